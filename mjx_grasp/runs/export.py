"""Actor parameters and normaliser -> policy.npz for mjx_grasp.evaluate.numpy_policy (no pickle)."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from mjx_grasp.learn.networks import mean_head
from mjx_grasp.evaluate.numpy_policy import FORMAT_VERSION


def export_policy(path: str | os.PathLike, actor_params, normalizer, normalize_obs: bool,
                  config: dict) -> None:
    mlp, log_std = mean_head(actor_params)
    hidden = sorted((k for k in mlp if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    arrays = {
        "format_version": np.array(FORMAT_VERSION),
        "num_hidden": np.array(len(hidden)),
        "out_kernel": np.asarray(mlp["out"]["kernel"], np.float32),
        "out_bias": np.asarray(mlp["out"]["bias"], np.float32),
        "log_std": np.asarray(log_std, np.float32),
        "obs_mean": np.asarray(normalizer.mean, np.float32),
        "obs_var": np.asarray(normalizer.var, np.float32),
        "normalize_obs": np.array(bool(normalize_obs)),
        "config_json": np.array(json.dumps(config, default=_jsonable)),
    }
    for i, name in enumerate(hidden):
        arrays[f"hidden_{i}_kernel"] = np.asarray(mlp[name]["kernel"], np.float32)
        arrays[f"hidden_{i}_bias"] = np.asarray(mlp[name]["bias"], np.float32)
    bad = [k for k, v in arrays.items() if v.dtype.kind == "f" and not np.all(np.isfinite(v))]
    if bad:
        raise ValueError(f"the policy holds non-finite values in {', '.join(bad)}: its training "
                         "diverged; export an earlier checkpoint")
    path = os.fspath(path)
    tmp = path + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


ACTOR_PREFIX = ".params['actor']"


def actor_from_checkpoint(flat: dict) -> tuple[dict, dict]:
    """(actor params, {"mean", "var"}) out of a checkpoint read raw (checkpoint.restore_raw):
    the policy needs nothing else, so no env (native or MJX) has to be rebuilt to export it."""
    actor: dict = {}
    for key, value in flat.items():
        if not key.startswith(ACTOR_PREFIX):
            continue
        names = [part.strip("'") for part in key[len(ACTOR_PREFIX):].strip("[]").split("][")]
        node = actor
        for name in names[:-1]:
            node = node.setdefault(name, {})
        node[names[-1]] = np.asarray(value)
    if "mlp" not in actor:
        raise ValueError("the checkpoint holds no actor (params['actor']): not a trainer's checkpoint")
    normalizer = {k: np.asarray(flat[f".normalizer.{k}"]) for k in ("mean", "var")}
    return actor, normalizer


def export_from_run(run_dir: str | os.PathLike, out: str | os.PathLike | None = None,
                    step: int | None = None, replace: bool = False):
    """A run's newest intact checkpoint (or `step`) -> an .npz policy; returns (the path
    written, the step). By default it goes beside the run's own policies, as
    RUN_DIR/policy_ckpt<step>.npz; the run's policy.npz (the policy its summary describes) is
    written only with replace, and then records that it is the checkpoint's."""
    from pathlib import Path
    from types import SimpleNamespace

    from mjx_grasp.runs import checkpoint

    run_dir = Path(run_dir)
    ckpt = run_dir / "ckpt"
    if not ckpt.is_dir():
        raise checkpoint.CheckpointError(f"{run_dir} has no ckpt/ folder: not a run directory of "
                                         "experiments/train.py")
    meta = checkpoint.read_meta(ckpt)
    step, flat = checkpoint.restore_raw(ckpt, step)
    actor, norm = actor_from_checkpoint(flat)
    out = Path(out) if out is not None else run_dir / f"policy_ckpt{step}.npz"
    kept = run_dir / "policy.npz"
    if out.resolve() == kept.resolve() and kept.exists() and not replace:
        raise ValueError(f"{kept} is the policy the run kept (its summary.json describes it); "
                         "export beside it (the default), or pass --replace to overwrite it")
    selection = {"rule": "checkpoint", "checkpoint_step": step, "last_iterate": None}
    export_policy(out, actor, SimpleNamespace(**norm), bool(meta["train_config"]["normalize_obs"]),
                  {**meta, "checkpoint_step": step, "policy_selection": selection})
    return out, step


def _jsonable(o):
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    return str(o)
