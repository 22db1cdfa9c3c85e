"""brax's own SAC (brax.training.agents.sac), unchanged, on the FR5 grasping task through
mjx_grasp.brax_env: the paper's SAC baseline as its users would run it. Needs MJX (a GPU for
anything beyond a smoke run).

    python experiments/train_brax_sac.py --out runs/reproduce/brax_sac_s0 --seed 0
    python experiments/reproduce.py --methods brax_sac --seeds 3      # on a GPU

Like every baseline here it learns from the reward alone (which holds R_danger); the cost is
only recorded. brax reports progress through its evaluator only (num_eval_envs fresh episodes,
deterministic policy, every 1/num_evals of training), so metrics.jsonl holds one row per
evaluation, and its curves are evaluation curves rather than training-episode curves. The
final evaluation is this repository's protocol (evaluation.evaluate_mjx, --eval-episodes
held-out resets). Writes to --out: metrics.jsonl, brax_sac_params.npz, curves.png,
evaluation.json and summary.json (the files reproduce.py reads). brax's trainer cannot resume
a replay buffer, so a killed run starts again from scratch (reproduce.py reruns it). Its
steady_steps_per_s is measured between brax's progress calls, so it includes brax's evaluations.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from mjx_grasp import brax_env, plots, run_files  # noqa: E402
from mjx_grasp.config import IMPLS  # noqa: E402
from mjx_grasp.env import EnvConfig, GraspEnv  # noqa: E402

#: metrics.jsonl key -> brax evaluator metric (per-step metrics summed over an episode by brax's
#: EpisodeWrapper: a 0/1 event that happens at most once per episode sums to its rate).
EVAL_KEYS = {
    "episode_return": "eval/episode_reward",
    "episode_cost": "eval/episode_cost",
    "success_rate": "eval/episode_success",
    "constraint_violation_rate": "eval/episode_constraint_violation",
    "collision_table_rate": "eval/episode_collision_table",
    "collision_obstacle_rate": "eval/episode_collision_obstacle",
    "collision_self_rate": "eval/episode_collision_self",
    "collision_target_rate": "eval/episode_collision_target",
    "target_knocked_rate": "eval/episode_target_knocked",
    "grasp_failed_rate": "eval/episode_grasp_failed",
    "episode_length": "eval/avg_episode_length",
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-steps", type=run_files.positive(int), default=2_000_000, help="env steps to train for")
    p.add_argument("--num-envs", type=run_files.positive(int), default=256, help="parallel scenes")
    p.add_argument("--grad-updates-per-step", type=run_files.positive(int), default=32,
                   help="gradient steps per batched env step (32 of 256 envs: 1 per 8 env steps)")
    p.add_argument("--batch-size", type=run_files.positive(int), default=256)
    p.add_argument("--learning-rate", type=run_files.positive(float), default=3e-4)
    p.add_argument("--discounting", type=run_files.positive(float), default=0.99)
    p.add_argument("--reward-scaling", type=run_files.positive(float), default=0.01,
                   help="reward factor inside the critic targets (rewards reach ~1000)")
    p.add_argument("--min-replay-size", type=int, default=10_000)
    p.add_argument("--max-replay-size", type=run_files.positive(int), default=1_000_000)
    p.add_argument("--hidden", type=run_files.hidden_sizes, default=(256, 256),
                   help="hidden layer sizes of actor and critics, e.g. 256,256")
    p.add_argument("--num-evals", type=run_files.positive(int), default=20, help="brax evaluations (log rows)")
    p.add_argument("--num-eval-envs", type=run_files.positive(int), default=128, help="episodes per brax evaluation")
    p.add_argument("--impl", choices=IMPLS, default="jax", help="MJX implementation")
    p.add_argument("--out", default=None, help="output directory (default runs/brax_sac_s<seed>)")
    p.add_argument("--eval-episodes", type=run_files.positive(int), default=1000,
                   help="held-out resets of the final evaluation")
    p.add_argument("--no-progress", action="store_true", help="accepted for reproduce.py; brax logs per evaluation")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    p.add_argument("--backend", choices=("mjx",), default="mjx", help="brax's trainers need MJX")
    args = p.parse_args(argv)
    if args.min_replay_size < 0 or args.min_replay_size >= args.total_steps:
        p.error(f"--min-replay-size must lie in [0, --total-steps), got {args.min_replay_size}")
    return args


def progress_row(iteration: int, env_steps: int, metrics: dict, num_eval_envs: int,
                 elapsed_s: float, steps_per_s: float) -> dict:
    """One metrics.jsonl row from a brax evaluation, in train.py's keys."""
    row = {k: float(metrics.get(v, np.nan)) for k, v in EVAL_KEYS.items()}
    row.update(iteration=iteration, env_steps=int(env_steps), episodes=num_eval_envs,
               steps_per_s=steps_per_s, wall_s=elapsed_s, **{"lambda": 0.0, "weight": 1.0})
    return row


