"""DWL-PPO (and its special cases PPO and PPO-Lagrangian) as compiled JAX functions.

`make_train(env, config)` returns a `Trainer` whose `iteration(state)` is one whole training
iteration (rollout with auto-reset, reward and cost GAE, epochs over shuffled minibatches,
multiplier and weight update, metrics) with no host round-trip, and whose `train(rng)` is the
whole run as one `lax.scan` over iterations, jit-able and vmap-able over seeds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_grasp import lagrange
from mjx_grasp import losses
from mjx_grasp import networks as nets_lib

ALGORITHMS = ("dwl_ppo", "ppo_lag", "ppo")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    algorithm: str = "dwl_ppo"
    num_envs: int = 2048
    num_steps: int = 32  # rollout length per env and iteration
    total_env_steps: int = 20_000_000
    update_epochs: int = 4
    num_minibatches: int = 8
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.0
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    normalize_obs: bool = True
    value_scale: float = 100.0
    cost_limit: float = 25.0  # d_max, cost per episode
    lambda_init: float = 0.001
    lambda_lr: float = 0.035
    lambda_method: str = "adam"
    pid_gains: tuple[float, float, float] = (0.1, 0.01, 0.01)  # Kp, Ki, Kd (lambda_method "pid")
    # The paper steps lambda once per 20,000 env steps; an iteration of B steps takes
    # max(1, round(B / lambda_update_every)) multiplier steps, so the multiplier moves at the
    # paper's rate per env step whatever the batch.
    lambda_update_every: int = 20_000
    m0: float = 0.2  # Eq. 14, m(0): more weight on the constraint early
    mf: float = 0.8  # m(T)
    normalize_by_weights: bool = True
    seed: int = 0

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_iterations(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.batch_size))

    @property
    def lambda_steps_per_iteration(self) -> int:
        return max(1, round(self.batch_size / self.lambda_update_every))

    @property
    def lambda_update_period(self) -> int:
        """Iterations between multiplier updates (> 1 when a batch is under 20,000 steps)."""
        return max(1, round(self.lambda_update_every / self.batch_size))

    def validate(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; choose one of {ALGORITHMS}")
        if self.lambda_method not in lagrange.METHODS:
            raise ValueError(f"unknown lambda_method {self.lambda_method!r}; "
                             f"choose one of {lagrange.METHODS}")
        if len(self.pid_gains) != 3 or min(self.pid_gains) < 0:
            raise ValueError(f"pid_gains must be three non-negative numbers (Kp, Ki, Kd), got "
                             f"{self.pid_gains!r}")
        for name in ("num_envs", "num_steps", "total_env_steps", "update_epochs", "num_minibatches"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.batch_size % self.num_minibatches:
            raise ValueError(f"num_envs * num_steps = {self.batch_size} is not divisible by "
                             f"num_minibatches = {self.num_minibatches}")

    def weights(self) -> tuple[float, float]:
        """(m0, mf) after the algorithm's special case: PPO m = 1, PPO-Lagrangian m = 0.5."""
        if self.algorithm == "ppo":
            return 1.0, 1.0
        if self.algorithm == "ppo_lag":
            return 0.5, 0.5
        return self.m0, self.mf


PRESETS: dict[str, dict[str, Any]] = {
    # Table 1 of the paper: 20,000 steps per update, minibatch 64, 40 update iterations.
    "paper": dict(num_steps=10, update_epochs=40, learning_rate=3e-4, entropy_coef=0.0,
                  clip=0.2, gamma=0.99, gae_lambda=0.95, cost_limit=25.0, lambda_init=0.001,
                  lambda_lr=0.035, lambda_method="adam", normalize_obs=False),
    # Thousands of envs: short rollouts, few large minibatches.
    "gpu": dict(num_steps=32, update_epochs=4, num_minibatches=8, normalize_obs=True),
    # A CPU machine with the native MuJoCo backend: 64 envs, minutes on 2 cores.
    "cpu": dict(num_envs=64, num_steps=32, update_epochs=4, num_minibatches=4,
                total_env_steps=2_000_000),
}


