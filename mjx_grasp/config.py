"""Env configuration shared by every backend (MJX and native MuJoCo); imports no JAX."""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_grasp import domain
from mjx_grasp import task as cmdp

IMPLS = ("jax", "warp")  # MJX implementations
BACKENDS = ("mjx", "native")  # physics: MJX, or plain MuJoCo stepped on the host
ACTION_PROJECTIONS = ("none", "optlayer")  # optlayer: each action projected by a QP first


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 1024
    impl: str = "jax"  # MJX only; the native backend ignores it
    dtheta_max: float = 0.035  # rad per control step for a = +-1 (Eq. 2)
    n_substeps: int = 5  # physics steps of 4 ms per control step: 50 Hz control
    target_band: float = 0.2  # joint targets stay within this many rad of the joint angles
    task: cmdp.TaskConfig = cmdp.TaskConfig()
    reset: cmdp.ResetConfig = cmdp.ResetConfig()
    randomize: domain.RandomizeConfig = domain.RandomizeConfig()  # training scenes only
    contacts_per_env: int = 48  # warp: naconmax = num_envs * contacts_per_env
    njmax: int = 192  # warp: constraint rows per scene
    model_path: str | None = None

    def validate(self) -> None:
        if not isinstance(self.num_envs, (int, np.integer)) or self.num_envs <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {self.num_envs!r}")
        if self.impl not in IMPLS:
            raise ValueError(f"unknown impl {self.impl!r}; choose one of {IMPLS}")
        if not self.dtheta_max > 0:
            raise ValueError(f"dtheta_max must be positive, got {self.dtheta_max!r}")
        if self.n_substeps < 1:
            raise ValueError(f"n_substeps must be at least 1, got {self.n_substeps!r}")
        self.task.validate()
        self.randomize.validate()
        for name in ("edge_fraction", "corner_fraction"):
            if not 0.0 <= getattr(self.reset, name) <= 1.0:
                raise ValueError(f"reset.{name} is a probability, got {getattr(self.reset, name)}")
        if not 0.0 <= self.reset.range_margin <= 0.5:
            raise ValueError(f"reset.range_margin is a fraction of each range's width in [0, 0.5], "
                             f"got {self.reset.range_margin}")


def evaluation_config(config: EnvConfig, num_envs: int | None = None) -> EnvConfig:
    """The env an evaluation runs on: the training env's task and ranges, drawn uniformly
    (no edge-biased resets, no widened ranges), on the nominal scene (no randomisation), with
    num_envs scenes."""
    reset = dataclasses.replace(config.reset, edge_fraction=0.0, corner_fraction=0.0,
                                range_margin=0.0)
    return dataclasses.replace(config, reset=reset, randomize=domain.RandomizeConfig(),
                               num_envs=config.num_envs if num_envs is None else num_envs)


def env_config_from_dict(d: dict) -> EnvConfig:
    """The EnvConfig that dataclasses.asdict (and a JSON round trip) made `d` from; keys it does
    not know (from a newer or older version) are refused by name."""
    def build(cls, values: dict):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {', '.join(sorted(unknown))}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    d = dict(d)
    d["task"] = build(cmdp.TaskConfig, d.get("task", {}))
    d["reset"] = build(cmdp.ResetConfig, d.get("reset", {}))
    d["randomize"] = build(domain.RandomizeConfig, d.get("randomize", {}))
    return build(EnvConfig, d)


METRIC_KEYS = cmdp.METRIC_KEYS
