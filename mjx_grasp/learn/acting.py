"""One rollout for every algorithm and for evaluation, as brax's acting module: a lax.scan over
an MJX env (`scan_rollout`), a loop over a host env (`HostCollector`, NumPy only), one
transition structure (`Transition`) and the episode statistics every trainer reports.

A policy is given to both as `act(obs, key) -> (action, log_prob, env_action)`: `action` is
what the learner stores (PPO: the pre-squash Gaussian sample; off-policy methods: the env
action itself), `env_action` what the env steps with.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import numpy as np

ROLLOUT_METRICS = ("success", "grasp_failed", "dropped", "collision_table", "collision_obstacle",
                   "collision_self", "collision_target", "target_knocked",
                   "constraint_violation", "diverged", "episode_done", "episode_return",
                   "episode_cost", "episode_length")
#: Extra per-step metrics an evaluation keeps (how close each episode came, when it grasped).
EVAL_METRICS = ROLLOUT_METRICS + ("distance", "orientation_error", "grasp_triggered",
                                  "target_rise")


class Transition(NamedTuple):
    """A [T, N] rollout: obs is the observation a step started from (raw, not normalised)."""

    obs: Any
    action: Any
    log_prob: Any
    reward: Any
    cost: Any
    terminated: Any
    done: Any
    final_obs: Any  # the observation that ended the step, before any auto-reset
    metrics: dict


def strip_weak(tree):
    """Strongly typed leaves: a weak-typed state would make the next jitted call retrace."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype) if hasattr(x, "dtype") else x, tree)


def episode_stats(m: dict) -> dict:
    """Per-episode means over the episodes that finished in a [T, N] batch of step metrics
    (ROLLOUT_METRICS); "episodes" is how many finished. With none finished, every per-episode
    statistic is NaN (not a made-up 0); "episode_cost_sum" is their summed cost."""
    import jax.numpy as jnp

    d = m["episode_done"]
    n = jnp.sum(d)
    per_episode = lambda total: jnp.where(n > 0, total / jnp.maximum(n, 1.0), jnp.nan)
    out = {"episodes": n,
           "episode_return": per_episode(jnp.sum(m["episode_return"] * d)),
           "episode_cost": per_episode(jnp.sum(m["episode_cost"] * d)),
           "episode_length": per_episode(jnp.sum(m["episode_length"] * d)),
           "episode_cost_sum": jnp.sum(m["episode_cost"] * d)}
    for k in ("success", "grasp_failed", "dropped", "collision_table", "collision_obstacle",
              "collision_self", "collision_target", "target_knocked", "constraint_violation"):
        out[k + "_rate"] = per_episode(jnp.sum(m[k]))
    out["diverged"] = jnp.sum(m["diverged"])
    return out


def scan_rollout(env, act: Callable, env_state, rng, num_steps: int,
                 metric_keys=ROLLOUT_METRICS):
    """`num_steps` steps of every scene of an MJX env in one lax.scan (auto-reset inside the
    env). Returns (env_state, rng, Transition of [num_steps, num_envs] arrays)."""
    import jax

    def one_step(carry, _):
        state, rng = carry
        rng, key = jax.random.split(rng)
        action, log_prob, env_action = act(state.obs, key)
        nxt = env.step(state, env_action)
        tr = Transition(obs=state.obs, action=action, log_prob=log_prob, reward=nxt.reward,
                        cost=nxt.cost, terminated=nxt.terminated, done=nxt.done,
                        final_obs=nxt.final_obs, metrics={k: nxt.metrics[k] for k in metric_keys})
        return (nxt, rng), tr

    (env_state, rng), traj = jax.lax.scan(one_step, (env_state, rng), None, length=num_steps)
    return env_state, rng, traj


class HostPolicy(NamedTuple):
    """A learner's policy as HostCollector.collect_for runs it: `act(inputs, obs, key) ->
    (action, log_prob, env_action)`, jitted; `inputs(state)` what it reads of the learner's
    state (its parameters...); `num_steps` per rollout; the metrics it keeps."""

    act: Callable
    inputs: Callable
    num_steps: int
    metric_keys: tuple = ROLLOUT_METRICS


class HostCollector:
    """[T, N] rollouts from a host env (NativeGraspEnv), for training and evaluation alike: the
    env steps in C and NumPy, the policy is any `act_step(t, obs) -> (action, log_prob,
    env_action)` (a jitted JAX policy with its t-th key, or a NumPy policy), or a learner's
    HostPolicy (collect_for)."""

    def __init__(self, env, seed: int = 0, stagger: bool = False, uniforms=None,
                 policy: HostPolicy | None = None):
        self.env = env
        self.policy = policy
        self.obs = env.reset(seed=seed, uniforms=uniforms)
        if stagger:
            env.stagger()

    def collect_for(self, state) -> tuple[Transition, Any]:
        """One rollout of the learner's HostPolicy from its `state` (whose rng it splits):
        (the transitions, the rng to carry on with)."""
        p = self.policy
        act_step, rng = jax_act_step(p.act, p.inputs(state), state.rng, p.num_steps)
        return self.collect(act_step, p.num_steps, p.metric_keys), rng

    def collect(self, act_step: Callable, num_steps: int, metric_keys=ROLLOUT_METRICS,
                observe: Callable | None = None, until_first_episodes_end: bool = False
                ) -> Transition:
        """`observe(env)`, if given, is called before each step and its outputs are stacked into
        metrics["observed"] (for example the qpos of every scene, to render an episode). With
        `until_first_episodes_end` the rollout stops, short of num_steps, at the step that ends
        the last scene's first episode (an evaluation reads nothing after it)."""
        fields = {k: [] for k in Transition._fields if k != "metrics"}
        mets = {k: [] for k in metric_keys}
        seen = []
        ended = np.zeros(len(self.obs), bool)
        for t in range(num_steps):
            if observe is not None:
                seen.append(observe(self.env))
            action, log_prob, env_action = act_step(t, self.obs)
            obs, reward, cost, terminated, truncated, info = self.env.step(np.asarray(env_action))
            for k, v in (("obs", self.obs), ("action", action), ("log_prob", log_prob),
                         ("reward", reward), ("cost", cost), ("terminated", terminated),
                         ("done", terminated | truncated), ("final_obs", info["final_obs"])):
                fields[k].append(np.asarray(v))
            for k in metric_keys:
                mets[k].append(info["metrics"][k])
            self.obs = obs
            ended |= np.asarray(terminated | truncated, bool)
            if until_first_episodes_end and ended.all():
                break
        out = {k: np.stack(v).astype(np.bool_ if k in ("terminated", "done") else np.float32)
               for k, v in fields.items()}
        metrics = {k: np.stack(v).astype(np.float32) for k, v in mets.items()}
        if observe is not None:
            metrics["observed"] = np.stack(seen)
        return Transition(**out, metrics=metrics)


def jax_act_step(act: Callable, params, rng, num_steps: int):
    """(act_step for HostCollector.collect, the rng to carry on with) from a jitted
    act(params, obs, key): the keys are split from rng as scan_rollout would not, but as the
    host loop always has (one split, then num_steps keys)."""
    import jax

    rng, key = jax.random.split(rng)
    keys = jax.random.split(key, num_steps)

    def act_step(t, obs):
        return jax.device_get(act(params, obs, keys[t]))

    return act_step, rng
