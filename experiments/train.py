"""Train DWL-PPO (or PPO / PPO-Lagrangian) on the FR5 grasping CMDP in MJX or plain MuJoCo.

    python experiments/train.py --num-envs 2048                 # the main job (MJX on a GPU)
    python experiments/train.py                                 # the same without a GPU: native
    python experiments/train.py --preset paper --num-envs 64    # Table 1 and the literal reward
    python experiments/train.py --algorithm ppo_lag --seed 3 --out runs/lag3
    python experiments/train.py --out runs/x --resume           # continue a killed run
    python experiments/train.py --out runs/x --resume --total-steps 9000000   # train it on for longer
    python experiments/train.py --algorithm ppo --action-projection optlayer   # OptLayer baseline
    python experiments/train.py --seeds 0-9 --num-envs 256 --out runs/dwl_s{seed}  # 10 seeds, one vmapped run

Several hosts: set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID and run the same
command on each (docs/distributed.md); process 0 writes everything but the checkpoints.

Writes to --out: metrics.jsonl, TensorBoard events (tb/), checkpoints (ckpt/), the policy of
every periodic evaluation (evals/), policy.npz (by default the periodic evaluations' best, see
--select; policy_last.npz is the last iterate), curves.png, evaluation.json, and summary.json
(final and boundary-set evaluation of policy.npz, which policy it is, time-to-95 %,
training-time violations, provenance).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

import jax  # noqa: E402
import numpy as np  # noqa: E402

from mjx_grasp import fields  # noqa: E402
from mjx_grasp import domain  # noqa: E402
from mjx_grasp.evaluate import evaluation, plots  # noqa: E402
from mjx_grasp.runs import assembly, checkpoint, distributed, export, loop, run_evaluation, run_files, run_folder  # noqa: E402
from mjx_grasp import task as cmdp  # noqa: E402
from mjx_grasp.envs.backends import make_env  # noqa: E402
from mjx_grasp.study.seeds import parse_seeds  # noqa: E402
from mjx_grasp.config import ACTION_PROJECTIONS, BACKENDS, IMPLS, EnvConfig, env_config_from_dict  # noqa: E402
from mjx_grasp.learn.train import make_train  # noqa: E402
from mjx_grasp.learn.train_config import (ALGORITHMS, PRESETS, UPDATE_SCHEDULES,  # noqa: E402
                                          TrainConfig, preset, preset_randomize, preset_reset,
                                          preset_task, update_schedule)

LOG_KEYS = ("env_steps", "episode_return", "episode_cost", "success_rate", "constraint_violation_rate",
            "collision_table_rate", "collision_obstacle_rate", "collision_self_rate",
            "collision_target_rate", "target_knocked_rate", "grasp_failed_rate", "episode_length",
            "lambda", "weight", "cost_estimate", "approx_kl", "entropy", "value_loss",
            "cost_value_loss", "episodes", "diverged", "cost_limit", "learning_rate")


def _seeds(text):
    try:
        return tuple(parse_seeds(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


#: EnvConfig's scalar fields that --env sets (num_envs and impl have flags of their own).
ENV_SCALARS = tuple(f.name for f in dataclasses.fields(EnvConfig)
                    if f.name not in ("num_envs", "impl", "task", "reset", "randomize"))
#: TrainConfig fields with flags of their own below (defaults that are not the preset's).
CLI_OWN_FIELDS = ("num_envs", "algorithm", "seed")
CPU_NUM_ENVS = 2048  # the default scene count without a GPU (the native backend)
GPU_NUM_ENVS = 2048


def parse_args(argv=None):
    gpu = jax.default_backend() == "gpu"
    p = fields.OneLineParser(prog="train.py", description=__doc__,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=None,
                   help=f"parallel scenes (default {GPU_NUM_ENVS} on a GPU, {CPU_NUM_ENVS} without)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="dwl_ppo")
    p.add_argument("--preset", choices=tuple(PRESETS), default="default",
                   help="'paper': Table 1's hyperparameters and the paper's literal reward")
    p.add_argument("--schedule", choices=("auto", *UPDATE_SCHEDULES), default="auto",
                   help="the default preset's update: 'gpu' (minibatches of 512, step size 6e-4) "
                        "or 'cpu' (minibatches of 128); auto: gpu for MJX on a GPU, else cpu")
    fields.add_flags(p, TrainConfig, exclude=CLI_OWN_FIELDS)
    p.add_argument("--no-log-std-cap", action="store_true",
                   help="no cap on the actor's log-std, whatever the preset sets (a --state-std "
                        "actor has none to cap either)")
    p.add_argument("--task", action="append", default=[], metavar="NAME=VALUE",
                   help="override a field of task.TaskConfig (reward, cost, termination), e.g. "
                        "--task shaping=paper; repeatable")
    p.add_argument("--reset", action="append", default=[], metavar="NAME=VALUE",
                   help="override a field of task.ResetConfig (the training resets' ranges), e.g. "
                        "--reset obstacle_y=-0.1,0.1; repeatable")
    p.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scalar field of config.EnvConfig (" + ", ".join(ENV_SCALARS)
                        + "), e.g. --env n_substeps=10; repeatable")
    p.add_argument("--edge-fraction", type=float, default=None,
                   help="training resets: probability that each reset coordinate is drawn at an "
                        "end of its range (evaluation always resets uniformly)")
    p.add_argument("--corner-fraction", type=float, default=None,
                   help="training resets: probability that a reset is a corner of the reset box, "
                        "every coordinate at an end of its range (the boundary set's kind)")
    p.add_argument("--reset-margin", type=float, default=None,
                   help="training resets: widen every reset range by this fraction of its width "
                        "on each side (evaluation uses the ranges as they are)")
    rand = p.add_mutually_exclusive_group()
    rand.add_argument("--randomize", action="store_true",
                      help="wide domain randomisation of the training scenes (domain.ROBUST: servo "
                           "gain, damping, friction, target mass, stand-off, latency, observation "
                           "noise and bias) instead of the preset's (the default's: one control "
                           "step of latency and target-position noise); evaluation stays nominal")
    rand.add_argument("--no-randomize", action="store_true",
                      help="train on the nominal scene only, whatever the preset randomises")
    p.add_argument("--randomize-set", action="append", default=[], metavar="NAME=VALUE",
                   help="override one range of the randomisation in use, e.g. "
                        "--randomize-set servo_gain=0.5,1.5 or max_latency=3; repeatable")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=_seeds, default=None,
                   help="train several seeds vmapped in one compiled run (MJX backend), e.g. 0-9 or "
                        "0,3,5; --out must then hold {seed}, e.g. runs/reproduce/dwl_ppo_s{seed}")
    p.add_argument("--backend", choices=BACKENDS, default="mjx" if gpu else "native",
                   help="physics: MJX (rollout fused into the compiled iteration) or plain MuJoCo "
                        "stepped on the host (default without a GPU)")
    p.add_argument("--impl", choices=IMPLS, default=None, help="MJX implementation (default: warp for one seed on one GPU where MuJoCo "
                        "Warp is installed, else jax)")
    p.add_argument("--action-projection", choices=ACTION_PROJECTIONS, default="none",
                   help="optlayer: project every action onto the joint-limit and linearised "
                        "obstacle/table-distance constraints by a QP (the OptLayer baseline)")
    p.add_argument("--out", default=None, help="output directory (default runs/<algorithm>_s<seed>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the newest intact checkpoint in --out (fresh if it has none)")
    p.add_argument("--overwrite", action="store_true",
                   help="start over in an --out that holds another run (its files are deleted)")
    p.add_argument("--checkpoint-every", type=int, default=20, help="iterations between checkpoints")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="final evaluation episodes (default 1000; 16 for MJX on a CPU)")
    p.add_argument("--boundary-episodes", type=int, default=None,
                   help="final evaluation on the boundary set, on the run's backend (default: as "
                        "many as --eval-episodes, none for MJX on a CPU; 0: none)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="env steps between evaluations during training (default 320,000 on the "
                        "native backend or a GPU, 0 (none) for MJX on a CPU)")
    p.add_argument("--eval-during", type=int, default=256,
                   help="held-out episodes per evaluation during training")
    p.add_argument("--eval-boundary-during", type=int,
                   default=run_evaluation.BOUNDARY_VALIDATION_EPISODES,
                   help="boundary-set episodes per evaluation during training (plain MuJoCo, "
                        "joint signs of their own; 0: none), for --select best")
    p.add_argument("--select", choices=("best", "last"), default="best",
                   help="policy.npz: 'best', the periodic evaluation with the highest success "
                        "among those with <= 1 %% collisions and at least half the run's best "
                        "success, ranked by held-out plus boundary success among those with "
                        "<= 2 %% boundary collisions where there are any (resets of their own, "
                        "not the final evaluation's), else the last iterate; 'last': the last "
                        "iterate")
    p.add_argument("--no-progress", action="store_true", help="plain log lines instead of a progress bar")
    p.add_argument("--compile-cache", default=str(Path.home() / ".cache" / "mjx_grasp" / "jax"),
                   help="JAX persistent compilation cache directory ('' turns it off)")
    args = p.parse_args(argv)
    try:  # the flag combinations; main() chooses the mode once the devices are known
        assembly.choose_mode(args.backend, len(args.seeds or ()), args.impl)
    except ValueError as e:
        p.error(str(e))
    if args.seeds is not None and len(args.seeds) > 1 and args.out is not None \
            and "{seed}" not in args.out:
        p.error(f"--out must hold {{seed}} with several --seeds, got {args.out!r}")
    for name, lowest in (("checkpoint_every", 1), ("eval_episodes", 1), ("eval_during", 1),
                         ("eval_every", 0),
                         ("boundary_episodes", 0), ("eval_boundary_during", 0)):
        v = getattr(args, name)
        if v is not None and v < lowest:
            p.error(f"--{name.replace('_', '-')} must be at least {lowest}, got {v}")
    try:
        args.task_overrides = run_files.task_overrides(args.task)
        args.reset_overrides = run_files.field_overrides(cmdp.ResetConfig(), args.reset, "--reset")
        bad = [x for x in args.env if x.partition("=")[0] not in ENV_SCALARS]
        if bad:
            raise ValueError(f"--env takes NAME=VALUE with NAME one of {', '.join(ENV_SCALARS)}; "
                             f"got {bad[0]!r} (the task, resets and randomisation have --task, "
                             "--reset and --randomize-set)")
        args.env_overrides = run_files.field_overrides(EnvConfig(), args.env, "--env")
        args.randomize_overrides = run_files.field_overrides(domain.ROBUST, args.randomize_set,
                                                   "--randomize-set")
    except ValueError as e:
        p.error(str(e))
    if args.randomize_set and args.no_randomize:
        p.error("--randomize-set changes the randomisation that --no-randomize turns off; drop one")
    if args.no_log_std_cap and (args.log_std_final is not None or args.log_std_cap_by):
        p.error("--no-log-std-cap leaves no cap for --log-std-final or --log-std-cap-by to set")
    return args, gpu


def usage_error(message: str):
    """A bad argument: one line naming it, exit code 2, nothing written."""
    print(f"train.py: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def run_configs(args, gpu: bool, seeds) -> tuple[list, EnvConfig]:
    """The TrainConfig of each seed and the EnvConfig a run's flags ask for, validated; a bad
    combination raises ValueError."""
    mjx_on_cpu = args.backend == "mjx" and not gpu
    num_envs = (args.num_envs if args.num_envs is not None else PRESETS[args.preset].get("num_envs")
                or (GPU_NUM_ENVS if gpu else CPU_NUM_ENVS))
    overrides = {**fields.given(args, TrainConfig, exclude=CLI_OWN_FIELDS), "num_envs": num_envs}
    if args.num_minibatches is not None and args.minibatch_size is None:
        overrides["minibatch_size"] = 0
    if mjx_on_cpu and args.num_envs is None:
        # MJX on a CPU steps ~70 env steps/s: a smoke run only.
        overrides.update(num_envs=8, num_steps=args.num_steps or 16, minibatch_size=0,
                         num_minibatches=args.num_minibatches or 2,
                         total_env_steps=args.total_env_steps or 1_280)
    args.update_schedule = (update_schedule(args.backend, "gpu" if gpu else "cpu")
                            if args.schedule == "auto" else args.schedule)
    cfgs = [preset(args.preset, schedule=args.update_schedule, algorithm=args.algorithm,
                   seed=seed, **overrides) for seed in seeds]
    if args.no_log_std_cap or (args.state_std and args.log_std_final is None):
        cfgs = [dataclasses.replace(c, log_std_final=None) for c in cfgs]
    for c in cfgs:
        c.validate()
    reset = {**args.reset_overrides, **{k: v for k, v in (
        ("edge_fraction", args.edge_fraction), ("corner_fraction", args.corner_fraction),
        ("range_margin", args.reset_margin)) if v is not None}}
    env_config = EnvConfig(num_envs=cfgs[0].num_envs, impl=args.impl or "jax", **args.env_overrides,
                           task=preset_task(args.preset, **args.task_overrides),
                           reset=preset_reset(args.preset, **reset),
                           randomize=dataclasses.replace(
                               domain.ROBUST if args.randomize else domain.RandomizeConfig()
                               if args.no_randomize else preset_randomize(args.preset),
                               **args.randomize_overrides))
    env_config.validate()
    return cfgs, env_config


def main(argv=None) -> dict:
    # Multi-host: before any JAX computation. Process 0 evaluates alone after training; the
    # others wait for it at exit (JAX's default shutdown timeout is 5 min).
    distributed.initialize_from_env(shutdown_timeout_seconds=3600)
    primary = distributed.is_primary()
    args, gpu = parse_args(argv)
    seeds = args.seeds or (args.seed,)
    try:
        mode = assembly.choose_mode(args.backend, len(seeds), args.impl, len(jax.devices()),
                                    jax.process_count())
    except ValueError as e:
        usage_error(str(e))
    mjx_on_cpu = args.backend == "mjx" and not gpu
    run_files.enable_compile_cache(args.compile_cache)
    try:
        cfgs, env_config = run_configs(args, gpu, seeds)
    except ValueError as e:
        usage_error(str(e))
    if args.impl is None and args.backend == "mjx":
        from mjx_grasp.envs.mjx_import import warp_installed

        args.impl = assembly.default_impl(args.backend, "gpu" if gpu else "cpu", mode,
                                          env_config.randomize.physics, warp_installed())
        env_config = dataclasses.replace(env_config, impl=args.impl)
    if args.impl == "warp":  # only with --backend mjx (choose_mode)
        from mjx_grasp.envs.mjx_import import WARP_INSTALL_HINT, warp_installed

        if not warp_installed():
            usage_error(WARP_INSTALL_HINT)
    cfg = cfgs[0]
    if args.seeds is not None:
        template = args.out or f"runs/{args.algorithm}_s{{seed}}"
        outs = [Path(template.format(seed=seed)) for seed in seeds]
    else:
        outs = [Path(args.out or f"runs/{args.algorithm}_s{cfg.seed}")]
    if primary:
        try:
            for out in outs:
                run_folder.lock_run_dir(out)
        except run_folder.RunDirError as e:
            usage_error(str(e))
    taken = [str(o) for o in outs if run_folder.existing_run(o)]
    if taken and not (args.resume or args.overwrite):
        usage_error(f"{', '.join(taken)} already holds a run: --resume continues it, --overwrite "
                    "starts over there, or choose another --out")
    if args.resume:
        try:
            cfgs = [run_folder.continued_config(c, out / "ckpt", args.total_env_steps,
                                               say=print if primary else (lambda *a, **k: None))
                    for c, out in zip(cfgs, outs)]
        except (run_folder.RunDirError, checkpoint.CheckpointError) as e:
            usage_error(str(e))
        cfg = cfgs[0]
    if primary:
        for out in outs:
            if args.overwrite and not args.resume:
                run_folder.clear_run(out)
            out.mkdir(parents=True, exist_ok=True)
    if primary:
        where = "no GPU found: training on the CPU" if not gpu else f"training on {jax.devices()[0].device_kind}"
        print(f"[mjx_grasp] {where}: preset '{args.preset}', {cfg.algorithm}, {cfg.num_envs} envs, "
              f"{cfg.num_iterations * cfg.batch_size:,} env steps"
              + (f" (--total-steps {cfg.total_env_steps:,} rounded up to whole batches)"
                 if cfg.num_iterations * cfg.batch_size != cfg.total_env_steps else "")
              + f", backend {args.backend}"
              + (f" (impl {args.impl})" if args.backend == "mjx" else "")
              + f"; {cfg.update_epochs} epochs of {cfg.minibatches} minibatches of {cfg.sgd_batch} per "
              f"{cfg.batch_size:,}-step batch ({1 / cfg.sgd_steps_per_env_step:.0f} env steps per SGD step"
              + (f", the {args.update_schedule.upper()} update schedule" if args.preset == "default" else "")
              + ")" + ("" if gpu else ". On a GPU: python experiments/train.py --num-envs 2048"), flush=True)

    if args.resume and primary:
        for c, out in zip(cfgs, outs):
            if not checkpoint.has_checkpoints(out / "ckpt"):
                continue
            try:
                saved = checkpoint.read_meta(out / "ckpt")
            except checkpoint.CheckpointError as e:
                usage_error(str(e))
            changed = run_folder.config_changes(saved, {"train_config": dataclasses.asdict(c),
                                                       "env_config": dataclasses.asdict(env_config)},
                                               free=run_folder.BUDGET_FIELDS)
            if changed:
                usage_error(f"--resume: {out} was trained with other settings: "
                            + "; ".join(changed) + ". Pass the original flags, or a new --out")

    env = make_env(args.backend, env_config, seed=cfg.seed, action_projection=args.action_projection)
    trainer = make_train(env, cfg)
    metas = [{"train_config": dataclasses.asdict(c), "env_config": dataclasses.asdict(env.config),
              "backend": args.backend, "action_projection": args.action_projection,
              "command": run_files.command_line(sys.argv),
              "device": jax.devices()[0].device_kind} for c in cfgs]
    match = {"train_config": None, "action_projection": "none"}
    started = run_files.provenance()  # the code that trains, whatever HEAD is when it ends

    t_start = time.perf_counter()
    run = assembly.assemble(mode, trainer, env, seeds=seeds, run_dirs=outs, metas=metas,
                            resume=args.resume, match=match, primary=primary)

    writers = ([loop.tensorboard_writer(o / "tb", o / "metrics.jsonl", LOG_KEYS) for o in outs]
               if primary else None)
    eval_every = args.eval_every if args.eval_every is not None else (0 if mjx_on_cpu else 320_000)
    evaluate = None
    if eval_every:
        evaluate = run_evaluation.periodic_evaluator(args.backend, trainer.policy, args.eval_during,
                                                cfg.seed, env_config,
                                                action_projection=args.action_projection,
                                                seeds=len(seeds), run_dirs=outs if primary else None,
                                                boundary_episodes=args.eval_boundary_during)
    paths = [o / "metrics.jsonl" for o in outs]
    resumed_from = int(np.ravel(jax.device_get(run.state.iteration))[0])
    try:
        state, compile_s, steady_steps_per_s, train_s = loop.training_loop(
            run.iterate, run.state, num_iterations=cfg.num_iterations, batch_steps=cfg.batch_size,
            t_start=t_start, metrics_path=paths if len(seeds) > 1 else paths[0],
            writer=(writers if len(seeds) > 1 else writers[0]) if primary else None,
            log_keys=LOG_KEYS, line_tail=progress_tail, save=run.save,
            checkpoint_every=args.checkpoint_every, progress=not args.no_progress,
            primary=primary, evaluate=evaluate,
            eval_every=max(1, round(eval_every / cfg.batch_size)) if eval_every else 0)
    except loop.TrainingDiverged as e:
        print(f"train.py: {e}", file=sys.stderr)
        raise SystemExit(1)
    except KeyboardInterrupt:
        usage_error(f"interrupted; {run_folder.resume_hint(outs)}")
    except Exception as e:  # noqa: BLE001  (a full disk reaches here wrapped by orbax)
        if not run_folder.disk_full(e):
            raise
        usage_error(f"no space left on the device ({getattr(e, 'filename', None) or outs[0]}); "
                    f"{run_folder.resume_hint(outs)} once there is room")
    # OptLayer's projection statistics over the training steps (kept by the host env's wrapper)
    projection_train = env.summary() if mode == "native" and args.action_projection != "none" \
        else None
    if not primary:
        return {}
    for w in writers:
        w.close()

    reports = []
    for k, (out, c, meta) in enumerate(zip(outs, cfgs, metas)):
        one = jax.tree.map(lambda x: x[k], state) if len(seeds) > 1 else state
        reports.append(finish_run(out, c, meta, trainer, one, args, mjx_on_cpu, projection_train,
                                  resumed_from=resumed_from, train_s=train_s, compile_s=compile_s,
                                  steady_steps_per_s=steady_steps_per_s, provenance=started))
    return reports[0] if len(seeds) == 1 else reports


def progress_tail(m: dict) -> str:
    return f"lam {m['lambda']:.3f} | m {m['weight']:.2f} | d_max {m['cost_limit']:.1f}"


def env_config_of(meta: dict) -> EnvConfig:
    return env_config_from_dict(meta["env_config"])


def finish_run(out: Path, cfg, meta: dict, trainer, state, args, mjx_on_cpu: bool,
               projection_train, *, resumed_from: int, train_s: float, compile_s,
               steady_steps_per_s, provenance: dict) -> dict:
    """Export, curves, the held-out evaluation and summary.json of one trained seed."""
    # Host copies (replicated across processes): the evaluation below runs in process 0 alone.
    params, normalizer = jax.device_get((state.params, state.normalizer))
    export.export_policy(out / "policy_last.npz", params["actor"], normalizer, cfg.normalize_obs, meta)
    rows = plots.read_jsonl(out / "metrics.jsonl")
    params, normalizer, selection = run_evaluation.select_policy(out, rows, params, normalizer, args.select,
                                                  int(state.env_steps))
    export.export_policy(out / "policy.npz", params["actor"], normalizer, cfg.normalize_obs,
                         {**meta, "policy_selection": selection})
    plots.training_curves(rows, out / "curves.png", cfg.cost_limit,
                          title=f"{cfg.algorithm}, {cfg.num_envs} envs, seed {cfg.seed}",
                          kept_env_steps=selection["env_steps"])

    n_eval = args.eval_episodes or (16 if mjx_on_cpu else 1000)
    summary, eval_env = run_evaluation.evaluate_run(
        out, args.backend, n_eval, cfg.seed, args.impl,
        lambda policy_params, obs: trainer.policy(*policy_params, obs),
        action_projection=args.action_projection, policy_params=(params, normalizer),
        env_config=env_config_of(meta),
        boundary_episodes=(args.boundary_episodes if args.boundary_episodes is not None
                           else 0 if mjx_on_cpu else n_eval))
    extra = {"action_projection": args.action_projection, "policy_selection": selection,
             "time_to_target": evaluation.time_to_target(rows),
             "training_violations": evaluation.training_violations(rows),
             "provenance": provenance, "resumed_from_iteration": resumed_from,
             "update_schedule": args.update_schedule if args.preset == "default" else None}
    if projection_train is not None:  # per scene step, training and evaluation
        extra.update(projection_train=projection_train, projection_eval=eval_env.summary())
    if args.seeds is not None and len(args.seeds) > 1:
        extra["vmapped_seeds"] = list(args.seeds)  # wall_clock_s is the whole vmapped run's
    return loop.write_summary(
        out, summary, train_s=train_s, first_iteration_s=compile_s,
        steady_steps_per_s=steady_steps_per_s, env_steps=state.env_steps, num_envs=cfg.num_envs,
        backend=args.backend, impl=args.impl, algorithm=cfg.algorithm, command=meta["command"],
        **extra)


if __name__ == "__main__":
    main()
