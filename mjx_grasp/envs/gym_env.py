"""A Gymnasium-style vector env over the native MuJoCo backend, with the CMDP cost.

gymnasium's convention: `step(actions)` returns (obs, reward, terminated, truncated, info) with
the cost in info["cost"]; `step_with_cost(actions)` returns Safety-Gymnasium's (obs, reward,
cost, terminated, truncated, info); `reset(seed=...)` returns (obs, info). Finished scenes reset within the same step
(Gymnasium's "SameStep" autoreset mode): `obs` holds the new episodes' first observations,
info["final_obs"] the observations that ended the step and info["_final_obs"] which scenes
ended. info also holds every metric of env.METRIC_KEYS, each (num_envs,).

Spaces are gymnasium.spaces.Box when gymnasium is installed (optional extra "gym"), else
`Box` below, with the same attributes (shape, dtype, low, high, sample, contains, seed).
No JAX anywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv

try:
    import gymnasium
except ImportError:  # optional
    gymnasium = None


class Box:
    """Minimal stand-in for gymnasium.spaces.Box (bounded boxes only)."""

    def __init__(self, low, high, shape, dtype=np.float32, seed: int | None = None):
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self.low = np.broadcast_to(np.asarray(low, self.dtype), self.shape).copy()
        self.high = np.broadcast_to(np.asarray(high, self.dtype), self.shape).copy()
        self.np_random = np.random.default_rng(seed)

    def seed(self, seed: int | None = None) -> list[int | None]:
        self.np_random = np.random.default_rng(seed)
        return [seed]

    def sample(self) -> np.ndarray:
        return self.np_random.uniform(self.low, self.high).astype(self.dtype)

    def contains(self, x) -> bool:
        x = np.asarray(x)
        return (x.shape == self.shape and np.can_cast(x.dtype, self.dtype)
                and bool(np.all((x >= self.low) & (x <= self.high))))

    __contains__ = contains

    def __repr__(self) -> str:
        return f"Box({self.low.min()}, {self.high.max()}, {self.shape}, {self.dtype})"


def make_box(low, high, shape, dtype=np.float32):
    if gymnasium is not None:
        return gymnasium.spaces.Box(low=low, high=high, shape=tuple(shape), dtype=dtype)
    return Box(low, high, shape, dtype)


_VectorBase = gymnasium.vector.VectorEnv if gymnasium is not None else object


class GraspVectorEnv(_VectorBase):
    """`num_envs` grasping scenes as one vector env: a gymnasium.vector.VectorEnv when
    gymnasium is installed (the "gym" extra), so gymnasium's vector wrappers and checks take it.

    step(actions) is gymnasium's 5-tuple (obs, reward, terminated, truncated, info), with the
    CMDP's per-scene cost in info["cost"], as Safety-Gymnasium's gymnasium wrappers carry it;
    step_with_cost(actions) is the safe-RL 6-tuple (obs, reward, cost, terminated, truncated,
    info). Finished scenes reset within the step (AutoresetMode.SAME_STEP)."""

    metadata: dict[str, Any] = {
        "autoreset_mode": (gymnasium.vector.AutoresetMode.SAME_STEP if gymnasium is not None
                           else "SameStep"),
    }
    render_mode = None

    def __init__(self, config: EnvConfig = EnvConfig(num_envs=16), seed: int | None = None,
                 nthread: int = 0):
        self.env = NativeGraspEnv(config, seed=0 if seed is None else seed, nthread=nthread)
        self.config = config
        self.num_envs = n = self.env.num_envs
        obs_dim, act_dim = self.env.observation_size, self.env.action_size
        self.single_observation_space = make_box(0.0, 1.0, (obs_dim,))
        self.single_action_space = make_box(-1.0, 1.0, (act_dim,))
        self.observation_space = make_box(0.0, 1.0, (n, obs_dim))
        self.action_space = make_box(-1.0, 1.0, (n, act_dim))
        self.closed = False

    def _live(self) -> NativeGraspEnv:
        if self.closed:
            raise RuntimeError("GraspVectorEnv is closed; make a new one")
        return self.env

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self.action_space.seed(seed)
        return self._live().reset(seed=seed), {}

    def step_with_cost(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                               np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, np.float64)
        if actions.ndim == 2 and not np.all(np.isfinite(actions)):
            bad = np.flatnonzero(~np.all(np.isfinite(actions), axis=1))
            raise ValueError(f"actions of scene(s) {bad.tolist()} are NaN or infinite; the env "
                             "takes finite actions in [-1, 1] (clipped beyond)")
        obs, reward, cost, terminated, truncated, info = self._live().step(actions)
        out: dict[str, Any] = dict(info["metrics"])
        out["final_obs"] = info["final_obs"]
        out["_final_obs"] = terminated | truncated
        return obs, reward, cost, terminated, truncated, out

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     dict[str, Any]]:
        obs, reward, cost, terminated, truncated, info = self.step_with_cost(actions)
        info["cost"] = cost
        return obs, reward, terminated, truncated, info

    def close(self, **kwargs) -> None:
        if not self.closed:
            self.env.close()
            self.closed = True

    def __del__(self):
        pass  # gymnasium's VectorEnv closes on deletion; nothing is left to release here

    def __repr__(self) -> str:
        return f"GraspVectorEnv(num_envs={self.num_envs})"
