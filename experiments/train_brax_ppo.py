"""brax's own PPO (brax.training.agents.ppo), unchanged, on the FR5 grasping task through
mjx_grasp.envs.brax_env, with Playground's manipulation config (its PandaPickCube PPO parameters):
a reward-only reference that separates the optimiser's quality from the Lagrangian. Needs MJX
(a GPU for anything beyond a smoke run).

    python experiments/train_brax_ppo.py --out runs/brax_ppo_s0 --seed 0            # on a GPU
    python experiments/train_brax_ppo.py --num-envs 8 --total-steps 2000 --num-evals 2   # smoke

Defaults (Playground's PandaPickCube): 2,048 envs, 10-step unrolls, 32 minibatches of 512,
8 updates per batch, discount 0.97, learning rate 1e-3, entropy cost 2e-2, policy 4 x 32,
value 5 x 256, observation normalisation, 20 M env steps, 4 evaluations. One departure:
--reward-scaling 0.01 (Playground: 1.0), since this task's bonus is +1000 where Playground's
rewards are of order 1 and brax's PPO does not normalise the value targets. Like every
baseline here it learns from the reward alone (which holds R_danger); the cost is only
recorded. Logging, the final evaluation (held-out resets in MJX) and summary.json:
mjx_grasp.runs.brax_runs. A killed run starts again from scratch.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.envs import brax_env  # noqa: E402
from mjx_grasp.runs import brax_runs, run_files  # noqa: E402
from mjx_grasp.config import IMPLS  # noqa: E402

CONFIG_KEYS = ("unroll_length", "batch_size", "num_minibatches", "num_updates_per_batch",
               "discounting", "learning_rate", "entropy_cost", "reward_scaling", "max_grad_norm",
               "num_evals", "num_eval_envs")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    pos = run_files.positive
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-steps", type=pos(int), default=20_000_000, help="env steps to train for")
    p.add_argument("--num-envs", type=pos(int), default=2048, help="parallel scenes")
    p.add_argument("--unroll-length", type=pos(int), default=10)
    p.add_argument("--batch-size", type=pos(int), default=512, help="unrolls per minibatch")
    p.add_argument("--num-minibatches", type=pos(int), default=32)
    p.add_argument("--num-updates-per-batch", type=pos(int), default=8)
    p.add_argument("--discounting", type=pos(float), default=0.97)
    p.add_argument("--learning-rate", type=pos(float), default=1e-3)
    p.add_argument("--entropy-cost", type=float, default=2e-2)
    p.add_argument("--reward-scaling", type=pos(float), default=0.01,
                   help="brax's reward factor (Playground 1.0; this task's bonus is +1000)")
    p.add_argument("--max-grad-norm", type=pos(float), default=1.0)
    p.add_argument("--policy-hidden", type=run_files.hidden_sizes, default=(32, 32, 32, 32))
    p.add_argument("--value-hidden", type=run_files.hidden_sizes, default=(256, 256, 256, 256, 256))
    p.add_argument("--num-evals", type=pos(int), default=4, help="brax evaluations (log rows)")
    p.add_argument("--num-eval-envs", type=pos(int), default=128, help="episodes per brax evaluation")
    p.add_argument("--impl", choices=IMPLS, default="jax", help="MJX implementation")
    p.add_argument("--out", default=None, help="output directory (default runs/brax_ppo_s<seed>)")
    p.add_argument("--eval-episodes", type=pos(int), default=1000, help="held-out resets of the final evaluation")
    p.add_argument("--boundary-episodes", type=run_files.non_negative(int), default=1000,
                   help="final evaluation on the boundary set (0: none)")
    p.add_argument("--no-progress", action="store_true", help="accepted like train.py's; brax logs per evaluation")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    args = p.parse_args(argv)
    per_step = args.batch_size * args.num_minibatches
    if per_step % args.num_envs:
        p.error(f"--batch-size x --num-minibatches ({per_step}) must be a multiple of --num-envs "
                f"({args.num_envs}): brax collects whole unrolls of every scene")
    return args


def main(argv=None) -> dict:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    args = parse_args(argv)
    env, run = brax_runs.start(args, "brax_ppo")
    make_policy, params, _ = ppo.train(
        environment=brax_env.BraxGraspEnv(env=env), wrap_env_fn=brax_env.wrap_for_training,
        num_timesteps=args.total_steps, episode_length=env.config.task.episode_length,
        num_envs=args.num_envs, num_eval_envs=args.num_eval_envs, num_evals=args.num_evals,
        unroll_length=args.unroll_length, batch_size=args.batch_size,
        num_minibatches=args.num_minibatches, num_updates_per_batch=args.num_updates_per_batch,
        discounting=args.discounting, learning_rate=args.learning_rate,
        entropy_cost=args.entropy_cost, reward_scaling=args.reward_scaling,
        max_grad_norm=args.max_grad_norm, normalize_observations=True, seed=args.seed,
        deterministic_eval=True,
        network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                          policy_hidden_layer_sizes=args.policy_hidden,
                                          value_hidden_layer_sizes=args.value_hidden),
        progress_fn=run.progress)
    return run.finish(
        make_policy, params, args, title=f"brax PPO, Playground manipulation config (evaluation curves), {args.num_envs} envs, "
              f"seed {args.seed}",
        brax_config={k: getattr(args, k) for k in CONFIG_KEYS}
        | {"policy_hidden": list(args.policy_hidden), "value_hidden": list(args.value_hidden)})


if __name__ == "__main__":
    main()
