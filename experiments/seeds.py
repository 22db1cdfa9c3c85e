"""K seeds of one training configuration, one train.py process each, summarised per seed.

    python experiments/seeds.py --name default_cpu --seeds 100-109
    python experiments/seeds.py --name default_2048 --seeds 100-104 -- --num-envs 2048
    python experiments/seeds.py --name paper_64 --seeds 0-2 -- --preset paper --num-envs 64 --total-steps 1000000
    python experiments/seeds.py --name configs --combine default_2048,paper_64

Everything after `--` goes to experiments/train.py unchanged. Each seed trains into
runs/seeds/<name>/s<seed> (with --skip-existing, finished seeds are reused and killed ones
resume) and the table goes
to runs/results/seeds_<name>.json and .md (--results docs/results for the repository's own): per seed, final success and collision rate on 1,000
held-out resets and on the 1,000-episode boundary set (exported NumPy policy, plain MuJoCo, for
the native backend), time-to-95 % (evaluation.time_to_target), the training episodes' violation
rate over the last 20 % of training, and the wall-clock of the whole command (compile and
evaluation included). --combine puts the tables of earlier calls side by side, one row per
configuration (T1+T2 pools the seeds of tables run with the same flags), into
docs/results/seeds_<name>.json and .md; nothing trains. Every table of
seeds also gets seeds_<name>.png, the seeds' periodic evaluations and training collisions over
env steps; --curves A,B,... draws that figure for the runs of earlier tables together. --versus A,B tests
A against B column by column (Welch's test on the rates, a log-rank test on time-to-95 % with
the seeds that never got there censored), each an earlier table's name (T1+T2 pools the seeds
of tables of one configuration) or a folder of the comparison's records
(docs/results/records/<arm>/<method>); nothing trains either.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.evaluate import plots  # noqa: E402
from mjx_grasp.runs import run_files, run_folder  # noqa: E402
from mjx_grasp.study.comparison import inference  # noqa: E402
from mjx_grasp.evaluate.evaluation import POOLED_COLLISIONS_TARGET, SEED_TARGETS  # noqa: E402
from mjx_grasp.study import seed_tables  # noqa: E402
from mjx_grasp.study.seed_tables import aggregate, markdown, mean_ci, mean_cell, pct, seed_record  # noqa: E402
from mjx_grasp.study.seeds import (boundary_of, parse_seeds, robustness_of, run_dir,  # noqa: E402
                                   seed_text, train_seed)


def run_seed(name: str, seed: int, train_args: list[str], runs: Path, skip_existing: bool,
             jobs: int = 1) -> dict:
    out = run_dir(runs, name, seed)
    if skip_existing and (out / "summary.json").is_file():
        print(f"[seeds] {name} seed {seed}: reusing {out}", flush=True)
    elif run_folder.existing_run(out) and not skip_existing:
        raise SystemExit(f"[seeds] {out} already holds a run: --skip-existing reuses it (or "
                         "continues it from its checkpoints), or choose another --name")
    else:  # with --skip-existing a run killed before continues from its checkpoints
        try:
            train_seed(ROOT / "experiments" / "train.py", seed, out, train_args, jobs=jobs, cwd=ROOT,
                       say=lambda msg: print(f"[seeds] {name} {msg}", flush=True))
        except RuntimeError as e:
            raise SystemExit(f"[seeds] {e}") from None
    summary = json.loads((out / "summary.json").read_text())
    if "boundary" not in summary and (out / "policy.npz").is_file():
        summary["boundary"] = boundary_of(out / "policy.npz", seed)
        run_files.write_json(out / "summary.json", summary)
    if "robustness" not in summary and (out / "policy.npz").is_file():
        summary["robustness"] = robustness_of(out / "policy.npz", seed)
        run_files.write_json(out / "summary.json", summary)
    return seed_record(seed, out)


def plot_seeds(run_dirs: list[Path], out_png: Path, title: str) -> int:
    """Every run's learning curves in one figure (plots.seed_curves); the number plotted."""
    runs = [plots.read_jsonl(d / "metrics.jsonl") for d in run_dirs
            if (d / "metrics.jsonl").is_file()]
    if runs:
        plots.seed_curves(runs, out_png, title=title)
    return len(runs)


