"""The policy a finished run keeps with and without the boundary set in --select best.

    python experiments/reselect.py --name NAME --seeds 515-524     # a seeds.py study's runs
    python experiments/reselect.py runs/seeds/NAME/s* --name NAME   # or any run directories

`--select best` keeps the policy of one periodic evaluation (evaluation.select_policy). It
ranks them on the held-out periodic resets alone where they carry no boundary set, as before
train.py's --eval-boundary-during, and on held-out plus boundary success where they do. For each
run this script fills in the boundary set of every snapshot the run kept (RUN/evals/) where its
metrics.jsonl lacks it (16 episodes per corner, joint signs from generator 40,000 + seed, plain
MuJoCo and the exported NumPy policy, as in training), applies both rules, and gives the final
evaluation of each choice as train.py makes it (1,000 held-out resets from 10,000 + seed, the
1,000-episode boundary set from 30,000 + seed), evaluating the choice the run did not keep.
The choice leaves training untouched, so a run's two rows are the same seed trained once.
Writes runs/results/reselect_NAME.json and .md (or --results DIR, docs/results for the repository's own); the runs are not changed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from mjx_grasp.runs import run_evaluation, run_files
from mjx_grasp.study.reselection import reselect, table
from mjx_grasp.study.seeds import parse_seeds, run_dir

ROOT = Path(__file__).resolve().parents[1]


def seeds_arg(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", type=Path,
                   help="run directories of experiments/train.py (or --seeds of a seeds.py study)")
    p.add_argument("--name", required=True,
                   help="names the results: reselect_NAME.json and .md; with --seeds, the "
                        "seeds.py study whose runs to read (--runs/NAME/s<seed>)")
    p.add_argument("--seeds", type=seeds_arg, default=None,
                   help="seeds of the study NAME, in seeds.py's grammar (e.g. 515-524)")
    p.add_argument("--runs", dest="runs_root", type=Path, default=ROOT / "runs" / "seeds",
                   help="where seeds.py trained the study (default runs/seeds)")
    p.add_argument("--results", type=Path, default=ROOT / "runs" / "results",
                   help="where the tables go (the repository's own: --results docs/results)")
    p.add_argument("--episodes", type=int, default=run_evaluation.BOUNDARY_VALIDATION_EPISODES,
                   help="boundary-set episodes per snapshot (default %(default)s, as in training)")
    args = p.parse_args(argv)
    if bool(args.runs) == (args.seeds is not None):
        p.error("name the runs either as directories or as --seeds of the study --name")
    if args.seeds is not None:
        args.runs = [run_dir(args.runs_root, args.name, s) for s in args.seeds]
    for run in args.runs:
        missing = [f for f in ("summary.json", "policy.npz", "metrics.jsonl", "evals")
                   if not (run / f).exists()]
        if missing:
            p.error(f"{run} is not a finished run of experiments/train.py with snapshots "
                    f"(no {', '.join(missing)})")
    command = run_files.command_line(["experiments/reselect.py",
                                      *(sys.argv[1:] if argv is None else argv)])
    results = []
    with tempfile.TemporaryDirectory() as scratch:
        for run in sorted(args.runs):
            try:
                r = reselect(run, Path(scratch), args.episodes)
            except ValueError as e:
                raise SystemExit(f"reselect.py: error: {e}") from None
            results.append(r)
            h, b = r["rules"]["held_out"], r["rules"]["held_out_and_boundary"]
            print(f"[reselect] {run}: held-out rule {h['env_steps']:,} (boundary "
                  f"{h['boundary_success']:.3f}), both sets {b['env_steps']:,} (boundary "
                  f"{b['boundary_success']:.3f})", flush=True)
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / f"reselect_{args.name}.json").write_text(json.dumps(
        {"command": command, "provenance": run_files.provenance(), "runs": results}, indent=1))
    (args.results / f"reselect_{args.name}.md").write_text(table(args.name, command, results))
    return results


if __name__ == "__main__":
    main()
