"""The brax adapter: brax's own PPO trainer runs on it end to end, and its wrappers see the
env's termination, cost and resets."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from mjx_grasp.envs import brax_env
from mjx_grasp.envs.brax_env import BRAX_METRIC_KEYS, BraxGraspEnv, install_brax_compat

PADS_IN_TABLE_Q = (-0.3806, -1.7167, -2.2971, -0.6986, 1.5708, -1.9514)  # see test_env.py


def test_install_brax_compat_is_idempotent_and_replicates():
    install_brax_compat()
    fn = jax.device_put_replicated
    install_brax_compat()
    assert jax.device_put_replicated is fn
    devices = jax.local_devices()
    tree = {"w": jnp.arange(3.0), "n": jnp.int32(4)}
    out = jax.device_put_replicated(tree, devices)
    assert out["w"].shape == (len(devices), 3) and out["n"].shape == (len(devices),)
    np.testing.assert_array_equal(np.asarray(out["w"][0]), [0.0, 1.0, 2.0])
    assert int(out["n"][0]) == 4


def test_adapter_interface(env):
    benv = BraxGraspEnv(env=env)
    assert benv.observation_size == 12 and benv.action_size == 6 and benv.backend == "mjx"
    assert benv.dt == pytest.approx(0.02)
    state = jax.eval_shape(benv.reset, jax.random.PRNGKey(0))
    assert state.obs.shape == (12,) and state.reward.shape == () and state.done.shape == ()
    assert set(state.metrics) == set(BRAX_METRIC_KEYS) and "cost" in state.metrics
    assert all(v.shape == () for v in state.metrics.values())
    data, info = state.pipeline_state
    assert data.qpos.shape == (env.mj_model.nq,) and info.joint_target.shape == (6,)
    nxt = jax.eval_shape(benv.step, state, jax.ShapeDtypeStruct((6,), jnp.float32))
    assert jax.tree.structure(nxt) == jax.tree.structure(state)


def test_fresh_reset_wrapper_on_collision(env):
    """A scene driven into the table ends with done, cost 100 and a freshly sampled scene."""
    wrapped = brax_env.wrap_for_training(BraxGraspEnv(env=env), episode_length=100)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(3), 2))
    data, info = state.pipeline_state
    ids = env.ids
    q = jnp.asarray(PADS_IN_TABLE_Q, jnp.float32)
    data = data.replace(qpos=data.qpos.at[0, ids.arm_qpos].set(q),
                        ctrl=data.ctrl.at[0, ids.arm_actuators].set(q))
    info = info.replace(joint_target=info.joint_target.at[0].set(q))
    state = state.replace(pipeline_state=(data, info))
    target_before = np.asarray(data.qpos[:, ids.target_qpos:ids.target_qpos + 2])
    nxt = jax.jit(wrapped.step)(state, jnp.zeros((2, 6)))
    np.testing.assert_array_equal(np.asarray(nxt.done), [1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(nxt.metrics["cost"]), [100.0, 0.0])
    assert float(nxt.metrics["collision_table"][0]) == 1.0
    assert float(nxt.reward[0]) < -100.0
    new_data, new_info = nxt.pipeline_state
    assert int(new_info.step[0]) == 0 and int(new_info.step[1]) == 1
    target_after = np.asarray(new_data.qpos[:, ids.target_qpos:ids.target_qpos + 2])
    assert np.linalg.norm(target_after[0] - target_before[0]) > 1e-3
    np.testing.assert_allclose(target_after[1], target_before[1], atol=1e-3)
    q_after = np.asarray(new_data.qpos[0, ids.arm_qpos])
    assert np.abs(q_after - np.asarray(q)).max() > 0.1


def test_brax_ppo_trains_on_adapter(env):
    install_brax_compat()
    make_policy, params, metrics = ppo.train(
        environment=BraxGraspEnv(env=env),
        num_timesteps=20,
        num_envs=2,
        episode_length=100,
        unroll_length=5,
        batch_size=2,
        num_minibatches=2,
        num_updates_per_batch=1,
        num_evals=1,
        num_eval_envs=2,
        network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                          policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,)),
        seed=0,
    )
    normalizer, policy, value = params
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))
    assert "eval/episode_reward" in metrics and "eval/episode_cost" in metrics
    assert np.isfinite(metrics["eval/episode_reward"])
    act, _ = make_policy(params, deterministic=True)(jnp.zeros(12), jax.random.PRNGKey(0))
    assert act.shape == (6,) and np.all(np.abs(np.asarray(act)) <= 1.0)


def test_brax_sac_script_trains_and_evaluates(tmp_path):
    """experiments/train_brax_sac.py: brax's SAC, unchanged, end to end on the adapter, with the
    files the study runners read."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    import train_brax_sac

    out = tmp_path / "brax_sac"
    report = train_brax_sac.main([
        "--out", str(out), "--total-steps", "48", "--num-envs", "2", "--min-replay-size", "8",
        "--grad-updates-per-step", "1", "--batch-size", "4", "--hidden", "8", "--num-evals", "2",
        "--num-eval-envs", "2", "--eval-episodes", "2", "--boundary-episodes", "0",
        "--compile-cache", ""])
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1] and rows[-1]["env_steps"] >= 48
    for key in ("episode_return", "episode_cost", "success_rate", "episodes", "lambda", "weight"):
        assert np.isfinite(rows[-1][key]), key
    assert 0.0 <= rows[-1]["success_rate"] <= 1.0 and rows[-1]["episode_cost"] >= 0.0
    assert report["algorithm"] == "brax_sac" and report["episodes"] == 2
    assert json.loads((out / "summary.json").read_text())["brax_config"]["batch_size"] == 4
    params = np.load(out / "brax_sac_params.npz")
    assert params.files and all(np.all(np.isfinite(params[k])) for k in params.files)
    assert (out / "curves.png").exists() and (out / "evaluation.json").exists()


