"""What the training scripts share around a run: resuming its checkpoint and metrics.jsonl,
evaluating its exported policy on the backend it trained on, and argument types."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mjx_grasp.evaluate import evaluation, plots
from mjx_grasp.runs import checkpoint
from mjx_grasp import task as cmdp
from mjx_grasp.envs.backends import make_env
from mjx_grasp.config import EnvConfig, env_config_from_dict, evaluation_config  # noqa: F401

EVAL_SEED_OFFSET = 10_000  # a run's held-out evaluation resets from seed EVAL_SEED_OFFSET + its seed
BOUNDARY_SEED_OFFSET = 30_000  # the final boundary set's joint signs
# The boundary set's joint signs during training (periodic_evaluator), apart from the final
# boundary set's.
BOUNDARY_VALIDATION_SEED_OFFSET = 40_000
BOUNDARY_VALIDATION_EPISODES = 128  # train.py's --eval-boundary-during


def boundary_set(env_config: EnvConfig, episodes: int, seed: int, action_projection: str = "none"):
    """(env, uniforms): the boundary set (evaluation.boundary_uniforms, `episodes` rounded to a
    multiple of 8, joint signs from generator `seed`) and the plain-MuJoCo env that runs it,
    for evaluation.evaluate_native(env, policy, seed=seed, uniforms=uniforms)."""
    uniforms = evaluation.boundary_uniforms(max(1, round(episodes / 8)), seed)
    env = make_env("native", evaluation_config(env_config, len(uniforms)), seed, action_projection)
    return env, uniforms


def boundary_validation(env, uniforms, seed: int, policy) -> dict:
    """The eval_boundary_* statistics of `policy(obs) -> action` on a boundary_set."""
    s = evaluation.summarize(evaluation.evaluate_native(env, policy, seed=seed, uniforms=uniforms))
    return {"eval_boundary_success_rate": s["success_rate"],
            "eval_boundary_collision_rate": s["collision_rate"]}


def with_host_env(state, host_env):
    """The state to checkpoint: a host env's packed state (NativeGraspEnv.packed_state) takes
    the place of the trainer's env-state placeholder, so a resumed run continues the same
    episodes with the same generator, bit for bit."""
    return state if host_env is None else state.replace(env_state=host_env.packed_state())


def save_run(ckpt_dir: Path, step: int, state, meta: dict, host_env=None) -> None:
    checkpoint.save(ckpt_dir, step, with_host_env(state, host_env), meta)


def trim_metrics(metrics_path: Path, iteration: int) -> None:
    """metrics.jsonl keeps the rows of iterations before `iteration` (and drops a half-written
    last line); written atomically."""
    rows = [r for r in plots.read_jsonl(metrics_path) if r["iteration"] < iteration] \
        if metrics_path.exists() else []
    tmp = metrics_path.with_name(metrics_path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tmp.replace(metrics_path)


#: Fields a resumed run may change: where and how it runs, not what it trains.
RESUME_FREE_FIELDS = {"env_config.impl", "env_config.contacts_per_env", "env_config.njmax",
                      "env_config.model_path"}
#: The budget, which a resumed run may raise on purpose (train.py --resume --total-steps N:
#: continued_config keeps the schedules on the original budget).
BUDGET_FIELDS = {"train_config.total_env_steps", "train_config.schedule_env_steps"}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def config_changes(saved: dict, new: dict, sections=("train_config", "env_config"),
                   free=frozenset()) -> list[str]:
    """Each field of `sections` on which a run's checkpoint meta `saved` and the new run's meta
    `new` differ, as "field old -> new" (RESUME_FREE_FIELDS and `free` aside); a section the
    checkpoint predates is not compared."""
    changes = []
    for section in sections:
        if section not in saved:
            continue
        old = _flat(json.loads(json.dumps(saved[section])), section + ".")
        cur = _flat(json.loads(json.dumps(new.get(section, {}))), section + ".")
        for key in sorted(set(old) | set(cur)):
            if key in RESUME_FREE_FIELDS or key in free or old.get(key) == cur.get(key):
                continue
            changes.append(f"{key.split('.', 1)[1]} {old.get(key, 'unset')!r} -> "
                           f"{cur.get(key, 'unset')!r}")
    return changes


def resume_or_start(ckpt_dir: Path, metrics_path: Path, state, meta: dict, resume: bool,
                    match: dict, primary: bool = True, step: int | None = None, host_env=None):
    """The restored state when `resume` and an intact checkpoint exist, else `state` (and a
    fresh log). metrics.jsonl always ends up holding exactly the iterations before the state's.

    `match` maps meta keys to the value a checkpoint written before that key existed stands for
    (None: the key must be present); a checkpoint whose meta differs on them is refused, since it
    was written by another configuration. With `host_env` the checkpoint also holds that env's
    packed state, which is loaded back into it.
    """
    say = print if primary else (lambda *a, **k: None)
    if resume and checkpoint.has_checkpoints(ckpt_dir):
        saved = checkpoint.read_meta(ckpt_dir)
        for key, default in match.items():
            if key in ("train_config", "env_config") and key in saved:
                # a config that can keep its schedules on the old budget may raise the budget
                free = BUDGET_FIELDS if "schedule_env_steps" in meta.get("train_config", {}) else ()
                differs = bool(config_changes(saved, meta, (key,), frozenset(free)))
            else:
                differs = saved.get(key, default) != json.loads(json.dumps(meta.get(key)))
            if differs:
                raise checkpoint.CheckpointError(
                    f"{ckpt_dir} was written by a different training configuration ({key}); "
                    "pass the same flags as the original run or a new --out")
        try:
            step, restored = checkpoint.restore(ckpt_dir, with_host_env(state, host_env), step,
                                                report=say)
        except checkpoint.CheckpointError as e:
            if step is not None or checkpoint.latest_step(ckpt_dir) is not None:
                raise
            kept = []
            if primary:  # nothing is deleted: the run's files so far go aside, it starts over
                kept = [set_aside(p) for p in (ckpt_dir, metrics_path, ckpt_dir.parent / "tb")
                        if p.exists()]
            say(f"[mjx_grasp] --resume: no intact checkpoint in {ckpt_dir} ({e}); starting fresh"
                + (f"; the earlier files are kept as {', '.join(p.name for p in kept)}" if kept else ""),
                flush=True)
        else:
            if host_env is not None:
                host_env.load_packed_state(jax_to_numpy(restored.env_state))
                restored = restored.replace(env_state=state.env_state)
            state = restored
            if primary:  # newer steps are broken ones passed over; the run writes them again
                dest = aside_name(ckpt_dir)
                moved = checkpoint.move_after(ckpt_dir, step, dest)
                if moved:
                    say(f"[mjx_grasp] the broken checkpoints {', '.join(map(str, moved))} are kept "
                        f"in {dest}", flush=True)
            say(f"[mjx_grasp] resumed from {ckpt_dir}/{step} (iteration {int(state.iteration)})",
                flush=True)
    elif resume:
        say(f"[mjx_grasp] --resume: no checkpoint in {ckpt_dir}; starting fresh", flush=True)
    if primary:
        import numpy as np

        trim_metrics(metrics_path, int(np.ravel(np.asarray(state.iteration))[0]))
    return state


def aside_name(path: Path) -> Path:
    """A free name beside `path` for setting it aside: <name>.unreadable-<UTC time>[-k]."""
    import time

    base = f"{path.name}.unreadable-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}"
    dest, k = path.with_name(base), 1
    while dest.exists():
        k += 1
        dest = path.with_name(f"{base}-{k}")
    return dest


def set_aside(path: Path) -> Path:
    """Renames `path` to aside_name(path) (never deletes); the new path."""
    dest = aside_name(path)
    path.rename(dest)
    return dest


def disk_full(e: BaseException) -> bool:
    """Whether `e`, or an exception it was raised from, is 'no space left on device'."""
    import errno

    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        e = e.__cause__ or e.__context__
    return False


def resume_hint(outs: list[Path]) -> str:
    """Where an interrupted run stands: its newest intact checkpoint and how to go on."""
    steps = [checkpoint.latest_step(o / "ckpt") for o in outs]
    if all(s is None for s in steps):
        return f"no checkpoint was written in {outs[0]}: run the same command again"
    kept = ", ".join(f"{o / 'ckpt'}/{s}" for o, s in zip(outs, steps) if s is not None)
    return f"the newest intact checkpoint is {kept}: the same command with --resume continues it"


def continued_config(cfg, ckpt_dir: Path, total_steps: int | None, say=print):
    """The TrainConfig with which `--resume` continues the run in ckpt_dir: its recorded budget
    when no --total-steps is given; with one, that budget and the schedules kept on the
    original budget (the continuation trains the steps after it with each schedule at its end).
    Raises RunDirError where the new budget ends at or before the checkpoint."""
    import dataclasses
    import math

    if not checkpoint.has_checkpoints(ckpt_dir):
        return cfg
    recorded = checkpoint.read_meta(ckpt_dir).get("train_config", {})
    if "total_env_steps" not in recorded:
        return cfg
    old_total = recorded["total_env_steps"]
    old_schedule = recorded.get("schedule_env_steps") or old_total
    if total_steps is None or total_steps == old_total:
        return dataclasses.replace(cfg, total_env_steps=old_total,
                                   schedule_env_steps=recorded.get("schedule_env_steps"))
    cfg = dataclasses.replace(cfg, total_env_steps=total_steps, schedule_env_steps=old_schedule)
    done = checkpoint.latest_step(ckpt_dir) or 0
    if cfg.num_iterations <= done:
        raise RunDirError(f"--total-steps {total_steps:,} ends at or before the checkpoint's "
                          f"{done * cfg.batch_size:,} env steps in {ckpt_dir}: give a larger budget")
    say(f"[mjx_grasp] --resume --total-steps: continuing to {cfg.num_iterations * cfg.batch_size:,} "
        f"env steps (was {math.ceil(old_total / cfg.batch_size) * cfg.batch_size:,}); the schedules "
        f"(d_max, m(t), learning rate, log-std cap) keep the original budget of "
        f"{old_schedule:,} env steps and stay at their end values after it", flush=True)
    return cfg


def jax_to_numpy(tree):
    import jax
    import numpy as np

    return jax.tree.map(np.asarray, tree)


def clear_run(out: Path) -> None:
    """Deletes a run's outputs in `out` (checkpoints, logs, policy, results), nothing else."""
    import shutil

    for name in ("ckpt", "tb", SNAPSHOTS):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("metrics.jsonl", "policy.npz", "policy_last.npz", "curves.png", "evaluation.json",
                 "summary.json"):
        (out / name).unlink(missing_ok=True)


