"""policy.npz export: the NumPy policy reproduces the trainer's JAX policy, imports no JAX, and
rejects malformed files. No MJX: the trainer is built over a stub env (make_train only reads its
sizes), the networks come from networks.make_networks / init_params."""

from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.runs import export
from mjx_grasp.learn import networks as nets_lib
from mjx_grasp.evaluate.numpy_policy import FORMAT_VERSION, NumpyPolicy, PolicyFileError
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

ROOT = Path(__file__).resolve().parent.parent
OBS, ACT = 12, 6
HIDDEN = (32, 24, 16)  # three layers of different widths: order and chaining matter


class _StubEnv:
    observation_size = OBS
    action_size = ACT

    def __init__(self, num_envs):
        self.config = types.SimpleNamespace(num_envs=num_envs)


def _trainer(normalize_obs, state_std=False):
    cfg = TrainConfig(num_envs=2, num_steps=2, num_minibatches=1, hidden=HIDDEN,
                      normalize_obs=normalize_obs, state_std=state_std)
    return make_train(_StubEnv(2), cfg)


def _random_actor(nets, seed):
    """Actor params with every leaf re-drawn, so actions fill (-1, 1) and depend on all inputs
    (the init's out layer is scaled by 0.01, which would make any comparison trivially pass)."""
    params = nets_lib.init_params(nets, jax.random.PRNGKey(seed), OBS)
    leaves, treedef = jax.tree.flatten(params["actor"])
    keys = jax.random.split(jax.random.PRNGKey(seed + 100), len(leaves))
    leaves = [jax.random.normal(k, x.shape) * (1.0 / np.sqrt(x.shape[0]) if x.ndim == 2 else 0.3)
              for k, x in zip(keys, leaves)]
    params["actor"] = jax.tree.unflatten(treedef, leaves)
    return params


def _normalizer():
    rng = np.random.default_rng(3)
    mean = rng.uniform(0.2, 0.8, OBS)
    var = rng.uniform(0.005, 0.5, OBS)
    var[0] = 1e-4  # a nearly constant input: (obs - mean) / std hits the +-10 clip
    return nets_lib.NormalizerState(mean=jnp.asarray(mean, jnp.float32),
                                    var=jnp.asarray(var, jnp.float32), count=jnp.array(5000.0))


@pytest.fixture(scope="module")
def observations():
    return np.random.default_rng(7).uniform(0.0, 1.0, (256, OBS)).astype(np.float32)


@pytest.mark.parametrize("normalize_obs", [True, False])
def test_numpy_policy_matches_jax_policy(tmp_path, observations, normalize_obs):
    trainer = _trainer(normalize_obs)
    params = _random_actor(trainer.nets, seed=int(normalize_obs))
    normalizer = _normalizer()
    path = tmp_path / "policy.npz"
    export.export_policy(path, params["actor"], normalizer, normalize_obs, trainer.config)
    assert sorted(os.listdir(tmp_path)) == ["policy.npz"]  # no temporary file left behind

    policy = NumpyPolicy.load(path)
    assert policy.observation_size == OBS and policy.action_size == ACT
    assert policy.normalize_obs is normalize_obs
    assert policy.config["algorithm"] == "dwl_ppo" and tuple(policy.config["hidden"]) == HIDDEN

    got = policy(observations)
    want = np.asarray(trainer.policy(params, normalizer, jnp.asarray(observations)))
    direct = np.asarray(nets_lib.deterministic_action(
        trainer.nets, params["actor"],
        nets_lib.normalize(normalizer, jnp.asarray(observations), normalize_obs)))
    np.testing.assert_allclose(want, direct, atol=1e-6)
    assert got.shape == (256, ACT) and np.all(np.abs(got) <= 1.0)
    assert np.std(got) > 0.2  # actions spread over (-1, 1): the comparison is not trivial
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    # A single observation gives the same action as its row of the batch.
    np.testing.assert_allclose(policy(observations[5]), got[5], atol=1e-12)


def test_state_std_actor_exports_its_mean_head(tmp_path, observations):
    """A state_std actor's noise depends on the observation; its export keeps the mean head
    alone and acts as the trainer's deterministic policy does."""
    trainer = _trainer(True, state_std=True)
    params = _random_actor(trainer.nets, seed=4)
    assert "log_std" not in params["actor"]
    _, log_std = trainer.nets.actor.apply({"params": params["actor"]}, jnp.asarray(observations))
    assert log_std.shape == (256, ACT) and float(jnp.std(log_std, axis=0).min()) > 0.01
    normalizer = _normalizer()
    path = tmp_path / "policy.npz"
    export.export_policy(path, params["actor"], normalizer, True, trainer.config)
    policy = NumpyPolicy.load(path)
    assert policy.action_size == ACT
    want = np.asarray(trainer.policy(params, normalizer, jnp.asarray(observations)))
    np.testing.assert_allclose(policy(observations), want, atol=1e-5, rtol=0)
    with np.load(path) as f:
        bias = np.asarray(params["actor"]["mlp"]["out"]["bias"])[ACT:]
        np.testing.assert_allclose(f["log_std"], nets_lib.INIT_LOG_STD + bias, rtol=1e-6)


def test_state_std_rejects_the_log_std_cap():
    with pytest.raises(ValueError, match="state_std"):
        TrainConfig(state_std=True, log_std_final=-2.0).validate()