def preset(name: str, **overrides) -> TrainConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(PRESETS)}")
    fields = dict(PRESETS[name])
    fields.update({k: v for k, v in overrides.items() if v is not None})
    if name == "paper":
        # 20,000 steps per update and minibatches of about 64, whatever the number of envs.
        num_envs = fields.get("num_envs", TrainConfig.num_envs)
        fields["num_steps"] = max(1, round(20_000 / num_envs))
        batch = num_envs * fields["num_steps"]
        mb = max(1, batch // 64)
        while batch % mb:
            mb -= 1
        fields["num_minibatches"] = mb
    return TrainConfig(**fields)


@struct.dataclass
class TrainState:
    params: dict
    opt_state: Any
    normalizer: nets_lib.NormalizerState
    lagrange: lagrange.LagrangeState
    env_state: Any
    rng: jax.Array
    iteration: jax.Array
    env_steps: jax.Array
    cost_estimate: jax.Array  # J_c used by the last multiplier step


ROLLOUT_METRICS = ("success", "grasp_failed", "collision_table", "collision_obstacle",
                   "collision_self", "collision_target", "target_knocked",
                   "constraint_violation", "diverged", "episode_done", "episode_return",
                   "episode_cost", "episode_length")


def strip_weak(tree):
    """Strongly typed leaves: a weak-typed state would make the next jitted call retrace."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype) if hasattr(x, "dtype") else x, tree)


def episode_stats(m: dict) -> dict:
    """Per-episode means over the episodes that finished in a [T, N] batch of step metrics
    (ROLLOUT_METRICS); "episodes" is how many finished."""
    d = m["episode_done"]
    n = jnp.sum(d)
    safe = jnp.maximum(n, 1.0)
    out = {"episodes": n,
           "episode_return": jnp.sum(m["episode_return"] * d) / safe,
           "episode_cost": jnp.sum(m["episode_cost"] * d) / safe,
           "episode_length": jnp.sum(m["episode_length"] * d) / safe}
    for k in ("success", "grasp_failed", "collision_table", "collision_obstacle",
              "collision_self", "collision_target", "target_knocked", "constraint_violation"):
        out[k + "_rate"] = jnp.sum(m[k]) / safe
    out["diverged"] = jnp.sum(m["diverged"])
    return out


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: TrainConfig
    env: Any
    nets: nets_lib.Networks
    optimizer: optax.GradientTransformation
    init: Callable
    iteration: Callable  # fused MJX rollout + update, one compiled function
    rollout: Callable  # state -> (env_state, rng, traj): the MJX rollout alone
    update: Callable  # (state, traj, env_state) -> (state, metrics), for host rollouts
    act: Callable  # (params, normalizer, obs, key) -> (u, log_prob, action)
    train: Callable
    policy: Callable  # (params, normalizer, obs) -> deterministic action


def make_train(env, config: TrainConfig) -> Trainer:
    config.validate()
    if env.config.num_envs != config.num_envs:
        raise ValueError(f"env has num_envs={env.config.num_envs} but the trainer expects "
                         f"{config.num_envs}")
    cfg = config
    # A JAX env is stepped inside the compiled iteration; any other (the native MuJoCo
    # backend) is stepped on the host and fed to `update`.
    fused = bool(getattr(env, "jax_native", False))
    nets = nets_lib.make_networks(env.observation_size, env.action_size, cfg.hidden)
    m0, mf = cfg.weights()
    use_lambda = cfg.algorithm != "ppo"

    def group_tx():
        return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                           optax.adam(cfg.learning_rate))

    optimizer = optax.multi_transform(
        {k: group_tx() for k in ("actor", "reward_critic", "cost_critic")},
        lambda p: {k: jax.tree.map(lambda _: k, v) for k, v in p.items()})

    def value(params_key, params, obs):
        return getattr(nets, params_key).apply({"params": params[params_key]}, obs) * cfg.value_scale

    def init(rng) -> TrainState:
        rng, k_net, k_env = jax.random.split(rng, 3)
        params = nets_lib.init_params(nets, k_net, env.observation_size)
        lam0 = cfg.lambda_init if use_lambda else 0.0
        state = TrainState(
            params=params, opt_state=optimizer.init(params),
            normalizer=nets_lib.normalizer_init(env.observation_size),
            lagrange=lagrange.init(lam0),
            env_state=env.reset(k_env) if fused else jnp.zeros(()), rng=rng,
            iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            cost_estimate=jnp.zeros(()))
        return strip_weak(state)

    def rollout(state: TrainState):
        def one_step(carry, _):
            env_state, rng = carry
            rng, key = jax.random.split(rng)
            obs = nets_lib.normalize(state.normalizer, env_state.obs, cfg.normalize_obs)
            mean, log_std = nets.actor.apply({"params": state.params["actor"]}, obs)
            u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
            log_prob = nets_lib.gaussian_log_prob(u, mean, log_std)
            nxt = env.step(env_state, jnp.tanh(u))
            tr = {
                "raw_obs": env_state.obs, "raw_action": u, "log_prob": log_prob,
                "reward": nxt.reward, "cost": nxt.cost, "terminated": nxt.terminated,
                "done": nxt.done, "final_obs": nxt.final_obs,
                "metrics": {k: nxt.metrics[k] for k in ROLLOUT_METRICS},
            }
            return (nxt, rng), tr

        (env_state, rng), traj = jax.lax.scan(one_step, (state.env_state, state.rng), None,
                                              length=cfg.num_steps)
        return env_state, rng, traj

    def act(params, normalizer, obs, key):
        """Samples (pre-squash action u, its log-probability, action tanh(u))."""
        obs = nets_lib.normalize(normalizer, obs, cfg.normalize_obs)
        mean, log_std = nets.actor.apply({"params": params["actor"]}, obs)
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return u, nets_lib.gaussian_log_prob(u, mean, log_std), jnp.tanh(u)

    def iteration(state: TrainState):
        env_state, rng, traj = rollout(state)
        return update(state.replace(rng=rng), traj, env_state)

    def update(state: TrainState, traj: dict, env_state):
        """Everything after the rollout: GAE, epochs, multiplier, weight, normaliser, metrics.

        traj holds [num_steps, num_envs] arrays (raw_obs, raw_action, log_prob, reward, cost,
        terminated, done, final_obs, metrics); a host-side rollout can feed it too.
        """
        rng = state.rng
        params = state.params
        obs = nets_lib.normalize(state.normalizer, traj["raw_obs"], cfg.normalize_obs)
        final_obs = nets_lib.normalize(state.normalizer, traj["final_obs"], cfg.normalize_obs)
        v_r = value("reward_critic", params, obs)
        v_r_next = value("reward_critic", params, final_obs)
        v_c = value("cost_critic", params, obs)
        v_c_next = value("cost_critic", params, final_obs)
        adv, ret = losses.compute_gae(traj["reward"], v_r, v_r_next, traj["terminated"],
                                      traj["done"], cfg.gamma, cfg.gae_lambda)
        cost_adv, cost_ret = losses.compute_gae(traj["cost"], v_c, v_c_next, traj["terminated"],
                                                traj["done"], cfg.gamma, cfg.gae_lambda)
        stats = episode_stats(traj["metrics"])
        n_done = stats["episodes"]

        # Multiplier step (Eq. 12) on J_c, the mean cost of the episodes finished in this batch.
        cost_estimate = jnp.where(n_done > 0, stats["episode_cost"], state.cost_estimate)
        lam_state = state.lagrange
        if use_lambda:
            stepped = jax.lax.fori_loop(
                0, cfg.lambda_steps_per_iteration,
                lambda _, s: lagrange.update(s, cost_estimate, cfg.cost_limit, cfg.lambda_lr,
                                             cfg.lambda_method, cfg.pid_gains), lam_state)
            due = (n_done > 0) & (state.iteration % cfg.lambda_update_period == 0)
            lam_state = jax.tree.map(lambda a, b: jnp.where(due, a, b), stepped, lam_state)
        progress = state.iteration.astype(jnp.float32) / cfg.num_iterations
        weight = lagrange.dynamic_weight(progress, m0, mf)

        batch = {"obs": obs, "raw_action": traj["raw_action"],
                 "log_prob": traj["log_prob"], "adv": adv, "return": ret,
                 "cost_adv": cost_adv, "cost_return": cost_ret}
        batch = jax.tree.map(lambda x: x.reshape((cfg.batch_size,) + x.shape[2:]), batch)

        def sgd_step(carry, minibatch):
            params, opt_state = carry
            grads, metrics = jax.grad(losses.dwl_ppo_loss, has_aux=True)(
                params, nets, minibatch, lam_state.value, weight, cfg.clip, cfg.entropy_coef,
                cfg.value_coef, cfg.normalize_by_weights, cfg.value_scale)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), metrics

        def epoch(carry, key):
            perm = jax.random.permutation(key, cfg.batch_size)
            shuffled = jax.tree.map(
                lambda x: x[perm].reshape((cfg.num_minibatches, cfg.minibatch_size) + x.shape[1:]),
                batch)
            return jax.lax.scan(sgd_step, carry, shuffled)

        rng, key = jax.random.split(rng)
        (params, opt_state), loss_metrics = jax.lax.scan(
            epoch, (params, state.opt_state), jax.random.split(key, cfg.update_epochs))

        normalizer = state.normalizer
        if cfg.normalize_obs:
            normalizer = nets_lib.normalizer_update(normalizer, traj["raw_obs"])
        new_state = state.replace(
            params=params, opt_state=opt_state, normalizer=normalizer, lagrange=lam_state,
            env_state=env_state, rng=rng, iteration=state.iteration + 1,
            env_steps=state.env_steps + cfg.batch_size, cost_estimate=cost_estimate)
        metrics = {**stats, **jax.tree.map(jnp.mean, loss_metrics),
                   "lambda": lam_state.value, "weight": weight, "cost_estimate": cost_estimate,
                   "step_reward": jnp.mean(traj["reward"]), "step_cost": jnp.mean(traj["cost"]),
                   "env_steps": new_state.env_steps}
        return new_state, metrics

    def train(rng):
        if not fused:
            raise ValueError("train(rng) needs a JAX env; use host_rollout.train_host for this env")
        state = init(rng)
        return jax.lax.scan(lambda s, _: iteration(s), state, None, length=cfg.num_iterations)

    def policy(params, normalizer, obs):
        obs = nets_lib.normalize(normalizer, obs, cfg.normalize_obs)
        return nets_lib.deterministic_action(nets, params["actor"], obs)

    return Trainer(config=cfg, env=env, nets=nets, optimizer=optimizer, init=init,
                   iteration=iteration, rollout=rollout, update=update, act=act, train=train, policy=policy)