def test_brax_ppo_script_trains_with_playgrounds_config_shape_and_evaluates(tmp_path):
    """experiments/train_brax_ppo.py: brax's PPO, unchanged, end to end on the adapter."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    import train_brax_ppo

    out = tmp_path / "brax_ppo"
    report = train_brax_ppo.main([
        "--out", str(out), "--total-steps", "64", "--num-envs", "2", "--unroll-length", "2",
        "--batch-size", "2", "--num-minibatches", "2", "--num-updates-per-batch", "1",
        "--policy-hidden", "8", "--value-hidden", "8", "--num-evals", "2", "--num-eval-envs", "2",
        "--eval-episodes", "2", "--boundary-episodes", "8", "--compile-cache", ""])
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and rows[-1]["env_steps"] >= 64
    assert 0.0 <= rows[-1]["success_rate"] <= 1.0 and rows[-1]["episode_cost"] >= 0.0
    assert report["algorithm"] == "brax_ppo" and report["episodes"] == 2
    config = json.loads((out / "summary.json").read_text())["brax_config"]
    assert config["num_minibatches"] == 2 and config["value_hidden"] == [8]
    params = np.load(out / "brax_ppo_params.npz")
    assert params.files and all(np.all(np.isfinite(params[k])) for k in params.files)
    # the final evaluation is plain MuJoCo's on the task it trained on, the boundary set included
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluation_backend"] == "native" and summary["boundary"]["episodes"] == 8
    # evaluated again from the saved params alone, it gives the same figures
    import evaluate_brax
    again = evaluate_brax.main([str(out), "--out", str(tmp_path / "again"), "--episodes", "2",
                                "--boundary-episodes", "8"])
    for key in ("success_rate", "collision_rate", "mean_return", "min_distance_mean"):
        assert again[key] == pytest.approx(summary[key]), key
    assert again["boundary"]["mean_return"] == pytest.approx(summary["boundary"]["mean_return"])
    assert again["seed"] == 0 and "success_rate" in again["replaced_final_evaluation"]


def test_evaluate_brax_refuses_a_folder_that_is_not_a_brax_ppo_run(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    import evaluate_brax

    with pytest.raises(SystemExit):
        evaluate_brax.main([str(tmp_path)])
    assert "must be a finished train_brax_ppo.py directory" in capsys.readouterr().err


def test_brax_ppo_refuses_a_batch_that_is_not_whole_unrolls_of_every_scene(capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    import train_brax_ppo

    with pytest.raises(SystemExit):
        train_brax_ppo.parse_args(["--num-envs", "3", "--batch-size", "2", "--num-minibatches", "2"])
    assert "must be a multiple of --num-envs (3)" in capsys.readouterr().err


def test_restart_finished_writes_only_the_initial_state_fields(env):
    """The finished scene gets a fresh initial state, the other one keeps its own; Data buffers
    with no scene axis (MuJoCo Warp has some) pass through untouched."""
    benv = BraxGraspEnv(env=env)
    state = jax.jit(jax.vmap(benv.reset))(jax.random.split(jax.random.PRNGKey(5), 2))
    data, info = state.pipeline_state
    data = data.replace(qvel=data.qvel + 1.0, qfrc_applied=jnp.zeros((0,)))
    pipeline_state = (data, info.replace(step=info.step + 7))
    (new_data, new_info), obs = jax.jit(benv.restart_finished)(pipeline_state, state.obs,
                                                                jnp.array([1.0, 0.0]))
    assert new_data.qfrc_applied.shape == (0,)
    np.testing.assert_array_equal(np.asarray(new_data.qvel[0]), 0.0)
    np.testing.assert_array_equal(np.asarray(new_data.qvel[1]), np.asarray(data.qvel[1]))
    np.testing.assert_array_equal(np.asarray(new_info.step), [0, 7])
    np.testing.assert_array_equal(np.asarray(obs[1]), np.asarray(state.obs[1]))
    assert np.abs(np.asarray(obs[0]) - np.asarray(state.obs[0])).max() > 1e-3
    assert not np.array_equal(np.asarray(new_info.rng[0]), np.asarray(info.rng[0]))
