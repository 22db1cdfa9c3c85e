"""Env configuration shared by every backend (MJX and native MuJoCo); imports no JAX."""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_grasp import task as cmdp

IMPLS = ("jax", "warp")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 1024
    impl: str = "jax"  # MJX only; the native backend ignores it
    dtheta_max: float = 0.035  # rad per control step for a = +-1 (Eq. 2)
    n_substeps: int = 5  # physics steps of 4 ms per control step: 50 Hz control
    target_band: float = 0.2  # joint targets stay within this many rad of the joint angles
    task: cmdp.TaskConfig = cmdp.TaskConfig()
    reset: cmdp.ResetConfig = cmdp.ResetConfig()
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
        if self.task.episode_length < 1:
            raise ValueError("episode_length must be at least 1")


METRIC_KEYS = (
    "success", "grasp_triggered", "grasp_failed", "collision_table", "collision_obstacle",
    "collision_self", "collision_target", "target_knocked", "constraint_violation", "diverged",
    "distance", "orientation_error", "reward_position", "reward_orientation", "reward_danger",
    "cost_target", "cost_others", "episode_done", "episode_return", "episode_cost",
    "episode_length",
)
