"""Orbax checkpoints of the whole TrainState (params, optimiser states, multiplier, normaliser,
env state, rng, step), written atomically, plus the run's config as JSON beside them.

"The newest checkpoint" always means the newest intact one: after orbax has committed step N,
a digest file N.intact.json (SHA-256 of every file of the step, written atomically) marks it
complete. A step without its digest (killed before it was written), with files that no longer
match it (truncated or garbled data, a missing manifest) or that orbax cannot read is passed
over with a one-line note, and the next older intact step is used.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from mjx_grasp.errors import CheckpointError  # noqa: F401  (re-exported)

MAX_TO_KEEP = 3


@contextlib.contextmanager
def _quiet_orbax():
    """Orbax logs every save and restore, and hundreds of lines on a failure, through absl's
    logger: kept out of the terminal (set MJX_GRASP_ORBAX_LOGS=1 to see them)."""
    if os.environ.get("MJX_GRASP_ORBAX_LOGS"):
        yield
        return
    loggers = [logging.getLogger(name) for name in ("absl", "orbax")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _flat(state: Any) -> dict:
    """{path: leaf} of the non-empty leaves (orbax refuses zero-size arrays, which mjx.Data has)."""
    leaves = jax.tree_util.tree_flatten_with_path(state)[0]
    return {jax.tree_util.keystr(p): x for p, x in leaves if getattr(x, "size", 1) > 0}


def _unflat(flat: dict, like: Any) -> Any:
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = [flat.get(jax.tree_util.keystr(p), x) for p, x in paths]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _manager(directory: str | os.PathLike, max_to_keep: int = MAX_TO_KEEP) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(Path(directory).resolve(), options=options)


def _digest_path(directory: Path, step: int) -> Path:
    return directory / f"{step}.intact.json"


def _file_digests(step_dir: Path) -> dict[str, str]:
    out = {}
    for path in sorted(p for p in step_dir.rglob("*") if p.is_file()):
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        out[str(path.relative_to(step_dir))] = h.hexdigest()
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save(directory: str | os.PathLike, step: int, state: Any, meta: dict | None = None) -> None:
    """Saves `state` under directory/<step>; orbax writes to a temporary folder and renames it
    into place, and the step counts as intact once its digest is written after that.

    In a multi-process run every process calls this (on a directory all of them see): orbax
    writes each process's shards and lets process 0 commit; meta.json and the digest come from
    process 0."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with _quiet_orbax(), _manager(directory) as mgr:
        if step in mgr.all_steps():  # a broken leftover of a killed run: written again
            mgr.delete(step)
            _digest_path(directory, step).unlink(missing_ok=True)
        mgr.save(step, args=ocp.args.StandardSave(_flat(state)), force=True)
        mgr.wait_until_finished()
        kept = set(mgr.all_steps())
    if jax.process_index() != 0:
        return
    if meta is not None:
        _write_atomic(directory / "meta.json", json.dumps(meta, indent=2, default=str))
    _write_atomic(_digest_path(directory, step),
                  json.dumps({"step": step, "files": _file_digests(directory / str(step))}))
    for digest in directory.glob("*.intact.json"):  # digests of steps orbax has rotated out
        if int(digest.name.split(".")[0]) not in kept:
            digest.unlink(missing_ok=True)


def _orbax_steps(directory: Path) -> list[int]:
    if not directory.is_dir():
        return []
    with _quiet_orbax(), _manager(directory) as mgr:
        return sorted(mgr.all_steps())


