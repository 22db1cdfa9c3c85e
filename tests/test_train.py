"""The compiled training iteration and whole run on the MJX env (tiny batches), its algorithm
special cases, checkpoint/resume equivalence, and config validation.

MJX compiles slowly on CPU, so each jitted function is built once per session: the DWL-PPO
iteration (shared by the iteration and checkpoint tests), the PPO iteration, and the vmapped
PPO-Lagrangian run. Trainer states are made by calling `trainer.init` eagerly over the session's
jitted env reset (conftest.reset_fn), which is the same function as env.reset, compiled once.
"""

from __future__ import annotations

import dataclasses
import glob
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.runs import checkpoint
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

NUM_ENVS = 2  # the session env of conftest.py (make_train refuses any other)

# num_envs matches the session env; batch 4, 2 minibatches of 2, 2 epochs, 2 iterations.
BASE = dict(num_envs=NUM_ENVS, num_steps=2, update_epochs=2, num_minibatches=2,
            total_env_steps=2 * NUM_ENVS * 2, hidden=(16, 16), normalize_obs=True,
            # the episodes _ending_episodes ends have paid a cost of 1 above this limit, so a
            # multiplier that is stepped on them must rise
            cost_limit=0.0, lambda_method="dual_ascent", lambda_lr=0.05, lambda_init=0.001,
            lambda_update_every=2)  # batch 4 -> 2 multiplier steps per iteration
DWL = TrainConfig(algorithm="dwl_ppo", m0=0.2, mf=0.8, **BASE)
PPO = TrainConfig(algorithm="ppo", **BASE)
PPO_LAG = TrainConfig(algorithm="ppo_lag", **BASE)

METRIC_KEYS = {
    "episodes", "episode_return", "episode_cost", "episode_length", "success_rate",
    "grasp_failed_rate", "dropped_rate", "collision_table_rate", "collision_obstacle_rate",
    "collision_self_rate",
    "collision_target_rate", "target_knocked_rate", "constraint_violation_rate", "diverged",
    "policy_loss", "value_loss", "cost_value_loss", "surrogate_reward", "surrogate_cost",
    "entropy", "approx_kl", "clip_fraction", "lambda", "weight", "cost_estimate", "step_reward",
    "step_cost", "env_steps", "learning_rate", "cost_limit", "success_estimate",
}


class _SharedResetEnv:
    """The session env with `reset` replaced by its session-jitted twin."""

    def __init__(self, env, reset_fn):
        self._env = env
        self.reset = reset_fn

    def __getattr__(self, name):
        return getattr(self._env, name)


def _ending_episodes(state, env):
    """The state with every scene one step before the time limit, having paid a cost of 1 so
    far, so the first rollout step ends (truncates) all episodes, each with a cost above the
    limit of 0, and the multiplier is stepped in that iteration."""
    info = state.env_state.info
    last = env.config.task.episode_length - 1
    return state.replace(env_state=state.env_state.replace(
        info=info.replace(step=jnp.full_like(info.step, last),
                          episode_cost=jnp.ones_like(info.episode_cost))))


@pytest.fixture(scope="session")
def shared_env(env, reset_fn):
    return _SharedResetEnv(env, reset_fn)


@pytest.fixture(scope="session")
def dwl_trainer(shared_env):
    return make_train(shared_env, DWL)


@pytest.fixture(scope="session")
def dwl_iteration(dwl_trainer):
    return jax.jit(dwl_trainer.iteration)


@pytest.fixture(scope="session")
def dwl_initial(dwl_trainer, env):
    return _ending_episodes(dwl_trainer.init(jax.random.PRNGKey(0)), env)


@pytest.fixture(scope="session")
def dwl_run(dwl_iteration, dwl_initial):
    """Two uninterrupted iterations from dwl_initial: [(state_k, metrics_k)] for k = 1, 2."""
    s1, m1 = dwl_iteration(dwl_initial)
    s2, m2 = dwl_iteration(s1)
    return [(s1, m1), (s2, m2)]


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _assert_trees_close(a, b, **kw):
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **kw)


# ---- one iteration ----------------------------------------------------------------------------

PER_EPISODE = {"episode_return", "episode_cost", "episode_length"} | {
    k for k in METRIC_KEYS if k.endswith("_rate") and k != "learning_rate"}


def test_iteration_metrics_finite_with_documented_keys(dwl_run, dwl_initial):
    for k, (state, metrics) in enumerate(dwl_run, start=1):
        assert set(metrics) == METRIC_KEYS
        finished = float(metrics["episodes"]) > 0
        for name, v in metrics.items():
            assert np.shape(v) == (), name
            if name in PER_EPISODE and not finished:
                assert np.isnan(float(v)), name  # undefined, never a made-up 0
            else:
                assert np.isfinite(float(v)), name
        assert int(state.iteration) == k
        assert int(metrics["env_steps"]) == int(state.env_steps) == k * DWL.batch_size
    assert int(dwl_initial.env_steps) == 0


