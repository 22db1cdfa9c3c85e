"""Train DWL-PPO (or PPO / PPO-Lagrangian) on the FR5 grasping CMDP in MJX.

    python experiments/train.py --num-envs 2048                 # GPU: the 'gpu' preset
    python experiments/train.py                                 # no GPU: a small CPU run
    python experiments/train.py --algorithm ppo_lag --seed 3 --out runs/lag3
    python experiments/train.py --out runs/x --resume           # continue a killed run
    python experiments/train.py --algorithm ppo --action-projection optlayer   # OptLayer baseline
    python experiments/train.py --seeds 0-9 --num-envs 256 --out runs/dwl_s{seed}  # 10 seeds, one vmapped run

Several hosts: set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID and run the same
command on each (docs/distributed.md); process 0 writes everything but the checkpoints.

Writes to --out: metrics.jsonl, TensorBoard events (tb/), checkpoints (ckpt/), policy.npz,
curves.png, evaluation.json, and summary.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from mjx_grasp import checkpoint, distributed, export, plots, run_files  # noqa: E402
from mjx_grasp.env import EnvConfig, GraspEnv  # noqa: E402
from mjx_grasp.train import ALGORITHMS, PRESETS, make_train, preset  # noqa: E402

LOG_KEYS = ("env_steps", "episode_return", "episode_cost", "success_rate", "constraint_violation_rate",
            "collision_table_rate", "collision_obstacle_rate", "collision_self_rate",
            "collision_target_rate", "target_knocked_rate", "grasp_failed_rate", "episode_length",
            "lambda", "weight", "cost_estimate", "approx_kl", "entropy", "value_loss",
            "cost_value_loss", "episodes", "diverged")


def _gains(text):
    try:
        gains = tuple(float(g) for g in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected Kp,Ki,Kd, got {text!r}")
    if len(gains) != 3 or min(gains) < 0:
        raise argparse.ArgumentTypeError(f"expected three non-negative numbers Kp,Ki,Kd, got {text!r}")
    return gains


def _seeds(text):
    try:
        if "-" in text.strip("-"):
            first, last = (int(t) for t in text.split("-"))
            seeds = tuple(range(first, last + 1))
        else:
            seeds = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds as FIRST-LAST or a,b,c, got {text!r}")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected distinct non-negative seeds, got {text!r}")
    return seeds


def parse_args(argv=None):
    gpu = jax.default_backend() == "gpu"
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=None, help="parallel scenes (gpu preset: 2048)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="dwl_ppo")
    p.add_argument("--preset", choices=tuple(PRESETS), default="gpu" if gpu else "cpu")
    p.add_argument("--total-steps", type=int, default=None, help="env steps to train for")
    p.add_argument("--num-steps", type=int, default=None, help="rollout length per env per iteration")
    p.add_argument("--update-epochs", type=int, default=None)
    p.add_argument("--num-minibatches", type=int, default=None)
    p.add_argument("--learning-rate", type=float, default=None)
    p.add_argument("--cost-limit", type=float, default=None)
    p.add_argument("--lambda-method", choices=("dual_ascent", "adam", "pid"), default=None)
    p.add_argument("--lambda-lr", type=float, default=None)
    p.add_argument("--pid-gains", type=_gains, default=None,
                   help="Kp,Ki,Kd of --lambda-method pid (default 0.1,0.01,0.01)")
    p.add_argument("--m0", type=float, default=None)
    p.add_argument("--mf", type=float, default=None)
    p.add_argument("--entropy-coef", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=_seeds, default=None,
                   help="train several seeds vmapped in one compiled run (MJX backend), e.g. 0-9 or "
                        "0,3,5; --out must then hold {seed}, e.g. runs/reproduce/dwl_ppo_s{seed}")
    p.add_argument("--backend", choices=("mjx", "native"), default="mjx" if gpu else "native",
                   help="physics: MJX (rollout fused into the compiled iteration) or plain MuJoCo "
                        "stepped on the host (default without a GPU)")
    p.add_argument("--impl", choices=("jax", "warp"), default="jax", help="MJX implementation")
    p.add_argument("--action-projection", choices=("none", "optlayer"), default="none",
                   help="optlayer: project every action onto the joint-limit and linearised "
                        "obstacle/table-distance constraints by a QP (the OptLayer baseline)")
    p.add_argument("--out", default=None, help="output directory (default runs/<algorithm>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--checkpoint-every", type=int, default=20, help="iterations between checkpoints")
    p.add_argument("--eval-episodes", type=int, default=None, help="(default 1000; 16 for MJX on a CPU)")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of a progress bar")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    args = p.parse_args(argv)
    if args.seeds is not None and len(args.seeds) > 1:
        if args.backend != "mjx":
            p.error("--seeds vmaps the seeds inside one compiled iteration, which needs --backend mjx "
                    "(with plain MuJoCo run one process per seed, as experiments/reproduce.py does)")
        if args.impl != "jax":
            p.error("--seeds needs --impl jax (MuJoCo Warp's kernels are not vmapped over seeds "
                    "here); run one process per seed with --impl warp")
        if args.out is not None and "{seed}" not in args.out:
            p.error(f"--out must hold {{seed}} with several --seeds, got {args.out!r}")
    return args, gpu


def main(argv=None) -> dict:
    # Multi-host: before any JAX computation. Process 0 evaluates alone after training; the
    # others wait for it at exit (JAX's default shutdown timeout is 5 min).
    distributed.initialize_from_env(shutdown_timeout_seconds=3600)
    primary = distributed.is_primary()
    args, gpu = parse_args(argv)
    if jax.process_count() > 1 and args.backend == "native":
        raise SystemExit("multi-process training needs --backend mjx")
    seeds = args.seeds or (args.seed,)
    if len(seeds) > 1 and (jax.process_count() > 1 or len(jax.devices()) > 1):
        raise SystemExit(f"--seeds vmaps the seeds on one device, and this run sees "
                         f"{len(jax.devices())} in {jax.process_count()} process(es): make one "
                         "visible (CUDA_VISIBLE_DEVICES=0), or run one seed per process")
    run_files.enable_compile_cache(args.compile_cache)
    overrides = dict(num_envs=args.num_envs, total_env_steps=args.total_steps, num_steps=args.num_steps,
                     update_epochs=args.update_epochs, num_minibatches=args.num_minibatches,
                     learning_rate=args.learning_rate, cost_limit=args.cost_limit,
                     lambda_method=args.lambda_method, lambda_lr=args.lambda_lr, m0=args.m0,
                     mf=args.mf, entropy_coef=args.entropy_coef, pid_gains=args.pid_gains)
    if args.preset == "cpu" and args.backend == "mjx":
        # MJX on a CPU steps ~70 env steps/s: a smoke run only.
        overrides["num_envs"] = overrides["num_envs"] or 8
        overrides["num_steps"] = overrides["num_steps"] or 16
        overrides["num_minibatches"] = overrides["num_minibatches"] or 2
        overrides["total_env_steps"] = overrides["total_env_steps"] or 1_280
    cfgs = [preset(args.preset, algorithm=args.algorithm, seed=seed, **overrides) for seed in seeds]
    cfg = cfgs[0]
    if args.seeds is not None:
        template = args.out or f"runs/{args.algorithm}_s{{seed}}"
        outs = [Path(template.format(seed=seed)) for seed in seeds]
    else:
        outs = [Path(args.out or f"runs/{args.algorithm}_s{cfg.seed}")]
    for out in outs:
        out.mkdir(parents=True, exist_ok=True)
    if not gpu and primary:
        print(f"[mjx_grasp] no GPU found: running the small '{args.preset}' configuration on the CPU "
              f"({cfg.num_envs} envs, {cfg.total_env_steps:,} env steps, backend={args.backend}). "
              "On a GPU: python experiments/train.py --num-envs 2048", flush=True)

    if args.backend == "native":
        from mjx_grasp.host_rollout import HostCollector
        from mjx_grasp.native_env import NativeGraspEnv

        env = NativeGraspEnv(EnvConfig(num_envs=cfg.num_envs), seed=cfg.seed)
    else:
        env = GraspEnv(EnvConfig(num_envs=cfg.num_envs, impl=args.impl))
    project = args.action_projection == "optlayer"
    if project:
        from mjx_grasp import optlayer

        env = optlayer.wrap(env)
    trainer = make_train(env, cfg)
    metas = [{"train_config": dataclasses.asdict(c), "env_config": dataclasses.asdict(env.config),
              "backend": args.backend, "action_projection": args.action_projection,
              "command": " ".join(sys.argv), "device": jax.devices()[0].device_kind} for c in cfgs]
    match = {"train_config": None, "action_projection": "none"}

    t_start = time.perf_counter()
    sharded = args.backend != "native" and len(jax.devices()) > 1
    if len(seeds) > 1:
        # One state per seed stacked on a leading axis; each seed's directory is an ordinary run
        # directory (its own checkpoints, metrics.jsonl, policy and evaluation).
        # Initialised seed by seed (jit(vmap(init)) hangs in XLA:CPU with jax 0.10.2), then stacked.
        init = jax.jit(trainer.init)
        stacked = jax.tree.map(lambda *xs: jax.numpy.stack(xs),
                               *[init(jax.random.PRNGKey(seed)) for seed in seeds])
        state = run_files.resume_or_start_seeds([o / "ckpt" for o in outs],
                                                [o / "metrics.jsonl" for o in outs],
                                                stacked, metas, args.resume, match)
    elif sharded:
        mesh = distributed.data_mesh()
        state = distributed.init_state(trainer, jax.random.PRNGKey(cfg.seed), mesh)
    else:
        state = jax.jit(trainer.init)(jax.random.PRNGKey(cfg.seed))
    if len(seeds) == 1:
        state = run_files.resume_or_start(outs[0] / "ckpt", outs[0] / "metrics.jsonl", state,
                                          metas[0], args.resume, match=match, primary=primary)

    from tensorboardX import SummaryWriter

    writers = [SummaryWriter(str(o / "tb")) for o in outs] if primary else None
    if args.backend == "native":
        collector = HostCollector(trainer, env, seed=cfg.seed)
        update = jax.jit(trainer.update, donate_argnums=0)

        def iterate(state):
            traj, rng = collector.collect(state)
            return update(state.replace(rng=rng), traj, state.env_state)
    elif sharded:
        iterate, state = distributed.sharded_iteration(trainer, state, mesh)
        if primary:
            print(f"[mjx_grasp] data-parallel over {len(jax.devices())} devices in "
                  f"{jax.process_count()} process(es)", flush=True)
    elif len(seeds) > 1:
        iterate = jax.jit(jax.vmap(trainer.iteration), donate_argnums=0)
        print(f"[mjx_grasp] seeds {', '.join(map(str, seeds))} vmapped in one compiled iteration",
              flush=True)
    else:
        iterate = jax.jit(trainer.iteration, donate_argnums=0)

    def save(i, s):  # every process: orbax coordinates
        if len(seeds) == 1:
            checkpoint.save(outs[0] / "ckpt", i, s, metas[0])
        else:
            run_files.save_seeds([o / "ckpt" for o in outs], i, s, metas)

    paths = [o / "metrics.jsonl" for o in outs]
    state, compile_s, steady_steps_per_s = run_files.training_loop(
        iterate, state, num_iterations=cfg.num_iterations, batch_steps=cfg.batch_size, t_start=t_start,
        metrics_path=paths if len(seeds) > 1 else paths[0],
        writer=(writers if len(seeds) > 1 else writers[0]) if primary else None, log_keys=LOG_KEYS,
        line_tail=lambda m: f"lam {m['lambda']:.3f} | m {m['weight']:.2f}", save=save,
        checkpoint_every=args.checkpoint_every, progress=not args.no_progress, primary=primary)
    train_s = time.perf_counter() - t_start
    projection_train = env.summary() if project and args.backend == "native" else None
    if not primary:
        return {}
    for w in writers:
        w.close()

    reports = []
    for k, (out, c, meta) in enumerate(zip(outs, cfgs, metas)):
        one = jax.tree.map(lambda x: x[k], state) if len(seeds) > 1 else state
        reports.append(finish_run(out, c, meta, trainer, one, args, gpu, project, projection_train,
                                  train_s=train_s, compile_s=compile_s,
                                  steady_steps_per_s=steady_steps_per_s))
    return reports[0] if len(seeds) == 1 else reports


def finish_run(out: Path, cfg, meta: dict, trainer, state, args, gpu: bool, project: bool,
               projection_train, *, train_s: float, compile_s, steady_steps_per_s) -> dict:
    """Export, curves, the held-out evaluation and summary.json of one trained seed."""
    # Host copies (replicated across processes): the evaluation below runs in process 0 alone.
    params, normalizer = jax.device_get((state.params, state.normalizer))
    export.export_policy(out / "policy.npz", params["actor"], normalizer, cfg.normalize_obs, meta)
    rows = plots.read_jsonl(out / "metrics.jsonl")
    plots.training_curves(rows, out / "curves.png", cfg.cost_limit,
                          title=f"{cfg.algorithm}, {cfg.num_envs} envs, seed {cfg.seed}")

    n_eval = args.eval_episodes or (1000 if gpu or args.backend == "native" else 16)
    wrap = None
    if project:
        from mjx_grasp import optlayer

        wrap = optlayer.wrap
    summary, eval_env = run_files.evaluate_run(
        out, args.backend, n_eval, cfg.seed, args.impl,
        lambda policy_params, obs: trainer.policy(*policy_params, obs), wrap=wrap,
        policy_params=(params, normalizer))
    extra = {"action_projection": args.action_projection}
    if project and args.backend == "native":  # per scene step, training and evaluation
        extra.update(projection_train=projection_train, projection_eval=eval_env.summary())
    if args.seeds is not None and len(args.seeds) > 1:
        extra["vmapped_seeds"] = list(args.seeds)  # wall_clock_s is the whole vmapped run's
    return run_files.write_summary(
        out, summary, train_s=train_s, first_iteration_s=compile_s,
        steady_steps_per_s=steady_steps_per_s, env_steps=state.env_steps, num_envs=cfg.num_envs,
        backend=args.backend, impl=args.impl, algorithm=cfg.algorithm, command=meta["command"],
        **extra)


if __name__ == "__main__":
    main()