class RunDirError(ValueError):
    """A run folder that cannot be used: a file, unwritable, or held by another live run."""


_HELD_LOCKS: dict = {}  # run folder -> its open lock file, held for the life of the process


def lock_run_dir(out: Path) -> None:
    """Creates `out` and holds an exclusive OS file lock on out/.lock until the process ends
    (a crash releases it: no stale lock). Raises RunDirError in one line, naming the holder's
    pid, where another live run holds it, and where `out` is a file or cannot be written."""
    import fcntl
    import os

    out = Path(out)
    if out.resolve() in _HELD_LOCKS:  # this process holds it already (a run after a run)
        return
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out} is a file, not a folder: choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        handle = open(out / ".lock", "a+")
    except OSError as e:
        raise RunDirError(f"--out {out} cannot be written ({e.strerror}): choose a folder you "
                          "can write to") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        raise RunDirError(f"--out {out} is in use by a live run (pid {holder}): wait for it to "
                          "end, or choose another --out") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    _HELD_LOCKS[out.resolve()] = handle


def existing_run(out: Path) -> bool:
    """Whether `out` holds another run's checkpoints or metrics."""
    return (out / "metrics.jsonl").exists() or checkpoint.has_checkpoints(out / "ckpt")


def resume_or_start_seeds(ckpt_dirs: list[Path], metrics_paths: list[Path], stacked, metas: list[dict],
                          resume: bool, match: dict):
    """resume_or_start for a state stacked over seeds (one run directory per seed). The seeds
    resume together from the newest checkpoint step they all hold, so a run killed between two
    seeds' saves continues; a resume where only some seeds have checkpoints is refused."""
    import jax

    steps = [checkpoint.latest_step(d) for d in ckpt_dirs] if resume else []
    if resume and any(s is not None for s in steps):
        missing = [str(d) for d, s in zip(ckpt_dirs, steps) if s is None]
        if missing:
            raise checkpoint.CheckpointError(f"--resume: no checkpoint in {', '.join(missing)} while "
                                             "the other seeds have one; resume them separately")
        common = set.intersection(*(set(checkpoint.all_steps(d)) for d in ckpt_dirs))
        if not common:
            raise checkpoint.CheckpointError("--resume: the seeds' checkpoints share no step")
        step = max(common)
        for d in ckpt_dirs:
            checkpoint.delete_after(d, step)
    else:
        step = None
    states = [resume_or_start(d, m, jax.tree.map(lambda x: x[k], stacked), meta, resume, match,
                              step=step)
              for k, (d, m, meta) in enumerate(zip(ckpt_dirs, metrics_paths, metas))]
    return jax.tree.map(lambda *xs: jax.numpy.stack(xs), *states)


