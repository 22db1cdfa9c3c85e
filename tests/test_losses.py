"""GAE with termination vs truncation, the clipped surrogates, and the DWL-PPO loss (Eq. 15-16)
against direct computations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.learn import losses
from mjx_grasp.learn import networks as nets_lib

GAMMA, LAM = 0.9, 0.8
CLIP = 0.2


# ---- GAE ---------------------------------------------------------------------------------------

def _gae_columns():
    """Three envs (columns) over 3 steps with the same rewards and values:
    0: no episode end; 1: terminated at t=1; 2: truncated at t=1.
    next_values[1] = 4.0 is V(final_obs) of the state that ended step 1, unlike values[2],
    the value of the freshly reset state that follows."""
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([0.5, 1.0, 1.5])
    nv_cont = np.array([1.0, 1.5, 2.0])
    nv_end = np.array([1.0, 4.0, 2.0])
    rewards = np.stack([r, r, r], 1)
    values = np.stack([v, v, v], 1)
    next_values = np.stack([nv_cont, nv_end, nv_end], 1)
    terminated = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]], bool)
    done = np.array([[0, 0, 0], [0, 1, 1], [0, 0, 0]], bool)
    return rewards, values, next_values, terminated, done


def test_gae_hand_computed_three_steps():
    rewards, values, next_values, terminated, done = _gae_columns()
    adv, ret = losses.compute_gae(jnp.asarray(rewards, jnp.float32), jnp.asarray(values, jnp.float32),
                                  jnp.asarray(next_values, jnp.float32), jnp.asarray(terminated),
                                  jnp.asarray(done), GAMMA, LAM)
    gl = GAMMA * LAM  # 0.72
    # deltas (r + gamma * V' * not_terminated - V)
    d0 = 1.0 + 0.9 * 1.0 - 0.5           # 1.4
    d1_cont = 2.0 + 0.9 * 1.5 - 1.0      # 2.35
    d1_term = 2.0 - 1.0                  # 1.0: no bootstrap after termination
    d1_trunc = 2.0 + 0.9 * 4.0 - 1.0     # 4.6: bootstrapped from V(final_obs)
    d2 = 3.0 + 0.9 * 2.0 - 1.5           # 3.3
    expected = np.array([
        [d0 + gl * (d1_cont + gl * d2), d0 + gl * d1_term, d0 + gl * d1_trunc],
        [d1_cont + gl * d2, d1_term, d1_trunc],  # the trace is cut at done
        [d2, d2, d2],
    ])
    np.testing.assert_allclose(expected[:, 0], [4.80272, 4.726, 3.3], rtol=1e-12)  # by hand
    np.testing.assert_allclose(expected[:, 1], [2.12, 1.0, 3.3], rtol=1e-12)
    np.testing.assert_allclose(expected[:, 2], [4.712, 4.6, 3.3], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(adv), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), expected + values, rtol=1e-5, atol=1e-6)


def test_gae_termination_ignores_next_value_truncation_uses_it():
    rewards, values, next_values, terminated, done = _gae_columns()
    args = lambda nv: [jnp.asarray(x, jnp.float32) for x in (rewards, values, nv)] + [
        jnp.asarray(terminated), jnp.asarray(done)]
    changed = next_values.copy()
    changed[1, 1] += 100.0  # V(final_obs) of the terminated step
    changed[1, 2] += 100.0  # V(final_obs) of the truncated step
    adv0, _ = losses.compute_gae(*args(next_values), GAMMA, LAM)
    adv1, _ = losses.compute_gae(*args(changed), GAMMA, LAM)
    np.testing.assert_allclose(adv1[:, 1], adv0[:, 1], atol=1e-6)  # terminated: no effect
    np.testing.assert_allclose(adv1[1:, 2] - adv0[1:, 2], [90.0, 0.0], rtol=1e-5)
    np.testing.assert_allclose(adv1[0, 2] - adv0[0, 2], GAMMA * LAM * 90.0, rtol=1e-5)


# ---- clipped surrogates -----------------------------------------------------------------------

# (ratio, advantage, textbook min(r A, clip(r) A), pessimistic max(r C, clip(r) C) for C = A)
SURROGATE_CASES = [
    (1.0, 1.0, 1.0, 1.0),
    (1.1, 1.0, 1.1, 1.1),     # inside the range: unclipped
    (0.9, -1.0, -0.9, -0.9),
    (1.5, 1.0, 1.2, 1.5),     # above 1 + eps, A > 0: reward clipped to 1.2
    (0.5, 1.0, 0.5, 0.8),     # below 1 - eps, A > 0: reward unclipped, cost clipped up
    (1.5, -1.0, -1.5, -1.2),  # above, A < 0: reward pessimistic -1.5, cost clipped
    (0.5, -1.0, -0.8, -0.5),  # below, A < 0: reward clipped -0.8, cost unclipped
    (1.5, 2.0, 2.4, 3.0),
    (0.6, -3.0, -2.4, -1.8),
]


@pytest.mark.parametrize("ratio,adv,reward_value,cost_value", SURROGATE_CASES)
def test_clipped_surrogates_textbook_values(ratio, adv, reward_value, cost_value):
    r, a = jnp.array([ratio]), jnp.array([adv])
    assert float(losses.clipped_surrogate(r, a, CLIP)) == pytest.approx(reward_value, rel=1e-6)
    assert float(losses.clipped_cost_surrogate(r, a, CLIP)) == pytest.approx(cost_value, rel=1e-6)


def test_clipped_surrogates_average_over_the_batch():
    r = jnp.array([c[0] for c in SURROGATE_CASES])
    a = jnp.array([c[1] for c in SURROGATE_CASES])
    assert float(losses.clipped_surrogate(r, a, CLIP)) == pytest.approx(
        np.mean([c[2] for c in SURROGATE_CASES]), rel=1e-6)
    assert float(losses.clipped_cost_surrogate(r, a, CLIP)) == pytest.approx(
        np.mean([c[3] for c in SURROGATE_CASES]), rel=1e-6)


# ---- the DWL-PPO loss -------------------------------------------------------------------------

OBS, ACT, B = 12, 6, 64


@pytest.fixture(scope="module")
def setup():
    nets = nets_lib.make_networks(OBS, ACT, (16, 16))
    params = nets_lib.init_params(nets, jax.random.PRNGKey(0), OBS)
    k = jax.random.split(jax.random.PRNGKey(1), 6)
    # A policy whose actions depend visibly on the observation (the init's out layer is tiny).
    params["actor"]["mlp"]["out"]["kernel"] = jax.random.normal(k[0], (16, ACT)) * 0.5
    obs = jax.random.uniform(k[1], (B, OBS))
    mean, log_std = nets.actor.apply({"params": params["actor"]}, obs)
    raw_action = mean + jnp.exp(log_std) * jax.random.normal(k[2], mean.shape)
    # Old log-probs from a perturbed policy, so ratios spread both inside and outside the clip.
    old_log_prob = nets_lib.gaussian_log_prob(raw_action, mean, log_std) + \
        jax.random.uniform(k[3], (B,), minval=-0.6, maxval=0.6)
    batch = {"obs": obs, "raw_action": raw_action, "log_prob": old_log_prob,
             "adv": jax.random.normal(k[4], (B,)) * 3.0 + 1.0,
             "return": jnp.zeros(B), "cost_return": jnp.zeros(B),
             "cost_adv": jax.random.exponential(k[5], (B,)) * 10.0}
    return nets, params, batch


def _log_prob(actor, actor_params, obs, u):
    """Diagonal Gaussian log-density written out, independent of networks.gaussian_log_prob."""
    mean, log_std = actor.apply({"params": actor_params}, obs)
    std = jnp.exp(log_std)
    return jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi), -1)


def _direct_objective(actor, actor_params, batch, lam, m, normalize):
    """Eq. 16 written directly: [m L_clip(A_r) - lam (1 - m) L_cost(A_c)] (/ (m + lam (1 - m)))."""
    ratio = jnp.exp(_log_prob(actor, actor_params, batch["obs"], batch["raw_action"])
                    - batch["log_prob"])
    clipped = jnp.clip(ratio, 1 - CLIP, 1 + CLIP)
    a = batch["adv"]
    a = (a - a.mean()) / (a.std() + 1e-8)
    c = batch["cost_adv"] - batch["cost_adv"].mean()
    l_clip = jnp.mean(jnp.minimum(ratio * a, clipped * a))
    l_cost = jnp.mean(jnp.maximum(ratio * c, clipped * c))
    obj = m * l_clip - lam * (1 - m) * l_cost
    return obj / (m + lam * (1 - m)) if normalize else obj


def _actor_grad(nets, params, batch, lam, m, normalize=True):
    g = jax.grad(lambda p: losses.dwl_ppo_loss(p, nets, batch, lam, m, CLIP, 0.0, 0.5,
                                               normalize, 1.0)[0])(params)
    return g["actor"]


def _assert_tree_close(a, b, rtol=1e-5, atol=1e-7):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def _flat(tree):
    return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])


def test_fixture_ratios_straddle_the_clip_range(setup):
    nets, params, batch = setup
    ratio = np.exp(np.asarray(_log_prob(nets.actor, params["actor"], batch["obs"],
                                        batch["raw_action"]) - batch["log_prob"]))
    assert np.any(ratio > 1 + CLIP) and np.any(ratio < 1 - CLIP)
    assert np.any(np.abs(ratio - 1) < CLIP)


@pytest.mark.parametrize("normalize", [True, False])
def test_lambda_zero_weight_one_is_plain_ppo(setup, normalize):
    nets, params, batch = setup
    got = _actor_grad(nets, params, batch, 0.0, 1.0, normalize)
    ppo = jax.grad(lambda ap: -_direct_objective(nets.actor, ap, batch, 0.0, 1.0, False))(
        params["actor"])
    assert np.linalg.norm(_flat(ppo)) > 1e-3  # not a vacuous comparison
    _assert_tree_close(got, ppo)
    # The cost advantage plays no part when lambda = 0.
    other = dict(batch, cost_adv=batch["cost_adv"] * -7.0 + 3.0)
    _assert_tree_close(_actor_grad(nets, params, other, 0.0, 1.0, normalize), ppo)


@pytest.mark.parametrize("lam,m,normalize", [(0.7, 0.3, True), (0.7, 0.3, False),
                                              (2.5, 0.5, True), (0.1, 0.9, False)])
def test_policy_gradient_matches_eq16(setup, lam, m, normalize):
    nets, params, batch = setup
    got = _actor_grad(nets, params, batch, lam, m, normalize)
    want = jax.grad(lambda ap: -_direct_objective(nets.actor, ap, batch, lam, m, normalize))(
        params["actor"])
    _assert_tree_close(got, want, rtol=1e-4, atol=1e-6)


def test_loss_metrics_are_the_surrogates(setup):
    nets, params, batch = setup
    loss, metrics = losses.dwl_ppo_loss(params, nets, batch, 0.0, 1.0, CLIP, 0.0, 0.5, True, 1.0)
    want = _direct_objective(nets.actor, params["actor"], batch, 0.0, 1.0, False)
    assert float(metrics["surrogate_reward"]) == pytest.approx(float(want), rel=1e-5, abs=1e-6)
    assert float(metrics["policy_loss"]) == pytest.approx(-float(want), rel=1e-5, abs=1e-6)
    assert 0.0 < float(metrics["clip_fraction"]) < 1.0
    assert np.isfinite(float(loss))


def test_cost_advantage_lowers_probability_of_costly_actions(setup):
    """With no reward signal, a descent step on the loss makes the costly action less likely,
    and the push grows with lambda."""
    nets, params, batch = setup
    cur = nets_lib.gaussian_log_prob(batch["raw_action"],
                                     *nets.actor.apply({"params": params["actor"]}, batch["obs"]))
    costly = 5
    cost_adv = jnp.zeros(B).at[costly].set(50.0)
    b = dict(batch, log_prob=cur, adv=jnp.zeros(B), cost_adv=cost_adv)  # ratio 1: inside clip
    assert np.allclose(_flat(_actor_grad(nets, params, b, 0.0, 0.5)), 0.0)  # lambda = 0: no push

    def logp_costly(ap):
        return _log_prob(nets.actor, ap, b["obs"][costly:costly + 1],
                         b["raw_action"][costly:costly + 1])[0]

    g1 = _actor_grad(nets, params, b, 1.0, 0.5, normalize=False)
    g2 = _actor_grad(nets, params, b, 2.0, 0.5, normalize=False)
    # Loss gradient aligned with grad log pi(costly): gradient descent lowers log pi(costly).
    dlogp = jax.grad(logp_costly)(params["actor"])
    assert float(np.dot(_flat(dlogp), _flat(g1))) > 0.0
    stepped = jax.tree.map(lambda p, g: p - 1e-3 * g, params["actor"], g1)
    assert float(logp_costly(stepped)) < float(logp_costly(params["actor"]))
    # Eq. 16 without normalisation: the cost term scales with lambda.
    np.testing.assert_allclose(_flat(g2), 2.0 * _flat(g1), rtol=1e-5, atol=1e-8)
    # With normalize_by_weights it is divided by m + lambda (1 - m).
    gn = _actor_grad(nets, params, b, 1.0, 0.5, normalize=True)
    np.testing.assert_allclose(_flat(gn), _flat(g1) / (0.5 + 1.0 * 0.5), rtol=1e-5, atol=1e-8)
