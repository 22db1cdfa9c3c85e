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

from mjx_grasp.learn import lagrange
from mjx_grasp.learn import losses
from mjx_grasp.learn import networks as nets_lib
from mjx_grasp.learn.acting import (ROLLOUT_METRICS, Transition, episode_stats,  # noqa: F401
                              scan_rollout, strip_weak)
from mjx_grasp.learn.train_config import MEAN_POLICY_METRICS, TrainConfig, lambda_steps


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
    cost_sum: jax.Array  # decayed sums over finished episodes behind J_c (cost_window)
    cost_count: jax.Array
    success_sum: jax.Array  # the same for successes (cost_limit_gate)
    gated_at: jax.Array  # progress at which the success gate opened; -1 while shut
    lr_scale: jax.Array  # step-size factor of lr_schedule "kl" / "linear"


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


KL_LR_FACTOR = 1.5
KL_LR_RANGE = (1e-5, 1e-2)  # absolute step sizes the "kl" schedule keeps within


def make_train(env, config: TrainConfig) -> Trainer:
    config.validate()
    if env.config.num_envs != config.num_envs:
        raise ValueError(f"env has num_envs={env.config.num_envs} but the trainer expects "
                         f"{config.num_envs}")
    cfg = config
    # A JAX env is stepped inside the compiled iteration; any other (the native MuJoCo
    # backend) is stepped on the host and fed to `update`.
    fused = bool(getattr(env, "jax_native", False))
    nets = nets_lib.make_networks(env.observation_size, env.action_size, cfg.hidden, cfg.state_std)
    m0, mf = cfg.weights()
    use_lambda = cfg.algorithm != "ppo"

    def group_tx():
        return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                           optax.adam(cfg.learning_rate))

    optimizer = optax.multi_transform(
        {k: group_tx() for k in ("actor", "reward_critic", "cost_critic")},
        lambda p: {k: jax.tree.map(lambda _: k, v) for k, v in p.items()})

    def adapt_lr_scale(lr_scale, kl):
        lr_scale = jnp.where(kl > 2.0 * cfg.desired_kl, lr_scale / KL_LR_FACTOR,
                             jnp.where(kl < 0.5 * cfg.desired_kl, lr_scale * KL_LR_FACTOR, lr_scale))
        lo, hi = (r / cfg.learning_rate for r in KL_LR_RANGE)
        return jnp.clip(lr_scale, lo, hi).astype(jnp.float32)

    cost_decay = math.exp(-cfg.batch_size / cfg.cost_window) if cfg.cost_window else 0.0

    def cost_average(state: TrainState, stats: dict):
        """(cost_sum, cost_count, J_c): finished episodes' costs, older ones down-weighted by
        exp(-env steps / cost_window); J_c keeps its last value while no episode has finished."""
        n = stats["episodes"]
        cost_sum = cost_decay * state.cost_sum + stats["episode_cost_sum"]
        cost_count = cost_decay * state.cost_count + n
        estimate = jnp.where(cost_count > 0, cost_sum / jnp.maximum(cost_count, 1e-8),
                             state.cost_estimate)
        return cost_sum, cost_count, estimate

    def value(params_key, params, obs):
        return getattr(nets, params_key).apply({"params": params[params_key]}, obs) * cfg.value_scale

    def reset_env(key):
        if not cfg.stagger_episodes:
            return env.reset(key)
        k_reset, k_clock = jax.random.split(key)
        return env.stagger(env.reset(k_reset), k_clock)

    def init(rng) -> TrainState:
        rng, k_net, k_env = jax.random.split(rng, 3)
        params = nets_lib.init_params(nets, k_net, env.observation_size)
        lam0 = cfg.lambda_init if use_lambda else 0.0
        state = TrainState(
            params=params, opt_state=optimizer.init(params),
            normalizer=nets_lib.normalizer_init(env.observation_size),
            lagrange=lagrange.init(lam0),
            env_state=reset_env(k_env) if fused else jnp.zeros(()), rng=rng,
            iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            cost_estimate=jnp.zeros(()), cost_sum=jnp.zeros(()), cost_count=jnp.zeros(()),
            success_sum=jnp.zeros(()), gated_at=-jnp.ones(()),
            lr_scale=jnp.ones(()))
        return strip_weak(state)

    def act(params, normalizer, obs, key):
        """Samples (pre-squash action u, its log-probability, action tanh(u))."""
        obs = nets_lib.normalize(normalizer, obs, cfg.normalize_obs)
        mean, log_std = nets.actor.apply({"params": params["actor"]}, obs)
        noise = jax.random.normal(key, mean.shape)
        if cfg.mean_policy_envs:
            noise = noise * (jnp.arange(mean.shape[-2]) < cfg.train_envs)[:, None]
        u = mean + jnp.exp(log_std) * noise
        return u, nets_lib.gaussian_log_prob(u, mean, log_std), jnp.tanh(u)

    def rollout(state: TrainState):
        return scan_rollout(env, lambda obs, key: act(state.params, state.normalizer, obs, key),
                            state.env_state, state.rng, cfg.num_steps)

    def iteration(state: TrainState):
        env_state, rng, traj = rollout(state)
        return update(state.replace(rng=rng), traj, env_state)

    def update(state: TrainState, traj: Transition, env_state):
        """Everything after the rollout: GAE, epochs, multiplier, weight, normaliser, metrics.

        traj is a [num_steps, num_envs] acting.Transition (action: the pre-squash sample u),
        from scan_rollout or a host collector.
        """
        rng = state.rng
        params = state.params
        obs = nets_lib.normalize(state.normalizer, traj.obs, cfg.normalize_obs)
        final_obs = nets_lib.normalize(state.normalizer, traj.final_obs, cfg.normalize_obs)
        v_r = value("reward_critic", params, obs)
        v_r_next = value("reward_critic", params, final_obs)
        v_c = value("cost_critic", params, obs)
        v_c_next = value("cost_critic", params, final_obs)
        adv, ret = losses.compute_gae(traj.reward, v_r, v_r_next, traj.terminated, traj.done,
                                      cfg.gamma, cfg.gae_lambda)
        cost_adv, cost_ret = losses.compute_gae(traj.cost, v_c, v_c_next, traj.terminated,
                                                traj.done, cfg.gamma, cfg.gae_lambda)
        n_train = cfg.train_envs
        stats = episode_stats(jax.tree.map(lambda x: x[:, :n_train], traj.metrics))
        judged = stats
        if cfg.mean_policy_envs:
            judged = episode_stats(jax.tree.map(lambda x: x[:, n_train:], traj.metrics))
        cost_sum, cost_count, cost_estimate = cost_average(state, judged)
        success_sum = (cost_decay * state.success_sum
                       + jnp.nan_to_num(judged["success_rate"]) * judged["episodes"])
        success_estimate = success_sum / jnp.maximum(cost_count, 1e-8)
        lam_state = state.lagrange
        progress = jnp.minimum(state.iteration.astype(jnp.float32) / cfg.schedule_iterations, 1.0)
        opens = (success_estimate >= cfg.cost_limit_gate) & (cost_count > 0)
        if cfg.gate_deadline is not None:
            opens = opens | (progress >= cfg.gate_deadline)
        gated_at = jnp.where((state.gated_at < 0) & opens, progress, state.gated_at)
        cost_limit = cfg.cost_limit_at(progress, gated_at)
        if use_lambda:
            n_steps = lambda_steps(state.env_steps, cfg.batch_size, cfg.lambda_update_every)
            stepped = jax.lax.fori_loop(
                0, n_steps,
                lambda _, s: lagrange.update(s, cost_estimate, cost_limit, cfg.lambda_lr,
                                             cfg.lambda_method, cfg.pid_gains), lam_state)
            steps_now = cost_count > 0
            if cfg.lambda_waits_for_gate:
                steps_now = steps_now & (gated_at >= 0)
            lam_state = jax.tree.map(lambda a, b: jnp.where(steps_now, a, b), stepped, lam_state)
        weight = lagrange.dynamic_weight(progress, m0, mf)

        batch = {"obs": obs, "raw_action": traj.action,
                 "log_prob": traj.log_prob, "adv": adv, "return": ret,
                 "cost_adv": cost_adv, "cost_return": cost_ret}
        batch = jax.tree.map(lambda x: x[:, :n_train].reshape((cfg.train_batch_size,) + x.shape[2:]),
                             batch)
        n_mb, mb_size = cfg.minibatches, cfg.sgd_batch
        lr_scale = state.lr_scale
        if cfg.lr_schedule == "linear":
            lr_scale = jnp.maximum(1.0 - progress, 0.0).astype(jnp.float32)

        def sgd_step(carry, minibatch):
            params, opt_state, lr_scale = carry
            grads, metrics = jax.grad(losses.dwl_ppo_loss, has_aux=True)(
                params, nets, minibatch, lam_state.value, weight, cfg.clip, cfg.entropy_coef,
                cfg.value_coef, cfg.normalize_by_weights, cfg.value_scale,
                cfg.cost_advantage == "standardize")
            updates, opt_state = optimizer.update(grads, opt_state, params)
            updates = jax.tree.map(lambda u: u * lr_scale, updates)
            params = optax.apply_updates(params, updates)
            if cfg.lr_schedule == "kl":
                lr_scale = adapt_lr_scale(lr_scale, metrics["approx_kl"])
            return (params, opt_state, lr_scale), metrics

        def epoch(carry, key):
            # A fresh permutation each epoch; a remainder past n_mb * mb_size waits for the next.
            perm = jax.random.permutation(key, cfg.train_batch_size)[:n_mb * mb_size]
            shuffled = jax.tree.map(
                lambda x: x[perm].reshape((n_mb, mb_size) + x.shape[1:]), batch)
            return jax.lax.scan(sgd_step, carry, shuffled)

        rng, key = jax.random.split(rng)
        (params, opt_state, lr_scale), loss_metrics = jax.lax.scan(
            epoch, (params, state.opt_state, lr_scale), jax.random.split(key, cfg.update_epochs))

        if cfg.log_std_final is not None:
            cap = cfg.log_std_cap_at(jnp.minimum((state.iteration + 1).astype(jnp.float32)
                                                 / cfg.schedule_iterations, 1.0),
                                     gated_at, success_estimate)
            actor = dict(params["actor"])
            actor["log_std"] = jnp.minimum(actor["log_std"], cap).astype(actor["log_std"].dtype)
            params = {**params, "actor": actor}
        normalizer = state.normalizer
        if cfg.normalize_obs:
            normalizer = nets_lib.normalizer_update(normalizer, traj.obs)
        new_state = state.replace(
            params=params, opt_state=opt_state, normalizer=normalizer, lagrange=lam_state,
            env_state=env_state, rng=rng, iteration=state.iteration + 1,
            env_steps=state.env_steps + cfg.batch_size, cost_estimate=cost_estimate,
            cost_sum=cost_sum, cost_count=cost_count, success_sum=success_sum,
            gated_at=gated_at.astype(jnp.float32), lr_scale=lr_scale)
        stats.pop("episode_cost_sum")
        if cfg.mean_policy_envs:
            stats.update({"mean_policy_" + k: judged[k] for k in MEAN_POLICY_METRICS})
        metrics = {**stats, **jax.tree.map(jnp.mean, loss_metrics),
                   "lambda": lam_state.value, "weight": weight, "cost_estimate": cost_estimate,
                   "cost_limit": jnp.asarray(cost_limit, jnp.float32),
                   "success_estimate": success_estimate,
                   "learning_rate": cfg.learning_rate * lr_scale,
                   "step_reward": jnp.mean(traj.reward), "step_cost": jnp.mean(traj.cost),
                   "env_steps": new_state.env_steps}
        return new_state, metrics

    def train(rng):
        if not fused:
            raise ValueError("train(rng) needs a JAX env; a host env (the native backend) trains "
                             "through host_rollout.collector and update, as assembly.assemble does")
        state = init(rng)
        return jax.lax.scan(lambda s, _: iteration(s), state, None, length=cfg.num_iterations)

    def policy(params, normalizer, obs):
        obs = nets_lib.normalize(normalizer, obs, cfg.normalize_obs)
        return nets_lib.deterministic_action(nets, params["actor"], obs)

    return Trainer(config=cfg, env=env, nets=nets, optimizer=optimizer, init=init,
                   iteration=iteration, rollout=rollout, update=update, act=act, train=train, policy=policy)
