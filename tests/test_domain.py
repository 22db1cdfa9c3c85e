"""Domain randomisation (mjx_grasp.domain): each perturbation changes what it should, on the
native backend and in MJX, and the default changes nothing."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp import domain
from mjx_grasp import task as cmdp
from mjx_grasp.config import EnvConfig, env_config_from_dict, evaluation_config
from mjx_grasp.envs.native_env import NativeGraspEnv

N = 64


def native(rand: domain.RandomizeConfig, n: int = N, seed: int = 0,
           task: cmdp.TaskConfig = cmdp.TaskConfig()) -> NativeGraspEnv:
    env = NativeGraspEnv(EnvConfig(num_envs=n, randomize=rand, task=task), seed=seed, nthread=1)
    env.reset(seed=seed)
    return env


def test_delay_line_returns_the_action_of_k_steps_ago_and_zeros_before():
    actions = np.arange(1.0, 6.0)[:, None, None] * np.ones((5, 3, 2))  # step t: all t + 1
    latency = np.array([0, 1, 2])
    queue = np.zeros((3, 2, 2))
    applied = []
    for a in actions:
        out, queue = domain.delayed_action(queue, a, latency)
        applied.append(out[:, 0])
    applied = np.array(applied)  # (steps, scenes)
    np.testing.assert_array_equal(applied[:, 0], [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(applied[:, 1], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(applied[:, 2], [0, 0, 1, 2, 3])
    jax_out, _ = domain.delayed_action(jnp.zeros((3, 2, 2)), jnp.asarray(actions[0]),
                                       jnp.asarray(latency))
    np.testing.assert_array_equal(np.asarray(jax_out)[:, 0], [1, 0, 0])


def test_observation_noise_has_the_set_scale_on_its_entries_only():
    rand = domain.RandomizeConfig(obs_noise_joints=0.02, obs_noise_target=0.005)
    env = native(rand, n=256)
    clean = env._observe(env._all)
    diff = env.observations() - clean
    assert np.all(diff[:, 6:9] == 0.0)  # the TCP entries get none
    np.testing.assert_allclose(diff[:, :6].std(), 0.02, rtol=0.1)
    np.testing.assert_allclose(diff[:, 9:].std(), 0.005, rtol=0.1)
    obs, *_ = env.step(np.zeros((256, 6)))
    diff = obs - env._observe(env._all)  # fresh noise every step (no scene ended at step 1)
    np.testing.assert_allclose(diff[:, :6].std(), 0.02, rtol=0.1)


def test_target_offset_reads_the_noisy_positions():
    rand = domain.RandomizeConfig(obs_noise_joints=0.02, obs_noise_target=0.005)
    env = native(rand, n=64, task=cmdp.TaskConfig(observe_offset=True))
    for obs in (env.observations(), env.step(np.zeros((64, 6)))[0]):
        assert obs.shape == (64, 15)
        np.testing.assert_allclose(obs, cmdp.policy_observation(obs[:, :12], None,
                                                                 env.config.task), atol=1e-6)


def test_obstacle_entries_are_where_the_obstacle_stands_and_noise_free():
    rand = domain.RandomizeConfig(obs_noise_joints=0.02, obs_noise_target=0.005)
    env = native(rand, n=64, task=cmdp.TaskConfig(observe_obstacle=True))
    i = env.ids
    gap = i.target_radius + i.obstacle_radius
    for stepped in (False, True):
        obs = env.step(np.zeros((64, 6)))[0] if stepped else env.observations()
        assert obs.shape == (64, 14)
        offset = obs[:, 12:] * cmdp.OFFSET_SCALE
        truth = (env._mocap_pos[:, i.obstacle_mocap, :2]
                 - env._qpos[:, i.target_qpos:i.target_qpos + 2])
        np.testing.assert_allclose(offset, truth, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(offset, axis=1), gap, atol=2e-3)
        assert np.all(np.abs(np.degrees(np.arctan2(offset[:, 1], offset[:, 0]))) <= 20.5)


def test_latency_delays_the_servo_targets_by_each_scenes_k_steps():
    env = native(domain.RandomizeConfig(max_latency=2))
    latency = env.domain_draws()["latency"]
    assert set(latency.tolist()) == {0, 1, 2}
    actions = [np.full((N, 6), a) for a in (0.5, -0.25, 1.0)]
    moves = []
    for a in actions:
        before = env.joint_target.copy()
        env.step(a)
        moves.append(env.joint_target - before)
    moves = np.array(moves)[:, :, 0] / env.config.dtheta_max  # (steps, scenes), joint 1
    for k in (0, 1, 2):
        expected = [0.0] * k + [0.5, -0.25, 1.0][:3 - k]
        got = moves[:, latency == k]
        np.testing.assert_allclose(got, np.broadcast_to(np.array(expected)[:, None], got.shape),
                                   atol=1e-9)


def test_past_actions_are_the_commanded_ones_under_latency_and_restart_with_the_episode():
    task = cmdp.TaskConfig(observe_obstacle=True, observe_actions=3)
    env = native(domain.RandomizeConfig(max_latency=2), task=task)
    assert env.observations().shape == (N, 14 + 18)
    assert np.all(env.observations()[:, 14:] == 0.0)
    commanded = [np.full((N, 6), a) for a in (0.5, -0.25, 2.0)]
    for a in commanded:
        obs = env.step(a)[0]
    past = cmdp.observation_parts(obs, task)["past_actions"]
    np.testing.assert_array_equal(past[:, :, 0], np.broadcast_to([1.0, -0.25, 0.5], (N, 3)))
    packed = env.packed_state()
    twin = native(domain.RandomizeConfig(max_latency=2), task=task, seed=4)
    twin.load_packed_state(packed)
    np.testing.assert_array_equal(twin.observations(), env.observations())
    np.testing.assert_array_equal(twin.step(commanded[0])[0], env.step(commanded[0])[0])
    state = env.get_state()
    fresh = env.set_state(state["qpos"][:1], mocap_pos=state["mocap_pos"][:1], ids=[0])
    assert np.all(fresh[0, 14:] == 0.0) and np.all(fresh[1, 14:20] == 0.5)


def test_scaled_servo_gain_and_physics_fields_differ_per_scene():
    env = native(domain.RandomizeConfig(servo_gain=(0.5, 1.5), friction=(0.5, 2.0)))
    draw, ids = env.domain_draws(), env.ids
    kp = env.batch.expanded("actuator_gainprm")[:, ids.arm_actuators, 0]
    nominal = env.mj_model.actuator_gainprm[ids.arm_actuators, 0]
    np.testing.assert_allclose(kp, np.outer(draw["servo_gain"], nominal))
    np.testing.assert_allclose(env.batch.expanded("actuator_biasprm")[:, ids.arm_actuators, 1],
                               -kp)
    pairs = domain.pad_target_pairs(env.mj_model)
    assert len(pairs) == len(scene.PADS)
    friction = env.batch.expanded("pair_friction")
    nominal_friction = env.mj_model.pair_friction[pairs, 0]
    np.testing.assert_allclose(friction[:, pairs, 0], np.outer(draw["friction"], nominal_friction))
    others = np.setdiff1d(np.arange(env.mj_model.npair), pairs)
    assert np.all(friction[:, others] == env.mj_model.pair_friction[others])
    assert np.unique(np.round(kp[:, 0], 6)).size == N


@pytest.mark.parametrize("family", domain.SCALES)
def test_each_scaled_family_matches_the_recompiled_model_of_its_perturbation(family):
    """domain's field edits and perturb.py's model edits (recompiled from the MJCF) agree, so a
    policy trained over a range is evaluated on the same quantity."""
    from mjx_grasp.evaluate import perturb

    model = scene.load_model()
    edited = perturb.perturbed_model(perturb.Perturbation(family, 3.0))
    draw = {**dict.fromkeys(domain.SCALES, 1.0), family: 3.0}
    fields = domain.scaled_fields(domain.field_masks(model), draw)
    target = scene.scene_ids(model).target_body
    changed = 0
    for name, values in fields.items():
        expected = getattr(edited, name)
        if name == "body_subtreemass":  # the world body's total is not per scene
            values, expected = values[target], expected[target]
        np.testing.assert_allclose(values, expected, rtol=1e-12, err_msg=name)
        changed += not np.array_equal(expected, getattr(model, name)[target] if
                                      name == "body_subtreemass" else getattr(model, name))
    assert changed >= 1


def test_randomised_physics_stays_stable_under_random_actions():
    env = native(domain.ROBUST, n=32)
    rng = np.random.default_rng(1)
    for _ in range(150):
        _, reward, _, _, _, info = env.step(rng.uniform(-1, 1, (32, 6)))
        assert not info["metrics"]["diverged"].any()
        assert reward.min() > -500.0


def test_a_softer_servo_follows_its_targets_more_slowly():
    def joint_travel(gain):
        env = native(domain.RandomizeConfig(servo_gain=(gain, gain)), n=4)
        nominal = native(domain.RandomizeConfig(), n=4)
        state = nominal.get_state()
        env.set_state(state["qpos"], mocap_pos=state["mocap_pos"])
        q0 = env.get_state()["qpos"][:, env.ids.arm_qpos]
        for _ in range(3):
            env.step(np.full((4, 6), 1.0))
        return np.abs(env.get_state()["qpos"][:, env.ids.arm_qpos] - q0).sum()

    assert joint_travel(0.5) < 0.9 * joint_travel(1.0) < 0.9 * 0.9 * joint_travel(2.0)


def test_standoff_moves_the_target_off_the_obstacle():
    env = native(domain.RandomizeConfig(standoff=(0.004, 0.008)))
    i = env.ids
    target = env.get_state()["qpos"][:, i.target_qpos:i.target_qpos + 2]
    obstacle = env.get_state()["mocap_pos"][:, i.obstacle_mocap, :2]
    gap = np.linalg.norm(target - obstacle, axis=1) - i.target_radius - i.obstacle_radius
    np.testing.assert_allclose(gap, env.domain_draws()["standoff"], atol=1e-9)
    assert gap.min() >= 0.004 and gap.max() <= 0.008


def test_a_randomised_native_run_resumes_bit_for_bit():
    env = native(domain.ROBUST, n=8)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(rng.uniform(-1, 1, (8, 6)))
    packed = env.packed_state()
    twin = native(domain.ROBUST, n=8, seed=9)
    twin.load_packed_state(packed)
    for _ in range(120):  # across episode ends: fresh draws from the restored generator
        a = rng.uniform(-1, 1, (8, 6))
        for x, y in zip(env.step(a)[:5], twin.step(a)[:5]):
            np.testing.assert_array_equal(x, y)
    for name in ("actuator_gainprm", "pair_friction", "body_mass"):
        np.testing.assert_array_equal(env.batch.expanded(name), twin.batch.expanded(name))


def test_default_draws_nothing_and_evaluation_is_nominal():
    env = native(domain.RandomizeConfig(), n=4)
    assert env.domain_draws() is None
    assert env.batch.expanded("actuator_gainprm") is None
    assert "domain" not in env.packed_state()
    cfg = EnvConfig(randomize=domain.ROBUST)
    assert evaluation_config(cfg).randomize == domain.RandomizeConfig()
    assert env_config_from_dict(dataclasses.asdict(cfg)) == cfg


@pytest.mark.parametrize("change, message", [
    (dict(servo_gain=(1.5, 0.5)), "servo_gain"),
    (dict(standoff=(-0.01, 0.0)), "standoff"),
    (dict(max_latency=-1), "max_latency"),
    (dict(obs_noise_target=-0.1), "obs_noise"),
])
def test_bad_ranges_are_refused_by_name(change, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(randomize=domain.RandomizeConfig(**change)).validate()


@pytest.mark.slow
def test_randomised_mjx_scenes_differ_with_static_shapes():
    from mjx_grasp.envs.env import GraspEnv

    env = GraspEnv(EnvConfig(num_envs=3, impl="jax", randomize=domain.ROBUST,
                             task=cmdp.TaskConfig(observe_actions=2)))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    draws = state.info.domain
    assert np.unique(np.asarray(draws["servo_gain"])).size == 3
    model = jax.vmap(env.scene_model)(draws)
    kp = np.asarray(model.actuator_gainprm)[:, env.ids.arm_actuators[0], 0]
    np.testing.assert_allclose(kp, np.asarray(draws["servo_gain"])
                               * env.mj_model.actuator_gainprm[env.ids.arm_actuators[0], 0],
                               rtol=1e-6)
    for k in range(40):  # through episode ends, where scenes draw afresh
        state = step(state, jnp.full((3, 6), 0.5 if k % 2 else -0.5))
        if k == 1:  # the commanded actions, newest first, whatever each scene's latency
            past = cmdp.observation_parts(np.asarray(state.obs), env.config.task)["past_actions"]
            live = ~np.asarray(state.done)
            np.testing.assert_allclose(past[live][:, :, 0], [[0.5, -0.5]] * int(live.sum()))
    assert step._cache_size() == 1
    again = reset(jax.random.PRNGKey(1))
    assert not np.allclose(np.asarray(again.info.domain["friction"]), np.asarray(draws["friction"]))


def test_target_bias_is_one_gaussian_error_per_episode_of_the_stated_std():
    cfg = domain.RandomizeConfig(obs_bias_target=0.005)
    rng = np.random.default_rng(0)
    draw = domain.domain_from_uniforms(rng.random((20_000, domain.N_DOMAIN_UNIFORMS)), cfg)
    metres = draw["target_bias"] * (cmdp.WORKSPACE_HIGH - cmdp.WORKSPACE_LOW)[:2]
    np.testing.assert_allclose(metres.std(axis=0), 0.005, rtol=0.03)
    assert abs(np.corrcoef(metres.T)[0, 1]) < 0.03
    env = native(cfg)
    clean = native(domain.RandomizeConfig(standoff=(0.0, 0.0), max_latency=1))
    obs, ref = env.observations(), clean.observations()
    bias = env.domain_draws()["target_bias"]
    np.testing.assert_allclose(obs[:, 9:11] - ref[:, 9:11], bias, atol=1e-6)
    np.testing.assert_allclose(np.delete(obs - ref, [9, 10], axis=1), 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="obs_bias_target"):
        domain.RandomizeConfig(obs_bias_target=-1.0).validate()
