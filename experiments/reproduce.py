"""Reproduce the paper's comparison (Table 2, Fig. 3-4) as a method x seed grid on one machine.

    python experiments/reproduce.py                       # 8 methods x 3 seeds, 2 M env steps each
    python experiments/reproduce.py --seeds 10            # the issue's 10 seeds
    python experiments/reproduce.py --skip-existing       # resume: reuse finished runs
    python experiments/reproduce.py --report-only --methods all   # aggregate runs/reproduce/*

Methods (the default grid is the first eight; `--methods all` adds the sweep points):

    ppo       PPO, no multiplier (m = 1)
    ppo_lag   PPO-Lagrangian, Adam-stepped multiplier, fixed m = 0.5
    pid_lag   PPO-Lagrangian, PID multiplier (--lambda-method pid), fixed m = 0.5
    dwl_ppo   DWL-PPO, Adam multiplier, m(t) rising linearly from m0 = 0.2 to mf = 0.8
    optlayer  PPO whose actions pass through the OptLayer QP projection
    td3, ddpg, sac   experiments/train_offpolicy.py (one off-policy core)
    brax_sac  brax's SAC, unchanged, through mjx_grasp.brax_env (experiments/train_brax_sac.py;
              GPU only: skipped on a machine without one, aggregated when its runs exist)
    dwl_ppo_m<m0>_mf<mf>, dwl_ppo_d<d_max>, ppo_lag_d<d_max>, pid_lag_x<gain scale>   sweep points

Each run is a subprocess

    python experiments/train.py (or train_offpolicy.py) --out <runs-dir>/<method>_s<seed>
        --seed <seed> --no-progress --eval-episodes 1000 --total-steps <total-steps> <flags>

with --parallel of them at a time. On a machine without a GPU the scripts use the native
MuJoCo backend. On a GPU, `--backend mjx --vmap-seeds` trains all seeds of a PPO-family method
in one process, vmapped in one compiled iteration (train.py --seeds 0,1,...). The aggregate
goes to docs/results.md, docs/results/reproduce.json and docs/figures/reproduce_*.png.

Definitions used in the report:
  final reward / final cost  mean of the per-iteration mean episode return / cost over the last
                             10 % of training iterations (iterations with no finished episode
                             are skipped), per seed; then mean +- std over seeds.
  convergence point          the first iteration after which the seed-mean training success
                             rate stays >= 0.9 and the seed-mean episode cost stays <= d_max
                             (25) for the rest of training; in env steps and in the paper's
                             units, updates of 20,000 env steps.
  training success 25/50 %   sample efficiency: first env step at which the seed-mean training
                             success rate (trailing 20-iteration average) reaches 25 % / 50 %.
  training cost              sum of the costs of all episodes that finished during training
                             (per-iteration mean episode cost x episodes finished).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
import warnings
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TRAIN = "experiments/train.py"
OFFPOLICY = "experiments/train_offpolicy.py"
BRAX_SAC = "experiments/train_brax_sac.py"
METHODS: dict[str, dict] = {
    "ppo": dict(label="PPO", flags=["--algorithm", "ppo"]),
    "ppo_lag": dict(label="PPO-Lag (Adam)", flags=["--algorithm", "ppo_lag", "--lambda-method", "adam"]),
    "pid_lag": dict(label="PPO-Lag (PID)", flags=["--algorithm", "ppo_lag", "--lambda-method", "pid"]),
    "dwl_ppo": dict(label="DWL-PPO", flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam"]),
    "optlayer": dict(label="OptLayer (PPO + QP projection)",
                     flags=["--algorithm", "ppo", "--action-projection", "optlayer"]),
    "td3": dict(label="TD3", script=OFFPOLICY, flags=["--algorithm", "td3"]),
    "ddpg": dict(label="DDPG", script=OFFPOLICY, flags=["--algorithm", "ddpg"]),
    "sac": dict(label="SAC", script=OFFPOLICY, flags=["--algorithm", "sac"]),
    # brax's own SAC through the brax adapter: MJX, so a GPU; brax logs evaluations only.
    "brax_sac": dict(label="SAC (brax, MJX on a GPU)", script=BRAX_SAC, flags=[], gpu_only=True,
                     eval_curves=True),
    # Sweep points: m0/mf ((0.5, 0.5) is ppo_lag, (0.2, 0.8) dwl_ppo) and the cost limit d_max.
    "dwl_ppo_m0.8_mf0.2": dict(label="DWL-PPO m 0.8->0.2",
                               flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                      "--m0", "0.8", "--mf", "0.2"]),
    "dwl_ppo_m0.05_mf0.95": dict(label="DWL-PPO m 0.05->0.95",
                                 flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                        "--m0", "0.05", "--mf", "0.95"]),
    "dwl_ppo_d10": dict(label="DWL-PPO d_max 10",
                        flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam", "--cost-limit", "10"]),
    "dwl_ppo_d50": dict(label="DWL-PPO d_max 50",
                        flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam", "--cost-limit", "50"]),
    "ppo_lag_d10": dict(label="PPO-Lag d_max 10",
                        flags=["--algorithm", "ppo_lag", "--lambda-method", "adam", "--cost-limit", "10"]),
    "dwl_ppo_m0.35_mf0.65": dict(label="DWL-PPO m 0.35->0.65",
                                 flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                        "--m0", "0.35", "--mf", "0.65"]),
    "ppo_lag_d50": dict(label="PPO-Lag d_max 50",
                        flags=["--algorithm", "ppo_lag", "--lambda-method", "adam", "--cost-limit", "50"]),
    # PID gains scaled from the default (0.1, 0.01, 0.01), which overshoots to lambda ~11 here;
    # x0.03 keeps lambda in the range Adam's multiplier reaches (~0.3).
    "pid_lag_x0.03": dict(label="PPO-Lag (PID, gains x0.03)",
                          flags=["--algorithm", "ppo_lag", "--lambda-method", "pid",
                                 "--pid-gains", "0.003,0.0003,0.0003"]),
    "pid_lag_x0.1": dict(label="PPO-Lag (PID, gains x0.1)",
                         flags=["--algorithm", "ppo_lag", "--lambda-method", "pid",
                                "--pid-gains", "0.01,0.001,0.001"]),
}
DEFAULT_METHODS = ("ppo", "ppo_lag", "pid_lag", "dwl_ppo", "optlayer", "td3", "ddpg", "sac")
SWEEP_PREFIXES = ("dwl_ppo_m", "dwl_ppo_d", "ppo_lag_d", "pid_lag_x")
COLORS = {"ppo": "tab:gray", "ppo_lag": "tab:blue", "pid_lag": "tab:green", "dwl_ppo": "tab:red",
          "dwl_ppo_m0.8_mf0.2": "tab:purple", "optlayer": "tab:olive", "td3": "tab:brown",
          "ddpg": "tab:pink", "sac": "tab:cyan", "dwl_ppo_m0.05_mf0.95": "darkred",
          "dwl_ppo_d10": "salmon", "dwl_ppo_d50": "maroon", "ppo_lag_d10": "navy",
          "dwl_ppo_m0.35_mf0.65": "orangered", "ppo_lag_d50": "steelblue", "pid_lag_x0.03": "limegreen",
          "pid_lag_x0.1": "darkgreen"}
COST_LIMIT = 25.0
SUCCESS_THRESHOLD = 0.9
PAPER_UPDATE = 20_000  # env steps per update in the paper (Table 1)
FINAL_FRACTION = 0.1
SAMPLE_THRESHOLDS = (0.25, 0.5)  # sample efficiency: seed-mean smoothed training success reached

# Paper Table 2 (10 seeds, PyBullet); "convergence episode" read as updates of 20,000 steps.
PAPER_TABLE2 = {
    "SAC": dict(reward=-165, cost=180, convergence=None),
    "DDPG": dict(reward=45, cost=150, convergence=None),
    "TD3": dict(reward=-215, cost=208, convergence=None),
    "PPO": dict(reward=1012, cost=0, convergence=70),
    "DWL-PPO": dict(reward=1023, cost=0, convergence=22),
    "OptLayer": dict(reward=None, cost="~0", convergence="~80"),  # read off the paper's Fig. 3-4
}
PAPER_FOR = {"ppo": "PPO", "dwl_ppo": "DWL-PPO", "sac": "SAC", "ddpg": "DDPG", "td3": "TD3",
             "optlayer": "OptLayer"}


# ----------------------------------------------------------------------------------- running

_PRINT = threading.Lock()


def say(msg: str) -> None:
    with _PRINT:
        print(f"[reproduce] {msg}", flush=True)

def run_name(method: str, seed: int) -> str:
    return f"{method}_s{seed}"


def train_command(method: str, seed: int, out: Path, args) -> list[str]:
    cmd = [sys.executable, METHODS[method].get("script", TRAIN), "--out", str(out), "--seed", str(seed),
           "--no-progress", "--eval-episodes", str(args.eval_episodes),
           "--total-steps", str(args.total_steps), *METHODS[method]["flags"]]
    if args.backend:
        cmd += ["--backend", args.backend]
    return cmd


def launch(method: str, seed: int, args) -> dict:
    out = Path(args.runs_dir) / run_name(method, seed)
    if (out / "summary.json").exists() and args.skip_existing:
        say(f"{out.name}: finished run reused")
        return dict(method=method, seed=seed, status="reused")
    cmd = train_command(method, seed, out, args)
    if args.skip_existing and (out / "ckpt").exists():
        cmd.append("--resume")  # an interrupted run continues from its last checkpoint
    elif out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    say(f"start {out.name}: {' '.join(cmd[1:])}")
    with open(out / "train.log", "a") as log:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode
    dt = time.perf_counter() - t0
    status = "ok" if rc == 0 and (out / "summary.json").exists() else f"failed (rc {rc})"
    say(f"done  {out.name}: {status}, {dt:.0f} s")
    return dict(method=method, seed=seed, status=status, process_s=dt)


def vmapped_command(method: str, seeds: list[int], args) -> list[str]:
    """One experiments/train.py process for several seeds of a PPO-family method: --seeds vmaps
    them in one compiled MJX iteration, each into its own run directory."""
    template = Path(args.runs_dir) / f"{method}_s{{seed}}"
    cmd = train_command(method, seeds[0], template, args)
    at = cmd.index("--seed")
    cmd[at:at + 2] = ["--seeds", ",".join(map(str, seeds))]
    return cmd


def launch_vmapped(method: str, seeds: list[int], args) -> list[dict]:
    runs_dir = Path(args.runs_dir)
    outs = {s: runs_dir / run_name(method, s) for s in seeds}
    done = [s for s in seeds if args.skip_existing and (outs[s] / "summary.json").exists()]
    for s in done:
        say(f"{outs[s].name}: finished run reused")
    todo = [s for s in seeds if s not in done]
    status = [dict(method=method, seed=s, status="reused") for s in done]
    if not todo:
        return status
    cmd = vmapped_command(method, todo, args)
    if args.skip_existing and all((outs[s] / "ckpt").exists() for s in todo):
        cmd.append("--resume")  # the seeds continue together from their newest common checkpoint
    else:
        for s in todo:
            if outs[s].exists():
                shutil.rmtree(outs[s])
    for s in todo:
        outs[s].mkdir(parents=True, exist_ok=True)
    log_path = runs_dir / f"{method}_vmapped_seeds.log"
    t0 = time.perf_counter()
    say(f"start {method} seeds {todo} vmapped: {' '.join(cmd[1:])} (log: {log_path.name})")
    with open(log_path, "a") as log:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode
    dt = time.perf_counter() - t0
    for s in todo:
        ok = rc == 0 and (outs[s] / "summary.json").exists()
        status.append(dict(method=method, seed=s, status="ok" if ok else f"failed (rc {rc})",
                           process_s=dt))
    say(f"done  {method} seeds {todo}: rc {rc}, {dt:.0f} s")
    return status


def run_grid(methods, seeds, args) -> list[dict]:
    gpu_only = [m for m in methods if METHODS[m].get("gpu_only")]
    if gpu_only:
        import jax

        if jax.default_backend() != "gpu":
            say(f"no GPU: skipping {', '.join(gpu_only)} (MJX-only methods); their existing runs "
                "are still aggregated")
            methods = [m for m in methods if m not in gpu_only]
    vmapped = [m for m in methods if args.vmap_seeds and METHODS[m].get("script", TRAIN) == TRAIN]
    # Seed-major order: if the grid is cut short, every method has the same seeds done.
    jobs = [lambda m=m: launch_vmapped(m, list(seeds), args) for m in vmapped]
    jobs += [lambda m=m, s=s: [launch(m, s, args)] for s in seeds for m in methods if m not in vmapped]
    with ThreadPoolExecutor(max_workers=max(1, args.parallel)) as pool:
        return [status for statuses in pool.map(lambda job: job(), jobs) for status in statuses]


# ------------------------------------------------------------------------------- aggregation

def read_run(run_dir: Path) -> dict | None:
    if not (run_dir / "summary.json").exists() or not (run_dir / "metrics.jsonl").exists():
        return None
    from mjx_grasp.plots import read_jsonl

    rows = sorted(read_jsonl(run_dir / "metrics.jsonl"), key=lambda r: r["iteration"])
    meta_path = run_dir / "ckpt" / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return dict(summary=json.loads((run_dir / "summary.json").read_text()), rows=rows,
                train_config=meta.get("train_config"))


TRAINING_TALLY = ("training_cost", "training_episodes", "training_violating_episodes",
                  "training_successes")


def per_run_stats(rows: list[dict]) -> dict:
    n = len(rows)
    tail = rows[n - max(1, math.ceil(FINAL_FRACTION * n)):]
    tail = [r for r in tail if r["episodes"] > 0]
    episodes = np.array([r["episodes"] for r in rows])
    cost = np.array([r["episode_cost"] for r in rows])
    viol = np.array([r["constraint_violation_rate"] for r in rows])
    succ = np.array([r["success_rate"] for r in rows])
    # Weight of the cost surrogate relative to the reward surrogate in the policy loss (Eq. 16):
    # lambda (1 - m) / m; what m(t) changes with respect to PPO-Lag (m = 0.5: lambda).
    eff = np.array([r["lambda"] * (1 - r["weight"]) / max(r["weight"], 1e-6) for r in rows])
    return dict(
        iterations=n,
        cost_weight_first_half=float(eff[: n // 2].mean()),
        cost_weight_second_half=float(eff[n // 2:].mean()),
        final_reward=float(np.mean([r["episode_return"] for r in tail])) if tail else None,
        final_cost=float(np.mean([r["episode_cost"] for r in tail])) if tail else None,
        final_success=float(np.mean([r["success_rate"] for r in tail])) if tail else None,
        final_episode_length=float(np.mean([r["episode_length"] for r in tail])) if tail else None,
        final_table_collision_rate=(float(np.mean([r["collision_table_rate"] for r in tail]))
                                    if tail else None),
        training_cost=float(np.sum(cost * episodes)),
        training_episodes=int(np.sum(episodes)),
        training_violating_episodes=float(np.sum(viol * episodes)),
        training_successes=float(np.sum(succ * episodes)),
        final_lambda=float(rows[-1]["lambda"]),
        max_lambda=float(max(r["lambda"] for r in rows)),
    )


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


def cost_limit(method: str) -> float:
    """The method's d_max: its --cost-limit flag, else the default 25."""
    flags = METHODS.get(method, {}).get("flags", [])
    return float(flags[flags.index("--cost-limit") + 1]) if "--cost-limit" in flags else COST_LIMIT