def save_seeds(ckpt_dirs: list[Path], step: int, stacked, metas: list[dict]) -> None:
    """Saves seed k of a state stacked over seeds as an ordinary checkpoint in ckpt_dirs[k]."""
    import jax

    for k, (d, meta) in enumerate(zip(ckpt_dirs, metas)):
        checkpoint.save(d, step, jax.tree.map(lambda x: x[k], stacked), meta)


def evaluate_run(out: Path, backend: str, num_episodes: int, seed: int, impl: str, mjx_policy,
                 *, env_config: EnvConfig, action_projection: str = "none", policy_params=None,
                 boundary_episodes: int = 1000, native_policy=None):
    """Evaluates a finished run on env_config's task, the one it trained on: the exported
    policy.npz with NumPy on plain MuJoCo (backend "native"; `native_policy(obs) -> action`
    instead where given), or `mjx_policy(obs) -> action` in MJX (`mjx_policy(policy_params,
    obs)` if policy_params is given, see evaluation.evaluate_mjx), on the env backends.make_env
    builds (with `action_projection`). The boundary set (evaluation.boundary_uniforms,
    boundary_episodes rounded to a multiple of 8; 0 for none), on the same backend, is added
    as summary["boundary"].
    Returns (summary, eval env)."""
    import jax

    cfg = evaluation_config(env_config, num_episodes)
    if backend == "native":
        from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

        policy = native_policy or NumpyPolicy.load(out / "policy.npz")
        env = make_env(backend, cfg, EVAL_SEED_OFFSET + seed, action_projection)
        result = evaluation.evaluate_native(env, policy, seed=EVAL_SEED_OFFSET + seed)
        env.close()
        summary = evaluation.summarize(result)
        if boundary_episodes:
            benv, uniforms = boundary_set(env_config, boundary_episodes,
                                          BOUNDARY_SEED_OFFSET + seed, action_projection)
            bres = evaluation.evaluate_native(benv, policy, seed=BOUNDARY_SEED_OFFSET + seed,
                                              uniforms=uniforms)
            summary["boundary"] = {**evaluation.summarize(bres),
                                   "corners": evaluation.corner_rates(bres, env_config.reset)}
            benv.close()
    else:
        env = make_env(backend, dataclasses.replace(cfg, impl=impl),
                       action_projection=action_projection)
        run = evaluation.mjx_evaluator(env, mjx_policy)
        result = evaluation.evaluate_mjx(env, mjx_policy, jax.random.PRNGKey(EVAL_SEED_OFFSET + seed),
                                         params=policy_params, compiled=run)
        summary = evaluation.summarize(result)
        if boundary_episodes:
            uniforms = evaluation.boundary_uniforms(max(1, round(boundary_episodes / 8)),
                                                    BOUNDARY_SEED_OFFSET + seed)
            benv = env if len(uniforms) == cfg.num_envs else make_env(
                backend, dataclasses.replace(cfg, impl=impl, num_envs=len(uniforms)),
                action_projection=action_projection)
            bres = evaluation.evaluate_mjx(benv, mjx_policy,
                                           jax.random.PRNGKey(BOUNDARY_SEED_OFFSET + seed),
                                           params=policy_params, uniforms=uniforms,
                                           compiled=run if benv is env else None)
            summary["boundary"] = {**evaluation.summarize(bres),
                                   "corners": evaluation.corner_rates(bres, env_config.reset)}
    write_json(out / "evaluation.json", summary)
    print(evaluation.format_summary(
        {k: v for k, v in summary.items() if k != "boundary"},
        f"evaluation over {num_episodes} episodes ({backend}, deterministic policy):"))
    if "boundary" in summary:
        b = summary["boundary"]
        print(f"  boundary set ({b['episodes']} episodes at the edges of the reset ranges): "
              f"success {b['success_rate']:.3f}, collisions {b['collision_rate']:.3f}; per corner:")
        print(evaluation.format_corners(b["corners"]))
    return summary, env


