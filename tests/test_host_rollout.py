"""Training on the native backend: host rollout + the compiled update."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.config import EnvConfig
from mjx_grasp.learn.host_rollout import collector as host_collector
from mjx_grasp.envs.native_env import NativeGraspEnv
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train


@pytest.fixture(scope="module")
def setup():
    cfg = TrainConfig(num_envs=4, num_steps=8, total_env_steps=64, update_epochs=2,
                      num_minibatches=2, lambda_method="dual_ascent", lambda_update_every=1,
                      cost_limit=0.0)
    env = NativeGraspEnv(EnvConfig(num_envs=4), seed=0)
    trainer = make_train(env, cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    return cfg, env, trainer, state


def test_host_rollout_feeds_the_compiled_update(setup):
    cfg, env, trainer, state = setup
    collector = host_collector(trainer, env, seed=1)
    traj, rng = collector.collect_for(state)
    assert traj.obs.shape == (cfg.num_steps, cfg.num_envs, 12)
    assert traj.action.shape == (cfg.num_steps, cfg.num_envs, 6)
    assert np.all((traj.obs >= 0) & (traj.obs <= 1))
    update = jax.jit(trainer.update)
    new, metrics = update(state.replace(rng=rng), traj, state.env_state)
    assert int(new.env_steps) == cfg.batch_size
    # per-episode statistics are NaN in a batch where no episode finished
    assert all(np.isfinite(float(v)) for k, v in metrics.items()
               if not (k.startswith("episode_") or k.endswith("_rate")))
    changed = jax.tree.map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))),
                           state.params, new.params)
    assert all(jax.tree.leaves(changed))


def test_host_rollout_episode_cost_moves_the_multiplier(setup):
    cfg, env, trainer, state = setup
    collector = host_collector(trainer, env, seed=2)
    update = jax.jit(trainer.update)
    # Force every episode to end on the next step, so J_c is measured, and give each a cost of
    # 1 above the limit of 0 (the costs themselves come from contacts, rare in 8 steps).
    env.step_count[:] = env.config.task.episode_length - 1
    traj, rng = collector.collect_for(state)
    traj = traj._replace(metrics={**traj.metrics,
                                  "episode_cost": traj.metrics["episode_cost"] + 1.0})
    new, metrics = update(state.replace(rng=rng), traj, state.env_state)
    assert float(metrics["episodes"]) >= cfg.num_envs
    assert float(new.lagrange.value) > float(state.lagrange.value)

    # Waiting for the success gate: the same costs leave the multiplier where it was until the
    # gate has opened.
    waiting = make_train(env, dataclasses.replace(cfg, lambda_waits_for_gate=True,
                                                  cost_limit_gate=0.2))
    update = jax.jit(waiting.update)
    shut, metrics = update(state.replace(rng=rng), traj, state.env_state)
    assert float(metrics["success_estimate"]) < 0.2 and float(shut.gated_at) < 0
    assert float(shut.lagrange.value) == float(state.lagrange.value)
    opened, _ = update(state.replace(rng=rng, gated_at=jnp.zeros(())), traj, state.env_state)
    assert float(opened.lagrange.value) == pytest.approx(float(new.lagrange.value))

    # A deadline opens the gate without success once that much of the budget has gone.
    deadline = make_train(env, dataclasses.replace(cfg, lambda_waits_for_gate=True,
                                                   cost_limit_gate=0.2, gate_deadline=0.5))
    update = jax.jit(deadline.update)
    early, _ = update(state.replace(rng=rng), traj, state.env_state)
    assert float(early.gated_at) < 0 and float(early.lagrange.value) == float(state.lagrange.value)
    half = state.replace(rng=rng, iteration=jnp.asarray(cfg.num_iterations // 2,
                                                         dtype=state.iteration.dtype))
    late, metrics = update(half, traj, state.env_state)
    assert float(metrics["success_estimate"]) < 0.2 and float(late.gated_at) == 0.5
    assert float(late.lagrange.value) > float(state.lagrange.value)


def test_train_run_requires_a_jax_env(setup):
    _, _, trainer, _ = setup
    with pytest.raises(ValueError, match="JAX env"):
        trainer.train(jax.random.PRNGKey(0))


def test_log_std_cap_holds_the_exploration_noise_to_its_schedule():
    cfg = TrainConfig(num_envs=4, num_steps=8, total_env_steps=64, update_epochs=2,
                      num_minibatches=2, log_std_final=-2.0, cost_limit_anneal=1.0)
    env = NativeGraspEnv(EnvConfig(num_envs=4), seed=0)
    trainer = make_train(env, cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    collector = host_collector(trainer, env, seed=1)
    update = jax.jit(trainer.update)
    caps = []
    for _ in range(cfg.num_iterations):
        traj, rng = collector.collect_for(state)
        state, _ = update(state.replace(rng=rng), traj, state.env_state)
        caps.append(float(cfg.log_std_cap_at(int(state.iteration) / cfg.num_iterations)))
        assert np.all(np.asarray(state.params["actor"]["log_std"]) <= caps[-1] + 1e-6)
    assert caps == pytest.approx([-1.25, -2.0])
    np.testing.assert_allclose(np.asarray(state.params["actor"]["log_std"]), -2.0, atol=1e-6)

    # Following the training success rate instead: no episode of this run succeeds, so the cap
    # stays at the initial log-std.
    by_success = make_train(env, dataclasses.replace(cfg, log_std_cap_by="success",
                                                      cost_limit_gate=0.2))
    state = by_success.init(jax.random.PRNGKey(0))
    update = jax.jit(by_success.update)
    for _ in range(cfg.num_iterations):
        traj, rng = collector.collect_for(state)
        state, metrics = update(state.replace(rng=rng), traj, state.env_state)
        assert float(metrics["success_estimate"]) == 0.0
    log_std = np.asarray(state.params["actor"]["log_std"])
    assert np.all(log_std <= -0.5 + 1e-6) and np.all(log_std > -0.6)
    env.close()
    with pytest.raises(ValueError, match="log_std_final"):
        TrainConfig(log_std_final=0.5).validate()