def test_iteration_updates_params_normalizer_and_env(dwl_run, dwl_initial):
    s1, m1 = dwl_run[0]
    before, after = _np(dwl_initial.params), _np(s1.params)
    for group in ("actor", "reward_critic", "cost_critic"):
        diff = max(np.max(np.abs(a - b)) for a, b in
                   zip(jax.tree.leaves(before[group]), jax.tree.leaves(after[group])))
        assert diff > 0, group
    assert float(s1.normalizer.count) == pytest.approx(1e-4 + DWL.batch_size)
    assert not np.array_equal(np.asarray(s1.rng), np.asarray(dwl_initial.rng))
    # Every episode ended on the first step: all scenes were reset, their step counters restart.
    assert float(m1["episodes"]) == NUM_ENVS
    np.testing.assert_array_equal(np.asarray(s1.env_state.info.step), 1)


def test_dwl_multiplier_and_weight_follow_eq12_and_eq14(dwl_run):
    (s1, m1), (s2, m2) = dwl_run
    # Episodes ended in iteration 1: J_c is their mean cost, and lambda takes 2 dual-ascent
    # steps from lambda_init on it.
    assert float(m1["cost_estimate"]) == pytest.approx(float(m1["episode_cost"]))
    gap = float(m1["cost_estimate"]) - DWL.cost_limit
    assert gap > 0
    expected = max(0.0, DWL.lambda_init + DWL.lambda_steps_per_iteration * DWL.lambda_lr * gap)
    assert float(m1["lambda"]) == pytest.approx(expected, rel=1e-5)
    assert float(s1.lagrange.value) == pytest.approx(expected, rel=1e-5)
    assert float(m2["lambda"]) >= float(m1["lambda"])
    # m(t) at progress 0 and 1/2.
    assert float(m1["weight"]) == pytest.approx(DWL.m0)
    assert float(m2["weight"]) == pytest.approx(DWL.m0 + 0.5 * (DWL.mf - DWL.m0))


def test_ppo_keeps_lambda_zero_and_weight_one(shared_env, env):
    trainer = make_train(shared_env, PPO)
    state = _ending_episodes(trainer.init(jax.random.PRNGKey(1)), env)
    assert float(state.lagrange.value) == 0.0
    new_state, metrics = jax.jit(trainer.iteration)(state)
    # The episodes ended with J_c above the limit, yet PPO never steps the multiplier.
    assert float(metrics["episodes"]) == NUM_ENVS
    assert float(metrics["cost_estimate"]) > PPO.cost_limit
    assert float(metrics["lambda"]) == 0.0 and float(new_state.lagrange.value) == 0.0
    assert float(metrics["weight"]) == 1.0
    assert int(new_state.env_steps) == PPO.batch_size
    assert all(np.isfinite(float(v)) for v in metrics.values())


# ---- the whole run, vmapped over seeds --------------------------------------------------------

def test_vmapped_run_two_seeds_ppo_lag(shared_env):
    trainer = make_train(shared_env, PPO_LAG)
    assert PPO_LAG.num_iterations == 2
    final, metrics = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.PRNGKey(5), 2))
    assert final.env_steps.shape == (2,)
    np.testing.assert_array_equal(np.asarray(final.env_steps), 2 * PPO_LAG.batch_size)
    np.testing.assert_array_equal(np.asarray(final.iteration), 2)
    finished = np.asarray(metrics["episodes"]) > 0
    for name, v in metrics.items():
        assert v.shape == (2, 2), name  # (seed, iteration)
        v = np.asarray(v)
        if name in PER_EPISODE:
            np.testing.assert_array_equal(np.isfinite(v), finished, err_msg=name)
        else:
            assert np.all(np.isfinite(v)), name
    np.testing.assert_array_equal(np.asarray(metrics["env_steps"]),
                                  [[4, 8], [4, 8]])
    np.testing.assert_allclose(np.asarray(metrics["weight"]), 0.5)  # PPO-Lagrangian: m = 0.5
    assert np.all(np.asarray(metrics["lambda"]) >= 0.0)
    # The two seeds trained different networks.
    for group in ("actor", "reward_critic", "cost_critic"):
        leaves = jax.tree.leaves(final.params[group])
        assert all(x.shape[0] == 2 for x in leaves)
        assert max(float(jnp.max(jnp.abs(x[0] - x[1]))) for x in leaves) > 1e-3, group


# ---- checkpoints ------------------------------------------------------------------------------