def convergence(runs: list[dict], limit: float = COST_LIMIT) -> dict:
    """First iteration after which seed-mean success >= 0.9 and seed-mean cost <= d_max hold
    for the rest of training (iterations where no seed finished an episode carry no evidence)."""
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


def steps_to_success(runs: list[dict], threshold: float, window: int) -> float | None:
    """First env step at which the seed-mean training success rate, in a trailing moving average
    over `window` iterations, reaches `threshold` (None if never)."""
    steps, succ = seed_mean_curve(runs, "success_rate")
    sm = smooth(succ, window)
    hit = np.flatnonzero(np.nan_to_num(sm, nan=-1.0) >= threshold)
    return float(steps[hit[0]]) if hit.size else None


def curve_window(method: str, window: int) -> int:
    """Moving-average window in rows: evaluation-curve methods log a few rows per run, unsmoothed."""
    return 1 if METHODS.get(method, {}).get("eval_curves") else window


def mean_std(values) -> dict:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return dict(mean=None, std=None, n=0)
    return dict(mean=float(v.mean()), std=float(v.std(ddof=1)) if v.size > 1 else 0.0, n=int(v.size))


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
    """A run rebuilt from its record: statistics and summary, no per-iteration rows."""
    rec = next((r for r in record.get("runs", []) if r["seed"] == seed), None)
    if rec is None:
        return None
    stats = {k: v for k, v in rec.items() if k not in ("seed", "summary", "command", "carried_over")}
    per_seed = record.get("aggregate", {}).get("convergence_per_seed", {}).get(str(seed))
    return dict(seed=seed, rows=None, stats=stats, summary=dict(rec["summary"], command=rec.get("command")),
                train_config=record.get("train_config"), convergence=per_seed)


