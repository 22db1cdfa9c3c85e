"""brax's own SAC (brax.training.agents.sac), unchanged, on the FR5 grasping task through
mjx_grasp.envs.brax_env: the paper's SAC baseline as its users would run it. Needs MJX (a GPU for
anything beyond a smoke run).

    python experiments/train_brax_sac.py --out runs/brax_sac_s0 --seed 0

Like every baseline here it learns from the reward alone (which holds R_danger); the cost is
only recorded. Logging, the final evaluation and summary.json: mjx_grasp.runs.brax_runs. The
final evaluation is this repository's protocol (evaluation.evaluate_mjx, --eval-episodes
held-out resets). Writes to --out: metrics.jsonl, brax_sac_params.npz, curves.png,
evaluation.json and summary.json (the files the comparison reads). brax's trainer cannot resume
a replay buffer, so a killed run starts again from scratch.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.envs import brax_env  # noqa: E402
from mjx_grasp.runs import brax_runs, run_files  # noqa: E402
from mjx_grasp.config import IMPLS  # noqa: E402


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
    p.add_argument("--boundary-episodes", type=run_files.non_negative(int), default=1000,
                   help="final evaluation on the boundary set (0: none)")
    p.add_argument("--no-progress", action="store_true", help="accepted for the study runners; brax logs per evaluation")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    p.add_argument("--backend", choices=("mjx",), default="mjx", help="brax's trainers need MJX")
    args = p.parse_args(argv)
    if args.min_replay_size < 0 or args.min_replay_size >= args.total_steps:
        p.error(f"--min-replay-size must lie in [0, --total-steps), got {args.min_replay_size}")
    return args


def main(argv=None) -> dict:
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    args = parse_args(argv)
    env, run = brax_runs.start(args, "brax_sac")
    make_policy, params, _ = sac.train(
        environment=brax_env.BraxGraspEnv(env=env), wrap_env_fn=brax_env.wrap_for_training,
        num_timesteps=args.total_steps, episode_length=env.config.task.episode_length,
        num_envs=args.num_envs, num_eval_envs=args.num_eval_envs, num_evals=args.num_evals,
        learning_rate=args.learning_rate, discounting=args.discounting, seed=args.seed,
        batch_size=args.batch_size, reward_scaling=args.reward_scaling,
        min_replay_size=args.min_replay_size, max_replay_size=args.max_replay_size,
        grad_updates_per_step=args.grad_updates_per_step, deterministic_eval=True,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=args.hidden),
        progress_fn=run.progress)
    return run.finish(
        make_policy, params, args, title=f"brax SAC (evaluation curves), {args.num_envs} envs, seed {args.seed}",
        brax_config={k: getattr(args, k) for k in (
            "grad_updates_per_step", "batch_size", "learning_rate", "discounting", "reward_scaling",
            "min_replay_size", "max_replay_size", "num_evals", "num_eval_envs")} | {"hidden": list(args.hidden)})


if __name__ == "__main__":
    main()