def test_normalisation_flag_changes_the_actions(tmp_path, observations):
    """The exported normaliser is applied only when normalize_obs is set."""
    trainer = _trainer(True)
    params = _random_actor(trainer.nets, seed=0)
    for flag in (True, False):
        export.export_policy(tmp_path / f"{flag}.npz", params["actor"], _normalizer(), flag, {})
    on, off = NumpyPolicy.load(tmp_path / "True.npz"), NumpyPolicy.load(tmp_path / "False.npz")
    assert np.max(np.abs(on(observations) - off(observations))) > 0.1


def test_numpy_policy_imports_no_jax():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    code = "import mjx_grasp.evaluate.numpy_policy, sys; assert 'jax' not in sys.modules, 'jax imported'"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr


# ---- malformed files --------------------------------------------------------------------------

@pytest.fixture()
def good_arrays(tmp_path):
    trainer = _trainer(True)
    params = _random_actor(trainer.nets, seed=0)
    path = tmp_path / "good.npz"
    export.export_policy(path, params["actor"], _normalizer(), True, {"algorithm": "dwl_ppo"})
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def test_missing_file_raises(tmp_path):
    with pytest.raises(PolicyFileError, match="not found"):
        NumpyPolicy.load(tmp_path / "nope.npz")


def test_not_a_zip_raises(tmp_path):
    path = tmp_path / "policy.npz"
    path.write_text("this is not a zip archive\n")
    with pytest.raises(PolicyFileError, match="not a valid policy.npz"):
        NumpyPolicy.load(path)


def test_truncated_zip_raises(tmp_path, good_arrays):
    path = tmp_path / "policy.npz"
    np.savez(path, **good_arrays)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyFileError):
        NumpyPolicy.load(path)


def test_plain_npy_array_raises(tmp_path):
    path = tmp_path / "policy.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(PolicyFileError, match="single array"):
        NumpyPolicy.load(path)


@pytest.mark.parametrize("key", ["out_bias", "hidden_1_kernel", "obs_mean", "format_version",
                                 "config_json"])
def test_missing_key_raises_naming_it(tmp_path, good_arrays, key):
    path = tmp_path / "policy.npz"
    np.savez(path, **{k: v for k, v in good_arrays.items() if k != key})
    with pytest.raises(PolicyFileError, match=key):
        NumpyPolicy.load(path)


def test_wrong_format_version_raises(tmp_path, good_arrays):
    path = tmp_path / "policy.npz"
    np.savez(path, **dict(good_arrays, format_version=np.array(FORMAT_VERSION + 1)))
    with pytest.raises(PolicyFileError, match="format_version"):
        NumpyPolicy.load(path)


def test_layers_that_do_not_chain_raise(tmp_path, good_arrays):
    path = tmp_path / "policy.npz"
    np.savez(path, **dict(good_arrays, hidden_1_kernel=np.zeros((32, 5), np.float32),
                          hidden_1_bias=np.zeros(5, np.float32)))
    with pytest.raises(PolicyFileError, match="chain"):
        NumpyPolicy.load(path)


def test_corrupt_config_json_raises(tmp_path, good_arrays):
    path = tmp_path / "policy.npz"
    np.savez(path, **dict(good_arrays, config_json=np.array("{not json")))
    with pytest.raises(PolicyFileError, match="config_json"):
        NumpyPolicy.load(path)


@pytest.mark.parametrize("shape", [(11,), (4, 13), (3, 12, 1), ()])
def test_wrong_observation_shape_raises_naming_expected_size(tmp_path, good_arrays, shape):
    path = tmp_path / "policy.npz"
    np.savez(path, **good_arrays)
    policy = NumpyPolicy.load(path)
    with pytest.raises(ValueError, match=rf"dimension {OBS}\b"):
        policy(np.zeros(shape))


def test_training_noise_samples_around_the_mean(tmp_path, observations):
    """with_training_noise draws tanh(u + scale std N): scale 0 is the deterministic policy, and
    the pre-squash spread follows scale * exp(log_std)."""
    trainer = _trainer(True)
    params = _random_actor(trainer.nets, seed=2)
    path = tmp_path / "policy.npz"
    export.export_policy(path, params["actor"], _normalizer(), True, trainer.config)
    policy = NumpyPolicy.load(path)
    np.testing.assert_allclose(policy.with_training_noise(0.0, seed=0)(observations),
                               policy(observations), atol=1e-12)
    obs = np.repeat(observations[:1], 20_000, axis=0)
    u = np.arctanh(np.clip(policy.with_training_noise(0.5, seed=1)(obs), -1 + 1e-12, 1 - 1e-12))
    want = 0.5 * np.exp(np.asarray(params["actor"]["log_std"]))
    np.testing.assert_allclose(u.std(axis=0), want, rtol=0.05)
    np.testing.assert_allclose(u.mean(axis=0), policy.pre_squash(observations[0]), atol=0.05)


def test_training_noise_refuses_a_state_std_policy(tmp_path):
    trainer = _trainer(True, state_std=True)
    params = _random_actor(trainer.nets, seed=3)
    path = tmp_path / "policy.npz"
    export.export_policy(path, params["actor"], _normalizer(), True,
                         {"train_config": {"state_std": True}})
    with pytest.raises(ValueError, match="state_std"):
        NumpyPolicy.load(path).with_training_noise(1.0, seed=0)
