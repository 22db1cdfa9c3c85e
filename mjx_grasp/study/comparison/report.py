"""The comparison's report (docs/results.md and comparison.json): per arm, its methods' figures,
the tests against DWL-PPO, the seed targets and the verdict, written from the records."""

from __future__ import annotations

import json
import os
from pathlib import Path


from mjx_grasp.study.comparison import inference
from mjx_grasp.study.seeds import seed_text
from mjx_grasp.study.comparison.grid import METHODS, PAPER_UPDATE
from mjx_grasp.evaluate.evaluation import SEED_TARGETS
from mjx_grasp.study.comparison.figures import plot_frontier, plot_reached, plot_training_collisions
from mjx_grasp.study.comparison.rerun import ARMS, ARM_METHODS, EQUIVALENCE_AGAINST, METRICS, MIN_TESTED_SEEDS, OFFPOLICY_METHODS, REFERENCE, REPORTED_ARMS, compare, equivalence, frontier_points, methods_not_run, seeds_asked, summarize


def equivalence_markdown(eq: dict) -> str:
    parts = [f"{METRICS[m][0]} {100 * r['difference']:+.1f} points, 95 % interval "
             f"[{100 * r['low']:+.1f}, {100 * r['high']:+.1f}] "
             + (f"(TOST p = {_p(r['p'])})" if r["p"] is not None
                else "(no TOST: every seed of both scored the same)")
             for m, r in eq["metrics"].items()]
    n = next(iter(eq["metrics"].values()))["n"]
    return (f"Equivalence, {METHODS[eq['a']]['label']} ({n[0]} seeds) minus "
            f"{METHODS[eq['b']]['label']} ({n[1]} seeds), within +-{100 * eq['margin']:.0f} points: "
            + "; ".join(parts) + ". A TOST p below 0.05 shows the two equivalent within the margin; "
            "a larger one shows nothing either way.")


def _pct(ci: dict) -> str:
    if ci is None or ci["mean"] is None:
        return "-"
    half = "" if ci["ci"] is None else f" +- {100 * ci['ci']:.1f}"
    return f"{100 * ci['mean']:.1f}{half} %"


def _count(ci: dict) -> str:
    if ci is None or ci["mean"] is None:
        return "-"
    half = "" if ci["ci"] is None else f" +- {ci['ci']:,.0f}"
    return f"{ci['mean']:,.0f}{half}"


def _secs(ci: dict) -> str:
    return "-" if ci is None or ci["mean"] is None else f"{ci['mean']:.0f} s"


def _ttt(t: dict) -> str:
    med = t["median_km"]
    when = "not reached by half" if med is None else f"{med / 1e6:.2f} M ({med / PAPER_UPDATE:.0f} updates)"
    return f"{when}; {t['reached']} of {t['n']} reached"


def _difference(metric: str, d: dict | None) -> str:
    """A difference and its interval: episodes for counts, points for rates."""
    if d is None:
        return "-"
    if metric == "colliding_until_95":
        return f"{d['difference']:+,.0f} [{d['low']:+,.0f}, {d['high']:+,.0f}]"
    return f"{100 * d['difference']:+.1f} [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"


def _p(p) -> str:
    return "-" if p is None else f"{p:.2g}"


