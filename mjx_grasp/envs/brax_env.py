"""The grasping env behind brax's `Env` interface, so brax's trainers run on it unchanged.

    from brax.training.agents.ppo import train as ppo
    from mjx_grasp.envs.brax_env import BraxGraspEnv, install_brax_compat

    install_brax_compat()
    env = BraxGraspEnv(EnvConfig(num_envs=2048))
    make_policy, params, metrics = ppo.train(environment=env, num_envs=2048, episode_length=100, ...)

What brax sees, per scene (brax vmaps it itself):
  * obs: the 12-D observation (Eq. 1); reward: the task reward (Eq. 3-6); action: 6 joint
    increments in [-1, 1].
  * done: termination only (success, constraint violation, failed grasp, divergence). The time
    limit is brax's `episode_length` argument (its EpisodeWrapper marks it as truncation, which
    `bootstrap_on_timeout` uses); use 100 for the paper's episodes.
  * pipeline_state: (mjx.Data, EpisodeInfo). Both are per-episode physics/task state, and brax's
    AutoResetWrapper resets exactly pipeline_state and obs, so a finished scene restarts cleanly.
  * metrics: "cost" (Eq. 7) and the env's per-step metrics (METRIC_KEYS without the env's own
    episode accumulators), scalars; brax's EpisodeWrapper sums them per episode, e.g. the eval
    metric "eval/episode_cost" is the episode cost and "eval/episode_success" the success rate.

brax's AutoResetWrapper restarts a finished scene from that scene's *first* initial state, so a
run sees only num_envs distinct scenes (unless num_resets_per_eval > 0). `wrap_for_training`
is a drop-in `wrap_env_fn` that samples a fresh initial state instead.

config.num_envs only sizes MuJoCo Warp's contact buffer (impl="warp"); set it to the number of
scenes brax will step at once.
"""

from __future__ import annotations

from typing import Any

import mjx_grasp.envs.mjx_import  # noqa: F401  (before brax, which imports mujoco.mjx)
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training

from mjx_grasp.envs.env import METRIC_KEYS, EnvConfig, EnvState, GraspEnv

#: Env metrics exposed to brax: per-step quantities only (brax sums them per episode itself).
BRAX_METRIC_KEYS = ("cost",) + tuple(k for k in METRIC_KEYS if not k.startswith("episode_"))


BRAX_PMAP_AXIS = "i"  # brax.training.agents.ppo.train._PMAP_AXIS_NAME


def install_brax_compat() -> None:
    """Defines `jax.device_put_replicated` where this jax lacks it (removed in jax 0.10).

    brax 0.14.2's trainers call it once to copy the training state onto the local devices; the
    replacement returns the same thing: every leaf stacked along a new leading device axis, one
    copy per device, sharded the way pmap expects. Idempotent; does nothing on a jax that still
    has the function. The replicas carry brax's pmap axis name ("i"), so brax's compiled
    training epoch sees the same sharding on every call and is compiled once.
    """
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x: Any, devices):
        devices = list(devices)
        replicate = jax.pmap(lambda _: x, axis_name=BRAX_PMAP_AXIS, devices=devices)
        return replicate(jnp.arange(len(devices)))

    jax.device_put_replicated = device_put_replicated


class BraxGraspEnv(Env):
    """Unbatched brax view of GraspEnv (reset_one / step_one)."""

    def __init__(self, config: EnvConfig = EnvConfig(num_envs=1), env: GraspEnv | None = None):
        self.env = env if env is not None else GraspEnv(config)

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return GraspEnv.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return float(self.env.mj_model.opt.timestep) * self.env.config.n_substeps

    def _metrics(self, s: EnvState) -> dict[str, jax.Array]:
        metrics = {k: s.metrics[k].astype(jnp.float32) for k in BRAX_METRIC_KEYS if k != "cost"}
        return {"cost": s.cost.astype(jnp.float32), **metrics}

    def restart_finished(self, pipeline_state, obs: jax.Array, done: jax.Array):
        """Batched: (pipeline_state, obs) with the scenes where `done` is set restarted from fresh
        random initial states (GraspEnv.restart_finished)."""
        data, info = pipeline_state
        data, info, obs = self.env.restart_finished(data, info, obs, done)
        return (data, info), obs

    def reset(self, rng: jax.Array) -> State:
        s = self.env.reset_one(rng)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=(s.data, s.info), obs=s.obs, reward=zero, done=zero,
                     metrics=self._metrics(s), info={})

    def step(self, state: State, action: jax.Array) -> State:
        data, info = state.pipeline_state
        zero, false = jnp.zeros((), jnp.float32), jnp.zeros((), bool)
        current = EnvState(data=data, obs=state.obs, reward=zero, cost=zero, terminated=false,
                           truncated=false, final_obs=state.obs, info=info, metrics={})
        nxt = self.env.step_one(current, action)
        # keep keys that wrappers added (brax's EvalWrapper adds "reward")
        metrics = {**state.metrics, **self._metrics(nxt)}
        return state.replace(pipeline_state=(nxt.data, nxt.info), obs=nxt.obs,
                             reward=nxt.reward.astype(jnp.float32),
                             done=nxt.terminated.astype(jnp.float32), metrics=metrics)


class FreshAutoResetWrapper(Wrapper):
    """Like brax's AutoResetWrapper, but a finished scene restarts from a newly sampled initial
    state (drawn from the scene's own key in EpisodeInfo) instead of its first one. Wraps a
    batched (VmapWrapper-ed) BraxGraspEnv."""

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            state.info.update(steps=jnp.where(state.done, jnp.zeros_like(state.info["steps"]),
                                              state.info["steps"]))
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        pipeline_state, obs = self.env.unwrapped.restart_finished(state.pipeline_state, state.obs,
                                                                  state.done)
        return state.replace(pipeline_state=pipeline_state, obs=obs)


def wrap_for_training(env: Env, episode_length: int = 100, action_repeat: int = 1,
                      randomization_fn=None) -> Wrapper:
    """brax's training wrappers (vmap, episode limit) with FreshAutoResetWrapper; pass as
    `wrap_env_fn` to brax's trainers."""
    if randomization_fn is not None:
        raise ValueError("wrap_for_training does not support randomization_fn")
    env = brax_training.VmapWrapper(env)
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat)
    return FreshAutoResetWrapper(env)
