"""The paper's comparison (Table 2, Fig. 3-4) as a method x seed grid, in four parts:

    grid       the methods (flags, labels, colours), the sweep points and the paper's values
    schedule   training the grid: one subprocess per run (or per method with vmapped seeds),
               several at a time, reusing or resuming finished runs
    stats      reading runs (or an earlier report's records of them) and their statistics:
               final reward / cost, convergence, sample efficiency, seed means, Welch's tests
    report     docs/results/old_learner_grid.md, docs/results/reproduce.json; figures draws the curves

experiments/reproduce.py is the command line over them. The definitions the report uses are
in stats' docstring; each run's cost limit is the one its recorded train_config states.
"""
