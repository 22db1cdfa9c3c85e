"""The table of a batch of seeds: one record per seed's run folder, the aggregates and targets,
and its Markdown (the seeds page and the README's results table are both written from it)."""

from __future__ import annotations

import json
from pathlib import Path

from mjx_grasp.study.comparison import inference
from mjx_grasp.evaluate.evaluation import SEED_TARGETS, seed_targets_met


def seed_record(seed: int, out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    b = s.get("boundary") or {}
    t = s.get("time_to_target") or {}
    v = s.get("training_violations") or {}
    return {"seed": seed, "success": s["success_rate"], "collisions": s["collision_rate"],
            "episodes": s["episodes"], "boundary_success": b.get("success_rate"),
            "boundary_collisions": b.get("collision_rate"),
            "time_to_95_env_steps": t.get("env_steps") if t.get("reached") else None,
            "time_to_95_train_s": t.get("train_s") if t.get("reached") else None,
            "time_to_95_reached": bool(t.get("reached")),
            "kept_policy_env_steps": (s.get("policy_selection") or {}).get("env_steps"),
            "training_violation_rate_last20": v.get("rate_last"),
            "env_steps": s["env_steps"], "wall_clock_s": s.get("command_wall_s"),
            "train_s": s["wall_clock_s"], "num_envs": s["num_envs"], "backend": s["backend"],
            "latency_success": ((s.get("robustness") or {}).get("latency_1") or {}).get("success_rate"),
            "latency_collisions": ((s.get("robustness") or {}).get("latency_1") or {}).get("collision_rate"),
            "bias_success": ((s.get("robustness") or {}).get("target_bias_0.005") or {}).get("success_rate"),
            "bias_collisions": ((s.get("robustness") or {}).get("target_bias_0.005") or {}).get("collision_rate"),
            "git_commit": (s.get("provenance") or {}).get("git_commit"),
            "host": (s.get("provenance") or {}).get("host")}


def mean_ci(values: list[float]) -> tuple[float, float, float] | None:
    """Mean, sample std and the half-width of a 95 % t interval (nan for one value)."""
    ci = inference.mean_ci(values)
    if ci["n"] == 0:
        return None
    return ci["mean"], ci["std"] or 0.0, float("nan") if ci["ci"] is None else ci["ci"]


def aggregate(records: list[dict], targets: dict) -> dict:
    agg = {}
    for key in ("success", "collisions", "boundary_success", "boundary_collisions",
                "latency_success", "bias_success",
                "time_to_95_env_steps", "time_to_95_train_s", "training_violation_rate_last20",
                "wall_clock_s"):
        r = mean_ci([rec.get(key) for rec in records])
        agg[key] = None if r is None else {"mean": r[0], "std": r[1], "ci95": r[2]}
    agg["pooled_collisions"] = (sum(r["collisions"] * r["episodes"] for r in records)
                                / sum(r["episodes"] for r in records))
    agg["seeds_reaching_95"] = sum(r["time_to_95_reached"] for r in records)
    ok = lambda r: (r["success"] >= targets["success"] and r["collisions"] <= targets["seed_collisions"]
                    and (targets["wall_s"] is None
                         or (r["wall_clock_s"] is not None and r["wall_clock_s"] <= targets["wall_s"])))
    agg["seeds_meeting_target"] = sum(ok(r) for r in records)
    agg["all_seeds_meet_target"] = (agg["seeds_meeting_target"] == len(records)
                                    and agg["pooled_collisions"] <= targets["pooled_collisions"])
    # the other per-seed targets (evaluation.SEED_TARGETS), judged where the seed has the figure
    for target in ("boundary", "late_violations"):
        verdicts = [(r.get("seed"), seed_targets_met({
            "boundary_success": r["boundary_success"], "boundary_collisions": r["boundary_collisions"],
            "violations_last20": r["training_violation_rate_last20"]})[target]) for r in records]
        agg[f"{target}_target"] = {
            "met": sum(v is True for _, v in verdicts), "judged": sum(v is not None for _, v in verdicts),
            "missed_by": [seed for seed, v in verdicts if v is False]}
    return agg


def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def mean_cell(a: dict | None, fmt) -> str:
    """'mean +- ci95' of an aggregate entry; '-' for a missing one or interval."""
    if a is None:
        return "-"
    return f"{fmt(a['mean'])} +- {fmt(a['ci95']) if a['ci95'] == a['ci95'] else '-'}"


def markdown(name: str, records: list[dict], agg: dict, meta: dict) -> str:
    steps = lambda x: "not reached" if x is None else f"{x / 1e6:.2f} M"
    secs = lambda x: "-" if x is None else f"{x:.0f} s"
    lines = [f"# {name}", "", f"`{meta['command']}`", "",
             f"Machine: {meta['host']}"
             + (f", {meta['jobs']} seeds training at once" if meta.get("jobs", 1) > 1 else "")
             + f"; commit {meta['git_commit']}. Targets: success >= "
             f"{pct(meta['targets']['success'])}, collisions <= {pct(meta['targets']['seed_collisions'])} "
             f"per seed and <= {pct(meta['targets']['pooled_collisions'])} pooled"
             + (f", within {meta['targets']['wall_s']:.0f} s" if meta['targets']['wall_s'] else "") + ".", "",
             "| seed | success | collisions | boundary success | boundary collisions | time to 95 % "
             "(env steps) | time to 95 % (train s) | training violations, last 20 % | wall-clock "
             "| 1-step latency: success / collisions | 5 mm target bias: success / collisions |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    both = lambda a, b: "-" if a is None else f"{pct(a)} / {pct(b)}"
    for r in records:
        lines.append(f"| {r['seed']} | {pct(r['success'])} | {pct(r['collisions'])} | "
                     f"{pct(r['boundary_success'])} | {pct(r['boundary_collisions'])} | "
                     f"{steps(r['time_to_95_env_steps'])} | {secs(r['time_to_95_train_s'])} | "
                     f"{pct(r['training_violation_rate_last20'])} | {secs(r['wall_clock_s'])} | "
                     f"{both(r.get('latency_success'), r.get('latency_collisions'))} | "
                     f"{both(r.get('bias_success'), r.get('bias_collisions'))} |")

    def cell(key, fmt):
        return mean_cell(agg[key], fmt)

    lines.append(f"| mean +- 95 % CI | {cell('success', pct)} | {cell('collisions', pct)} | "
                 f"{cell('boundary_success', pct)} | {cell('boundary_collisions', pct)} | "
                 f"{cell('time_to_95_env_steps', steps)} | {cell('time_to_95_train_s', secs)} | "
                 f"{cell('training_violation_rate_last20', pct)} | {cell('wall_clock_s', secs)} | "
                 f"{cell('latency_success', pct)} | {cell('bias_success', pct)} |")
    lines += ["", f"Pooled collisions {pct(agg['pooled_collisions'])}; {agg['seeds_reaching_95']} of "
              f"{len(records)} seeds reached 95 % success with <= 1 % collisions in a periodic "
              f"evaluation (the others are censored at their budget); {agg['seeds_meeting_target']} of "
              f"{len(records)} meet the per-seed target above.{other_targets(agg)}", ""]
    return "\n".join(lines)


def other_targets(agg: dict) -> str:
    """The sentence on the boundary-set and late-violation targets, where any seed has them."""
    parts = []
    for key, label in (("boundary_target", f"the boundary set (>= {pct(SEED_TARGETS['boundary_success'])} "
                                             f"success, <= {pct(SEED_TARGETS['boundary_collisions'])} "
                                             "collisions)"),
                       ("late_violations_target", "late training violations <= "
                                                  f"{pct(SEED_TARGETS['violations_last20'])}")):
        t = agg.get(key)
        if t and t["judged"]:
            missed = t["missed_by"]
            parts.append(f"{label}: {t['met']} of {t['judged']}"
                         + (f" (missed by seed{'s' if len(missed) > 1 else ''} "
                            f"{', '.join(str(x) for x in missed)})" if missed else ""))
    return f" Of the seeds with the figure, {'; '.join(parts)}." if parts else ""


README_BEGIN = "<!-- results table: python experiments/seeds.py --results docs/results --readme {name} -->"
README_END = "<!-- end of results table -->"


def table_lines(text: str) -> list[str]:
    """The Markdown table of a seeds page (the lines from its header row to its mean row)."""
    lines = text.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("| seed |"))
    end = next(k for k in range(start, len(lines)) if not lines[k].startswith("|"))
    return lines[start:end]


def page(report: dict) -> str:
    """The seeds page (docs/results/seeds_<name>.md) of a report as seeds.py writes it."""
    meta = {k: report[k] for k in ("command", "train_args", "jobs", "host", "git_commit", "targets")}
    text = markdown(report["name"], report["seeds"], report["aggregate"], meta)
    return text + (f"\n{report['note']}\n" if report.get("note") else "")


def readme_block(report: dict) -> str:
    """The README's results table of a report, between its markers."""
    return "\n".join([README_BEGIN.format(name=report["name"]), "", *table_lines(page(report)), "",
                      README_END])


def with_readme_block(readme: str, report: dict) -> str:
    """The README text with its results table replaced by the one of `report`."""
    begin = README_BEGIN.format(name=report["name"])
    if begin not in readme or README_END not in readme:
        raise ValueError(f"the README has no results table of {report['name']!r} "
                         f"(no line {begin!r} followed by {README_END!r})")
    head, rest = readme.split(begin, 1)
    _, tail = rest.split(README_END, 1)
    return head + readme_block(report) + tail


def read_report(results: Path, name: str) -> dict:
    path = results / f"seeds_{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"no seeds table {path}; run `experiments/seeds.py --name {name}` first")
    return json.loads(path.read_text())
