"""Reproduce the paper's comparison (Table 2, Fig. 3-4) as a method x seed grid on one machine.

    python experiments/reproduce.py                       # the default grid, 3 seeds, 2 M env steps each
    python experiments/reproduce.py --seeds 10            # the issue's 10 seeds
    python experiments/reproduce.py --skip-existing       # resume: reuse finished runs
    python experiments/reproduce.py --report-only --methods all   # aggregate runs/reproduce/*

Each run is a subprocess (experiments/train.py, train_offpolicy.py or train_brax_sac.py with the
method's flags), --parallel of them at a time; on a GPU, `--backend mjx --vmap-seeds` trains all
seeds of a PPO-family method in one process. The aggregate goes to
docs/results/old_learner_grid.md, docs/results/reproduce.json and docs/figures/reproduce_*.png; runs missing from --runs-dir
enter it through their records in the earlier reproduce.json.

The methods, the scheduling, the statistics and the report are mjx_grasp.comparison's grid,
schedule, stats and report (their docstrings define what the report's numbers mean).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mjx_grasp.comparison import grid, report, schedule, stats  # noqa: E402
from mjx_grasp.config import BACKENDS  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", default=",".join(grid.DEFAULT_METHODS),
                   help=f"comma-separated, from {', '.join(grid.METHODS)}; or 'all'")
    p.add_argument("--seeds", type=int, default=schedule.DEFAULT_SEEDS,
                   help=f"seeds 0..N-1 per method (the issue asks for {grid.ISSUE_SEEDS})")
    p.add_argument("--first-seed", type=int, default=0,
                   help="train seeds FIRST..N-1 only (another machine has the rest); the report "
                        "still aggregates 0..N-1")
    p.add_argument("--total-steps", type=int, default=schedule.DEFAULT_TOTAL_STEPS, help="env steps per run")
    p.add_argument("--parallel", type=int, default=schedule.DEFAULT_PARALLEL, help="training subprocesses at a time")
    p.add_argument("--runs-dir", default="runs/reproduce", help="relative to the repository")
    p.add_argument("--eval-episodes", type=int, default=schedule.DEFAULT_EVAL_EPISODES)
    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help="passed to train.py (its default: native without a GPU)")
    p.add_argument("--vmap-seeds", action="store_true",
                   help="with --backend mjx: the PPO family's seeds of each method train vmapped in "
                        "one process (experiments/train.py --seeds); the off-policy baselines and "
                        "brax's SAC still run one process per seed")
    p.add_argument("--skip-existing", action="store_true",
                   help="reuse runs that have summary.json; resume interrupted ones")
    p.add_argument("--report-only", action="store_true", help="aggregate existing runs only")
    p.add_argument("--report", default="docs/results/old_learner_grid.md")
    p.add_argument("--json", default="docs/results/reproduce.json")
    p.add_argument("--figures-dir", default="docs/figures")
    p.add_argument("--records", default=None,
                   help="an earlier report's JSON (default: the --json file it is about to replace): "
                        "runs missing from --runs-dir enter the tables through their records "
                        "there ('' to use only --runs-dir)")
    p.add_argument("--smooth", type=int, default=20, help="moving-average window (iterations) of the figures")
    args = p.parse_args(argv)
    args.method_list = grid.select(args.methods)
    unknown = [m for m in args.method_list if m not in grid.METHODS]
    if unknown:
        p.error(f"unknown methods {unknown}; choose from {list(grid.METHODS)}")
    if args.vmap_seeds and args.backend != "mjx":
        p.error("--vmap-seeds needs --backend mjx (plain MuJoCo scenes are stepped on the host, "
                "one process per seed)")
    if args.seeds <= 0:
        p.error(f"--seeds must be positive, got {args.seeds}")
    if not 0 <= args.first_seed < args.seeds:
        p.error(f"--first-seed must lie in [0, --seeds), got {args.first_seed} with --seeds {args.seeds}")
    return args


def grid_options(args) -> schedule.GridOptions:
    return schedule.GridOptions(root=ROOT, runs_dir=Path(args.runs_dir), total_steps=args.total_steps,
                                eval_episodes=args.eval_episodes, backend=args.backend,
                                skip_existing=args.skip_existing, vmap_seeds=args.vmap_seeds,
                                parallel=args.parallel)


def grid_command(args) -> str:
    """The grid's command line, as the report's JSON records it."""
    return "python experiments/reproduce.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in (("methods", args.methods), ("seeds", args.seeds),
                                                   ("total_steps", args.total_steps),
                                                   ("parallel", args.parallel)))


def main(argv=None) -> dict:
    args = parse_args(argv)
    seeds = list(range(args.seeds))
    opts = grid_options(args)
    if not args.report_only:
        t0 = time.perf_counter()
        status = schedule.run_grid(args.method_list, seeds[args.first_seed:], opts)
        failed = [s for s in status if s["status"] not in ("ok", "reused")]
        print(f"[reproduce] grid done in {time.perf_counter() - t0:.0f} s; "
              f"{len(failed)} failed: {failed}", flush=True)
    records_path = None if args.records == "" else ROOT / (args.json if args.records is None else args.records)
    previous = stats.load_previous(records_path)
    try:
        results = stats.aggregate(args.method_list, seeds, opts.runs, args.smooth,
                                  stats.usable_records(previous, args.total_steps), root=ROOT)
    except ValueError as e:
        raise SystemExit(str(e))
    if not results:
        raise SystemExit(f"no finished runs under {args.runs_dir}")
    return report.write_report(results, ROOT / args.report, ROOT / args.json, ROOT / args.figures_dir,
                               total_steps=args.total_steps, window=args.smooth,
                               command=grid_command(args), previous=previous)


if __name__ == "__main__":
    main()