def check_intact(directory: str | os.PathLike, step: int) -> str | None:
    """None if step's files match its digest, else why not."""
    directory = Path(directory)
    digest = _digest_path(directory, step)
    if not digest.is_file():
        return "it was not completed (no digest: the run stopped while saving it)"
    try:
        want = json.loads(digest.read_text())["files"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        return f"its digest file {digest} is corrupt"
    have = _file_digests(directory / str(step))
    missing = sorted(set(want) - set(have))
    if missing:
        return f"{missing[0]} is missing"
    changed = sorted(k for k in want if have[k] != want[k])
    if changed:
        return f"{changed[0]} is truncated or garbled"
    return None


def all_steps(directory: str | os.PathLike) -> list[int]:
    """The steps of the intact checkpoints kept in `directory` (the newest few), ascending."""
    directory = Path(directory)
    return [s for s in _orbax_steps(directory) if check_intact(directory, s) is None]


def latest_step(directory: str | os.PathLike) -> int | None:
    """The newest intact step, or None."""
    steps = all_steps(directory)
    return steps[-1] if steps else None


def has_checkpoints(directory: str | os.PathLike) -> bool:
    """Whether any step was saved there at all, intact or not."""
    return bool(_orbax_steps(Path(directory)))


def delete_after(directory: str | os.PathLike, step: int) -> None:
    """Deletes the checkpoints newer than `step` (a run that goes back to `step` rewrites them)."""
    directory = Path(directory)
    with _quiet_orbax(), _manager(directory) as mgr:
        for newer in [s for s in mgr.all_steps() if s > step]:
            mgr.delete(newer)
            _digest_path(directory, newer).unlink(missing_ok=True)


def move_after(directory: str | os.PathLike, step: int, dest: str | os.PathLike) -> list[int]:
    """Moves the checkpoints newer than `step` (and their digests) into `dest`, out of the run's
    way; the steps moved."""
    directory, dest = Path(directory), Path(dest)
    newer = [s for s in _orbax_steps(directory) if s > step]
    for s in newer:
        dest.mkdir(parents=True, exist_ok=True)
        (directory / str(s)).rename(dest / str(s))
        if _digest_path(directory, s).exists():
            _digest_path(directory, s).rename(dest / _digest_path(directory, s).name)
    return newer


def _restore_step(directory: Path, step: int, like: Any) -> Any:
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _flat(like))
    with _quiet_orbax(), _manager(directory) as mgr:
        return _unflat(mgr.restore(step, args=ocp.args.StandardRestore(abstract)), like)


def restore(directory: str | os.PathLike, like: Any, step: int | None = None,
            report=print) -> tuple[int, Any]:
    """Restores into the structure of `like`: `step`, or else the newest intact checkpoint,
    passing over broken ones with a line each through `report`. Raises CheckpointError with the
    reason when none can be restored."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"no checkpoint directory at {directory}")
    candidates = [step] if step is not None else sorted(_orbax_steps(directory), reverse=True)
    if not candidates:
        raise CheckpointError(f"no checkpoint found in {directory}")
    reasons = []
    for s in candidates:
        why = check_intact(directory, s)
        if why is None:
            try:
                return s, _restore_step(directory, s, like)
            except Exception as e:  # orbax raises many kinds for foreign or damaged files
                why = f"it does not match this run's state ({type(e).__name__}: {str(e).splitlines()[0][:200]})"
        reasons.append(f"{directory / str(s)}: {why}")
        if step is None:
            report(f"[mjx_grasp] skipping checkpoint {directory / str(s)}: {why}")
    raise CheckpointError("no intact checkpoint could be restored: " + "; ".join(reasons))


def read_meta(directory: str | os.PathLike) -> dict:
    path = Path(directory) / "meta.json"
    if not path.is_file():
        raise CheckpointError(f"no meta.json in {directory}: not a run's checkpoint directory "
                              "(or its first save did not finish)")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} is corrupt ({type(e).__name__}): start a new --out, or "
                              "restore the file") from None


def restore_raw(directory: str | os.PathLike, step: int | None = None) -> tuple[int, dict]:
    """The newest intact checkpoint (or `step`) as saved: {leaf path: array}, with no
    structure to restore into (for export, which needs only the actor and the normaliser)."""
    directory = Path(directory)
    steps = [step] if step is not None else sorted(all_steps(directory), reverse=True)
    if not steps:
        raise CheckpointError(f"no intact checkpoint in {directory}")
    errors = []
    for s in steps:
        try:
            with _quiet_orbax(), _manager(directory) as mgr:
                return s, dict(mgr.restore(s, args=ocp.args.StandardRestore()))
        except Exception as e:  # noqa: BLE001  (as in restore)
            errors.append(f"{s}: {type(e).__name__}")
    raise CheckpointError(f"no checkpoint in {directory} could be read ({', '.join(errors)})")
