"""TD3, DDPG and SAC on one off-policy core: device replay buffer, twin critics, Polyak targets.

`make_offpolicy(env, config)` returns an `OffPolicy` of pure functions. `update(state,
transitions)` inserts a [num_steps, num_envs] batch into the replay buffer and runs
`grad_steps` gradient steps in one `lax.scan`; `iteration(state)` (JAX env only) rolls the env
out for `num_steps` steps first, so a whole iteration is one compiled function.
`collector` feeds `update` from a host env (mjx_grasp.envs.native_env.NativeGraspEnv).

The cost is not used for learning (the paper's plain baselines train on the reward, which
already holds R_danger); per-episode cost metrics are recorded as in mjx_grasp.learn.train.

Defaults: [64, 64] hidden layers, as the PPO family's networks (the paper gives no sizes for its
baselines; [256, 256], the TD3 and SAC papers' size, is 5-7x slower per gradient step on a
CPU), Adam 3e-4, batch 256, 0.25 gradient steps per env step,
gamma 0.99, tau 0.005, rewards times 0.01 inside the critic targets (returns run from about
-1000 to +1000; scaled, Q stays near [-10, 10]), 10,000 uniform random env steps before
learning. The actor's hidden layers use tanh, so the exported policy is
tanh(MLP(obs)) as mjx_grasp.evaluate.numpy_policy runs it; the critics use ReLU.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_grasp.learn import acting
from mjx_grasp.learn.offpolicy_parts import (DeterministicActor, GaussianActor, QNetwork, ReplayBuffer,
                                    buffer_init, buffer_insert, buffer_sample, critic_target,
                                    polyak, smoothed_target_action, tanh_gaussian_sample)
from mjx_grasp.learn.train import ROLLOUT_METRICS, episode_stats, strip_weak

ALGORITHMS = ("td3", "ddpg", "sac")
EPISODE_METRICS = ROLLOUT_METRICS


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig:
    algorithm: str = "td3"
    num_envs: int = 16
    num_steps: int = 16  # env steps per env between updates
    total_env_steps: int = 2_000_000
    buffer_size: int = 1_000_000
    batch_size: int = 256
    grad_steps_per_env_step: float = 0.25  # gradient steps per collected transition
    learning_starts: int = 10_000  # uniform random actions, no updates, until this many steps
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    hidden: tuple[int, ...] = (64, 64)
    reward_scale: float = 0.01
    exploration_noise: float = 0.1  # TD3 / DDPG: Gaussian std added to the action
    policy_noise: float = 0.2  # TD3 target policy smoothing
    noise_clip: float = 0.5
    policy_delay: int = 2  # TD3: critic steps per actor and target step
    init_alpha: float = 1.0  # SAC entropy temperature at the start (then tuned)
    target_entropy: float | None = None  # SAC; None: -action_size
    seed: int = 0

    @property
    def batch_transitions(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def grad_steps(self) -> int:
        return max(1, round(self.batch_transitions * self.grad_steps_per_env_step))

    @property
    def num_iterations(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.batch_transitions))

    @property
    def num_critics(self) -> int:
        return 1 if self.algorithm == "ddpg" else 2

    def validate(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; choose one of {ALGORITHMS}")
        for name in ("num_envs", "num_steps", "total_env_steps", "buffer_size", "batch_size",
                     "policy_delay"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.learning_starts, int) or self.learning_starts < 0:
            raise ValueError(f"learning_starts must be a non-negative integer, got "
                             f"{self.learning_starts!r}")
        if self.buffer_size < self.batch_transitions:
            raise ValueError(f"buffer_size {self.buffer_size} is smaller than one iteration's "
                             f"transitions ({self.batch_transitions})")
        if not self.grad_steps_per_env_step > 0:
            raise ValueError("grad_steps_per_env_step must be positive")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")


@struct.dataclass
class OffPolicyState:
    params: dict  # actor, critic (stacked over critics), SAC: log_alpha
    target_params: dict  # critic, TD3 / DDPG: actor
    opt_state: dict
    buffer: ReplayBuffer
    env_state: Any
    rng: jax.Array
    iteration: jax.Array
    env_steps: jax.Array
    grad_steps: jax.Array


@dataclasses.dataclass(frozen=True)
class OffPolicy:
    config: OffPolicyConfig
    env: Any
    actor: nn.Module
    critic: nn.Module
    init: Callable  # rng -> state
    update: Callable  # (state, transitions) -> (state, metrics)
    iteration: Callable  # state -> (state, metrics); JAX env only
    train: Callable  # rng -> (state, metrics per iteration); JAX env only
    act: Callable  # (params, obs, key, explore) -> action in [-1, 1]
    explore_action: Callable  # (params, obs, key, env_steps) -> action, uniform during warm-up
    policy: Callable  # (params, obs) -> deterministic action in [-1, 1]
    q_values: Callable  # (critic_params, obs, action) -> [critics, B]


def make_offpolicy(env, config: OffPolicyConfig) -> OffPolicy:
    config.validate()
    if env.config.num_envs != config.num_envs:
        raise ValueError(f"env has num_envs={env.config.num_envs} but the config expects "
                         f"{config.num_envs}")
    cfg = config
    algo = cfg.algorithm
    fused = bool(getattr(env, "jax_native", False))
    obs_size, act_size = env.observation_size, env.action_size
    hidden = tuple(cfg.hidden)
    actor = GaussianActor(act_size, hidden) if algo == "sac" else DeterministicActor(act_size, hidden)
    critic = QNetwork(hidden)
    target_entropy = -float(act_size) if cfg.target_entropy is None else cfg.target_entropy
    optimizers = {"actor": optax.adam(cfg.actor_lr), "critic": optax.adam(cfg.critic_lr)}
    if algo == "sac":
        optimizers["log_alpha"] = optax.adam(cfg.alpha_lr)

    def q_values(critic_params, obs, action):
        return jax.vmap(lambda p: critic.apply({"params": p}, obs, action))(critic_params)

    def actor_out(actor_params, obs):
        return actor.apply({"params": actor_params}, obs)

    def policy(params, obs):
        out = actor_out(params["actor"], obs)
        return jnp.tanh(out[0] if algo == "sac" else out)

    def act(params, obs, key, explore: bool = True):
        if not explore:
            return policy(params, obs)
        if algo == "sac":
            mean, log_std = actor_out(params["actor"], obs)
            return tanh_gaussian_sample(key, mean, log_std)[0]
        a = policy(params, obs)
        return jnp.clip(a + cfg.exploration_noise * jax.random.normal(key, a.shape), -1.0, 1.0)

    def explore_action(params, obs, key, env_steps):
        k_act, k_rand = jax.random.split(key)
        uniform = jax.random.uniform(k_rand, obs.shape[:-1] + (act_size,), minval=-1.0, maxval=1.0)
        return jnp.where(env_steps < cfg.learning_starts, uniform, act(params, obs, k_act, True))

    def init(rng) -> OffPolicyState:
        rng, k_actor, k_critic, k_env = jax.random.split(rng, 4)
        obs0, act0 = jnp.zeros((1, obs_size)), jnp.zeros((1, act_size))
        params = {
            "actor": actor.init(k_actor, obs0)["params"],
            "critic": jax.vmap(lambda k: critic.init(k, obs0, act0)["params"])(
                jax.random.split(k_critic, cfg.num_critics)),
        }
        if algo == "sac":
            params["log_alpha"] = jnp.asarray(math.log(cfg.init_alpha), jnp.float32)
        target = {"critic": params["critic"]}
        if algo != "sac":
            target["actor"] = params["actor"]
        example = {"obs": jnp.zeros(obs_size), "action": jnp.zeros(act_size),
                   "reward": jnp.zeros(()), "next_obs": jnp.zeros(obs_size),
                   "terminated": jnp.zeros(())}
        state = OffPolicyState(
            params=params, target_params=target,
            opt_state={k: tx.init(params[k]) for k, tx in optimizers.items()},
            buffer=buffer_init(cfg.buffer_size, example),
            env_state=env.reset(k_env) if fused else jnp.zeros(()), rng=rng,
            iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32))
        return strip_weak(state)

    def apply_grads(name, params, opt_state, grads):
        updates, new_opt = optimizers[name].update(grads, opt_state[name], params[name])
        return ({**params, name: optax.apply_updates(params[name], updates)},
                {**opt_state, name: new_opt})

    def critic_loss(critic_params, batch, y):
        q = q_values(critic_params, batch["obs"], batch["action"])
        loss = jnp.sum(jnp.mean((q - y[None]) ** 2, axis=1))  # summed over the critics
        return loss, jnp.mean(q)

    def actor_loss(actor_params, critic_params, log_alpha, batch, key):
        if algo == "sac":
            mean, log_std = actor_out(actor_params, batch["obs"])
            a, log_prob = tanh_gaussian_sample(key, mean, log_std)
            q = jnp.min(q_values(critic_params, batch["obs"], a), axis=0)
            return jnp.mean(jnp.exp(log_alpha) * log_prob - q), log_prob
        a = jnp.tanh(actor_out(actor_params, batch["obs"]))
        q = q_values(critic_params, batch["obs"], a)[0]  # TD3: Q_1 only
        return -jnp.mean(q), jnp.zeros(a.shape[:1])

    def next_target(params, target, batch, key):
        """(critic target y, entropy of the next action for metrics)."""
        next_obs = batch["next_obs"]
        if algo == "sac":
            mean, log_std = actor_out(params["actor"], next_obs)
            a_next, logp_next = tanh_gaussian_sample(key, mean, log_std)
            bonus = -jnp.exp(params["log_alpha"]) * logp_next
        else:
            a_next = jnp.tanh(actor_out(target["actor"], next_obs))
            if algo == "td3":
                a_next = smoothed_target_action(a_next, key, cfg.policy_noise, cfg.noise_clip)
            bonus = 0.0
        next_q = q_values(target["critic"], next_obs, a_next)
        return jax.lax.stop_gradient(critic_target(batch["reward"], batch["terminated"], next_q,
                                                   cfg.gamma, cfg.reward_scale, bonus))

    def sgd_step(buffer, carry, key):
        params, target, opt_state, step = carry
        k_sample, k_target, k_actor = jax.random.split(key, 3)
        batch = buffer_sample(buffer, k_sample, cfg.batch_size)
        y = next_target(params, target, batch, k_target)
        (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            params["critic"], batch, y)
        params, opt_state = apply_grads("critic", params, opt_state, grads)

        def actor_and_targets(args):
            params, target, opt_state = args
            log_alpha = params.get("log_alpha", jnp.zeros(()))
            (a_loss, log_prob), grads = jax.value_and_grad(actor_loss, has_aux=True)(
                params["actor"], params["critic"], log_alpha, batch, k_actor)
            params, opt_state = apply_grads("actor", params, opt_state, grads)
            if algo == "sac":
                entropy_gap = jax.lax.stop_gradient(jnp.mean(log_prob) + target_entropy)
                params, opt_state = apply_grads("log_alpha", params, opt_state, -entropy_gap)
                target = {"critic": polyak(target["critic"], params["critic"], cfg.tau)}
            else:
                target = polyak(target, {"actor": params["actor"], "critic": params["critic"]},
                                cfg.tau)
            return (params, target, opt_state), a_loss

        if algo == "td3":
            (params, target, opt_state), a_loss = jax.lax.cond(
                step % cfg.policy_delay == 0, actor_and_targets,
                lambda args: (args, jnp.zeros(())), (params, target, opt_state))
            actor_updated = (step % cfg.policy_delay == 0).astype(jnp.float32)
        else:
            (params, target, opt_state), a_loss = actor_and_targets((params, target, opt_state))
            actor_updated = jnp.ones(())
        metrics = {"critic_loss": c_loss, "q_mean": q_mean, "target_mean": jnp.mean(y),
                   "actor_loss": a_loss * actor_updated, "actor_updated": actor_updated}
        return (params, target, opt_state, step + 1), metrics

    loss_keys = ("critic_loss", "q_mean", "target_mean", "actor_loss")

    def update(state: OffPolicyState, transitions: dict):
        """Inserts [num_steps, num_envs] transitions (obs, action, reward, cost, terminated, done,
        final_obs, metrics), then `grad_steps` gradient steps once learning has started."""
        flat = {"obs": transitions["obs"], "action": transitions["action"],
                "reward": transitions["reward"], "next_obs": transitions["final_obs"],
                "terminated": transitions["terminated"]}
        flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), flat)
        buffer = buffer_insert(state.buffer, flat)
        env_steps = state.env_steps + cfg.batch_transitions
        rng, key = jax.random.split(state.rng)
        carry = (state.params, state.target_params, state.opt_state, state.grad_steps)

        def learn(carry):
            carry, m = jax.lax.scan(lambda c, k: sgd_step(buffer, c, k), carry,
                                    jax.random.split(key, cfg.grad_steps))
            out = {k: jnp.mean(m[k]) for k in loss_keys}
            out["actor_loss"] = jnp.sum(m["actor_loss"]) / jnp.maximum(jnp.sum(m["actor_updated"]), 1)
            return carry, out

        def skip(carry):
            return carry, {k: jnp.zeros(()) for k in loss_keys}

        ready = (env_steps >= cfg.learning_starts) & (buffer.size >= cfg.batch_size)
        (params, target, opt_state, grad_steps), loss_metrics = jax.lax.cond(ready, learn, skip, carry)
        new_state = state.replace(params=params, target_params=target, opt_state=opt_state,
                                  buffer=buffer, rng=rng, iteration=state.iteration + 1,
                                  env_steps=env_steps, grad_steps=grad_steps)
        metrics = {**episode_stats(transitions["metrics"]), **loss_metrics,
                   "lambda": jnp.zeros(()), "weight": jnp.ones(()),
                   "alpha": jnp.exp(params["log_alpha"]) if algo == "sac" else jnp.zeros(()),
                   "step_reward": jnp.mean(transitions["reward"]),
                   "step_cost": jnp.mean(transitions["cost"]),
                   "buffer_size": buffer.size.astype(jnp.float32),
                   "grad_steps": grad_steps.astype(jnp.float32), "env_steps": env_steps}
        return new_state, metrics

    def rollout(state: OffPolicyState):
        def one_step(carry, _):
            env_state, rng = carry
            rng, key = jax.random.split(rng)
            action = explore_action(state.params, env_state.obs, key, state.env_steps)
            nxt = env.step(env_state, action)
            tr = {"obs": env_state.obs, "action": action, "reward": nxt.reward, "cost": nxt.cost,
                  "terminated": nxt.terminated, "done": nxt.done, "final_obs": nxt.final_obs,
                  "metrics": {k: nxt.metrics[k] for k in EPISODE_METRICS}}
            return (nxt, rng), tr

        (env_state, rng), traj = jax.lax.scan(one_step, (state.env_state, state.rng), None,
                                              length=cfg.num_steps)
        return env_state, rng, traj

    def iteration(state: OffPolicyState):
        if not fused:
            raise ValueError("iteration(state) needs a JAX env; use collector and update")
        env_state, rng, traj = rollout(state)
        return update(state.replace(env_state=env_state, rng=rng), traj)

    def train(rng):
        state = init(rng)
        return jax.lax.scan(lambda s, _: iteration(s), state, None, length=cfg.num_iterations)

    return OffPolicy(config=cfg, env=env, actor=actor, critic=critic, init=init, update=update,
                     iteration=iteration, train=train, act=act, explore_action=explore_action,
                     policy=policy, q_values=q_values)


def collector(algo: OffPolicy, env, seed: int = 0) -> acting.HostCollector:
    """The collector of [num_steps, num_envs] transitions from host env `env` with the jitted
    exploration policy (acting.HostCollector.collect_for; `host_batch` makes its rollout the
    update's input)."""
    def act(params_and_steps, obs, key):
        params, env_steps = params_and_steps
        action = algo.explore_action(params, obs, key, env_steps)
        return action, jnp.zeros(action.shape[:-1]), action

    policy = acting.HostPolicy(jax.jit(act), lambda state: (state.params, state.env_steps),
                               algo.config.num_steps, EPISODE_METRICS)
    return acting.HostCollector(env, seed=seed, policy=policy)


def host_batch(traj: acting.Transition) -> dict:
    """A host rollout as `update` takes it: no log-probabilities off-policy."""
    batch = traj._asdict()
    batch.pop("log_prob")
    return batch


def export_params(algo: OffPolicy, params: dict) -> dict:
    """Actor parameters in networks.Actor's layout for mjx_grasp.runs.export.export_policy: the
    deterministic mean head and a zero log_std."""
    mlp = dict(params["actor"]["mlp"])
    act_size = algo.env.action_size
    if algo.config.algorithm == "sac":
        out = mlp["out"]
        mlp["out"] = {"kernel": out["kernel"][:, :act_size], "bias": out["bias"][:act_size]}
    return {"mlp": mlp, "log_std": jnp.zeros(act_size)}