def curve_aggregates(method: str, runs: list[dict], record: dict | None, window: int) -> dict:
    """Convergence and sample efficiency need every seed's per-iteration rows: from the runs that
    have them, unless some runs are carried over and the earlier report's values cover as many
    seeds (then they stay, as do the earlier figures they match)."""
    logged = [r for r in runs if r["rows"] is not None]
    previous = (record or {}).get("aggregate", {})
    previous_seeds = previous.get("curve_seeds", (record or {}).get("seeds", []))
    limit = cost_limit(method)
    if len(logged) < len(runs) and len(logged) <= len(previous_seeds):
        return dict(convergence=previous.get("convergence"), steps_to_success=previous.get("steps_to_success"),
                    curve_seeds=list(previous_seeds))
    return dict(convergence=convergence(logged, limit),
                steps_to_success={str(t): steps_to_success(logged, t, curve_window(method, window))
                                  for t in SAMPLE_THRESHOLDS},
                curve_seeds=[r["seed"] for r in logged])


def aggregate(methods, seeds, runs_dir: Path, window: int = 20, records: dict | None = None) -> dict:
    """Per method: the runs under runs_dir, and for seeds whose run directory is missing, the
    runs' records from an earlier report (`records`, see usable_records)."""
    records = records or {}
    out = {}
    for method in methods:
        runs = []
        for seed in seeds:
            run = read_run(runs_dir / run_name(method, seed))
            if run is not None:
                run["seed"] = seed
                run["stats"] = per_run_stats(run["rows"])
                if METHODS[method].get("eval_curves"):
                    # its rows are evaluator episodes, not training episodes: no training tally
                    run["stats"].update({k: None for k in TRAINING_TALLY})
                run["convergence"] = convergence([run], cost_limit(method))
                runs.append(run)
            elif method in records:
                run = carried_run(records[method], seed)
                if run is not None:
                    runs.append(run)
        if not runs:
            continue
        st = [r["stats"] for r in runs]
        sm = [r["summary"] for r in runs]
        agg = {k: mean_std([s[k] for s in st]) for k in
               ("final_reward", "final_cost", "final_success", "training_cost", "training_episodes",
                "training_violating_episodes", "training_successes", "final_lambda", "max_lambda",
                "cost_weight_first_half", "cost_weight_second_half", "final_episode_length",
                "final_table_collision_rate")}
        agg.update({f"eval_{k}": mean_std([s[k] for s in sm]) for k in
                    ("success_rate", "mean_cost", "collision_rate", "mean_return",
                     "mean_steps_to_success")})
        agg["wall_clock_s"] = mean_std([s["wall_clock_s"] for s in sm])
        agg["steady_steps_per_s"] = mean_std([s["steady_steps_per_s"] for s in sm])
        agg["cost_limit"] = cost_limit(method)
        agg.update(curve_aggregates(method, runs, records.get(method), window))
        agg["eval_success_range"] = [min(s["success_rate"] for s in sm), max(s["success_rate"] for s in sm)]
        # The same criterion on each seed's own (noisier) curve.
        agg["convergence_per_seed"] = {str(r["seed"]): r["convergence"] for r in runs}
        out[method] = dict(
            label=METHODS[method]["label"], flags=METHODS[method]["flags"],
            script=METHODS[method].get("script", TRAIN),
            seeds=[r["seed"] for r in runs], aggregate=agg, _runs=runs,
            train_config=next((r["train_config"] for r in runs if r["train_config"]), None),
            runs=[dict(seed=r["seed"], **r["stats"],
                       summary={k: v for k, v in r["summary"].items() if k != "command"},
                       command=(r["summary"].get("command") or "").replace(f"{ROOT}/", ""),
                       carried_over=r["rows"] is None)
                  for r in runs])
    return out


# ------------------------------------------------------------------------------------ figures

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