SNAPSHOTS = "evals"  # the policy of every periodic evaluation, by env steps


def snapshot_path(run_dir: Path, env_steps: int) -> Path:
    return Path(run_dir) / SNAPSHOTS / f"{int(env_steps)}.msgpack"


def save_snapshot(run_dir: Path, env_steps: int, actor_params, normalizer) -> None:
    """The evaluated policy (actor and observation normaliser), written atomically. A resumed
    run writes the snapshots after its checkpoint again, so they always match metrics.jsonl."""
    from flax import serialization

    path = snapshot_path(run_dir, env_steps)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, serialization.to_bytes({"actor": actor_params, "normalizer": normalizer}))


def load_snapshot(run_dir: Path, env_steps: int, actor_params, normalizer):
    """(actor_params, normalizer) of the snapshot, shaped like the given ones."""
    from flax import serialization

    data = snapshot_path(run_dir, env_steps).read_bytes()
    snap = serialization.from_bytes({"actor": actor_params, "normalizer": normalizer}, data)
    return snap["actor"], snap["normalizer"]


def select_policy(out: Path, rows: list[dict], params, normalizer, rule: str, last_env_steps: int):
    """The params of the policy a run keeps (evaluation.select_policy under rule 'best', from
    the snapshot of that evaluation; params["actor"] is replaced) and what was chosen."""
    chosen = evaluation.select_policy(rows) if rule == "best" else None
    if chosen is not None and not snapshot_path(out, chosen["env_steps"]).is_file():
        print(f"[mjx_grasp] the snapshot of the evaluation at {int(chosen['env_steps']):,} env "
              "steps is missing: keeping the last iterate")
        chosen = None
    if chosen is None:
        return params, normalizer, {"rule": rule, "env_steps": last_env_steps, "last_iterate": True}
    actor, normalizer = load_snapshot(out, chosen["env_steps"], params["actor"], normalizer)
    selection = {"rule": rule, "env_steps": int(chosen["env_steps"]),
                 "last_iterate": int(chosen["env_steps"]) == last_env_steps,
                 "eval_success_rate": chosen["eval_success_rate"],
                 "eval_collision_rate": chosen["eval_collision_rate"]}
    at_edges = ""
    if chosen.get("eval_boundary_success_rate") is not None:
        selection.update({k: chosen[k] for k in ("eval_boundary_success_rate",
                                                 "eval_boundary_collision_rate")})
        at_edges = (f"; boundary success {chosen['eval_boundary_success_rate']:.3f}, collisions "
                    f"{chosen['eval_boundary_collision_rate']:.3f}")
    print(f"[mjx_grasp] policy.npz: the policy evaluated at {selection['env_steps']:,} env steps "
          f"(held-out success {chosen['eval_success_rate']:.3f}, collisions "
          f"{chosen['eval_collision_rate']:.3f}{at_edges}); the last iterate is policy_last.npz")
    return {**params, "actor": actor}, normalizer, selection


