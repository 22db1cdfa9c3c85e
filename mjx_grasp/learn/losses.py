"""GAE for reward and cost, the clipped surrogates, and the DWL-PPO loss (Eq. 15-16)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_grasp.learn import networks as nets_lib


def compute_gae(rewards, values, next_values, terminated, done, gamma: float, lam: float):
    """Generalised advantage estimation over a [T, N] rollout.

    next_values[t] is V(s_{t+1}) of the observation that ended step t (before any auto-reset),
    so a truncated episode is bootstrapped from its last state and a terminated one from 0;
    `done` (terminated or truncated) cuts the trace between episodes.
    """
    not_term = 1.0 - terminated.astype(jnp.float32)
    not_done = 1.0 - done.astype(jnp.float32)
    deltas = rewards + gamma * not_term * next_values - values

    def backward(gae, x):
        delta, nd = x
        gae = delta + gamma * lam * nd * gae
        return gae, gae

    _, adv = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, not_done), reverse=True)
    return adv, adv + values


def clipped_surrogate(ratio, adv, clip: float):
    """Eq. 15, to be maximised."""
    return jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv))


def clipped_cost_surrogate(ratio, cost_adv, clip: float):
    """The pessimistic clipped bound on the cost advantage, to be minimised."""
    return jnp.mean(jnp.maximum(ratio * cost_adv, jnp.clip(ratio, 1 - clip, 1 + clip) * cost_adv))


def dwl_ppo_loss(params, nets: nets_lib.Networks, batch: dict, lagrange_multiplier, weight,
                 clip: float, entropy_coef: float, value_coef: float, normalize_by_weights: bool,
                 value_scale: float = 1.0, standardize_cost: bool = False):
    """Eq. 16: maximise m L_clip(A_r) - lambda (1 - m) L_cost(A_c), plus both critics' MSE.

    With normalize_by_weights the policy term is divided by m + lambda (1 - m), which keeps the
    step size independent of lambda (OmniSafe divides by 1 + lambda, the m = 0.5 case).
    Critics predict values divided by value_scale (returns here reach ~1000), and their MSE is
    taken in those units. The reward advantage is standardised per minibatch; the cost
    advantage is centred, and also scaled to unit std with standardize_cost. Returns
    (loss, metrics).
    """
    mean, log_std = nets.actor.apply({"params": params["actor"]}, batch["obs"])
    log_prob = nets_lib.gaussian_log_prob(batch["raw_action"], mean, log_std)
    log_ratio = log_prob - batch["log_prob"]
    ratio = jnp.exp(log_ratio)

    adv = batch["adv"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    cost_adv = batch["cost_adv"] - batch["cost_adv"].mean()
    if standardize_cost:
        cost_adv = cost_adv / (cost_adv.std() + 1e-8)

    lam = jax.lax.stop_gradient(lagrange_multiplier)
    m = jax.lax.stop_gradient(weight)
    surrogate_r = clipped_surrogate(ratio, adv, clip)
    surrogate_c = clipped_cost_surrogate(ratio, cost_adv, clip)
    objective = m * surrogate_r - lam * (1.0 - m) * surrogate_c
    if normalize_by_weights:
        objective = objective / (m + lam * (1.0 - m))
    entropy = jnp.mean(nets_lib.gaussian_entropy(log_std))
    policy_loss = -objective - entropy_coef * entropy

    v_r = nets.reward_critic.apply({"params": params["reward_critic"]}, batch["obs"])
    v_c = nets.cost_critic.apply({"params": params["cost_critic"]}, batch["obs"])
    value_loss = jnp.mean((v_r - batch["return"] / value_scale) ** 2)
    cost_value_loss = jnp.mean((v_c - batch["cost_return"] / value_scale) ** 2)
    loss = policy_loss + value_coef * (value_loss + cost_value_loss)
    metrics = {
        "policy_loss": policy_loss, "value_loss": value_loss, "cost_value_loss": cost_value_loss,
        "surrogate_reward": surrogate_r, "surrogate_cost": surrogate_c, "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clip).astype(jnp.float32)),
    }
    return loss, metrics