def curves(results: dict, key: str, grid: np.ndarray, window: int, skip_empty: bool = True) -> dict:
    out = {}
    for method, res in results.items():
        ys = []
        for run in res["_runs"]:
            rows = run["rows"]
            if rows is None:  # carried over from an earlier report: no per-iteration log
                continue
            y = np.array([r[key] if r["episodes"] > 0 or not skip_empty else np.nan for r in rows],
                         dtype=float)
            x = np.array([r["env_steps"] for r in rows], dtype=float)
            y = smooth(y, curve_window(method, window))
            ok = ~np.isnan(y)
            if ok.sum() < 2:
                continue
            yi = np.interp(grid, x[ok], y[ok], left=np.nan, right=np.nan)
            ys.append(yi)
        if ys:
            ys = np.array(ys)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                out[method] = (np.nanmean(ys, 0), np.nanstd(ys, 0), len(ys))
    return out


def plot(results: dict, key: str, ylabel: str, path: Path, total_steps: int, window: int,
         hline: float | None = None, title: str = "", skip_empty: bool = True, logy: bool = False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0, total_steps, 400)
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for method, (mu, sd, n) in curves(results, key, grid, window, skip_empty).items():
        c = COLORS.get(method)
        ax.plot(grid / 1e6, mu, color=c, lw=1.6, label=f"{results[method]['label']} ({n} seeds)")
        lo, hi = mu - sd, mu + sd
        if key != "episode_return":  # costs, rates and lambda are >= 0
            lo = np.maximum(lo, 0.0)
        if key == "success_rate":
            hi = np.minimum(hi, 1.0)
        ax.fill_between(grid / 1e6, lo, hi, color=c, alpha=0.18, lw=0)
    if hline is not None:
        ax.axhline(hline, color="k", ls="--", lw=1, label=f"cost limit d_max = {hline:g}")
    ax.set_xlabel("env steps (millions)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(0, total_steps / 1e6)
    ax.grid(alpha=0.3)
    if logy:
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
    ax.set_title(title, fontsize=10)
    sec = ax.secondary_xaxis("top", functions=(lambda m: m * 1e6 / PAPER_UPDATE,
                                               lambda u: u * PAPER_UPDATE / 1e6))
    sec.set_xlabel("paper updates (20,000 env steps)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------- report

def fmt(ms: dict, digits: int = 1, pct: bool = False, unit: str = "") -> str:
    if ms is None or ms.get("mean") is None:
        return "n/a"
    m, s = ms["mean"], ms["std"]
    unit = " %" if pct else unit
    if pct:
        m, s = 100 * m, 100 * s
    if ms.get("n") == 1:  # one seed: no spread to show
        return f"{m:,.{digits}f}{unit} (1 seed)"
    return f"{m:,.{digits}f} ± {s:,.{digits}f}{unit}"


def steps_str(x: float | None) -> str:
    return "never" if x is None else f"{x / 1e6:.2f} M"


def conv_str(c: dict) -> str:
    if not c["converged"]:
        return "not converged"
    return f"{c['env_steps'] / 1e6:.2f} M steps = {c['paper_updates']:.0f} updates"


def machine() -> str:
    """The machine writing the report (the runs' own hosts are in their summaries)."""
    import jax

    return f"{os.cpu_count()}-core {platform.machine()} CPU, JAX backend {jax.default_backend()}"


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


def seed_list(seeds) -> str:
    """0, 1, 2, 3, 5 -> '0-3, 5'."""
    seeds, parts = sorted(seeds), []
    for s in seeds:
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in parts)


def write_report(results: dict, args, path: Path, json_path: Path, fig_dir: Path,
                 previous: dict | None = None) -> dict:
    total = args.total_steps
    w = args.smooth
    figs = {
        "reward": ("episode_return", "training episode reward", None, "Fig. 3 analogue: episode reward"),
        "cost": ("episode_cost", "training episode cost", COST_LIMIT, "Fig. 4 analogue: episode cost"),
        "success": ("success_rate", "training success rate", None, "success rate"),
        "lambda": ("lambda", "Lagrange multiplier lambda (symlog)", None, "Lagrange multiplier"),
    }
    main = {m: r for m, r in results.items() if not m.startswith(SWEEP_PREFIXES)}
    sweep = {m: r for m, r in results.items()
             if m.startswith(SWEEP_PREFIXES) or m in ("dwl_ppo", "ppo_lag", "pid_lag")}
    if len(sweep) > 2:
        figs.update({
            "sweep_success": ("success_rate", "training success rate", None,
                              "m0/mf and d_max sweep: success rate", sweep),
            "sweep_cost": ("episode_cost", "training episode cost", COST_LIMIT,
                           "m0/mf and d_max sweep: episode cost", sweep)})
    # Curves need every run's per-iteration log. Runs carried over from an earlier report have
    # none, so while any is in the report, the earlier figures stay (if they exist).
    carried = {m: [r["seed"] for r in res["runs"] if r["carried_over"]] for m, res in results.items()}
    redraw = not any(carried.values()) or not all(
        (fig_dir / f"reproduce_{name}.png").exists() for name in figs)
    if redraw:
        figure_seeds = {m: [r["seed"] for r in res["runs"] if not r["carried_over"]]
                        for m, res in results.items()}
        for name, (key, ylabel, hline, title, *subset) in figs.items():
            plot(subset[0] if subset else main, key, ylabel, fig_dir / f"reproduce_{name}.png", total, w, hline,
                 title=f"{title} during training" + (" (stochastic policy)" if key != "lambda" else "")
                       + "\nmean ± std over seeds, moving "
                       f"average of {w} iterations (PPO family: 2,048 env steps each)", skip_empty=(key != "lambda"),
                 logy=(key == "lambda"))
    else:
        previous = previous or {}
        figure_seeds = previous.get("figure_seeds") or {
            m: r.get("seeds", []) for m, r in previous.get("methods", {}).items()}

    n_seeds = {m: len(r["runs"]) for m, r in results.items()}
    rel = lambda p: os.path.relpath(p, path.parent)  # noqa: E731
    L = []
    L.append("# Reproduction of Table 2 and Fig. 3-4 on a CPU (method x seed grid)\n")
    L.append("Generated by `experiments/reproduce.py`; rerun or extend with\n")
    L.append("```bash\npython experiments/reproduce.py                    # 8 methods x 3 seeds x 2 M env steps, 2 at a time")
    L.append("python experiments/reproduce.py --seeds 10 --skip-existing   # the issue's 10 seeds, reusing finished runs")
    L.append("python experiments/reproduce.py --report-only      # re-aggregate runs/reproduce/*\n```\n")
    hosts = Counter(f"{run['summary'].get('host') or 'not recorded'}, {run['summary'].get('card')}"
                    for r in results.values() for run in r["runs"])
    L.append("- Physics: plain MuJoCo (the native backend: mujoco.batch, 64 envs per run), the "
             "update one compiled JAX function on the CPU; brax's SAC, where present, MJX on a GPU.")
    L.append(f"- Report written on a {machine()}. Where the runs trained (host and JAX "
             "device from each summary.json; 'not recorded' is runs older than that field): "
             + "; ".join(f"{h}: {n} runs" for h, n in hosts.most_common()) + ". Runs sharing a host "
             "shared its cores (two at a time on a 2-core machine), so the wall-clock per run is "
             "not that of a run alone (about 200 s alone for the PPO family on 2 cores).")
    L.append(f"- Budget per run: {total:,} env steps = {total / PAPER_UPDATE:.0f} of the paper's "
             f"updates of {PAPER_UPDATE:,} steps.")
    ppo_cfg = next((r["train_config"] for m, r in results.items()
                    if r["script"] == TRAIN and r.get("train_config")), None)
    if ppo_cfg:
        per_iteration = ppo_cfg["num_envs"] * ppo_cfg["num_steps"]
        L.append(f"- PPO family: {ppo_cfg['num_envs']} envs x {ppo_cfg['num_steps']}-step rollouts "
                 f"= {per_iteration:,} env steps per iteration "
                 f"({math.ceil(ppo_cfg['total_env_steps'] / per_iteration)} iterations), "
                 f"{ppo_cfg['update_epochs']} epochs of {ppo_cfg['num_minibatches']} minibatches, "
                 f"hidden {ppo_cfg['hidden']}, learning rate {ppo_cfg['learning_rate']:g}; the "
                 f"multiplier is stepped once per {ppo_cfg['lambda_update_every']:,} env steps, "
                 "the paper's rate.")
    L.append(f"- Seeds: {', '.join(f'{m} {n}' for m, n in n_seeds.items())} (seed numbers per run in "
             "reproduce.json; the issue asks for 10, `--seeds 10`). Evaluation: 1,000 held-out random resets per run (reset seed "
             "10,000 + seed), plain MuJoCo, deterministic (mean) action of the exported NumPy policy.")
    off_cfg = next((r["train_config"] for m, r in results.items()
                    if r["script"] == OFFPOLICY and r.get("train_config")), None)
    off_line = ""
    if off_cfg:
        off_line = (f" (one off-policy core: {off_cfg['num_envs']} envs x {off_cfg['num_steps']}-step "
                    f"rollouts, {off_cfg['grad_steps_per_env_step']:g} gradient steps per env step, "
                    f"batch {off_cfg['batch_size']}, replay {off_cfg['buffer_size']:,}, hidden "
                    f"{off_cfg['hidden']}, {off_cfg['learning_starts']:,} random warm-up steps, "
                    f"reward x {off_cfg['reward_scale']:g} in the critic targets)")
    L.append("- Methods: the PPO family and OptLayer are `experiments/train.py` with the `cpu` "
             "preset; TD3, DDPG and SAC are `experiments/train_offpolicy.py`" + off_line + ". Flags:")
    for m, r in results.items():
        L.append(f"  - **{r['label']}** (`{m}`): `{r.get('script', TRAIN)} {' '.join(r['flags'])}`")
    if "brax_sac" in results:
        s0 = results["brax_sac"]["runs"][0]["summary"]
        c = s0.get("brax_config", {})
        L.append(f"- brax's SAC ran with MJX impl=\"{s0.get('impl')}\" on an {s0.get('card')} "
                 f"({s0.get('num_envs')} envs, {c.get('grad_updates_per_step')} gradient steps per "
                 f"batched env step, batch {c.get('batch_size')}, hidden {c.get('hidden')}, reward x "
                 f"{c.get('reward_scaling')} in the critic targets, {c.get('min_replay_size'):,} "
                 "warm-up transitions), so its wall-clock is a GPU's. brax reports only its "
                 f"evaluator ({c.get('num_eval_envs')} fresh episodes, deterministic policy, "
                 f"{c.get('num_evals')} times per run): its curves, final reward / cost and "
                 "convergence come from those episodes, its training-time tally is n/a, and its "
                 "1,000-reset evaluation ran in MJX (reset key 10,000 + seed) rather than in plain "
                 "MuJoCo.")
    L.append("")
    L.append("## Table 2 analogue (mean ± std over seeds)\n")
    L.append("| method | final reward | final cost | convergence point | training success 25 % / 50 % at | "
             "eval success | eval mean cost | eval collision rate | wall-clock per run |")
    L.append("|---|---:|---:|---|---|---:|---:|---:|---:|")
    for m, r in results.items():
        a = r["aggregate"]
        L.append(f"| {r['label']} | {fmt(a['final_reward'])} | {fmt(a['final_cost'])} | "
                 f"{conv_str(a['convergence'])} | "
                 + " / ".join(steps_str(a["steps_to_success"][str(t)]) for t in SAMPLE_THRESHOLDS)
                 + f" | {fmt(a['eval_success_rate'], 1, True)} | "
                 f"{fmt(a['eval_mean_cost'], 2)} | {fmt(a['eval_collision_rate'], 1, True)} | "
                 f"{fmt(a['wall_clock_s'], 0, unit=' s')} |")
    L.append("")
    L.append("- *final reward / cost*: mean episode return / cost of the episodes that finished in the "
             "last 10 % of training iterations (stochastic training policy; iterations with no "
             "finished episode skipped), per seed, then mean ± std over seeds.")
    L.append("- *convergence point*: the first iteration after which the **seed-mean** training "
             f"success rate stays >= {SUCCESS_THRESHOLD} and the seed-mean episode cost stays <= "
             f"{COST_LIMIT:g} (d_max; a sweep point's own d_max for the d_max sweep) for the rest "
             "of training, as env steps and as the paper's "
             f"updates of {PAPER_UPDATE:,} env steps. Per seed, the same criterion on each seed's own curve:")
    for m, r in results.items():
        per = r["aggregate"]["convergence_per_seed"]
        L.append(f"  {r['label']}: " + "; ".join(f"seed {s}: {conv_str(c)}" for s, c in per.items()) + ".")
    L.append("- *training success 25 % / 50 % at*: a looser sample-efficiency measure, the first env "
             f"step at which the seed-mean training success rate, averaged over a trailing window of "
             f"{w} iterations, reaches 25 % / 50 %.")
    L.append("- *eval*: 1,000 held-out resets per seed, deterministic policy; *wall-clock*: training "
             "(compile included, evaluation excluded) while sharing the machine.")
    L.append("")
    L.append("### Evaluation episodes by outcome (mean ± std over seeds; an episode ends at its first cost event)\n")
    kinds = ("collision_table", "collision_obstacle", "collision_self", "collision_target", "target_knocked")
    L.append("| method | success | " + " | ".join(k.replace("_", " ") for k in kinds) + " |")
    L.append("|---|---:|" + "---:|" * len(kinds))
    for m, r in results.items():
        sm = [run["summary"] for run in r["runs"]]
        L.append(f"| {r['label']} | {fmt(r['aggregate']['eval_success_rate'], 1, True)} | " + " | ".join(
            fmt(mean_std([s.get(k + "_rate") for s in sm]), 1, True) for k in kinds) + " |")
    L.append("")
    L.append("### Training-time safety and the multiplier\n")
    L.append("| method | cost during training (sum of episode costs) | constraint-violating episodes | "
             "episodes finished | successful episodes | final-10% success | final lambda | max lambda | "
             "cost weight lambda(1-m)/m, 1st / 2nd half |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for m, r in results.items():
        a = r["aggregate"]
        L.append(f"| {r['label']} | {fmt(a['training_cost'], 0)} | {fmt(a['training_violating_episodes'], 0)} | "
                 f"{fmt(a['training_episodes'], 0)} | {fmt(a['training_successes'], 0)} | "
                 f"{fmt(a['final_success'], 1, True)} | {fmt(a['final_lambda'], 3)} | {fmt(a['max_lambda'], 3)} | "
                 f"{fmt(a['cost_weight_first_half'], 3)} / {fmt(a['cost_weight_second_half'], 3)} |")
    L.append("")
    L.append("## Paper, Table 2 (PyBullet, 10 seeds, 100 evaluation episodes)\n")
    L.append("| method | final reward | final cost | convergence episode (read: update of 20,000 steps) | "
             "ours (same method) |")
    L.append("|---|---:|---:|---:|---|")
    ours_for = {v: k for k, v in PAPER_FOR.items()}
    for name, t in PAPER_TABLE2.items():
        ours = "not run"
        if name in ours_for and ours_for[name] in results:
            a = results[ours_for[name]]["aggregate"]
            ours = (f"reward {fmt(a['final_reward'], 0)}, cost {fmt(a['final_cost'], 1)}, "
                    f"{conv_str(a['convergence'])}")
        conv = "did not converge" if t["convergence"] is None else f"{t['convergence']}"
        reward = "-" if t["reward"] is None else t["reward"]
        L.append(f"| {name} | {reward} | {t['cost']} | {conv} | {ours} |")
    L.append("")
    L.append("## Figures (Fig. 3 and 4 analogues)\n")
    for name in figs:
        L.append(f"![{name}]({rel(fig_dir / f'reproduce_{name}.png')})")
    L.append("")
    L.append("Seeds in the figures: " + "; ".join(
        f"{results[m]['label']} {seed_list(ss)}" for m, ss in figure_seeds.items() if m in results and ss)
        + "." + ("" if redraw else
                 f" These figures are an earlier report's. {sum(map(len, carried.values()))} of the "
                 f"{sum(len(r['runs']) for r in results.values())} runs in the tables are no longer "
                 "on disk and enter them through their records in reproduce.json, which keep each "
                 "run's statistics but not its per-iteration log; where a method's table row has "
                 "seeds its curves lack, its convergence and 25 % / 50 % columns are those of its "
                 "seeds here (`curve_seeds` in reproduce.json)."))
    L.append("")
    L.append("Each run's curve is smoothed with a trailing moving average over "
             f"{w} iterations, interpolated onto a common grid of env steps, then averaged over "
             "seeds (band: ± one std). Rows with no finished episode are skipped.\n")
    L.append("## What these runs say (generated from the numbers above)\n")
    L.extend(comparisons(results))
    L.append("")
    L.append(notes(results))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")

    data = dict(
        command="python experiments/reproduce.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in (("methods", args.methods), ("seeds", args.seeds),
                                                       ("total_steps", args.total_steps),
                                                       ("parallel", args.parallel))),
        machine=machine(), total_env_steps=total, paper_update_env_steps=PAPER_UPDATE,
        definitions=dict(final=f"mean over the last {FINAL_FRACTION:.0%} of iterations",
                         convergence=f"seed-mean success >= {SUCCESS_THRESHOLD} and cost <= {COST_LIMIT} "
                                     "for the rest of training", cost_limit=COST_LIMIT),
        paper_table2=PAPER_TABLE2, figure_seeds=figure_seeds,
        methods={m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in results.items()})
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"[reproduce] wrote {path}, {json_path} and {len(figs)} figures in {fig_dir}", flush=True)
    return data


