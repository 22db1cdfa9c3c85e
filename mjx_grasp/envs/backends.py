"""The physics backends and the env each one builds: `make_env` is the one place that maps a
backend name to its env class (and wraps the OptLayer projection around it).

    "mjx"     mjx_grasp.envs.env.GraspEnv: pure functions over an EnvState pytree, stepped inside
              compiled code (a `JaxEnv`)
    "native"  mjx_grasp.envs.native_env.NativeGraspEnv: plain MuJoCo holding its own state, stepped
              on the host in C and NumPy (a `HostEnv`)

Both share `Env`: the EnvConfig they were built from, and the observation and action sizes.
The learners tell the two apart by `jax_native` (mjx_grasp.learn.train.make_train,
mjx_grasp.learn.offpolicy.make_offpolicy), and the OptLayer wrappers (mjx_grasp.envs.optlayer) keep the
protocol of the env they wrap.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from mjx_grasp.config import ACTION_PROJECTIONS, BACKENDS, EnvConfig

__all__ = ["ACTION_PROJECTIONS", "BACKENDS", "Env", "HostEnv", "JaxEnv", "make_env"]


@runtime_checkable
class Env(Protocol):
    """What every backend's env has: num_envs scenes of the grasping CMDP."""

    config: EnvConfig
    observation_size: int
    action_size: int


@runtime_checkable
class JaxEnv(Env, Protocol):
    """A batched env of pure JAX functions (backend "mjx"). Finished scenes restart inside
    `step`; the state's final_obs keeps the observation that ended the episode."""

    jax_native: bool  # True: the learners step it inside their compiled iteration

    def reset(self, rng) -> Any:
        """A batched EnvState (obs, reward, cost, terminated, truncated, final_obs, metrics)."""

    def step(self, state, action) -> Any:
        """The next batched EnvState for actions (num_envs, action_size) in [-1, 1]."""

    def stagger(self, state, rng) -> Any:
        """The state with its episode clocks spread over the time limit."""


@runtime_checkable
class HostEnv(Env, Protocol):
    """A batched env that holds its own state and steps on the host (backend "native").
    Finished scenes restart inside `step`; info["final_obs"] keeps the observation that ended
    the step and info["metrics"] the per-scene step metrics."""

    def reset(self, seed: int | None = None, uniforms=None) -> Any:
        """Restarts every scene (the generator from `seed` if given); the observations."""

    def step(self, actions) -> tuple:
        """(obs, reward, cost, terminated, truncated, info) for actions (num_envs, action_size)."""

    def stagger(self) -> None:
        """Spreads the scenes' episode clocks over the time limit."""

    def observations(self) -> Any:
        """The current observations (num_envs, observation_size)."""

    def packed_state(self) -> dict:
        """Everything the next steps depend on as uint32 arrays (checkpointed with a run)."""

    def load_packed_state(self, packed: dict) -> Any:
        """Restores packed_state's output exactly; the observations."""

    def close(self) -> None:
        """Releases the simulations."""


def make_env(backend: str, env_config: EnvConfig, seed: int = 0,
             action_projection: str = "none") -> Env:
    """The env of `backend` ("mjx" or "native") for `env_config`, its actions projected by
    OptLayer first with action_projection "optlayer". `seed` seeds the native env's reset
    generator; an MJX env draws from the keys it is given (and runs env_config.impl, which the
    native env ignores)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if action_projection not in ACTION_PROJECTIONS:
        raise ValueError(f"unknown action projection {action_projection!r}; choose one of "
                         f"{ACTION_PROJECTIONS}")
    if backend == "native":
        from mjx_grasp.envs.native_env import NativeGraspEnv

        env = NativeGraspEnv(env_config, seed=seed)
    else:
        from mjx_grasp.envs.env import GraspEnv

        env = GraspEnv(env_config)
    if action_projection == "optlayer":
        from mjx_grasp.envs import optlayer

        env = optlayer.wrap(env)
    return env