def arm_markdown(arm: str, summary: dict, tests: list[dict], command: str) -> list[str]:
    lines = [f"## Arm `{arm}`: {ARMS[arm]['label']}", "", f"`{command}`", ""]
    lines += ["Each cell: the mean over seeds +- the half-width of its 95 % t-interval.", "",
              "| method | seeds | success | collisions | boundary success | boundary collisions "
              "| time to 95 % (Kaplan-Meier median) | colliding training episodes until 95 % "
              "| training violations, last 20 % | wall-clock |",
              "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    for method, s in summary.items():
        st = s["stats"]
        wall = st["wall_s"]
        lines.append(f"| {s['label']} | {len(s['seeds'])} | {_pct(st['success'])} | {_pct(st['collisions'])} "
                     f"| {_pct(st['boundary_success'])} | {_pct(st['boundary_collisions'])} "
                     f"| {_ttt(st['time_to_95'])} | {_count(st['colliding_until_95'])} "
                     f"| {_pct(st['violations_last20'])} "
                     f"| {_secs(wall)} |")
    lines.append("")
    lines += seed_targets_markdown(summary)
    lines.append("Means with 95 % t-intervals over seeds. Time to 95 %: the first periodic evaluation "
                 "(256 held-out resets) with >= 95 % success and <= 1 % collisions; seeds that never "
                 "got there are censored at the budget, and so is their count of colliding training "
                 "episodes. The wall-clock includes compile and evaluations and depends on how many "
                 "runs shared the machine (hosts in the records). Seeds and config hashes per method: "
                 + "; ".join(f"{m} {seed_text(s['seeds'])} ({s['config_hash']})" for m, s in summary.items())
                 + ".")
    lines.append("Where they trained: " + "; ".join(
        f"{m}: commits {', '.join(s['git_commits'])} on {', '.join(s['hosts'])}" for m, s in summary.items()) + ".")
    apart = {m: s["left_out"] for m, s in summary.items() if s["left_out"]}
    if apart:
        lines.append("Records of another configuration, not pooled: "
                     + "; ".join(f"{m}: " + ", ".join(f"seed {x['seed']} ({x['config_hash']})" for x in v)
                                 for m, v in apart.items()) + ".")
    if tests:
        tested = sum(t["p"] is not None for t in tests)
        untested = (f"; the other {len(tests) - tested} have none: fewer than two seeds a side, or "
                    "no seed at 95 % for the log-rank test"
                    if tested < len(tests) else "")
        lines += ["", f"DWL-PPO against each method (Holm's correction over the {tested} tests with "
                  f"a p-value{untested}; "
                  "the difference is DWL-PPO minus the method, in points for rates, with its 95 % "
                  "Welch interval):", "",
                  "| method | metric | difference | test | p | p (Holm) |", "|---|---|---:|---|---:|---:|"]
        for t in tests:
            lines.append(f"| {summary[t['method']]['label']} | {METRICS[t['metric']][0]} "
                         f"| {_difference(t['metric'], t.get('difference'))} | {t['test']} "
                         f"| {_p(t['p'])} | {_p(t['p_holm'])} |")
    lines.append("")
    lines += verdict(arm, summary, tests)
    return lines


def seed_targets_markdown(summary: dict) -> list[str]:
    """How many seeds of each method meet the learning issue's per-seed targets."""
    t = SEED_TARGETS
    lines = [f"Seeds meeting the learning issue's per-seed targets: held-out (success >= "
             f"{100 * t['success']:.0f} %, collisions <= {100 * t['collisions']:.0f} %), boundary set "
             f"(success >= {100 * t['boundary_success']:.0f} %, collisions <= "
             f"{100 * t['boundary_collisions']:.0f} %), training violations over the last 20 % <= "
             f"{100 * t['violations_last20']:.0f} %, and all three:", "",
             "| method | seeds | held-out | boundary set | late violations | all three |",
             "|---|---:|---:|---:|---:|---:|"]
    for s in summary.values():
        c = s["stats"]["seeds_meeting"]
        if s["runs"]:
            lines.append(f"| {s['label']} | {len(s['runs'])} | {c['held_out']} | {c['boundary']} "
                         f"| {c['late_violations']} | {c['all_three']} |")
    return lines + [""]


# Not the late training success: late episodes that do not succeed mostly collide, so the
# two rates are near complements and their correlation says nothing. Seeds that never reached
# 95 % rank at the budget, tied.
LATE_CORRELATES = {"time_to_95": "time to 95 % (env steps)",
                   "boundary_success": "success, boundary set"}


def late_violation_correlates(runs: list[dict]) -> dict:
    """Across one method's seeds: Spearman's rank correlation of the late training violations
    with what else a seed did, so that a report can say what the violations follow."""
    out = {}
    for key in LATE_CORRELATES:
        pairs = [(r["violations_last20"], r[key]) for r in runs
                 if r.get("violations_last20") is not None and r.get(key) is not None]
        out[key] = inference.spearman(*zip(*pairs)) if len(pairs) >= 10 else None
    return out


def late_correlates_markdown(label_: str, rho: dict) -> str:
    tested = {k: v for k, v in rho.items() if v is not None}
    parts = [f"{LATE_CORRELATES[k]} {v['rho']:+.2f} (p = {v['p']:.2g})" for k, v in tested.items()]
    n = max(v["n"] for v in tested.values())
    return (f"The late training violations against what else a seed did, over {label_}'s {n} "
            f"seeds (Spearman's rank correlation): " + "; ".join(parts) + ". A positive "
            "correlation with the time to 95 % means the seeds that converge later are the ones "
            "that still collide late.")


def verdict(arm: str, summary: dict, tests: list[dict]) -> list[str]:
    """What the data support, in plain words, from the tests as they came out."""
    if REFERENCE not in summary:
        return ["No DWL-PPO records in this arm yet: nothing is compared."]
    if not tests:
        if len(summary) == 1:
            return ["Only DWL-PPO has records in this arm yet: nothing is compared."]
        return [f"No other method has {MIN_TESTED_SEEDS} seeds yet: nothing is tested."]
    sig = [t for t in tests if t["p_holm"] is not None and t["p_holm"] < 0.05]
    ref = summary[REFERENCE]["stats"]
    out = []
    if not sig:
        out.append("No difference between DWL-PPO and another method is significant at 5 % after "
                   "Holm's correction, at these seed counts; the data do not support a claim "
                   "either way.")
    for t in sig:
        other = summary[t["method"]]["stats"]
        key = t["metric"]
        if key == "time_to_95":
            desc = f"{_ttt(ref[key])}, against {_ttt(other[key])}"
        else:
            desc = (f"{_pct(ref[key])} against {_pct(other[key])}" if key != "colliding_until_95"
                    else f"{_count(ref[key])} against {_count(other[key])}")
        out.append(f"- DWL-PPO differs from {summary[t['method']]['label']} in "
                   f"{METRICS[key][0]} ({desc}; p = {t['p_holm']:.2g} after Holm).")
    short = [f"{m} ({len(s['seeds'])} of {seeds_asked(arm, m)})" for m, s in summary.items()
             if len(s["seeds"]) < seeds_asked(arm, m)]
    if short:
        out += ["", "Fewer seeds so far than the comparison asks for: " + ", ".join(short) + "."]
    untested = [f"{m} ({len(s['seeds'])})" for m, s in summary.items()
                if m != REFERENCE and len(s["seeds"]) < MIN_TESTED_SEEDS]
    if untested:
        out += ["", f"Described, without intervals or tests, until they have {MIN_TESTED_SEEDS} "
                    "seeds: " + ", ".join(untested) + "."]
    missing = methods_not_run(arm, summary)
    if missing:
        out += ["", "Asked for and not run yet in this arm: " + ", ".join(
            f"{m} ({seeds_asked(arm, m)} seeds)" for m in missing) + "."]
    return out


def earlier_offpolicy_markdown(grid_json: Path) -> list[str]:
    """TD3, DDPG and SAC on the paper's task: the earlier grid's figures (its reproduce.json),
    which this arm reuses, the task being the same (the literal reward, the reset ranges as
    they are, the arm servoing while the gripper closes)."""
    if not Path(grid_json).is_file():
        return []
    methods = json.loads(Path(grid_json).read_text())["methods"]
    parts = []
    for m in OFFPOLICY_METHODS:
        if m not in methods:
            continue
        agg = methods[m]["aggregate"]
        parts.append(f"{METHODS[m]['label']} {len(methods[m]['seeds'])} seeds, "
                     f"{agg['eval_success_rate']['mean'] * 100:.1f} % success and "
                     f"{agg['eval_collision_rate']['mean'] * 100:.1f} % collisions")
    if not parts:
        return []
    return ["", "TD3, DDPG and SAC are not rerun in this arm: on its task (the paper's literal "
                "reward, the reset ranges as they are) their records are the earlier grid's "
                "(2 M env steps, 16 scenes, 1,000 held-out resets; no boundary set or periodic "
                "evaluations): " + "; ".join(parts) + "."]


BRAX_REFERENCES = (("brax_ppo", "brax's PPO (Playground's manipulation config)"),
                   ("brax_sac", "brax's SAC"))


def brax_reference_markdown(results_dir: Path) -> list[str]:
    """brax's own learners on the default task, one seed each on a GPU: the summaries
    `experiments/gpu_measure.sh brax` returned (docs/results/gpu_<card>_brax_<learner>.json),
    final figures in plain MuJoCo. Reward-only references, so outside the tests."""
    rows = []
    for name, text in BRAX_REFERENCES:
        for path in sorted(Path(results_dir).glob(f"gpu_*_{name}.json")):
            s = json.loads(path.read_text())
            b = s.get("boundary") or {}
            link = os.path.relpath(path, Path(results_dir).parent)
            bnd = (f"{b['success_rate'] * 100:.1f} % / {b['collision_rate'] * 100:.1f} %"
                   if b else "-")
            rows.append(f"| {text} | {s['env_steps'] / 1e6:.1f} M | {s['success_rate'] * 100:.1f} % "
                        f"/ {s['collision_rate'] * 100:.1f} % | {bnd} | {s['card']}, "
                        f"{s['wall_clock_s']:.0f} s | [{path.name}]({link}) |")
    if not rows:
        return []
    return ["", "brax's own learners on this arm's task (reward only, the cost recorded; one seed "
                "each, MJX on a GPU, `bash experiments/gpu_measure.sh brax`; final figures on the "
                "same 1,000 held-out resets and boundary set, in plain MuJoCo). One seed is a "
                "description, not a test:", "",
            "| learner | env steps | success / collisions, held-out | success / collisions, "
            "boundary set | card, training | summary |", "|---|---:|---:|---:|---|---|"] + rows


def write_report(by_arm: dict, report: Path, json_path: Path, fig_dir: Path,
                 commands: dict[str, str]) -> dict:
    """docs/results.md, docs/results/comparison.json and the figures, from the records of every
    arm."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    figs = os.path.relpath(fig_dir, report.parent)
    old_grid = os.path.relpath(report.parent / "results" / "old_learner_grid.md", report.parent)
    lines = ["# Results: the paper's comparison on the new default learner", "",
             "Every record below was trained on the capture task (success: both pads on the target "
             "once the gripper closed, on the earlier capsule pads), before the default task "
             "became grasp, lift and hold on 2026-12-22; no arm has been rerun on the lift task yet. "
             "Rerunning an arm today trains on today's scene and task.", "",
             "Generated by `python experiments/compare.py --docs --report-only` from the committed records "
             "in docs/results/records/ (one JSON file per run: its curves, its final evaluation, "
             "its git commit and the hash of its config). Definitions: "
             "`mjx_grasp/study/comparison/rerun.py`. The earlier grid on the old learner (every method "
             "including TD3, DDPG and SAC, 2 M env steps on the retired `cpu` preset: 64 scenes) is "
             f"[{old_grid}]({old_grid}).", ""]
    out = {"arms": {}}
    for arm in REPORTED_ARMS:
        by_method = by_arm.get(arm, {})
        if not by_method:
            lines += [f"## Arm `{arm}`: {ARMS[arm]['label']}", "", "No records yet: "
                      f"`{commands.get(arm, 'python experiments/compare.py --docs --arm ' + arm)}`.", ""]
            continue
        ordered = {m: by_method[m] for m in sorted(by_method, key=_order)}
        summary = summarize(ordered)
        tests = compare(summary)
        lines += arm_markdown(arm, summary, tests, commands.get(arm, ""))
        if "earlier_offpolicy" in ARMS[arm].get("sections", ()):
            lines += earlier_offpolicy_markdown(report.parent / "results" / "reproduce.json")
        if "brax_reference" in ARMS[arm].get("sections", ()):
            lines += brax_reference_markdown(report.parent / "results")
        coll = fig_dir / f"comparison_{arm}_training_collisions.png"
        reached = fig_dir / f"comparison_{arm}_time_to_95.png"
        plot_training_collisions(summary, ordered, coll, f"collisions paid while learning ({arm} arm)")
        plot_reached(summary, reached, f"time to 95 % ({arm} arm)")
        lines += ["", f"![training collisions]({figs}/{coll.name})",
                  f"![time to 95 %]({figs}/{reached.name})", ""]
        equivalences = [eq for b in EQUIVALENCE_AGAINST
                        if (eq := equivalence(summary, b=b)) is not None and eq["metrics"]]
        for eq in equivalences:
            lines += [equivalence_markdown(eq), ""]
        rho = late_violation_correlates(summary[REFERENCE]["runs"]) if REFERENCE in summary else {}
        if any(v is not None for v in rho.values()):
            lines += [late_correlates_markdown(summary[REFERENCE]["label"], rho), ""]
        out["arms"][arm] = {"summary": {m: {k: v for k, v in s.items()} for m, s in summary.items()},
                            "tests": tests, "equivalence": equivalences,
                            "late_violation_correlates": rho}
    points = frontier_points(by_arm)
    if any(len(p) > 1 for p in points.values()):
        path = fig_dir / "comparison_frontier.png"
        plot_frontier(points, path)
        lines += ["## The success-collision frontier", "", f"`{commands.get('frontier', '')}`", "",
                  "| method | final d_max | seeds | success | collisions | boundary success "
                  "| boundary collisions | training violations, last 20 % |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for base, pts in points.items():
            for limit, s in pts:
                st = s["stats"]
                lines.append(f"| {METHODS[base]['label']} | {limit:g} | {len(s['seeds'])} "
                             f"| {_pct(st['success'])} | {_pct(st['collisions'])} "
                             f"| {_pct(st['boundary_success'])} | {_pct(st['boundary_collisions'])} "
                             f"| {_pct(st['violations_last20'])} |")
        lines += ["", f"![frontier]({figs}/{path.name})", ""]
        out["frontier"] = {b: [{"cost_limit_final": l, "seeds": s["seeds"], "stats": s["stats"]}
                               for l, s in pts] for b, pts in points.items()}
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text("\n".join(lines).rstrip() + "\n")
    json_path.write_text(json.dumps(out, indent=1, default=float) + "\n")
    return out


def _order(method: str) -> int:
    """The PPO family first, then TD3, DDPG and SAC, then sweep points."""
    known = ARM_METHODS + OFFPOLICY_METHODS
    return known.index(method) if method in known else len(known)
