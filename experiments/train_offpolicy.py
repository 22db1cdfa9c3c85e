"""Train the paper's off-policy baselines (TD3, DDPG, SAC) on the FR5 grasping task.

    python experiments/train_offpolicy.py --algorithm td3                  # no GPU: native MuJoCo
    python experiments/train_offpolicy.py --algorithm sac --backend mjx --num-envs 128   # GPU
    python experiments/train_offpolicy.py --algorithm ddpg --out runs/x --resume

They learn from the reward alone (which holds R_danger); the cost is only recorded. They train
on a preset's task and training resets (`--preset paper`: the paper's literal reward), as
train.py's PPO family does, evaluate the deterministic actor on 256 held-out resets every
320,000 env steps (time-to-95 %), and keep the policy that train.py's `--select best` would.
Writes to --out the same files as experiments/train.py: metrics.jsonl, tb/, ckpt/, evals/,
policy.npz, policy_last.npz, curves.png, evaluation.json and summary.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent

import jax  # noqa: E402

from mjx_grasp.evaluate import evaluation, plots  # noqa: E402
from mjx_grasp.runs import assembly, export, loop, run_evaluation, run_files  # noqa: E402
from mjx_grasp.learn import networks as nets_lib  # noqa: E402
from mjx_grasp.envs.backends import make_env  # noqa: E402
from mjx_grasp.config import BACKENDS, IMPLS, EnvConfig  # noqa: E402
from mjx_grasp.learn.offpolicy import ALGORITHMS, OffPolicyConfig, export_params, make_offpolicy  # noqa: E402
from mjx_grasp.learn.train_config import TASK_PRESETS, preset_env  # noqa: E402

LOG_KEYS = ("env_steps", "episode_return", "episode_cost", "success_rate", "constraint_violation_rate",
            "collision_table_rate", "collision_obstacle_rate", "collision_self_rate",
            "collision_target_rate", "target_knocked_rate", "grasp_failed_rate", "episode_length",
            "lambda", "weight", "critic_loss", "actor_loss", "q_mean", "alpha", "episodes",
            "diverged")


def parse_args(argv=None):
    gpu = jax.default_backend() == "gpu"
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algorithm", choices=ALGORITHMS, default="td3")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", choices=tuple(TASK_PRESETS), default="default",
                   help="the task and training resets: 'paper' is the paper's literal reward")
    p.add_argument("--task", action="append", default=[], metavar="NAME=VALUE",
                   help="override a field of task.TaskConfig on top of the preset's, e.g. "
                        "--task observe_obstacle=false")
    p.add_argument("--reset-margin", type=run_files.non_negative(float), default=None,
                   help="training resets: widen every reset range by this fraction of its width "
                        "on each side (default: the preset's; evaluation uses the ranges as they are)")
    p.add_argument("--total-steps", type=run_files.positive(int), default=2_000_000, help="env steps to train for")
    p.add_argument("--num-envs", type=run_files.positive(int), default=None,
                   help="parallel scenes (default 16; mjx on a GPU: 128)")
    p.add_argument("--num-steps", type=run_files.positive(int), default=16,
                   help="env steps per env between updates")
    p.add_argument("--grad-steps-per-env-step", type=run_files.positive(float), default=0.25)
    p.add_argument("--batch-size", type=run_files.positive(int), default=256)
    p.add_argument("--buffer-size", type=run_files.positive(int), default=1_000_000)
    p.add_argument("--learning-starts", type=int, default=10_000,
                   help="uniform random env steps before learning")
    p.add_argument("--learning-rate", type=run_files.positive(float), default=3e-4, help="actor, critic (and alpha)")
    p.add_argument("--hidden", type=run_files.hidden_sizes, default=(64, 64), help="hidden layer sizes, e.g. 256,256")
    p.add_argument("--reward-scale", type=run_files.positive(float), default=0.01,
                   help="reward factor inside the critic targets")
    p.add_argument("--backend", choices=BACKENDS, default="mjx" if gpu else "native",
                   help="physics: MJX (rollout fused into the compiled iteration) or plain MuJoCo "
                        "stepped on the host (default without a GPU)")
    p.add_argument("--impl", choices=IMPLS, default="jax", help="MJX implementation")
    p.add_argument("--out", default=None, help="output directory (default runs/<algorithm>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--checkpoint-every", type=run_files.positive(int), default=200,
                   help="iterations between checkpoints (the replay buffer is saved too)")
    p.add_argument("--eval-episodes", type=run_files.positive(int), default=None,
                   help="(default 1000; 16 for MJX on a CPU)")
    p.add_argument("--boundary-episodes", type=run_files.non_negative(int), default=1000,
                   help="final evaluation on the boundary set (native backend; 0: none)")
    p.add_argument("--eval-every", type=run_files.non_negative(int), default=None,
                   help="env steps between evaluations during training (default 320,000 on the "
                        "native backend or a GPU, 0 (none) for MJX on a CPU)")
    p.add_argument("--eval-during", type=run_files.positive(int), default=256,
                   help="held-out episodes per evaluation during training")
    p.add_argument("--select", choices=("best", "last"), default="best",
                   help="policy.npz: 'best', the periodic evaluation train.py's --select best "
                        "keeps, else the last iterate; 'last': the last iterate "
                        "(policy_last.npz either way)")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of a progress bar")
    p.add_argument("--print-every", type=run_files.positive(int), default=10,
                   help="iterations between log lines with --no-progress")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    args = p.parse_args(argv)
    if args.learning_starts < 0:
        p.error(f"--learning-starts must be non-negative, got {args.learning_starts}")
    try:
        args.task_overrides = run_files.task_overrides(args.task)
        preset_env(args.preset, task=args.task_overrides,
                   reset={"range_margin": args.reset_margin}).validate()
    except ValueError as e:
        p.error(str(e))
    return args, gpu


def make_config(args, gpu: bool) -> OffPolicyConfig:
    num_envs, num_steps, total = args.num_envs, args.num_steps, args.total_steps
    if args.backend == "mjx" and not gpu:
        # MJX on a CPU steps ~70 env steps/s: a smoke run only.
        num_envs = num_envs or 4
        total = min(total, 256)
    num_envs = num_envs or (128 if args.backend == "mjx" else 16)
    buffer_size = max(args.buffer_size, num_envs * num_steps)
    lr = args.learning_rate
    return OffPolicyConfig(
        algorithm=args.algorithm, num_envs=num_envs, num_steps=num_steps, total_env_steps=total,
        buffer_size=buffer_size, batch_size=args.batch_size,
        grad_steps_per_env_step=args.grad_steps_per_env_step, learning_starts=args.learning_starts,
        actor_lr=lr, critic_lr=lr, alpha_lr=lr, hidden=tuple(args.hidden),
        reward_scale=args.reward_scale, seed=args.seed)


class NoNormalizer(NamedTuple):
    """What run_evaluation.periodic_evaluator reads of a state: off-policy actors see the raw
    observations (already in [0, 1])."""

    params: dict
    env_steps: jax.Array
    normalizer: None = None


def main(argv=None) -> dict:
    args, gpu = parse_args(argv)
    mode = assembly.choose_mode(args.backend, shardable=False)
    run_files.enable_compile_cache(args.compile_cache)
    cfg = make_config(args, gpu)
    out = Path(args.out or f"runs/{args.algorithm}_s{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    if not gpu:
        print(f"[mjx_grasp] no GPU found: {cfg.algorithm} on the CPU ({cfg.num_envs} envs, "
              f"{cfg.total_env_steps:,} env steps, backend={args.backend})", flush=True)

    impl = args.impl if mode != "native" else EnvConfig.impl  # plain MuJoCo has no MJX impl
    env_config = preset_env(args.preset, task=args.task_overrides,
                            reset={"range_margin": args.reset_margin}, num_envs=cfg.num_envs,
                            impl=impl)
    env = make_env(args.backend, env_config, seed=cfg.seed)
    algo = make_offpolicy(env, cfg)
    meta = {"train_config": dataclasses.asdict(cfg), "env_config": dataclasses.asdict(env.config),
            "backend": args.backend, "command": run_files.command_line(sys.argv),
            "device": jax.devices()[0].device_kind}
    started = run_files.provenance()

    t_start = time.perf_counter()
    run = assembly.assemble(mode, algo, env, seeds=[cfg.seed], run_dirs=[out], metas=[meta],
                            resume=args.resume, match={"train_config": None})
    metrics_path = out / "metrics.jsonl"

    writer = loop.tensorboard_writer(out / "tb", metrics_path, LOG_KEYS)
    mjx_on_cpu = args.backend == "mjx" and not gpu
    eval_every = args.eval_every if args.eval_every is not None else (0 if mjx_on_cpu else 320_000)
    evaluate = None
    if eval_every:
        evaluate_policy = run_evaluation.periodic_evaluator(
            args.backend, lambda params, _normalizer, obs: algo.policy(params, obs),
            args.eval_during, cfg.seed, env_config, run_dirs=[out])
        evaluate = lambda s: evaluate_policy(NoNormalizer(s.params, s.env_steps))
    state, compile_s, steady_steps_per_s, train_s = loop.training_loop(
        run.iterate, run.state, num_iterations=cfg.num_iterations,
        batch_steps=cfg.batch_transitions, t_start=t_start, metrics_path=metrics_path,
        writer=writer, log_keys=LOG_KEYS,
        line_tail=lambda m: f"Q {m['q_mean']:6.2f} | Lq {m['critic_loss']:.3f}", save=run.save,
        checkpoint_every=args.checkpoint_every, progress=not args.no_progress,
        print_every=args.print_every, evaluate=evaluate,
        eval_every=max(1, round(eval_every / cfg.batch_transitions)) if eval_every else 0)
    writer.close()

    # Deterministic actor, no observation normaliser (the observations already lie in [0, 1]).
    no_normalizer = nets_lib.normalizer_init(env.observation_size)
    params = jax.device_get(state.params)
    export.export_policy(out / "policy_last.npz", export_params(algo, params), no_normalizer,
                         False, meta)
    rows = plots.read_jsonl(metrics_path)
    params, _, selection = run_evaluation.select_policy(out, rows, params, None, args.select,
                                                   int(state.env_steps))
    export.export_policy(out / "policy.npz", export_params(algo, params), no_normalizer, False,
                         {**meta, "policy_selection": selection})
    plots.training_curves(rows, out / "curves.png", None,
                          title=f"{cfg.algorithm}, {cfg.num_envs} envs, seed {cfg.seed}")

    n_eval = args.eval_episodes or (16 if mjx_on_cpu else 1000)
    summary, _ = run_evaluation.evaluate_run(out, args.backend, n_eval, cfg.seed, args.impl,
                                        algo.policy, policy_params=params,
                                        env_config=env_config,
                                        boundary_episodes=args.boundary_episodes)
    report = loop.write_summary(
        out, summary, train_s=train_s, first_iteration_s=compile_s,
        steady_steps_per_s=steady_steps_per_s, env_steps=state.env_steps, num_envs=cfg.num_envs,
        backend=args.backend, impl=args.impl, algorithm=cfg.algorithm, command=meta["command"],
        policy_selection=selection,
        time_to_target=evaluation.time_to_target(rows),
        training_violations=evaluation.training_violations(rows), provenance=started)
    return report


if __name__ == "__main__":
    main()
