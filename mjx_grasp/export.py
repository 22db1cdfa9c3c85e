"""Actor parameters and normaliser -> policy.npz for mjx_grasp.numpy_policy (no pickle)."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from mjx_grasp.numpy_policy import FORMAT_VERSION


def export_policy(path: str | os.PathLike, actor_params, normalizer, normalize_obs: bool,
                  config: dict) -> None:
    mlp = actor_params["mlp"]
    hidden = sorted((k for k in mlp if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    arrays = {
        "format_version": np.array(FORMAT_VERSION),
        "num_hidden": np.array(len(hidden)),
        "out_kernel": np.asarray(mlp["out"]["kernel"], np.float32),
        "out_bias": np.asarray(mlp["out"]["bias"], np.float32),
        "log_std": np.asarray(actor_params["log_std"], np.float32),
        "obs_mean": np.asarray(normalizer.mean, np.float32),
        "obs_var": np.asarray(normalizer.var, np.float32),
        "normalize_obs": np.array(bool(normalize_obs)),
        "config_json": np.array(json.dumps(config, default=_jsonable)),
    }
    for i, name in enumerate(hidden):
        arrays[f"hidden_{i}_kernel"] = np.asarray(mlp[name]["kernel"], np.float32)
        arrays[f"hidden_{i}_bias"] = np.asarray(mlp[name]["bias"], np.float32)
    path = os.fspath(path)
    tmp = path + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _jsonable(o):
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    return str(o)