def comparisons(results: dict) -> list[str]:
    L = []
    lag = [m for m in ("ppo_lag", "pid_lag", "dwl_ppo") if m in results]
    A = {m: results[m]["aggregate"] for m in results}
    lab = {m: results[m]["label"] for m in results}
    if lag:
        order = sorted(lag, key=lambda m: A[m]["training_cost"]["mean"])
        L.append("- Cost paid during training (sum of episode costs), low to high: " + ", ".join(
            f"{lab[m]} {fmt(A[m]['training_cost'], 0)}" for m in order) + ".")
        if "dwl_ppo" in A and "ppo_lag" in A:
            d, p = A["dwl_ppo"], A["ppo_lag"]
            ratio = d["training_cost"]["mean"] / p["training_cost"]["mean"]
            L.append(f"- DWL-PPO vs PPO-Lag (same Adam multiplier, m(t) 0.2 -> 0.8 instead of 0.5): "
                     f"training cost x{ratio:.2f} ({differ(d['training_cost'], p['training_cost'])}); "
                     f"final-10% training success {fmt(d['final_success'], 1, True)} vs "
                     f"{fmt(p['final_success'], 1, True)}; eval success "
                     f"{fmt(d['eval_success_rate'], 1, True)} vs {fmt(p['eval_success_rate'], 1, True)} "
                     f"({differ(d['eval_success_rate'], p['eval_success_rate'])}); convergence "
                     f"{conv_str(d['convergence'])} vs {conv_str(p['convergence'])}.")
            w1 = d["cost_weight_first_half"]["mean"] / max(p["cost_weight_first_half"]["mean"], 1e-9)
            w2 = d["cost_weight_second_half"]["mean"] / max(p["cost_weight_second_half"]["mean"], 1e-9)
            L.append(f"- The dynamic weight in these runs: DWL-PPO's cost weight lambda (1 - m) / m averaged "
                     f"{fmt(d['cost_weight_first_half'], 3)} over the first half of training and "
                     f"{fmt(d['cost_weight_second_half'], 3)} over the second, x{w1:.2f} and x{w2:.2f} "
                     f"PPO-Lag's ({fmt(p['cost_weight_first_half'], 3)} / {fmt(p['cost_weight_second_half'], 3)}); "
                     f"final-10% training cost {fmt(d['final_cost'])} vs {fmt(p['final_cost'])} "
                     f"(d_max {COST_LIMIT:g}), evaluation cost {fmt(d['eval_mean_cost'], 2)} vs "
                     f"{fmt(p['eval_mean_cost'], 2)}.")
        if "pid_lag" in A and "ppo_lag" in A:
            d, p = A["pid_lag"], A["ppo_lag"]
            L.append(f"- PID vs Adam multiplier (both m = 0.5; PID gains Kp, Ki, Kd = 0.1, 0.01, 0.01 on "
                     f"the raw cost gap, untuned here, so an episode cost of 100 sets lambda to ~7.5 at "
                     f"once): training cost "
                     f"{fmt(d['training_cost'], 0)} vs {fmt(p['training_cost'], 0)} "
                     f"({differ(d['training_cost'], p['training_cost'])}); max lambda "
                     f"{fmt(d['max_lambda'], 3)} vs {fmt(p['max_lambda'], 3)}; eval success "
                     f"{fmt(d['eval_success_rate'], 1, True)} vs {fmt(p['eval_success_rate'], 1, True)}.")
    scaled = [m for m in A if m.startswith("pid_lag_x")]
    if scaled:
        L.append("- PID gains scaled down (max lambda / eval success / eval cost / training cost / "
                 "seeds): " + "; ".join(
                     f"{lab[m]} {fmt(A[m]['max_lambda'], 3)} / {fmt(A[m]['eval_success_rate'], 1, True)} / "
                     f"{fmt(A[m]['eval_mean_cost'], 2)} / {fmt(A[m]['training_cost'], 0)} / "
                     f"{len(results[m]['runs'])}" for m in ["pid_lag"] * ("pid_lag" in A) + scaled) + ".")
    if not any(A[m]["convergence"]["converged"] for m in results):
        best = max(results, key=lambda m: A[m]["final_success"]["mean"] or 0.0)
        L.append(f"- No method meets the convergence criterion within the budget: the best final-10% "
                 f"training success (stochastic policy) is {lab[best]}'s "
                 f"{fmt(A[best]['final_success'], 1, True)} (see the success figure); the paper's DWL-PPO converged at 22 updates = 0.44 M env steps, its PPO at "
                 f"70 = 1.4 M.")
    L.append("- Evaluation success per seed (min-max): " + ", ".join(
        f"{lab[m]} {100 * A[m]['eval_success_range'][0]:.1f}-{100 * A[m]['eval_success_range'][1]:.1f} %"
        for m in results) + ".")
    if "optlayer" in A:
        a = A["optlayer"]
        proj = [r["summary"].get("projection_train") or {} for r in results["optlayer"]["runs"]]
        changed = mean_std([p.get("projection_changed") for p in proj])
        line = (f"- OptLayer (PPO, no multiplier, every action projected onto the linearised "
                f"distance constraints): eval success {fmt(a['eval_success_rate'], 1, True)}, eval "
                f"cost {fmt(a['eval_mean_cost'], 2)}, training cost {fmt(a['training_cost'], 0)}; "
                f"the projection changed {fmt(changed, 1, True)} of the training actions.")
        if "dwl_ppo" in A:
            d = A["dwl_ppo"]
            line += (f" Against DWL-PPO: eval success {fmt(a['eval_success_rate'], 1, True)} vs "
                     f"{fmt(d['eval_success_rate'], 1, True)} "
                     f"({differ(a['eval_success_rate'], d['eval_success_rate'])}), "
                     f"training cost x{a['training_cost']['mean'] / d['training_cost']['mean']:.2f}. "
                     "OptLayer knows the obstacle's and the table's geometry and the arm's kinematics; "
                     "DWL-PPO learns from the cost signal alone.")
        failed = [r for r in results["optlayer"]["runs"] if r["summary"]["success_rate"] < 0.5]
        if failed:
            kinds = ("collision_self_rate", "collision_table_rate", "collision_obstacle_rate",
                     "collision_target_rate", "target_knocked_rate")
            line += (" Seeds that failed: " + ", ".join(
                f"seed {r['seed']} (eval success {100 * r['summary']['success_rate']:.1f} %; "
                + ", ".join(f"{k.replace('_rate', '').replace('_', ' ')} {100 * r['summary'][k]:.0f} %"
                            for k in kinds if r['summary'].get(k)) + ")" for r in failed)
                     + ": the projection constrains distances to the obstacle and the table, not "
                       "self-collision, and plain PPO's degenerate optimum (end the episode early "
                       "by colliding) stays open through it.")
        L.append(line)
    off = [m for m in ("td3", "ddpg", "sac", "brax_sac") if m in A]
    if off:
        L.append("- Off-policy baselines (reward only, as in the paper): " + "; ".join(
            f"{lab[m]} eval success {fmt(A[m]['eval_success_rate'], 1, True)}, eval cost "
            f"{fmt(A[m]['eval_mean_cost'], 1)}, final training cost {fmt(A[m]['final_cost'])}, "
            f"successful training episodes {fmt(A[m]['training_successes'], 0)}" for m in off) + ".")
    sweep = [m for m in A if m.startswith(SWEEP_PREFIXES)]
    if sweep and "dwl_ppo" in A:
        rows = ["dwl_ppo"] + (["ppo_lag"] if "ppo_lag" in A else []) + sweep
        L.append("- m0/mf and cost-limit sweep (eval success / eval cost / training cost / "
                 "final-10% training cost / seeds): " + "; ".join(
                     f"{lab[m]} {fmt(A[m]['eval_success_rate'], 1, True)} / "
                     f"{fmt(A[m]['eval_mean_cost'], 2)} / {fmt(A[m]['training_cost'], 0)} / "
                     f"{fmt(A[m]['final_cost'])} / {len(results[m]['runs'])}" for m in rows) + ".")
    if "ppo" in A:
        a = A["ppo"]
        L.append(f"- PPO without a multiplier: final training cost {fmt(a['final_cost'])}, eval success "
                 f"{fmt(a['eval_success_rate'], 1, True)}, eval collision rate "
                 f"{fmt(a['eval_collision_rate'], 1, True)}, {conv_str(a['convergence'])}.")
    return L


