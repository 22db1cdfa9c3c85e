"""The comparison on the new default learner: train what is missing, keep a record per run,
report from the records.

    python experiments/compare.py --arm default --methods dwl_ppo,ppo_lag --seeds 200-229 --jobs 2
    python experiments/compare.py --arm paper --methods dwl_ppo,ppo_lag,ppo --seeds 0-9 --jobs 2
    python experiments/compare.py --arm frontier --methods dwl_ppo_d0,ppo_lag_d0 --seeds 0-4
    python experiments/compare.py --adopt dwl_ppo=runs/seeds/default_cpu --arm default
    python experiments/compare.py --docs --report-only

Each (method, seed) without a record trains into runs/compare/<arm>/<method>/s<seed> (an
interrupted run resumes from its checkpoint), and its record goes to
runs/comparison/records/<arm>/<method>/s<seed>.json; the report (results.md, comparison.json,
figures/comparison_*.png beside them) reads the records only. With --docs the records and the
report are the repository's own: docs/results/records/ (committed), docs/results.md,
docs/results/comparison.json and docs/figures/.
--adopt METHOD=DIR records finished runs of the same arm trained elsewhere (DIR/s<seed>).
The arms, the per-run measures and the tests: mjx_grasp/study/comparison/rerun.py.
"""

from __future__ import annotations

import argparse
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.study.comparison import records, rerun
from mjx_grasp.study.comparison import report as comparison_report  # noqa: E402
from mjx_grasp.study.seeds import parse_seeds, seed_text, train_seed  # noqa: E402

_PRINT = threading.Lock()


def say(msg: str) -> None:
    with _PRINT:
        print(f"[compare] {msg}", flush=True)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arm", choices=list(rerun.ARMS), default="default")
    p.add_argument("--methods", default="dwl_ppo,ppo_lag", help="comma-separated")
    p.add_argument("--seeds", default="200-209", help="e.g. 200-229 or 1,2,5")
    p.add_argument("--jobs", type=int, default=2, help="training processes at a time")
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "compare")
    p.add_argument("--docs", action="store_true",
                   help="read and write the repository's own records and report (docs/results/"
                        "records, docs/results.md, docs/results/comparison.json, docs/figures); "
                        "without it everything goes under runs/comparison/")
    p.add_argument("--records", type=Path, default=None)
    p.add_argument("--report", type=Path, default=None)
    p.add_argument("--report-json", type=Path, default=None)
    p.add_argument("--figures", type=Path, default=None)
    p.add_argument("--adopt", action="append", default=[], metavar="METHOD=DIR",
                   help="record the finished runs DIR/s<seed> as METHOD of --arm")
    p.add_argument("--report-only", action="store_true", help="train nothing; report the records")
    p.add_argument("--no-report", action="store_true", help="train and record only")
    args = p.parse_args(argv)
    docs, mine = ROOT / "docs", ROOT / "runs" / "comparison"
    where = ({"records": docs / "results" / "records", "report": docs / "results.md",
              "report_json": docs / "results" / "comparison.json", "figures": docs / "figures"}
             if args.docs else
             {"records": mine / "records", "report": mine / "results.md",
              "report_json": mine / "comparison.json", "figures": mine / "figures"})
    for key, path in where.items():
        if getattr(args, key) is None:
            setattr(args, key, path)
    try:
        args.seed_list = parse_seeds(args.seeds)
    except ValueError as e:
        p.error(f"--seeds: {e}")
    args.method_list = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in args.method_list:
        try:
            rerun.method_flags(args.arm, m)
        except ValueError as e:
            p.error(str(e))
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    args.adoptions = []
    for item in args.adopt:
        method, sep, folder = item.partition("=")
        if not sep or not Path(folder).is_dir():
            p.error(f"--adopt expects METHOD=DIR with DIR a folder of s<seed> runs, got {item!r}")
        args.adoptions.append((method, Path(folder)))
    return args


def train_one(arm: str, method: str, seed: int, args) -> str:
    path = records.record_path(args.records, arm, method, seed)
    if path.is_file():
        return "recorded"
    out = args.runs / arm / method / f"s{seed}"
    if not (out / "summary.json").is_file():  # a run killed before continues from its checkpoints
        try:
            train_seed(ROOT / rerun.method_script(method), seed, out, rerun.method_flags(arm, method),
                       jobs=args.jobs, cwd=ROOT, say=lambda msg: say(f"{arm}/{method} {msg}"))
        except RuntimeError as e:
            say(f"{arm}/{method} FAILED: {e}")
            return "failed"
    records.write_record(records.build_record(out, method, arm, seed), args.records)
    say(f"{arm}/{method} seed {seed}: recorded")
    return "trained"


def adopt(arm: str, method: str, folder: Path, records_dir: Path) -> int:
    n = 0
    for run in sorted(folder.glob("s*")):
        if not (run / "summary.json").is_file():
            continue
        seed = int(run.name[1:])
        records.write_record(records.build_record(run, method, arm, seed), records_dir)
        n += 1
    say(f"adopted {n} runs of {folder} as {arm}/{method}")
    return n


def arm_commands(arm: str, by_method: dict, docs: bool = False) -> str:
    """The commands that train an arm's records: one per set of seeds shared by its methods."""
    by_seeds: dict[str, list[str]] = {}
    for method in sorted(by_method):
        seeds = seed_text(sorted({r["seed"] for r in by_method[method]}))
        by_seeds.setdefault(seeds, []).append(method)
    where = "--docs " if docs else ""
    return "`; `".join(f"python experiments/compare.py {where}--arm {arm} --methods {','.join(methods)} "
                       f"--seeds {seeds}" for seeds, methods in by_seeds.items())


def write_the_report(args) -> None:
    by_arm = {arm: records.load_records(args.records, arm) for arm in rerun.ARMS}
    if not any(by_arm.values()):
        raise SystemExit(f"no records under {args.records}: train some first")
    commands = {arm: arm_commands(arm, by_arm[arm], args.docs) for arm in by_arm if by_arm[arm]}
    comparison_report.write_report(by_arm, args.report, args.report_json, args.figures, commands)
    say(f"report: {args.report}")


def main(argv=None) -> None:
    args = parse_args(argv)
    for method, folder in args.adoptions:
        adopt(args.arm, method, folder, args.records)
    if not args.report_only and not args.adoptions:
        jobs = [(m, s) for s in args.seed_list for m in args.method_list]  # seed-major
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            status = list(pool.map(lambda job: train_one(args.arm, *job, args), jobs))
        failed = [job for job, st in zip(jobs, status) if st == "failed"]
        say(f"{len(jobs)} runs: {status.count('recorded')} already recorded, "
            f"{status.count('trained')} trained, {len(failed)} failed {failed or ''}")
    if not args.no_report:
        write_the_report(args)


if __name__ == "__main__":
    main()