def periodic_evaluator(backend: str, policy, num_episodes: int, seed: int, env_config: EnvConfig,
                       action_projection: str = "none", seeds: int = 1, run_dirs=None,
                       boundary_episodes: int = 0):
    """evaluate(state) -> eval_* statistics of the deterministic policy on `num_episodes`
    held-out resets (generator seed 20,000 + seed, the same resets every time), for
    training_loop. policy(params, normalizer, obs) -> action is the trainer's. With seeds > 1
    the state is stacked over seeds and a list (one dict per seed) comes back. With run_dirs
    (one per seed) each evaluated policy is saved there (save_snapshot) for select_policy.
    With boundary_episodes (rounded to a multiple of 8), each evaluation also runs a boundary
    set of its own (joint signs from BOUNDARY_VALIDATION_SEED_OFFSET + seed) in plain MuJoCo,
    whatever the backend: eval_boundary_success_rate and eval_boundary_collision_rate."""
    import jax
    import numpy as np

    cfg = evaluation_config(env_config, num_episodes)
    env = make_env(backend, cfg, 20_000 + seed, action_projection)
    act = jax.jit(policy)
    boundary_run = None
    if boundary_episodes:
        boundary_seed = BOUNDARY_VALIDATION_SEED_OFFSET + seed
        benv, uniforms = boundary_set(env_config, boundary_episodes, boundary_seed,
                                      action_projection)

        def boundary_run(params, normalizer):
            return boundary_validation(benv, uniforms, boundary_seed,
                                       lambda obs: np.asarray(act(params, normalizer, obs)))
    if backend == "native":
        def run(params, normalizer):
            return evaluation.evaluate_native(
                env, lambda obs: np.asarray(act(params, normalizer, obs)), seed=20_000 + seed)
    else:
        key = jax.random.PRNGKey(20_000 + seed)
        compiled = evaluation.mjx_evaluator(env, lambda p, obs: policy(*p, obs))

        def run(params, normalizer):
            return evaluation.evaluate_mjx(env, None, key, params=(params, normalizer),
                                           compiled=compiled)

    def one(params, normalizer) -> dict:
        s = evaluation.summarize(run(params, normalizer))
        return {"eval_success_rate": s["success_rate"], "eval_collision_rate": s["collision_rate"],
                "eval_mean_cost": s["mean_cost"], "eval_mean_return": s["mean_return"],
                "eval_min_distance": s["min_distance_mean"],
                "eval_orientation_at_min_distance": s["orientation_at_min_distance_mean"],
                "eval_episodes": s["episodes"],
                **(boundary_run(params, normalizer) if boundary_run else {})}

    def evaluate(state):
        params, normalizer, env_steps = jax.device_get((state.params, state.normalizer,
                                                        state.env_steps))
        per_seed = ([(params, normalizer, env_steps)] if seeds == 1 else
                    [jax.tree.map(lambda x: x[k], (params, normalizer, env_steps))
                     for k in range(seeds)])
        results = []
        for k, (p, n, steps) in enumerate(per_seed):
            if run_dirs is not None:
                save_snapshot(run_dirs[k], int(steps), p["actor"], n)
            results.append(one(p, n))
        return results[0] if seeds == 1 else results

    return evaluate


class TrainingDiverged(RuntimeError):
    """The losses went non-finite: nothing after this iteration is saved."""


def _num(v, fmt: str) -> str:
    """A statistic for the progress line; "-" where it is undefined (no episode finished)."""
    if v is None or v != v:
        width = int("".join(c for c in fmt.split(".")[0] if c.isdigit()) or 0)
        return "-".rjust(width)
    return format(v, fmt)