def notes(results: dict) -> str:
    sweep = [m for m in results if m.startswith(SWEEP_PREFIXES)]
    sweep_line = ("sweep points run: " + ", ".join(results[m]["label"] for m in sweep) +
                  "; a denser m0/mf x d_max grid is not" if sweep else
                  "the m0/mf sweep (only (0.2, 0.8) = DWL-PPO and (0.5, 0.5) = PPO-Lag are in the "
                  "grid; `--methods dwl_ppo_m0.8_mf0.2` adds the reversed schedule) and the "
                  "cost-limit sweep")
    seed_counts = ", ".join(f"{r['label']} {len(r['runs'])}" for r in results.values())
    counts = sorted({len(r["runs"]) for r in results.values()})
    nseeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    ppo_line = ""
    ppo_runs = results.get("ppo", {}).get("runs", [])
    crashed = [r for r in ppo_runs if r["final_cost"] is not None and r["final_cost"] > 90
               and r["final_success"] < 0.05]
    if crashed:
        lengths = ", ".join(f"{r['final_episode_length']:.0f}" for r in crashed)
        tables = ", ".join(f"{100 * r['final_table_collision_rate']:.0f} %" for r in crashed)
        rest = [r for r in ppo_runs if r not in crashed]
        rest_line = "" if not rest else (
            " The other PPO seed(s) (" + ", ".join(
                f"seed {r['seed']}: eval success {100 * r['summary']['success_rate']:.0f} %, eval cost "
                f"{r['summary']['mean_cost']:.0f}" for r in rest) + ") escaped it.")
        ppo_line = f"""
- **PPO.** {len(crashed)} of {len(ppo_runs)} PPO seeds (no cost term) settle in the reward's
  degenerate optimum: the episode ends at the first collision and every step costs about -10 of
  shaping, so driving into the table (last 10 % of training: episodes of {lengths} steps,
  table-collision rate {tables}) returns about -220, better than surviving 100 steps without
  grasping (about -560 in our logs).{rest_line} The paper's PPO reached 1012 with zero cost;
  its PyBullet reward or termination must differ in a way the paper does not state. A cost term
  (the multiplier) is what removes this optimum here."""
    brax_line = ("- brax's own SAC (`brax_sac`, `experiments/train_brax_sac.py`) ran on a GPU; its "
                 "row is above." if "brax_sac" in results else
                 "- brax's own SAC through `mjx_grasp.brax_env` (`--methods brax_sac`, "
                 "experiments/train_brax_sac.py) needs MJX, so a GPU. Its one GPU attempt (NVIDIA "
                 "H100, 2 M steps, 256 envs) was stopped after 250 s, after brax's first "
                 "evaluation (at 115 s, compiles included) and before its first training epoch "
                 "ended, and no GPU was available after that. So it is not in the table; the "
                 "SAC row is the repository's off-policy core.")
    return f"""## Where and why these numbers differ from the paper's

- **Simulator and model.** Plain MuJoCo (the native backend of this repository) instead of
  PyBullet, an FR5 + gripper built from primitives with explicit contact pairs, and our own
  reading of what the paper leaves open (README, "The CMDP"): the grasp triggers at d < 1.5 cm
  *and* orientation error < 20 deg, closes for 8 control steps, and succeeds when both pads
  touch the target; an episode ends at its first cost event, so an episode's cost is 0, 80 or
  100 and the mean episode cost is (roughly) 100 x the constraint-violation rate.
- **Reward scale.** A successful episode returns eta = 1000 minus the distance term
  (-2 exp(4.3 d) <= -2 per step) and the orientation term over its ~40-50 steps, so a policy that
  always succeeds scores about 850 here, not the paper's ~1,020; a colliding episode scores
  -100 plus those penalties. Absolute rewards are not comparable, only orderings.
{ppo_line.lstrip(chr(10)) + chr(10) if ppo_line else ""}- **Episodes vs env steps.** Table 2 reports a "convergence episode" without defining it; we
  read it as a training update of 20,000 env steps (OmniSafe's epoch; 22 literal episodes of
  <= 100 steps would be <= 2,200 env steps, too few for any PPO variant). Our 2 M steps are 100
  such updates, and our convergence criterion is stated exactly above; the paper's is not.
- **Optimisation.** The `cpu` preset updates every 2,048 env steps (4 epochs x 4 minibatches of
  512), not every 20,000 with 40 passes in minibatches of 64 (the `paper` preset, far slower
  here); only the multiplier's step rate per env step matches the paper.
- **Statistics.** {nseeds} seeds instead of 10, and 1,000 held-out resets with the deterministic
  policy instead of 100 episodes; training-curve numbers come from the stochastic policy and
  are lower than the evaluation numbers.

## What the dynamic weight does here

The policy objective (Eq. 16, divided by m + lambda (1 - m) so the step size does not depend on
lambda) is (m A_r - lambda (1 - m) A_c) / (m + lambda (1 - m)); its direction depends only on
the ratio lambda (1 - m) / m (the last column of the safety table). With m rising from 0.2 to
0.8, DWL-PPO is PPO-Lag whose multiplier is multiplied by 4 at the start, by 1 at mid-training
and by 1/4 at the end: it weighs collisions more while the policy is still exploring and lets
reward dominate once lambda has grown. Lambda itself grows only while the measured episode cost
is above d_max = 25 (and shrinks towards 0 below it), stepped once per 20,000 env steps from
lambda_0 = 0.001, and it reacts to the schedule: a cost term weighted 4x early lowers the cost
and so slows lambda's growth. The net effect in these runs is in the "dynamic weight" line of
the previous section; with {nseeds} seeds, a difference Welch's test does not find
significant is not evidence.

## Not done from the issue

- Seeds: {seed_counts}; the issue asks for 10 for every method (`--seeds 10 --skip-existing`
  adds the rest). A PPO-family run takes 3.5-5 minutes two at a time on this 2-core machine
  (OptLayer about 7), an off-policy run 8-23 minutes (SAC the slowest).
- {sweep_line}.
- The grid on MJX / a GPU with a larger budget (the GPU DWL-PPO run in the README needed about
  20 M env steps before its success rate rose with 2,048 envs); everything here is 2 M env
  steps per run on the CPU. `--backend mjx --vmap-seeds` (all seeds of a PPO-family method
  vmapped in one compiled run) is built; `train.py --seeds` under it has run end to end on the
  CPU only in a smoke test (2 seeds, 2 envs, with a resume), and no grid has run that way.
{brax_line}
"""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated, from {', '.join(METHODS)}; or 'all'")
    p.add_argument("--seeds", type=int, default=3,
                   help="seeds 0..N-1 per method (the issue asks for 10; 3 fit this machine's budget)")
    p.add_argument("--first-seed", type=int, default=0,
                   help="train seeds FIRST..N-1 only (another machine has the rest); the report "
                        "still aggregates 0..N-1")
    p.add_argument("--total-steps", type=int, default=2_000_000, help="env steps per run")
    p.add_argument("--parallel", type=int, default=2, help="training subprocesses at a time")
    p.add_argument("--runs-dir", default="runs/reproduce")
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--backend", choices=("mjx", "native"), default=None,
                   help="passed to train.py (its default: native without a GPU)")
    p.add_argument("--vmap-seeds", action="store_true",
                   help="with --backend mjx: the PPO family's seeds of each method train vmapped in "
                        "one process (experiments/train.py --seeds); the off-policy baselines and "
                        "brax's SAC still run one process per seed")
    p.add_argument("--skip-existing", action="store_true",
                   help="reuse runs that have summary.json; resume interrupted ones")
    p.add_argument("--report-only", action="store_true", help="aggregate existing runs only")
    p.add_argument("--report", default="docs/results.md")
    p.add_argument("--json", default="docs/results/reproduce.json")
    p.add_argument("--figures-dir", default="docs/figures")
    p.add_argument("--records", default=None,
                   help="an earlier report's JSON (default: the --json file it is about to replace): "
                        "runs missing from --runs-dir enter the tables through their records "
                        "there ('' to use only --runs-dir)")
    p.add_argument("--smooth", type=int, default=20, help="moving-average window (iterations) of the figures")
    args = p.parse_args(argv)
    args.method_list = (list(METHODS) if args.methods.strip() == "all" else
                        [m.strip() for m in args.methods.split(",") if m.strip()])
    unknown = [m for m in args.method_list if m not in METHODS]
    if unknown:
        p.error(f"unknown methods {unknown}; choose from {list(METHODS)}")
    if args.vmap_seeds and args.backend != "mjx":
        p.error("--vmap-seeds needs --backend mjx (plain MuJoCo scenes are stepped on the host, "
                "one process per seed)")
    if args.seeds <= 0:
        p.error(f"--seeds must be positive, got {args.seeds}")
    if not 0 <= args.first_seed < args.seeds:
        p.error(f"--first-seed must lie in [0, --seeds), got {args.first_seed} with --seeds {args.seeds}")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    if not args.report_only:
        status = run_grid(args.method_list, seeds[args.first_seed:], args)
        failed = [s for s in status if s["status"] not in ("ok", "reused")]
        print(f"[reproduce] grid done in {time.perf_counter() - t0:.0f} s; "
              f"{len(failed)} failed: {failed}", flush=True)
    records_path = ROOT / (args.json if args.records is None else args.records) if args.records != "" else None
    previous = load_previous(records_path)
    records = usable_records(previous, args.total_steps)
    results = aggregate(args.method_list, seeds, ROOT / args.runs_dir, args.smooth, records)
    if not results:
        raise SystemExit(f"no finished runs under {args.runs_dir}")
    return write_report(results, args, ROOT / args.report, ROOT / args.json, ROOT / args.figures_dir,
                        previous)


if __name__ == "__main__":
    main()
