"""Reading the grid's runs and the statistics the report gives of them.

A run directory holds metrics.jsonl (one row per training iteration), summary.json (the
held-out evaluation and how the run went) and ckpt/meta.json (its train_config). A run whose
directory is gone enters through its record in an earlier report's reproduce.json: its
statistics and summary, without the per-iteration rows.

Definitions:
  final reward / cost / success  mean of the per-iteration mean episode return / cost / success
                             over the last FINAL_FRACTION of training iterations (iterations with
                             no finished episode are skipped), per seed; then mean +- std over seeds.
  d_max                      a run's cost limit, as its recorded train_config states it
                             (train_config.cost_limit); configs without one (the reward-only
                             learners) are held to DEFAULT_COST_LIMIT, TrainConfig's default.
  convergence point          the first iteration after which the seed-mean training success
                             rate stays >= SUCCESS_THRESHOLD and the seed-mean episode cost stays
                             <= d_max for the rest of training; in env steps and in the paper's
                             updates (grid.PAPER_UPDATE env steps). Per seed: the same criterion
                             on the seed's own curve.
  training success 25/50 %   sample efficiency: the first env step at which the seed-mean
                             training success rate, in a trailing moving average over `window`
                             iterations, reaches each of SAMPLE_THRESHOLDS.
  training cost              sum of the costs of all episodes that finished during training
                             (per-iteration mean episode cost x episodes finished).
  cost weight                lambda (1 - m) / m, the weight of the cost surrogate relative to the
                             reward surrogate in the policy loss (Eq. 16), averaged over each half
                             of training.
  differ                     Welch's t-test on two seed means (mean, std, n).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np

from mjx_grasp.comparison.grid import METHODS, PAPER_UPDATE, run_name, script
from mjx_grasp.train import TrainConfig

SUCCESS_THRESHOLD = 0.9
FINAL_FRACTION = 0.1
SAMPLE_THRESHOLDS = (0.25, 0.5)
DEFAULT_COST_LIMIT = TrainConfig.cost_limit
TRAINING_TALLY = ("training_cost", "training_episodes", "training_violating_episodes",
                  "training_successes")
RUN_STATS = ("final_reward", "final_cost", "final_success", "training_cost", "training_episodes",
             "training_violating_episodes", "training_successes", "final_lambda", "max_lambda",
             "cost_weight_first_half", "cost_weight_second_half", "final_episode_length",
             "final_table_collision_rate")
EVAL_STATS = ("success_rate", "mean_cost", "collision_rate", "mean_return", "mean_steps_to_success")


def read_run(run_dir: Path) -> dict | None:
    """A finished run's rows (by iteration), summary and train_config; None if unfinished."""
    if not (run_dir / "summary.json").exists() or not (run_dir / "metrics.jsonl").exists():
        return None
    from mjx_grasp.plots import read_jsonl

    rows = sorted(read_jsonl(run_dir / "metrics.jsonl"), key=lambda r: r["iteration"])
    meta_path = run_dir / "ckpt" / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return dict(summary=json.loads((run_dir / "summary.json").read_text()), rows=rows,
                train_config=meta.get("train_config"))


def recorded_cost_limit(train_config: dict | None) -> float:
    """d_max of a run: its train_config's cost_limit; DEFAULT_COST_LIMIT where the config has
    none (off-policy and brax configs, runs without ckpt/meta.json)."""
    limit = (train_config or {}).get("cost_limit")
    return DEFAULT_COST_LIMIT if limit is None else float(limit)


def as_train_config(recorded: dict, config_class=TrainConfig):
    """A run's recorded train_config as `config_class` (a PPO-family run's TrainConfig by
    default); keys older configs lack take the class's defaults, keys it no longer has are
    dropped."""
    known = {f.name for f in dataclasses.fields(config_class)}
    return config_class(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in recorded.items() if k in known})