def progress_line(m: dict, tail: str) -> str:
    line = (f"steps {int(m['env_steps']):>10,d} | {m['steps_per_s']:>9,.0f}/s"
            f" | R {_num(m['episode_return'], '8.1f')} | C {_num(m['episode_cost'], '6.1f')}"
            f" | succ {_num(m['success_rate'], '.2f')} | coll {_num(m['constraint_violation_rate'], '.2f')}")
    if "mean_policy_success_rate" in m:
        line += (f" | mean {_num(m['mean_policy_success_rate'], '.2f')}"
                 f"/{_num(m['mean_policy_constraint_violation_rate'], '.2f')}")
    if m.get("eval_success_rate") is not None:
        line += f" | eval {m['eval_success_rate']:.2f}/{m['eval_collision_rate']:.3f}"
    return f"{line} | {tail}"


def _finite_or_none(row: dict) -> dict:
    """JSON has no NaN: undefined statistics are written as null."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}


def write_scalars(writer, row: dict, log_keys) -> None:
    """One iteration's TensorBoard scalars (log_keys, steps/s and the evaluation's), at its
    env steps; missing and non-finite values are left out."""
    for k in tuple(log_keys) + ("steps_per_s",) + tuple(k for k in row if k.startswith("eval_")):
        if row.get(k) is not None and row[k] == row[k]:
            writer.add_scalar(k, row[k], int(row["env_steps"]))


def tensorboard_writer(tb_dir: Path, metrics_path: Path, log_keys):
    """The run's TensorBoard writer, its events rebuilt from metrics.jsonl (the log of record,
    already trimmed to the checkpoint on a resume): every kept iteration once, none of those a
    killed run logged after its last checkpoint."""
    from tensorboardX import SummaryWriter

    tb_dir = Path(tb_dir)
    for old in tb_dir.glob("events.out.tfevents.*") if tb_dir.is_dir() else []:
        old.unlink()
    writer = SummaryWriter(str(tb_dir))
    for row in plots.read_jsonl(metrics_path) if Path(metrics_path).exists() else []:
        write_scalars(writer, row, log_keys)
    writer.flush()
    return writer


def training_loop(iterate, state, *, num_iterations: int, batch_steps: int, t_start: float,
                  metrics_path, writer, log_keys, line_tail, save, checkpoint_every: int,
                  progress: bool = True, print_every: int = 1, primary: bool = True,
                  evaluate=None, eval_every: int = 0):
    """Runs `state, metrics = iterate(state)` from state.iteration to num_iterations: one JSONL
    row and TensorBoard scalars per iteration, a progress bar (or a log line every
    `print_every`), `save(iteration, state)` every `checkpoint_every` iterations and at the end.
    With a list of metrics paths (and writers), state and metrics are stacked over seeds: row k
    goes to path k, and the progress line shows the mean over seeds. Only the primary process
    logs; every process saves.

    `evaluate(state)` (a dict, or a list of dicts per seed, of eval_* statistics) runs after
    every `eval_every` iterations and after the last; its time is kept apart (eval_s, and
    eval_total_s so far). A resumed run's wall_s continues from its last kept row, so
    wall-clock and time-to-target sum the segments that were kept. Returns (state, first
    iteration's time (compile included), steady-state env steps/s of all seeds together or
    None, wall-clock seconds of the whole run so far)."""
    import contextlib
    import time

    import jax
    import numpy as np

    stacked = isinstance(metrics_path, (list, tuple))
    paths = list(metrics_path) if stacked else [metrics_path]
    writers = (list(writer) if stacked else [writer]) if primary else []
    start = int(np.ravel(jax.device_get(state.iteration))[0])
    eval_total, wall_before = 0.0, 0.0
    if start and primary:  # a resumed run keeps counting its wall-clock and evaluation time
        for r in plots.read_jsonl(paths[0]) if paths[0].exists() else []:
            eval_total = r.get("eval_total_s", eval_total)
            wall_before = r.get("wall_s", wall_before)
    bar = None
    if progress and primary:
        from tqdm import tqdm
        bar = tqdm(total=num_iterations, initial=start, unit="it", dynamic_ncols=True)
    compile_s, steady_steps, steady_time = None, 0, 0.0
    with contextlib.ExitStack() as files:
        logs = [files.enter_context(open(p, "a")) for p in paths] if primary else []
        for i in range(start, num_iterations):
            t0 = time.perf_counter()
            state, m = iterate(state)
            m = jax.device_get(m)
            rows = ([{k: float(v[s]) for k, v in m.items()} for s in range(len(paths))] if stacked
                    else [{k: float(v) for k, v in m.items()}])
            for row in rows:
                bad = [k for k in ("policy_loss", "value_loss", "cost_value_loss")
                       if k in row and not np.isfinite(row[k])]
                if bad:
                    raise TrainingDiverged(
                        f"training diverged at iteration {i + 1}: {bad[0]} is {row[bad[0]]}; the "
                        f"checkpoints up to iteration {i - i % checkpoint_every} are kept (lower "
                        "--learning-rate, or --resume from them)")
            dt = time.perf_counter() - t0
            if compile_s is None:
                compile_s = dt
            else:
                steady_steps += batch_steps * len(rows)
                steady_time += dt
            if evaluate is not None and eval_every and ((i + 1) % eval_every == 0
                                                        or i + 1 == num_iterations):
                t_eval = time.perf_counter()
                results = evaluate(state)
                results = results if isinstance(results, list) else [results]
                eval_s = time.perf_counter() - t_eval
                eval_total += eval_s
                for row, res in zip(rows, results):
                    row.update(res, eval_s=eval_s, eval_total_s=eval_total)
                if primary:
                    succ = np.mean([r["eval_success_rate"] for r in results])
                    coll = np.mean([r["eval_collision_rate"] for r in results])
                    msg = (f"[eval] {int(rows[0]['env_steps']):,} env steps: success {succ:.3f}, "
                           f"collisions {coll:.3f} ({results[0]['eval_episodes']} held-out "
                           f"episodes{' per seed' if len(results) > 1 else ''}")
                    if results[0].get("eval_boundary_success_rate") is not None:
                        bsucc = np.mean([r["eval_boundary_success_rate"] for r in results])
                        bcoll = np.mean([r["eval_boundary_collision_rate"] for r in results])
                        msg += f"; boundary set {bsucc:.3f}, {bcoll:.3f}"
                    msg += f", {eval_s:.1f} s)"
                    (bar.write if bar is not None else print)(msg)
            for row in rows:
                row.update(iteration=i, wall_s=wall_before + time.perf_counter() - t_start,
                           steps_per_s=batch_steps / dt)
            if primary:
                for row, log, w in zip(rows, logs, writers):
                    log.write(json.dumps(_finite_or_none(row)) + "\n")
                    log.flush()
                    write_scalars(w, row, log_keys)
                shown = {k: float(np.nanmean([r.get(k, np.nan) for r in rows]))
                         if any(r.get(k) is not None and r.get(k) == r.get(k) for r in rows)
                         else float("nan") for k in rows[0]}
                shown["steps_per_s"] *= len(rows)
                if "eval_success_rate" not in rows[0]:
                    shown.pop("eval_success_rate", None)
                line = progress_line(shown, line_tail(shown))
                if bar is not None:
                    bar.set_description_str(line, refresh=False)
                    bar.update(1)
                elif (i + 1) % print_every == 0 or i + 1 == num_iterations:
                    print(f"it {i + 1}/{num_iterations} | {line}", flush=True)
            if (i + 1) % checkpoint_every == 0 or i + 1 == num_iterations:
                save(i + 1, state)
    if bar is not None:
        bar.close()
    return (state, compile_s, (steady_steps / steady_time if steady_time else None),
            wall_before + time.perf_counter() - t_start)


def write_summary(out: Path, summary: dict, *, train_s: float, first_iteration_s, steady_steps_per_s,
                  env_steps: int, num_envs: int, backend: str, impl: str, algorithm: str,
                  command: str, **extra) -> dict:
    """summary.json: the evaluation summary plus how the run went (the keys the study runners read).
    first_iteration_s times the first iteration's call; first_iteration_end_s, read from the
    first row of out/metrics.jsonl, is how far into the run that iteration ended, so it also
    holds what compiled before it (the env's reset, warp's kernels)."""
    import jax

    metrics = out / "metrics.jsonl"
    start = extra.get("resumed_from_iteration") or 0  # a resumed run: this process's first one
    first_row = next((r for r in (plots.read_jsonl(metrics) if metrics.is_file() else [])
                      if r.get("iteration", 0) >= start), {})
    report = {
        **summary, "wall_clock_s": train_s, "first_iteration_s": first_iteration_s,
        "first_iteration_end_s": first_row.get("wall_s"),
        "steady_steps_per_s": steady_steps_per_s, "env_steps": int(env_steps),
        "num_envs": num_envs, "backend": backend, "impl": impl if backend == "mjx" else None,
        "algorithm": algorithm, **extra, "card": jax.devices()[0].device_kind, "host": host_cpu(),
        "command": command,
    }
    write_json(out / "summary.json", report)
    first = f"first iteration after the resume at iteration {start}" if start else "first iteration"
    timing = (f"{first}, compile included: {first_iteration_s:.1f} s, ending "
              f"{report['first_iteration_end_s'] or 0:.1f} s into the run"
              if first_iteration_s is not None else
              f"resumed at iteration {start}: nothing was left to train")
    print(f"[mjx_grasp] trained {report['env_steps']:,} env steps in {train_s:.1f} s ({timing}); "
          f"outputs in {out}", flush=True)
    return report


PROVENANCE_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax",
                       "orbax-checkpoint", "numpy", "brax", "warp-lang")


def command_line(argv: list[str]) -> str:
    """A script's command line as a run records it: `python` and the arguments, with paths
    inside the repository written relative to its root, so shipped files name no machine."""
    root = Path(__file__).resolve().parents[2]

    def portable(word: str) -> str:
        path = Path(word)
        if path.is_absolute() and path.resolve().is_relative_to(root):
            return str(path.resolve().relative_to(root))
        return word

    return " ".join(["python", *(portable(w) for w in argv)])


def provenance() -> dict:
    """What produced a result: the git commit (and whether the tree had changes), the package
    versions, Python, the host CPU and the JAX device."""
    import platform
    import subprocess
    from importlib import metadata

    root = Path(__file__).resolve().parents[2]

    def git(*args):
        try:
            done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                                  timeout=10)
            return done.stdout.strip() if done.returncode == 0 else None
        except (OSError, subprocess.SubprocessError):
            return None

    versions = {}
    for name in PROVENANCE_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    try:
        import jax

        device = jax.devices()[0].device_kind
    except Exception:  # provenance never fails a run
        device = None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": git("rev-parse", "HEAD") or None,
            "git_dirty": bool(status) if status is not None else None,
            "packages": versions, "python": platform.python_version(), "host": host_cpu(),
            "device": device}


def shared_host_env(jobs: int) -> dict:
    """The environment of one of `jobs` training processes sharing this host: native threads
    and XLA's CPU threads held to its share of the cores."""
    import os

    env = dict(os.environ)
    env["MJX_GRASP_NATIVE_THREADS"] = str(max(1, (os.cpu_count() or 1) // jobs))
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
                        " intra_op_parallelism_threads=1").strip()
    return env


def write_atomic(path: Path, data: bytes) -> None:
    """A kill or a full disk leaves the old file or the new one, never a part."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def write_json(path: Path, obj) -> None:
    write_atomic(path, (json.dumps(obj, indent=2) + "\n").encode())


def host_cpu() -> str:
    """The host's core count and CPU model, e.g. '16-core AMD EPYC 7R13 Processor'."""
    import os
    import platform

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()}-core {model}"


