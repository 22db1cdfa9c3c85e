"""Seeds as every command line writes them, training one seed in a subprocess, and the
evaluations every seed's kept policy gets beyond its run's own.

One grammar for --seeds (train.py, seeds.py, compare.py): comma-separated numbers and ranges,
e.g. "200-229", "1,2,5", "320-329,340-349,350"; distinct and non-negative. seed_text writes a
list back in it."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from mjx_grasp.runs import run_evaluation, run_files, run_folder


def parse_seeds(text: str) -> list[int]:
    """The seeds of `text` in the order written; ValueError naming what is wrong."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        first, sep, last = part.partition("-")
        try:
            lo, hi = int(first), int(last if sep else first)
        except ValueError:
            raise ValueError(f"expected seeds as numbers and ranges (200-229, 1,2,5), got {text!r}") from None
        if hi < lo:
            raise ValueError(f"the range {part!r} runs backwards; write it FIRST-LAST")
        seeds += range(lo, hi + 1)
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed appears twice in {text!r}")
    return seeds


def seed_text(seeds) -> str:
    """Sorted seeds in parse_seeds' grammar, runs of three or more as ranges."""
    parts, run = [], []
    for seed in sorted(seeds):
        if run and seed != run[-1] + 1:
            parts.append(run)
            run = []
        run.append(seed)
    if run:
        parts.append(run)
    return ",".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ",".join(map(str, r)) for r in parts)


def train_seed(script: Path, seed: int, out: Path, flags: list[str], *, jobs: int = 1,
               cwd: Path | None = None, say=print) -> dict:
    """Trains `seed` with `script` (train.py or another trainer of the same flags) into `out`,
    its output in out/train.log: a run killed before continues from its newest checkpoint. Returns
    the run's summary.json, with command_wall_s the whole command's wall-clock, or None where the
    run was resumed (a resumed command timed its last part only), and `resumed`. Raises
    RuntimeError naming the log when the command fails."""
    cmd = [sys.executable, str(script), "--seed", str(seed), "--out", str(out), "--no-progress", *flags]
    resumed = run_folder.existing_run(out)
    if resumed:
        cmd.append("--resume")
    say(f"seed {seed}: {' '.join(cmd[1:])}")
    out.mkdir(parents=True, exist_ok=True)
    env = run_files.shared_host_env(jobs) if jobs > 1 else None
    t0 = time.perf_counter()
    with open(out / "train.log", "a" if resumed else "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=cwd, env=env).returncode
    if rc != 0 or not (out / "summary.json").is_file():
        raise RuntimeError(f"seed {seed} failed (exit {rc}); see {out / 'train.log'}")
    summary = json.loads((out / "summary.json").read_text())
    summary["command_wall_s"] = None if resumed else time.perf_counter() - t0
    summary["resumed"] = bool(resumed)
    run_files.write_json(out / "summary.json", summary)
    return summary


def run_dir(runs: Path, name: str, seed: int) -> Path:
    """Where seed `seed` of the study `name` trains: runs/<name>/s<seed>."""
    return Path(runs) / name / f"s{seed}"


#: The perturbations every seed's kept policy is evaluated under (perturb.py's families): one
#: control step of action latency, and a 5 mm (std, x and y) per-episode error in the observed
#: target position.
ROBUSTNESS = (("latency", 1), ("target_bias", 0.005))
ROBUSTNESS_EPISODES = 1000


def boundary_of(policy_path: Path, seed: int, episodes: int = 1000) -> dict:
    """The boundary set train.py's final evaluation runs (the same corners and joint signs), on
    plain MuJoCo, for a run whose final evaluation had none (an MJX run before it had one)."""
    from mjx_grasp.config import env_config_from_dict
    from mjx_grasp.evaluate import evaluation
    from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

    policy = NumpyPolicy.load(policy_path)
    env_config = env_config_from_dict(policy.config["env_config"])
    env, uniforms = run_evaluation.boundary_set(env_config, episodes, run_evaluation.BOUNDARY_SEED_OFFSET + seed)
    result = evaluation.evaluate_native(env, policy, seed=run_evaluation.BOUNDARY_SEED_OFFSET + seed,
                                        uniforms=uniforms)
    env.close()
    return {**evaluation.summarize(result), "corners": evaluation.corner_rates(result, env_config.reset),
            "backend": "native"}


def robustness_of(policy_path: Path, seed: int) -> dict:
    """Success and collision rate of a policy under each ROBUSTNESS perturbation, on
    ROBUSTNESS_EPISODES held-out resets of its own (generator 30,000 + seed), plain MuJoCo."""
    import numpy as np

    from mjx_grasp import task
    from mjx_grasp.evaluate import evaluation, perturb
    from mjx_grasp.config import env_config_from_dict, evaluation_config
    from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

    policy = NumpyPolicy.load(policy_path)
    cfg = evaluation_config(env_config_from_dict(policy.config["env_config"]), ROBUSTNESS_EPISODES)
    u = np.random.default_rng(30_000 + seed).random((ROBUSTNESS_EPISODES, task.N_RESET_UNIFORMS))
    out = {}
    for family, magnitude in ROBUSTNESS:
        s = evaluation.summarize(perturb.evaluate(policy, cfg, perturb.Perturbation(family, magnitude),
                                                  u, seed=seed))
        out[f"{family}_{magnitude:g}"] = {"success_rate": s["success_rate"],
                                          "collision_rate": s["collision_rate"],
                                          "episodes": s["episodes"]}
    return out
