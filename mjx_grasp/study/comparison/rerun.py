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
from pathlib import Path

import numpy as np

from mjx_grasp.study.comparison import inference, records
from mjx_grasp.study.comparison.grid import METHODS, TRAIN
from mjx_grasp.evaluate.evaluation import seed_targets_met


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


def methods_not_run(arm: str, summary: dict) -> list[str]:
    """The methods an arm asks for that have no record in it: the PPO family in the default
    and the paper arm, and TD3, DDPG and SAC in the default arm (on the paper's CMDP their
    earlier records, results/old_learner_grid.md, stand)."""
    return [m for m in ARMS[arm].get("methods_asked", ()) if m not in summary]


def seeds_asked(arm: str, method: str) -> int:
    """The comparison issue's seed counts: 30 for DWL-PPO and PPO-Lag on the default arm (the
    effect size it asks about needs that many), 10 for every other method and arm."""
    return ARMS[arm].get("seeds_asked", {}).get(method, 10)