def enable_compile_cache(directory: str) -> None:
    """JAX's persistent compilation cache: a second run with the same shapes skips XLA compiles
    ('' leaves it off)."""
    if not directory:
        return
    import jax

    Path(directory).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _number(kind, ok, what: str):
    """argparse type: a number of `kind` (int, float) for which ok(value) holds."""
    def parse(text):
        v = kind(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v
    return parse


def positive(kind):
    """argparse type: a number of `kind` (int, float) that must be > 0."""
    return _number(kind, lambda v: v > 0, "positive")


def non_negative(kind):
    """argparse type: a number of `kind` (int, float) that must be >= 0."""
    return _number(kind, lambda v: v >= 0, "non-negative")


def hidden_sizes(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated positive layer widths, e.g. "256,256"."""
    try:
        sizes = tuple(int(h) for h in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"hidden sizes are comma-separated integers, got {text!r}")
    if not sizes or min(sizes) <= 0:
        raise argparse.ArgumentTypeError(f"hidden sizes must be positive, got {text!r}")
    return sizes


def task_overrides(items: list[str]) -> dict:
    """--task NAME=VALUE strings -> TaskConfig fields, typed like the defaults."""
    return field_overrides(cmdp.TaskConfig(), items, "--task")


def field_overrides(defaults, items: list[str], flag: str) -> dict:
    """NAME=VALUE strings -> fields of the dataclass instance `defaults`, typed like them
    (a tuple as comma-separated numbers)."""
    fields = [f.name for f in dataclasses.fields(defaults)]
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"{flag} takes NAME=VALUE with NAME one of {', '.join(fields)}; got {item!r}")
        default = getattr(defaults, name)
        try:
            if default is None:  # an optional path or name
                value = text
            elif isinstance(default, tuple):
                value = tuple(float(t) for t in text.split(","))
                if len(value) != len(default):
                    raise ValueError
            elif isinstance(default, bool):
                value = {"true": True, "false": False}[text.lower()]
            else:
                value = type(default)(text)
        except (ValueError, KeyError):
            kind = f"{len(default)} comma-separated numbers" if isinstance(default, tuple) \
                else type(default).__name__
            raise ValueError(f"{flag} {name}: cannot read {text!r} as {kind}")
        out[name] = value
    return out