def main(argv=None) -> dict:
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    args = parse_args(argv)
    run_files.enable_compile_cache(args.compile_cache)
    brax_env.install_brax_compat()
    out = Path(args.out or f"runs/brax_sac_s{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.jsonl"
    metrics_path.unlink(missing_ok=True)
    command = " ".join(sys.argv)

    env = GraspEnv(EnvConfig(num_envs=args.num_envs, impl=args.impl))
    t_start = time.perf_counter()
    times: list[tuple[float, int]] = []

    def progress(step: int, metrics: dict) -> None:
        now = time.perf_counter()
        rate = ((step - times[-1][1]) / (now - times[-1][0])) if times and step > times[-1][1] else 0.0
        times.append((now, step))
        row = progress_row(len(times) - 1, step, metrics, args.num_eval_envs, now - t_start, rate)
        with open(metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"[brax_sac] {run_files.progress_line(row, f'wall {now - t_start:.0f} s')}", flush=True)

    make_policy, params, _ = sac.train(
        environment=brax_env.BraxGraspEnv(env=env), wrap_env_fn=brax_env.wrap_for_training,
        num_timesteps=args.total_steps, episode_length=env.config.task.episode_length,
        num_envs=args.num_envs, num_eval_envs=args.num_eval_envs, num_evals=args.num_evals,
        learning_rate=args.learning_rate, discounting=args.discounting, seed=args.seed,
        batch_size=args.batch_size, reward_scaling=args.reward_scaling,
        min_replay_size=args.min_replay_size, max_replay_size=args.max_replay_size,
        grad_updates_per_step=args.grad_updates_per_step, deterministic_eval=True,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=args.hidden),
        progress_fn=progress)
    train_s = time.perf_counter() - t_start

    flat = {jax.tree_util.keystr(path): np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_leaves_with_path(params)}
    np.savez(out / "brax_sac_params.npz", **flat)
    rows = plots.read_jsonl(metrics_path)
    plots.training_curves(rows, out / "curves.png", None,
                          title=f"brax SAC (evaluation curves), {args.num_envs} envs, seed {args.seed}")

    policy = make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(0)
    summary, _ = run_files.evaluate_run(out, "mjx", args.eval_episodes, args.seed, args.impl,
                                        jax.jit(lambda obs: policy(obs, key)[0]))
    steady = [(s1 - s0) / (t1 - t0) for (t0, s0), (t1, s1) in zip(times[1:], times[2:]) if t1 > t0]
    return run_files.write_summary(
        out, summary, train_s=train_s,
        first_iteration_s=(times[1][0] - t_start) if len(times) > 1 else None,
        steady_steps_per_s=float(np.median(steady)) if steady else None,
        env_steps=times[-1][1] if times else args.total_steps, num_envs=args.num_envs,
        backend="mjx", impl=args.impl, algorithm="brax_sac", command=command,
        brax_config={k: getattr(args, k) for k in (
            "grad_updates_per_step", "batch_size", "learning_rate", "discounting", "reward_scaling",
            "min_replay_size", "max_replay_size", "num_evals", "num_eval_envs")} | {"hidden": list(args.hidden)})


if __name__ == "__main__":
    main()