def per_run_stats(rows: list[dict]) -> dict:
    n = len(rows)
    tail = rows[n - max(1, math.ceil(FINAL_FRACTION * n)):]
    tail = [r for r in tail if r["episodes"] > 0]
    episodes = np.array([r["episodes"] for r in rows])
    cost = np.array([r["episode_cost"] for r in rows])
    viol = np.array([r["constraint_violation_rate"] for r in rows])
    succ = np.array([r["success_rate"] for r in rows])
    cost_weight = np.array([r["lambda"] * (1 - r["weight"]) / max(r["weight"], 1e-6) for r in rows])

    def tail_mean(key):
        return float(np.mean([r[key] for r in tail])) if tail else None

    return dict(
        iterations=n,
        cost_weight_first_half=float(cost_weight[: n // 2].mean()),
        cost_weight_second_half=float(cost_weight[n // 2:].mean()),
        final_reward=tail_mean("episode_return"),
        final_cost=tail_mean("episode_cost"),
        final_success=tail_mean("success_rate"),
        final_episode_length=tail_mean("episode_length"),
        final_table_collision_rate=tail_mean("collision_table_rate"),
        training_cost=float(np.sum(cost * episodes)),
        training_episodes=int(np.sum(episodes)),
        training_violating_episodes=float(np.sum(viol * episodes)),
        training_successes=float(np.sum(succ * episodes)),
        final_lambda=float(rows[-1]["lambda"]),
        max_lambda=float(max(r["lambda"] for r in rows)),
    )


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average that ignores NaNs (iterations without finished episodes)."""
    ok = ~np.isnan(y)
    v = np.where(ok, y, 0.0)
    c = np.cumsum(np.insert(v, 0, 0.0))
    k = np.cumsum(np.insert(ok.astype(float), 0, 0.0))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(0, idx - window)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c[idx] - c[lo]) / (k[idx] - k[lo])


def seed_mean_curve(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-iteration mean over seeds (iterations with no finished episode skipped per seed)."""
    n = min(len(r["rows"]) for r in runs)
    vals = np.full((len(runs), n), np.nan)
    for i, run in enumerate(runs):
        for j, row in enumerate(run["rows"][:n]):
            if row["episodes"] > 0:
                vals[i, j] = row[key]
    steps = np.array([row["env_steps"] for row in runs[0]["rows"][:n]], dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no seed finished one
        return steps, np.nanmean(vals, axis=0)


def convergence(runs: list[dict], limit: float) -> dict:
    """First iteration after which seed-mean success >= SUCCESS_THRESHOLD and seed-mean cost
    <= limit hold for the rest of training (iterations where no seed finished an episode carry
    no evidence)."""
    steps, succ = seed_mean_curve(runs, "success_rate")
    _, cost = seed_mean_curve(runs, "episode_cost")
    ok = np.where(np.isnan(succ), True, (succ >= SUCCESS_THRESHOLD) & (cost <= limit))
    bad = np.flatnonzero(~ok)
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    # Require the condition to be met on at least one real (non-empty) iteration at the end.
    while first < len(ok) and np.isnan(succ[first]):
        first += 1
    if first >= len(ok):
        return dict(converged=False, iteration=None, env_steps=None, paper_updates=None)
    env_steps = float(steps[first])
    return dict(converged=True, iteration=first, env_steps=env_steps,
                paper_updates=env_steps / PAPER_UPDATE)


def curve_window(method: str, window: int) -> int:
    """Moving-average window in rows: evaluation-curve methods log a few rows per run, unsmoothed."""
    return 1 if METHODS.get(method, {}).get("eval_curves") else window


def steps_to_success(runs: list[dict], threshold: float, window: int) -> float | None:
    """First env step at which the seed-mean training success rate, in a trailing moving average
    over `window` iterations, reaches `threshold` (None if never)."""
    steps, succ = seed_mean_curve(runs, "success_rate")
    hit = np.flatnonzero(np.nan_to_num(smooth(succ, window), nan=-1.0) >= threshold)
    return float(steps[hit[0]]) if hit.size else None


def mean_std(values) -> dict:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return dict(mean=None, std=None, n=0)
    return dict(mean=float(v.mean()), std=float(v.std(ddof=1)) if v.size > 1 else 0.0, n=int(v.size))


def differ(a: dict, b: dict) -> str:
    """Welch's t-test on two seed means (mean, std, n); with fewer than 2 seeds on a side, whether
    the means differ by more than the sum of the stds."""
    if a["mean"] is None or b["mean"] is None:
        return "n/a"
    if min(a.get("n", 0), b.get("n", 0)) >= 2 and a["std"] + b["std"] > 0:
        from scipy import stats

        p = stats.ttest_ind_from_stats(a["mean"], a["std"], a["n"], b["mean"], b["std"], b["n"],
                                       equal_var=False).pvalue
        return f"Welch's t-test over seeds: p = {p:.2g}" + (", significant at 5 %" if p < 0.05 else "")
    return ("within the seed spread" if abs(a["mean"] - b["mean"]) <= a["std"] + b["std"]
            else "larger than the seed spread")


# ---------------------------------------------------------------- records of earlier reports

def load_previous(path: Path | None) -> dict:
    """An earlier report's reproduce.json ({} if there is none)."""
    if path is None or not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SystemExit(f"--records {path}: not valid JSON ({e}); pass --records '' to ignore it")


def usable_records(previous: dict, total_steps: int) -> dict:
    """An earlier report's per-run records by method, for runs whose directories are gone: only
    methods whose flags and step budget are those of this report."""
    if previous.get("total_env_steps") != total_steps:
        return {}
    return {m: r for m, r in previous.get("methods", {}).items()
            if m in METHODS and r.get("flags") == METHODS[m]["flags"]}


def carried_run(record: dict, seed: int) -> dict | None:
    """A run rebuilt from its record: statistics and summary, no per-iteration rows; its config
    is the one its method's record stores."""
    rec = next((r for r in record.get("runs", []) if r["seed"] == seed), None)
    if rec is None:
        return None
    stats = {k: v for k, v in rec.items() if k not in ("seed", "summary", "command", "carried_over")}
    per_seed = record.get("aggregate", {}).get("convergence_per_seed", {}).get(str(seed))
    return dict(seed=seed, rows=None, stats=stats, summary=dict(rec["summary"], command=rec.get("command")),
                train_config=record.get("train_config"), convergence=per_seed)


# -------------------------------------------------------------------------------- aggregation

def logged_run(method: str, seed: int, run: dict) -> dict:
    """A run read from its directory, with its statistics and its own convergence."""
    run = dict(run, seed=seed, stats=per_run_stats(run["rows"]),
               cost_limit=recorded_cost_limit(run["train_config"]))
    if METHODS[method].get("eval_curves"):
        # its rows are evaluator episodes, not training episodes: no training tally
        run["stats"].update({k: None for k in TRAINING_TALLY})
    run["convergence"] = convergence([run], run["cost_limit"])
    return run


def common_cost_limit(method: str, runs: list[dict]) -> float:
    """The d_max the seed-mean criterion holds a method's runs to: the one they all record."""
    limits = {r["cost_limit"] for r in runs}
    if len(limits) > 1:
        by_seed = ", ".join(f"seed {r['seed']}: {r['cost_limit']:g}" for r in runs)
        raise ValueError(f"{method}: its runs record different cost limits ({by_seed}); "
                         "retrain or remove the runs that differ")
    return limits.pop()


def curve_aggregates(method: str, runs: list[dict], record: dict | None, window: int,
                     limit: float) -> dict:
    """Convergence and sample efficiency need every seed's per-iteration rows: from the runs that
    have them, unless some runs are carried over and the earlier report's values cover as many
    seeds (then they stay, as do the earlier figures they match)."""
    logged = [r for r in runs if r["rows"] is not None]
    previous = (record or {}).get("aggregate", {})
    previous_seeds = previous.get("curve_seeds", (record or {}).get("seeds", []))
    if len(logged) < len(runs) and len(logged) <= len(previous_seeds):
        return dict(convergence=previous.get("convergence"), steps_to_success=previous.get("steps_to_success"),
                    curve_seeds=list(previous_seeds))
    return dict(convergence=convergence(logged, limit),
                steps_to_success={str(t): steps_to_success(logged, t, curve_window(method, window))
                                  for t in SAMPLE_THRESHOLDS},
                curve_seeds=[r["seed"] for r in logged])


def method_aggregate(method: str, runs: list[dict], record: dict | None, window: int) -> dict:
    st = [r["stats"] for r in runs]
    sm = [r["summary"] for r in runs]
    limit = common_cost_limit(method, runs)
    agg = {k: mean_std([s[k] for s in st]) for k in RUN_STATS}
    agg.update({f"eval_{k}": mean_std([s[k] for s in sm]) for k in EVAL_STATS})
    agg["wall_clock_s"] = mean_std([s["wall_clock_s"] for s in sm])
    agg["steady_steps_per_s"] = mean_std([s["steady_steps_per_s"] for s in sm])
    agg["cost_limit"] = limit
    agg.update(curve_aggregates(method, runs, record, window, limit))
    agg["eval_success_range"] = [min(s["success_rate"] for s in sm), max(s["success_rate"] for s in sm)]
    agg["convergence_per_seed"] = {str(r["seed"]): r["convergence"] for r in runs}
    return agg


def aggregate(methods, seeds, runs_dir: Path, window: int = 20, records: dict | None = None,
              root: Path | None = None) -> dict:
    """Per method: the runs under runs_dir, and for seeds whose run directory is missing, the
    runs' records from an earlier report (`records`, see usable_records). Commands are shown
    relative to `root`."""
    records = records or {}
    out = {}
    for method in methods:
        runs = []
        for seed in seeds:
            run = read_run(runs_dir / run_name(method, seed))
            if run is not None:
                runs.append(logged_run(method, seed, run))
            elif method in records:
                run = carried_run(records[method], seed)
                if run is not None:
                    runs.append(dict(run, cost_limit=recorded_cost_limit(run["train_config"])))
        if not runs:
            continue
        prefix = f"{root}/" if root is not None else None
        out[method] = dict(
            label=METHODS[method]["label"], flags=METHODS[method]["flags"], script=script(method),
            seeds=[r["seed"] for r in runs],
            aggregate=method_aggregate(method, runs, records.get(method), window), _runs=runs,
            train_config=next((r["train_config"] for r in runs if r["train_config"]), None),
            runs=[dict(seed=r["seed"], **r["stats"],
                       summary={k: v for k, v in r["summary"].items() if k != "command"},
                       command=_relative(r["summary"].get("command") or "", prefix),
                       carried_over=r["rows"] is None)
                  for r in runs])
    return out


def _relative(command: str, prefix: str | None) -> str:
    return command.replace(prefix, "") if prefix else command


def seed_curves(results: dict, key: str, grid: np.ndarray, window: int,
                skip_empty: bool = True) -> dict:
    """Per method: mean and std over seeds, and the seed count, of each run's smoothed `key`
    interpolated onto `grid` (env steps). Runs without per-iteration rows are left out."""
    out = {}
    for method, res in results.items():
        ys = []
        for run in res["_runs"]:
            rows = run["rows"]
            if rows is None:
                continue
            y = np.array([r[key] if r["episodes"] > 0 or not skip_empty else np.nan for r in rows],
                         dtype=float)
            x = np.array([r["env_steps"] for r in rows], dtype=float)
            y = smooth(y, curve_window(method, window))
            ok = ~np.isnan(y)
            if ok.sum() < 2:
                continue
            ys.append(np.interp(grid, x[ok], y[ok], left=np.nan, right=np.nan))
        if ys:
            ys = np.array(ys)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                out[method] = (np.nanmean(ys, 0), np.nanstd(ys, 0), len(ys))
    return out
