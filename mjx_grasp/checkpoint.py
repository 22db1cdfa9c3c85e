"""Orbax checkpoints of the whole TrainState (params, optimiser states, multiplier, normaliser,
env state, rng, step), written atomically, plus the run's config as JSON beside them."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or does not match the run."""


def _flat(state: Any) -> dict:
    """{path: leaf} of the non-empty leaves (orbax refuses zero-size arrays, which mjx.Data has)."""
    leaves = jax.tree_util.tree_flatten_with_path(state)[0]
    return {jax.tree_util.keystr(p): x for p, x in leaves if getattr(x, "size", 1) > 0}


def _unflat(flat: dict, like: Any) -> Any:
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = [flat.get(jax.tree_util.keystr(p), x) for p, x in paths]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _manager(directory: str | os.PathLike, max_to_keep: int = 3) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(Path(directory).resolve(), options=options)


def save(directory: str | os.PathLike, step: int, state: Any, meta: dict | None = None) -> None:
    """Saves `state` under directory/<step>; orbax writes to a temporary folder and renames it
    into place, so a killed run leaves either the old or the new checkpoint, never half of one.

    In a multi-process run every process calls this (on a directory all of them see): orbax
    writes each process's shards and lets process 0 commit; meta.json comes from process 0."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with _manager(directory) as mgr:
        mgr.save(step, args=ocp.args.StandardSave(_flat(state)))
        mgr.wait_until_finished()
    if meta is not None and jax.process_index() == 0:
        tmp = directory / "meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2, default=str))
        os.replace(tmp, directory / "meta.json")


def latest_step(directory: str | os.PathLike) -> int | None:
    directory = Path(directory)
    if not directory.is_dir():
        return None
    with _manager(directory) as mgr:
        return mgr.latest_step()


def all_steps(directory: str | os.PathLike) -> list[int]:
    """The steps of the checkpoints kept in `directory` (the newest few), ascending."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    with _manager(directory) as mgr:
        return sorted(mgr.all_steps())


def delete_after(directory: str | os.PathLike, step: int) -> None:
    """Deletes the checkpoints newer than `step` (a run that goes back to `step` rewrites them)."""
    with _manager(directory) as mgr:
        for newer in [s for s in mgr.all_steps() if s > step]:
            mgr.delete(newer)


def restore(directory: str | os.PathLike, like: Any, step: int | None = None) -> tuple[int, Any]:
    """Restores into the structure of `like`; raises CheckpointError with the reason."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"no checkpoint directory at {directory}")
    with _manager(directory) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint found in {directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _flat(like))
        try:
            state = _unflat(mgr.restore(step, args=ocp.args.StandardRestore(abstract)), like)
        except Exception as e:  # orbax raises many kinds for truncated or foreign files
            raise CheckpointError(
                f"checkpoint {directory / str(step)} is corrupt, incomplete or was written by a "
                f"different configuration: {type(e).__name__}: {e}") from e
    return step, state


def read_meta(directory: str | os.PathLike) -> dict:
    path = Path(directory) / "meta.json"
    if not path.is_file():
        raise CheckpointError(f"no meta.json in {directory}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path} is corrupt: {e}") from e
