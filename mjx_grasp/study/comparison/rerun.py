"""The comparison rerun on the new default learner, drawn from committed records (records.py).

Arms are data: docs/results/records/<arm>/arm.json, committed beside each arm's records (its
label, the flags every method of the arm shares, what it asks for; load_arms). Today's:
observed_obstacle (the default learner since seeds 505-514), default (the default learner as it
ran until its budget rose to 4.5 M env steps), before_hold, previous_default, paper (--preset
paper at 64 scenes for 2 M env steps) and frontier (the final cost limit swept). Every record
is of the capture task.

Per run (run_metrics): final success and collisions on the held-out resets and the boundary
set; time-to-95 % (evaluation.time_to_target; censored at the last evaluation when never
reached) in env steps and in the paper's updates of 20,000 env steps; the colliding training
episodes until then (the collisions paid while learning); the violation rate of the training
episodes over the last 20 % of the env steps. Per method: means with 95 % t-intervals over
seeds. DWL-PPO against each other method: Welch's test on each rate, the log-rank test on
time-to-95 %, and Holm's correction over all of these tests together.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mjx_grasp.study.comparison import inference, records
from mjx_grasp.study.seeds import seed_text
from mjx_grasp.study.comparison.grid import COLORS, METHODS, PAPER_UPDATE, TRAIN
from mjx_grasp.evaluate.evaluation import SEED_TARGETS, seed_targets_met

#: The arms' definitions, committed with their records: records/<arm>/arm.json holds the arm's
#: label, the train.py flags every method of it shares (offpolicy_flags: train_offpolicy.py's),
#: where it stands in the report (report_order; null: not an arm of its own there), the methods
#: and seed counts it asks for, a sweep (the frontier's) and the report's extra sections.
ARMS_DIR = Path(__file__).resolve().parents[3] / "docs" / "results" / "records"


def load_arms(records_dir: Path = ARMS_DIR) -> dict[str, dict]:
    """Every arm.json under records_dir, by arm name; empty where there are none (an installed
    package without the repository's docs/)."""
    arms = {}
    for path in sorted(Path(records_dir).glob("*/arm.json")):
        arm = json.loads(path.read_text())
        arms[arm["arm"]] = arm
    return arms


ARMS = load_arms()
REPORTED_ARMS = tuple(sorted((a for a in ARMS if ARMS[a].get("report_order") is not None),
                             key=lambda a: ARMS[a]["report_order"]))
SWEEP_ARM = next((a for a in ARMS if "sweep" in ARMS[a]), None)
_sweep = ARMS[SWEEP_ARM]["sweep"] if SWEEP_ARM else {"bases": [], "reference_arm": None,
                                                     "reference_limit": None}
FRONTIER_BASES = tuple(_sweep["bases"])
DEFAULT_FINAL_LIMIT = _sweep["reference_limit"]  # d_max the reference arm's records end at
ARM_METHODS = ("dwl_ppo", "ppo_lag", "pid_lag", "ppo", "optlayer")
OFFPOLICY_METHODS = ("td3", "ddpg", "sac")
REFERENCE = "dwl_ppo"
METRICS = {  # key: (label, kind) -- kind "rate" is tested with Welch, "time" with the log-rank test
    "success": ("success, held-out resets", "rate"),
    "collisions": ("collisions, held-out resets", "rate"),
    "boundary_success": ("success, boundary set", "rate"),
    "boundary_collisions": ("collisions, boundary set", "rate"),
    "time_to_95": ("time to 95 % (env steps)", "time"),
    "colliding_until_95": ("colliding training episodes until 95 %", "rate"),
    "violations_last20": ("training violation rate, last 20 %", "rate"),
}
# Below this many seeds a method is described (means) and neither given intervals nor tested,
# so that a method still being run does not widen the Holm family of the others.
MIN_TESTED_SEEDS = 5
TOST_MARGIN = 0.03
M_SCHEDULE_METHOD = "dwl_ppo_m0.05_mf0.95"
EQUIVALENCE_AGAINST = ("ppo_lag", M_SCHEDULE_METHOD)  # how close is "no difference"?


def parse_frontier(method: str) -> tuple[str, float] | None:
    for base in FRONTIER_BASES:
        if method.startswith(base + "_d"):
            try:
                return base, float(method[len(base) + 2:])
            except ValueError:
                return None
    return None


def method_flags(arm: str, method: str) -> list[str]:
    """train.py flags of a method in an arm; unknown names are refused."""
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; choose from {', '.join(ARMS)}")
    if "sweep" in ARMS[arm]:
        point = parse_frontier(method)
        if point is None:
            raise ValueError(f"frontier methods are <base>_d<limit> with base in "
                             f"{', '.join(FRONTIER_BASES)}, got {method!r}")
        base, limit = point
        start = max(25.0, limit)
        return [*ARMS[arm]["flags"], *METHODS[base]["flags"], "--cost-limit", f"{start:g}",
                "--cost-limit-final", f"{limit:g}"]
    if method in OFFPOLICY_METHODS:
        if "offpolicy_flags" not in ARMS[arm]:
            raise ValueError(f"{method} runs in the arms "
                             f"{', '.join(a for a in ARMS if 'offpolicy_flags' in ARMS[a])}, "
                             f"not in {arm}")
        return [*ARMS[arm]["offpolicy_flags"], *METHODS[method]["flags"]]
    if method not in METHODS or "script" in METHODS[method]:
        choices = [m for m in METHODS if "script" not in METHODS[m] or m in OFFPOLICY_METHODS]
        raise ValueError(f"unknown method {method!r} for arm {arm}; choose from "
                         f"{', '.join(choices)}")
    return [*ARMS[arm]["flags"], *METHODS[method]["flags"]]


def method_script(method: str) -> str:
    """The training script of a method, relative to the repository root."""
    return METHODS[method].get("script", TRAIN) if method in METHODS else TRAIN


def label(method: str) -> str:
    point = parse_frontier(method)
    if point is not None:
        return f"{METHODS[point[0]]['label']}, d_max {point[1]:g}"
    return METHODS[method]["label"]


# ------------------------------------------------------------------------------ per run

def _at(xs, ys, x):
    """The cumulative curve ys(xs) at x (step function: the last point at or before x)."""
    i = int(np.searchsorted(np.asarray(xs), x, side="right")) - 1
    return float(ys[i]) if i >= 0 else 0.0


def run_metrics(rec: dict) -> dict:
    t = rec["training"]
    ttt = rec["time_to_95"]
    steps = ttt.get("env_steps") or rec["env_steps"]
    total = rec["env_steps"]
    late_e = t["episodes"][-1] - _at(t["env_steps"], t["episodes"], 0.8 * total)
    late_c = t["colliding_episodes"][-1] - _at(t["env_steps"], t["colliding_episodes"], 0.8 * total)
    f = rec["final"]
    return {"success": f["success"], "collisions": f["collisions"],
            "boundary_success": f.get("boundary_success"),
            "boundary_collisions": f.get("boundary_collisions"),
            "time_to_95": float(steps), "reached": bool(ttt.get("reached")),
            "colliding_until_95": _at(t["env_steps"], t["colliding_episodes"], steps),
            "violations_last20": late_c / late_e if late_e > 0 else None,
            "wall_s": rec.get("wall_s")}


# --------------------------------------------------------------------------- per method

def summarize(by_method: dict[str, list[dict]]) -> dict:
    """Per method: the pooled records (one config hash), what was left out, and the statistics."""
    out = {}
    for method, recs in by_method.items():
        pooled, apart = records.poolable(recs)
        runs = [run_metrics(r) for r in pooled]
        stats = {k: inference.mean_ci([r[k] for r in runs]) for k in METRICS if k != "time_to_95"}
        if len(runs) < MIN_TESTED_SEEDS:  # an interval over so few seeds says nothing
            stats = {k: v if v is None else {**v, "ci": None} for k, v in stats.items()}
        times = [r["time_to_95"] for r in runs]
        reached = [r["reached"] for r in runs]
        stats["time_to_95"] = {"median_km": inference.km_median(times, reached),
                               "reached": int(sum(reached)), "n": len(runs)}
        stats["wall_s"] = inference.mean_ci([r["wall_s"] for r in runs])
        met = [seed_targets_met(r) for r in runs]
        stats["seeds_meeting"] = {k: int(sum(bool(m[k]) for m in met)) for k in met[0]} if met else {}
        stats["seeds_meeting"]["all_three"] = int(sum(all(m.values()) for m in met))
        out[method] = {"label": label(method), "seeds": [r["seed"] for r in pooled],
                       "config_hash": pooled[0]["config_hash"] if pooled else None,
                       "git_commits": sorted({(r["git_commit"] or "?")[:7] for r in pooled}),
                       "hosts": sorted({f"{r.get('host') or '?'} ({r.get('device') or '?'})" for r in pooled}),
                       "left_out": [{"seed": r["seed"], "config_hash": r["config_hash"]} for r in apart],
                       "stats": stats, "runs": runs}
    return out


def compare(summary: dict, reference: str = REFERENCE) -> list[dict]:
    """The reference against each other method with at least MIN_TESTED_SEEDS seeds, every
    metric; Holm over the whole family."""
    if reference not in summary:
        return []
    ref = summary[reference]["runs"]
    tests, pvals = [], {}
    for method, s in summary.items():
        if method == reference or len(s["runs"]) < MIN_TESTED_SEEDS:
            continue
        for key, (_, kind) in METRICS.items():
            if kind == "time":
                p = inference.logrank([r["time_to_95"] for r in ref], [r["reached"] for r in ref],
                                      [r["time_to_95"] for r in s["runs"]],
                                      [r["reached"] for r in s["runs"]])
                test = "log-rank"
            else:
                a = [r[key] for r in ref if r[key] is not None]
                b = [r[key] for r in s["runs"] if r[key] is not None]
                p = inference.welch(a, b)
                test = "Welch"
            tests.append({"method": method, "metric": key, "test": test, "p": p,
                          "difference": None if kind == "time" else inference.difference(a, b)})
            pvals[(method, key)] = p
    adjusted = inference.holm(pvals)
    for t in tests:
        t["p_holm"] = adjusted[(t["method"], t["metric"])]
    return tests


def equivalence(summary: dict, a: str = REFERENCE, b: str = M_SCHEDULE_METHOD,
                margin: float = TOST_MARGIN,
                metrics: tuple[str, ...] = ("success", "boundary_success")) -> dict | None:
    """TOST on the final success rates of two methods (the m(t) schedule, or DWL-PPO against
    PPO-Lag): per metric, the mean difference a - b with its 95 % interval and the p-value of
    equivalence within +-margin."""
    if a not in summary or b not in summary:
        return None
    if min(len(summary[m]["runs"]) for m in (a, b)) < MIN_TESTED_SEEDS:
        return None
    out = {"a": a, "b": b, "margin": margin, "metrics": {}}
    for metric in metrics:
        xa = [r[metric] for r in summary[a]["runs"] if r.get(metric) is not None]
        xb = [r[metric] for r in summary[b]["runs"] if r.get(metric) is not None]
        ci = inference.difference(xa, xb)
        if ci is not None:
            out["metrics"][metric] = {"p": inference.tost(xa, xb, margin), "n": [len(xa), len(xb)],
                                      "difference": ci["difference"], "low": ci["low"],
                                      "high": ci["high"]}
    return out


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


def frontier_points(by_arm: dict[str, dict[str, list[dict]]]) -> dict:
    """Per base method: [(limit, summary)] over the frontier arm's points and the default
    arm's record at the default's own limit."""
    points: dict[str, list] = {}
    for method, recs in by_arm.get(SWEEP_ARM, {}).items():
        base, limit = parse_frontier(method)
        points.setdefault(base, []).append((limit, summarize({method: recs})[method]))
    reference = by_arm.get(_sweep["reference_arm"], {})
    for base in FRONTIER_BASES:
        if base in reference:
            points.setdefault(base, []).append(
                (DEFAULT_FINAL_LIMIT, summarize({base: reference[base]})[base]))
    return {b: sorted(p, key=lambda x: x[0]) for b, p in points.items()}


# ------------------------------------------------------------------------------- report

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


def methods_not_run(arm: str, summary: dict) -> list[str]:
    """The methods an arm asks for that have no record in it: the PPO family in the default
    and the paper arm, and TD3, DDPG and SAC in the default arm (on the paper's CMDP their
    earlier records, results/old_learner_grid.md, stand)."""
    return [m for m in ARMS[arm].get("methods_asked", ()) if m not in summary]


def seeds_asked(arm: str, method: str) -> int:
    """The comparison issue's seed counts: 30 for DWL-PPO and PPO-Lag on the default arm (the
    effect size it asks about needs that many), 10 for every other method and arm."""
    return ARMS[arm].get("seeds_asked", {}).get(method, 10)


# ------------------------------------------------------------------------------ figures

def plot_training_collisions(summary: dict, by_method: dict, path: Path, title: str) -> None:
    """Cumulative colliding training episodes against env steps: mean and 95 % band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method, s in summary.items():
        recs = [r for r in by_method[method] if r["config_hash"] == s["config_hash"]]
        end = min(r["env_steps"] for r in recs)
        grid = np.linspace(0, end, 200)
        ys = np.array([[_at(r["training"]["env_steps"], r["training"]["colliding_episodes"], x)
                        for x in grid] for r in recs])
        mean = ys.mean(0)
        color = COLORS.get(method)
        ax.plot(grid / 1e6, mean, color=color, label=f"{s['label']} ({len(recs)} seeds)")
        if len(recs) > 1:
            half = inference_band(ys)
            ax.fill_between(grid / 1e6, mean - half, mean + half, color=color, alpha=0.2)
    ax.set_xlabel("env steps (M)")
    ax.set_ylabel("colliding training episodes (cumulative)")
    ax.set_title(title)
    _save(fig, ax, path)


def _save(fig, ax, path: Path) -> None:
    import matplotlib.pyplot as plt

    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def inference_band(ys: np.ndarray) -> np.ndarray:
    from scipy import stats

    n = ys.shape[0]
    return stats.t.ppf(0.975, n - 1) * ys.std(0, ddof=1) / np.sqrt(n)


def plot_reached(summary: dict, path: Path, title: str) -> None:
    """Share of seeds that have reached 95 % (Kaplan-Meier, 1 - survival) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method, s in summary.items():
        times = np.array([r["time_to_95"] for r in s["runs"]])
        reached = np.array([r["reached"] for r in s["runs"]])
        event_times, survival = inference.km_curve(times, reached)
        xs = [0.0, *event_times, times.max()]
        ys = [0.0, *(1 - survival), 1 - (survival[-1] if len(survival) else 1.0)]
        ax.step(np.array(xs) / 1e6, ys, where="post", color=COLORS.get(method),
                label=f"{s['label']} ({len(times)} seeds)")
    ax.set_xlabel("env steps (M)")
    ax.set_ylabel("share of seeds that reached 95 %")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    _save(fig, ax, path)


def plot_frontier(points: dict, path: Path) -> None:
    """Final success against collision rate, one curve per method over the cost limits, on the
    held-out resets and on the boundary set, with the seeds' standard deviations as error bars;
    and the late training violations against the final cost limit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def stat(s, key, field="mean"):
        v = s["stats"][key][field]
        return float("nan") if v is None else 100 * v

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    for base, pts in points.items():
        color, name = COLORS.get(base), METHODS[base]["label"]
        for ax, (success, collisions) in zip(axes[:2], (("success", "collisions"),
                                                        ("boundary_success", "boundary_collisions"))):
            xs = [stat(s, collisions) for _, s in pts]
            ys = [stat(s, success) for _, s in pts]
            ax.errorbar(xs, ys, xerr=[stat(s, collisions, "std") for _, s in pts],
                        yerr=[stat(s, success, "std") for _, s in pts], marker="o", capsize=3,
                        color=color, label=name)
            for (limit, s), x, y in zip(pts, xs, ys):
                ax.annotate(f"d={limit:g}", (x, y), fontsize=7, color=color,
                            textcoords="offset points", xytext=(4, 4))
        axes[2].errorbar([limit for limit, _ in pts], [stat(s, "violations_last20") for _, s in pts],
                         yerr=[stat(s, "violations_last20", "std") for _, s in pts], marker="o",
                         capsize=3, color=color, label=name)
    for ax, where in zip(axes[:2], ("held-out resets", "boundary set")):
        ax.set_xlabel(f"collision rate, {where} (%)")
        ax.set_ylabel(f"success, {where} (%)")
        ax.set_title(f"final policy, {where}")
    axes[2].set_xscale("symlog", linthresh=1.0)
    axes[2].set_xlabel("final cost limit d_max")
    axes[2].set_ylabel("colliding training episodes, last 20 % (%)")
    axes[2].set_title("collisions paid while learning")
    for ax in axes[:2]:
        # Rates live in [0, 100] %; the standard deviations' bars are cut there.
        ax.set_xlim(left=-0.03 * ax.get_xlim()[1])
        ax.set_ylim(top=102)
        ax.legend(fontsize=8, title="error bars: std over seeds", title_fontsize=7)
        ax.grid(alpha=0.3)
    _save(fig, axes[2], path)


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
