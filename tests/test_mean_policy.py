"""--mean-policy-fraction: the last scenes act with the mean action, their episodes alone give
J_c and the success gate, and no update trains on their samples. A stand-in env (no physics):
Trainer.update takes any [T, N] rollout, as from a host collector."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.learn.acting import ROLLOUT_METRICS, Transition
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

N, T, OBS, ACT = 8, 4, 5, 3


def _trainer(fraction: float):
    env = SimpleNamespace(jax_native=False, observation_size=OBS, action_size=ACT,
                          config=SimpleNamespace(num_envs=N))
    cfg = TrainConfig(num_envs=N, num_steps=T, total_env_steps=N * T * 10, minibatch_size=8,
                      mean_policy_fraction=fraction, lambda_update_every=N * T)
    return make_train(env, cfg)


def _rollout(seed: int = 0, mean_envs: int = 2):
    """Every episode ends at the last step: the sampling scenes' in a collision (cost 100), the
    mean-action scenes' in a success (cost 0). Obs, actions and rewards are random."""
    rng = np.random.default_rng(seed)
    sampled = np.arange(N) < N - mean_envs
    done = np.zeros((T, N), np.float32)
    done[-1] = 1.0
    metrics = {k: np.zeros((T, N), np.float32) for k in ROLLOUT_METRICS}
    metrics["episode_done"] = done
    metrics["episode_cost"] = done * np.where(sampled, 100.0, 0.0)
    metrics["constraint_violation"] = done * sampled
    metrics["success"] = done * ~sampled
    metrics["episode_length"] = done * 100.0
    f = lambda *shape: rng.normal(size=shape).astype(np.float32)
    traj = Transition(obs=f(T, N, OBS), action=f(T, N, ACT), log_prob=f(T, N), reward=f(T, N),
                      cost=np.zeros((T, N), np.float32), terminated=done, done=done,
                      final_obs=f(T, N, OBS), metrics=metrics)
    return jax.tree.map(jnp.asarray, traj)


def test_the_last_scenes_act_with_the_mean_action_and_the_others_sample():
    trainer = _trainer(0.25)
    state = trainer.init(jax.random.PRNGKey(0))
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(N, OBS)), jnp.float32)
    u, _, _ = trainer.act(state.params, state.normalizer, obs, jax.random.PRNGKey(2))
    mean = trainer.policy(state.params, state.normalizer, obs)
    assert np.allclose(np.tanh(np.asarray(u[-2:])), np.asarray(mean[-2:]), atol=1e-6)
    assert not np.allclose(np.tanh(np.asarray(u[:-2])), np.asarray(mean[:-2]), atol=1e-3)


def test_multiplier_and_gate_read_the_mean_action_episodes_and_the_log_keeps_both():
    trainer = _trainer(0.25)
    state = trainer.init(jax.random.PRNGKey(0))
    _, m = trainer.update(state, _rollout(), state.env_state)
    assert float(m["cost_estimate"]) == 0.0
    assert float(m["success_estimate"]) == 1.0
    assert float(m["episode_cost"]) == 100.0 and float(m["episodes"]) == 6
    assert float(m["mean_policy_success_rate"]) == 1.0 and float(m["mean_policy_episodes"]) == 2

    plain = _trainer(0.0)
    _, m0 = plain.update(plain.init(jax.random.PRNGKey(0)), _rollout(), state.env_state)
    assert float(m0["cost_estimate"]) == pytest.approx(75.0)
    assert "mean_policy_success_rate" not in m0


def test_no_update_trains_on_the_mean_action_scenes_samples():
    trainer = _trainer(0.25)
    state = trainer.init(jax.random.PRNGKey(0))
    a, b = _rollout(seed=0), _rollout(seed=1)
    # b: a's rollout with other obs, actions and rewards in the two mean-action scenes only.
    mixed = jax.tree.map(lambda x, y: x.at[:, :-2].set(y[:, :-2]) if x.ndim >= 2 else x, b, a)
    new_a, _ = trainer.update(state, a, state.env_state)
    new_mixed, _ = trainer.update(state, mixed, state.env_state)
    for x, y in zip(jax.tree.leaves(new_a.params), jax.tree.leaves(new_mixed.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    new_b, _ = trainer.update(state, b, state.env_state)
    assert not all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
                   zip(jax.tree.leaves(new_a.params), jax.tree.leaves(new_b.params)))


@pytest.mark.parametrize("fraction", [-0.1, 1.0, 0.99])
def test_a_fraction_leaving_no_sampling_scene_is_refused(fraction):
    cfg = TrainConfig(num_envs=N, num_steps=T, minibatch_size=8, mean_policy_fraction=fraction)
    with pytest.raises(ValueError, match="mean_policy_fraction"):
        cfg.validate()


def test_progress_line_shows_the_mean_action_scenes_rates_when_there_are_some():
    from mjx_grasp.runs.loop import progress_line

    trainer = _trainer(0.25)
    state = trainer.init(jax.random.PRNGKey(0))
    _, m = trainer.update(state, _rollout(), state.env_state)
    m = {k: float(v) for k, v in m.items()}
    assert "mean 1.00/0.00" in progress_line({**m, "steps_per_s": 1.0}, "")
    plain = _trainer(0.0)
    _, m0 = plain.update(plain.init(jax.random.PRNGKey(0)), _rollout(), state.env_state)
    assert " mean " not in progress_line({**{k: float(v) for k, v in m0.items()},
                                          "steps_per_s": 1.0}, "")