def test_resume_from_checkpoint_equals_uninterrupted_run(tmp_path, dwl_trainer, dwl_iteration,
                                                         dwl_run):
    (s1, _), (s2, m2) = dwl_run
    ckpt = tmp_path / "ckpt"
    checkpoint.save(ckpt, 1, s1, meta={"config": dataclasses.asdict(DWL)})
    assert checkpoint.latest_step(ckpt) == 1
    assert checkpoint.read_meta(ckpt)["config"]["algorithm"] == "dwl_ppo"

    fresh = dwl_trainer.init(jax.random.PRNGKey(123))  # a different seed: nothing carries over
    step, restored = checkpoint.restore(ckpt, fresh)
    assert step == 1
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(s1)):
        assert a.dtype == b.dtype and a.shape == b.shape
    _assert_trees_close(restored, s1, rtol=0, atol=0)
    # orbax hands back device-committed arrays, which jit caches apart from the uncommitted
    # ones of the reference run: plain copies keep the session's one compiled iteration.
    restored = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), restored)

    r2, m2_resumed = dwl_iteration(restored)
    _assert_trees_close(r2.params, s2.params, rtol=1e-6, atol=1e-7)
    _assert_trees_close(r2.opt_state, s2.opt_state, rtol=1e-6, atol=1e-7)
    _assert_trees_close(r2.lagrange, s2.lagrange, rtol=1e-6, atol=1e-7)
    _assert_trees_close(r2.normalizer, s2.normalizer, rtol=1e-6, atol=1e-7)
    _assert_trees_close(r2.env_state.obs, s2.env_state.obs, rtol=1e-6, atol=1e-7)
    assert set(m2_resumed) == set(m2)
    for k in m2:
        np.testing.assert_allclose(float(m2_resumed[k]), float(m2[k]), rtol=1e-6, atol=1e-7,
                                   err_msg=k)


def test_restore_missing_directory_raises(tmp_path, dwl_initial):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint directory"):
        checkpoint.restore(tmp_path / "does_not_exist", dwl_initial)


def test_restore_empty_directory_raises(tmp_path, dwl_initial):
    (tmp_path / "empty").mkdir()
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint found"):
        checkpoint.restore(tmp_path / "empty", dwl_initial)


def _step_files(directory, step):
    files = [p for p in glob.glob(os.path.join(directory, str(step), "**"), recursive=True)
             if os.path.isfile(p)]
    assert files
    return files


@pytest.mark.parametrize("damage", ["truncate_data", "overwrite_metadata"])
def test_restore_corrupt_checkpoint_raises(tmp_path, dwl_initial, damage):
    ckpt = tmp_path / "ckpt"
    checkpoint.save(ckpt, 3, dwl_initial)
    if damage == "truncate_data":
        # The largest file of the step folder holds array data: cut it in half.
        path = max(_step_files(ckpt, 3), key=os.path.getsize)
        data = open(path, "rb").read()
        open(path, "wb").write(data[: len(data) // 2])
    else:
        (path,) = [p for p in _step_files(ckpt, 3) if os.path.basename(p) == "_METADATA"]
        open(path, "wb").write(b"\x00 not metadata \x00" * 8)
    with pytest.raises(checkpoint.CheckpointError, match=r"no intact checkpoint .*3: .*(truncated|garbled|corrupt)"):
        checkpoint.restore(ckpt, dwl_initial)


def test_restore_into_other_architecture_raises(tmp_path, shared_env, dwl_initial):
    ckpt = tmp_path / "ckpt"
    checkpoint.save(ckpt, 1, dwl_initial)
    other = make_train(shared_env, dataclasses.replace(DWL, hidden=(8,))).init(
        jax.random.PRNGKey(0))
    with pytest.raises(checkpoint.CheckpointError, match="does not match this run's state"):
        checkpoint.restore(ckpt, other)


# ---- configuration ----------------------------------------------------------------------------

@pytest.mark.parametrize("overrides,field", [
    (dict(algorithm="trpo"), "algorithm"),
    (dict(lambda_method="newton"), "lambda_method"),
    (dict(num_envs=0), "num_envs"),
    (dict(num_steps=-1), "num_steps"),
    (dict(update_epochs=0), "update_epochs"),
    (dict(num_envs=3, num_steps=1, num_minibatches=2), "num_minibatches"),
    (dict(pid_gains=(0.1, 0.01)), "pid_gains"),
    (dict(pid_gains=(0.1, -0.01, 0.0)), "pid_gains"),
])
def test_config_validation_names_the_field(env, overrides, field):
    cfg = dataclasses.replace(DWL, **overrides)
    with pytest.raises(ValueError, match=field):
        cfg.validate()
    with pytest.raises(ValueError, match=field):
        make_train(env, cfg)


def test_make_train_refuses_env_with_other_num_envs(env):
    with pytest.raises(ValueError, match="num_envs"):
        make_train(env, dataclasses.replace(DWL, num_envs=NUM_ENVS * 2))


def test_algorithm_weights():
    assert PPO.weights() == (1.0, 1.0)
    assert PPO_LAG.weights() == (0.5, 0.5)
    assert DWL.weights() == (0.2, 0.8)
    assert DWL.batch_size == 4 and DWL.sgd_batch == 2 and DWL.minibatches == 2
    assert DWL.num_iterations == 2