def seeds_arg(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def read_tables(spec: str, results: Path, missing) -> list[dict]:
    """The earlier tables T1+T2+... names (results/seeds_<T>.json); missing(name, path) is the
    message for one that is not there."""
    reports = []
    for name in spec.split("+"):
        path = results / f"seeds_{name}.json"
        if not path.is_file():
            raise SystemExit(missing(name, path))
        reports.append(json.loads(path.read_text()))
    return reports


def combine(parts: list[str], results: Path) -> dict:
    """One row per earlier table (results/seeds_<part>.json), or per T1+T2+... of tables run
    with the same train.py flags, their seeds pooled: its configuration and aggregates."""
    rows = []
    for part in parts:
        reports = read_tables(part, results, lambda name, path: (
            f"[seeds] no table {path}; run `seeds.py --name {name}` first"))
        first = reports[0]
        differ = [r["name"] for r in reports if r["train_args"] != first["train_args"]]
        if differ:
            raise SystemExit(f"[seeds] {part}: {', '.join(differ)} ran with other train.py flags "
                             f"than {first['name']}; only tables of one configuration pool")
        recs = [rec for r in reports for rec in r["seeds"]]
        reached = [r["time_to_95_env_steps"] for r in recs if r["time_to_95_reached"]]
        rows.append({"name": part, "train_args": first["train_args"],
                     "num_envs": sorted({r["num_envs"] for r in recs}),
                     "seeds": [r["seed"] for r in recs],
                     "host": "; ".join(sorted({r["host"] for r in reports})),
                     "jobs": max(r.get("jobs", 1) for r in reports),
                     "git_commit": ", ".join(dict.fromkeys(r["git_commit"] for r in reports)),
                     "success_range": [min(r["success"] for r in recs), max(r["success"] for r in recs)],
                     "time_to_95_reached": len(reached),
                     "time_to_95_env_steps_reached": mean_ci(reached) if reached else None,
                     "aggregate": aggregate(recs, first["targets"])})
    return {"parts": rows}


def combined_markdown(name: str, table: dict, command: str) -> str:
    lines = [f"# {name}", "", f"`{command}`", "",
             "One row per configuration (its own table: docs/results/seeds_<configuration>.md); "
             "mean +- 95 % CI over its seeds. Time to 95 %: the first periodic evaluation with >= "
             "95 % success and <= 1 % collisions, averaged over the seeds that got there.", "",
             "| configuration | train.py flags | envs | seeds | success | success range | "
             "collisions (pooled) | boundary success / collisions | seeds at 95 % | time to 95 % "
             "(env steps) | training violations, last 20 % | wall-clock |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in table["parts"]:
        a = row["aggregate"]
        t = row["time_to_95_env_steps_reached"]
        lo, hi = row["success_range"]
        steps = "-" if t is None else f"{t[0] / 1e6:.2f} M"
        lines.append(
            f"| {row['name']} | `{' '.join(row['train_args']) or '(defaults)'}` | "
            f"{', '.join(f'{n:,}' for n in row['num_envs'])} | {len(row['seeds'])} | "
            f"{mean_cell(a['success'], pct)} | {pct(lo)}-{pct(hi)} | {pct(a['pooled_collisions'])} | "
            f"{mean_cell(a['boundary_success'], pct)} / {mean_cell(a['boundary_collisions'], pct)} | "
            f"{row['time_to_95_reached']} of {len(row['seeds'])} | {steps} | "
            f"{mean_cell(a['training_violation_rate_last20'], pct)} | "
            f"{mean_cell(a['wall_clock_s'], lambda x: f'{x:.0f} s')} |")
    hosts = sorted({r["host"] for r in table["parts"]})
    shared = [r["name"] for r in table["parts"] if r["jobs"] > 1]
    lines += ["", f"Machine: {'; '.join(hosts)}."
              + (f" Wall-clock of {', '.join(shared)}: several seeds trained at once on the "
                 "same cores." if shared else ""), ""]
    return "\n".join(lines)


VERSUS_COLUMNS = (("success", "success, held-out"), ("collisions", "collisions, held-out"),
                  ("boundary_success", "success, boundary set"),
                  ("boundary_collisions", "collisions, boundary set"),
                  ("training_violation_rate_last20", "training violations, last 20 %"),
                  ("wall_clock_s", "wall-clock"))


def versus_rows(spec: str, results: Path) -> tuple[str, list[dict]]:
    """The per-seed rows of an earlier table (by name) or of a folder of comparison records."""
    folder = Path(spec)
    if folder.is_dir():
        from mjx_grasp.study.comparison import records, rerun  # noqa: PLC0415

        recs = records.load_records(folder.parent.parent, folder.parent.name).get(folder.name)
        if not recs:
            raise SystemExit(f"[seeds] no records s<seed>.json in {folder}")
        pooled, apart = records.poolable(recs)
        if apart:
            raise SystemExit(f"[seeds] {folder} mixes configurations (seeds "
                             f"{[r['seed'] for r in apart]} differ); they are never pooled")
        rows = []
        for rec in pooled:
            m = rerun.run_metrics(rec)
            rows.append({"seed": rec["seed"], "success": m["success"], "collisions": m["collisions"],
                         "boundary_success": m["boundary_success"],
                         "boundary_collisions": m["boundary_collisions"],
                         "training_violation_rate_last20": m["violations_last20"],
                         "wall_clock_s": m["wall_s"], "env_steps": rec["env_steps"],
                         "time_to_95_reached": m["reached"],
                         "time_to_95_env_steps": m["time_to_95"] if m["reached"] else None})
        return str(folder), rows
    reports = read_tables(spec, results, lambda name, path: (
        f"[seeds] {name!r} is neither a folder of records nor a table {path}"))
    return spec, [rec for r in reports for rec in r["seeds"]]


def versus(a: list[dict], b: list[dict]) -> dict:
    """Mean, std and n of each column for A and B, Welch's p, and the log-rank p of time-to-95 %."""
    out = {}
    for key, _ in VERSUS_COLUMNS:
        xa = [r[key] for r in a if r.get(key) is not None]
        xb = [r[key] for r in b if r.get(key) is not None]
        out[key] = {"a": inference.mean_ci(xa), "b": inference.mean_ci(xb),
                    "welch_p": inference.welch(xa, xb)}

    def times(rows):
        return ([r["time_to_95_env_steps"] if r["time_to_95_reached"] else r["env_steps"]
                 for r in rows], [bool(r["time_to_95_reached"]) for r in rows])

    (ta, ra), (tb, rb) = times(a), times(b)
    out["time_to_95"] = {"a": {"reached": sum(ra), "n": len(ra), "median_km": inference.km_median(ta, ra)},
                         "b": {"reached": sum(rb), "n": len(rb), "median_km": inference.km_median(tb, rb)},
                         "logrank_p": inference.logrank(ta, ra, tb, rb)}
    return out


def versus_markdown(name: str, a_name: str, b_name: str, table: dict, seeds_a, seeds_b,
                    command: str) -> str:
    def val(ms, key):
        if not ms or not ms["n"]:
            return "-"
        f = (lambda x: f"{x:.0f} s") if key == "wall_clock_s" else pct
        return f"{f(ms['mean'])} +- {f(ms['std'] or 0.0)} (n {ms['n']})"

    p = lambda x: "-" if x is None else f"{x:.2g}"
    lines = [f"# {name}", "", f"`{command}`", "",
             f"A: {a_name} (seeds {seeds_a}). B: {b_name} (seeds {seeds_b}). Mean +- std over "
             "seeds; Welch's test per column, uncorrected.", "",
             "| | A | B | p |", "|---|---:|---:|---:|"]
    for key, label in VERSUS_COLUMNS:
        c = table[key]
        lines.append(f"| {label} | {val(c['a'], key)} | {val(c['b'], key)} | {p(c['welch_p'])} |")
    t = table["time_to_95"]
    km = lambda m: "-" if m is None else f"{m / 1e6:.2f} M"
    lines.append(f"| time to 95 %: seeds reaching it, Kaplan-Meier median | {t['a']['reached']} of "
                 f"{t['a']['n']}, {km(t['a']['median_km'])} | {t['b']['reached']} of {t['b']['n']}, "
                 f"{km(t['b']['median_km'])} | {p(t['logrank_p'])} (log-rank) |")
    return "\n".join(lines + [""])


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    train_args = []
    if "--" in argv:
        k = argv.index("--")
        argv, train_args = argv[:k], argv[k + 1:]
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--name", default=None, help="names the run folder and the results files")
    p.add_argument("--seeds", type=seeds_arg, default=parse_seeds("100-104"),
                   help="e.g. 100-109 or 1,2,5 or 320-329,340")
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "seeds")
    p.add_argument("--results", type=Path, default=ROOT / "runs" / "results",
                   help="where the tables go and earlier ones are read from (the repository's "
                        "own: --results docs/results)")
    p.add_argument("--skip-existing", action="store_true",
                   help="reuse seeds that finished before; continue killed ones from their checkpoints")
    p.add_argument("--jobs", type=int, default=1,
                   help="seeds trained at once, each on (cores / jobs) native threads; the "
                        "wall-clock column then measures a shared host")
    p.add_argument("--target-success", type=float, default=SEED_TARGETS["success"])
    p.add_argument("--target-seed-collisions", type=float, default=SEED_TARGETS["collisions"])
    p.add_argument("--target-pooled-collisions", type=float, default=POOLED_COLLISIONS_TARGET)
    p.add_argument("--target-wall-s", type=float, default=None, help="wall-clock bound per seed")
    p.add_argument("--combine", default=None,
                   help="comma-separated names of earlier tables to put side by side; T1+T2 pools "
                        "tables of one configuration (trains nothing)")
    p.add_argument("--versus", default=None, metavar="A,B",
                   help="test table or records folder A against B; T1+T2 pools tables (trains "
                        "nothing)")
    p.add_argument("--curves", default=None, metavar="A,B,...",
                   help="plot the runs of earlier tables (runs/seeds/<name>/s*) in one figure, "
                        "docs/results/seeds_<name>.png (trains nothing)")
    p.add_argument("--readme", default=None, metavar="NAME",
                   help="rewrite the README's results table from the table NAME "
                        "(docs/results/seeds_<NAME>.json; trains nothing)")
    p.add_argument("--readme-file", type=Path, default=ROOT / "README.md")
    p.add_argument("--note", default="", help="a paragraph for the end of the table (what the "
                                              "figures cannot say, e.g. a shared or paused host)")
    args = p.parse_args(argv)
    if args.readme is not None:
        if train_args:
            p.error("--readme trains nothing: drop the train.py flags after --")
        report = seed_tables.read_report(args.results, args.readme)
        text = seed_tables.with_readme_block(args.readme_file.read_text(), report)
        args.readme_file.write_text(text)
        print(f"[seeds] {args.readme_file}: results table of {args.readme} "
              f"({len(report['seeds'])} seeds)")
        return report
    if args.name is None:
        p.error("--name is required (except with --readme)")
    if not args.name.replace("_", "").replace("-", "").isalnum():
        p.error(f"--name takes letters, digits, '_' and '-', got {args.name!r}")
    command = "python experiments/seeds.py " + shlex.join(argv) + (
        " -- " + shlex.join(train_args) if train_args else "")
    if args.versus is not None:
        specs = [x for x in args.versus.split(",") if x]
        if len(specs) != 2 or train_args:
            p.error("--versus takes two names A,B and no train.py flags")
        (a_name, a), (b_name, b) = (versus_rows(x, args.results) for x in specs)
        table = {"name": args.name, "command": command, "a": a_name, "b": b_name,
                 "seeds_a": [r["seed"] for r in a], "seeds_b": [r["seed"] for r in b],
                 **versus(a, b)}
        args.results.mkdir(parents=True, exist_ok=True)
        (args.results / f"seeds_{args.name}.json").write_text(json.dumps(table, indent=2) + "\n")
        text = versus_markdown(args.name, a_name, b_name, table, seed_text(table["seeds_a"]),
                               seed_text(table["seeds_b"]), command)
        (args.results / f"seeds_{args.name}.md").write_text(text + (f"\n{args.note}\n" if args.note else ""))
        print(text)
        return table
    if args.curves is not None:
        parts = [x for x in args.curves.split(",") if x]
        if train_args or not parts:
            p.error("--curves takes one or more table names and no train.py flags")
        missing = [x for x in parts if not (args.runs / x).is_dir()]
        if missing:
            p.error(f"no runs for {', '.join(missing)} under {args.runs}; train them first")
        dirs = sorted(d for x in parts for d in (args.runs / x).glob("s*") if d.is_dir())
        args.results.mkdir(parents=True, exist_ok=True)
        png = args.results / f"seeds_{args.name}.png"
        n = plot_seeds(dirs, png, f"{args.name}: {', '.join(parts)}")
        print(f"[seeds] {n} runs plotted to {png}")
        return {"name": args.name, "runs": n}
    if args.combine is not None:
        if train_args:
            p.error("--combine trains nothing: drop the train.py flags after --")
        parts = [x for x in args.combine.split(",") if x]
        if not parts:
            p.error("--combine needs at least one table name")
        table = {"name": args.name, "command": command, **combine(parts, args.results)}
        args.results.mkdir(parents=True, exist_ok=True)
        (args.results / f"seeds_{args.name}.json").write_text(json.dumps(table, indent=2) + "\n")
        text = combined_markdown(args.name, table, command) + (f"{args.note}\n" if args.note else "")
        (args.results / f"seeds_{args.name}.md").write_text(text)
        print(text)
        return table
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.jobs == 1:
        records = [run_seed(args.name, s, train_args, args.runs, args.skip_existing) for s in args.seeds]
    else:
        from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

        with ThreadPoolExecutor(args.jobs) as pool:
            records = list(pool.map(lambda s: run_seed(args.name, s, train_args, args.runs,
                                                       args.skip_existing, args.jobs), args.seeds))
    targets = {"success": args.target_success, "seed_collisions": args.target_seed_collisions,
               "pooled_collisions": args.target_pooled_collisions, "wall_s": args.target_wall_s}
    agg = aggregate(records, targets)
    prov = run_files.provenance()
    meta = {"command": command,
            "train_args": train_args, "jobs": args.jobs,
            "host": "; ".join(sorted({r["host"] or "unknown" for r in records})), "git_commit": prov["git_commit"],
            "targets": targets}
    report = {"name": args.name, **meta, "provenance": prov, "seeds": records, "aggregate": agg}
    if args.note:
        report["note"] = args.note
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / f"seeds_{args.name}.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"[seeds] table: {args.results / f'seeds_{args.name}.md'}")
    text = markdown(args.name, records, agg, meta) + (f"\n{args.note}\n" if args.note else "")
    (args.results / f"seeds_{args.name}.md").write_text(text)
    plot_seeds([args.runs / args.name / f"s{s}" for s in args.seeds],
               args.results / f"seeds_{args.name}.png", f"{args.name}: {shlex.join(train_args)}")
    print(text)
    return report


if __name__ == "__main__":
    main()
