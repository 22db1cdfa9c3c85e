"""A run folder over time: its lock, resuming its newest intact checkpoint and metrics.jsonl
(naming what changed), continuing it for longer, setting unreadable files aside."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mjx_grasp.evaluate import plots
from mjx_grasp.runs import checkpoint
from mjx_grasp.runs.run_evaluation import SNAPSHOTS

_HELD_LOCKS: dict = {}  # run folder -> its open lock file, held for the life of the process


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
