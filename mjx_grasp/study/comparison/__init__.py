"""The paper's comparison (Table 2, Fig. 3-4), arm by arm:

    grid       the methods (flags, labels, colours) and the paper's values
    records    one JSON record per run (docs/results/records/<arm>/<method>/s<seed>.json)
    rerun      training an arm's runs into records, and the report (docs/results.md) from them
    inference  the statistics: mean and t interval, Welch's test, TOST, Kaplan-Meier, log-rank

experiments/compare.py is the command line over them. The grid of the earlier learner
(docs/results/old_learner_grid.md, docs/results/reproduce.json) was written by
experiments/reproduce.py, retired after commit 605f828, which can still regenerate it.
"""
