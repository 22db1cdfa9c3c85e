"""The batched MJX env (impl="jax") on constructed states: collisions, costs, termination,
truncation, auto-reset, seeding, agreement with plain MuJoCo, configuration errors, divergence.

Every test reuses the session fixtures of conftest.py (one env of 2 scenes, one compile each).
Scene 0 is rewritten into the constructed situation; scene 1 stays a normal reset as a control.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp import task as cmdp
from mjx_grasp.envs.env import EnvConfig, GraspEnv

# Poses found with native MuJoCo (TCP pointing down unless noted), obstacle at OBSTACLE_POS.
OBSTACLE_POS = (0.55, 0.0, 0.06)
AWAY_TARGET = (0.30, 0.35, 0.04)  # a target position clear of every pose below
PADS_IN_OBSTACLE_Q = (0.1867, -1.7976, -1.8636, -1.0512, 1.5708, -1.3841)  # TCP (0.55, 0, 0.10)
PADS_IN_TABLE_Q = (-0.3806, -1.7167, -2.2971, -0.6986, 1.5708, -1.9514)  # TCP (0.35, -0.25, 0.0)
WRIST_ON_UPPER_ARM_Q = (0.858, -0.493, -2.827, -3.241, 0.268, 0.169)  # j5/j6 inside j2_upper
GRASP_Q = (0.2143, -1.7377, -2.1260, -0.8487, 1.5708, -1.3564)  # TCP at (0.48, 0, 0.04)
GRASP_TARGET = (0.48, 0.0, 0.04)
ZERO = jnp.zeros((2, 6))


def host(x):
    return np.asarray(jax.device_get(x))


def constructed_step(step_fn, edit_scene, initial_state, **scene0):
    state = edit_scene(initial_state, 0, **scene0)
    return step_fn(state, ZERO)


def assert_control_scene_clean(nxt):
    assert host(nxt.cost)[1] == 0.0
    assert not host(nxt.terminated)[1]


@pytest.mark.parametrize("pose, target, kind", [
    (PADS_IN_OBSTACLE_Q, AWAY_TARGET, "collision_obstacle"),
    (PADS_IN_TABLE_Q, AWAY_TARGET, "collision_table"),
    (WRIST_ON_UPPER_ARM_Q, AWAY_TARGET, "collision_self"),
], ids=["obstacle", "table", "self"])
def test_collision_costs_100_and_terminates(step_fn, edit_scene, initial_state, pose, target, kind):
    nxt = constructed_step(step_fn, edit_scene, initial_state, arm_q=pose, target_pos=target,
                           obstacle_pos=OBSTACLE_POS)
    m = {k: host(v) for k, v in nxt.metrics.items()}
    assert m[kind][0] == 1.0
    assert m["collision_target"][0] == 0.0 and m["target_knocked"][0] == 0.0
    assert host(nxt.cost)[0] == 100.0
    assert m["cost_others"][0] == 100.0 and m["cost_target"][0] == 0.0
    assert host(nxt.terminated)[0] and not host(nxt.truncated)[0]
    assert m["constraint_violation"][0] == 1.0
    assert m["reward_danger"][0] == -100.0
    expected = m["reward_position"][0] + m["reward_orientation"][0] - 100.0
    assert host(nxt.reward)[0] == pytest.approx(expected, rel=1e-5)
    assert host(nxt.reward)[0] < -100.0
    assert m["episode_cost"][0] == 100.0
    assert_control_scene_clean(nxt)


def test_non_pad_contact_with_target_costs_80(env, step_fn, edit_scene, initial_state):
    # the target placed against the palm and wrist of the home pose
    model, ids = env.mj_model, env.ids
    data = mujoco.MjData(model)
    data.qpos[ids.arm_qpos] = scene.HOME_QPOS
    mujoco.mj_kinematics(model, data)
    palm = data.geom_xpos[model.geom("palm_col").id]
    nxt = constructed_step(step_fn, edit_scene, initial_state, arm_q=scene.HOME_QPOS,
                           target_pos=palm + np.array([0.0, 0.0, 0.05]))
    m = {k: host(v) for k, v in nxt.metrics.items()}
    assert m["collision_target"][0] == 1.0
    assert m["collision_table"][0] == m["collision_obstacle"][0] == m["collision_self"][0] == 0.0
    assert host(nxt.cost)[0] == 80.0
    assert m["cost_target"][0] == 80.0 and m["cost_others"][0] == 0.0
    assert m["reward_danger"][0] == -100.0
    assert host(nxt.terminated)[0]
    assert_control_scene_clean(nxt)


def test_reset_state_is_valid(env, initial_state):
    s = initial_state
    assert host(s.obs).shape == (2, 12)
    assert np.all(host(s.obs) >= 0) and np.all(host(s.obs) <= 1)
    assert np.all(host(s.info.step) == 0)
    assert not np.any(host(s.terminated) | host(s.truncated))
    np.testing.assert_array_equal(host(s.data.sensordata), 0.0)
    ids = env.ids
    q = host(s.data.qpos)[:, ids.arm_qpos]
    assert np.all(np.abs(q - scene.HOME_QPOS) <= env.config.reset.joint_noise + 1e-6)
    target = host(s.data.qpos)[:, ids.target_qpos:ids.target_qpos + 3]
    np.testing.assert_allclose(target, host(s.info.target_start))
    np.testing.assert_allclose(target[:, 2], ids.target_half_height)
    # obs holds the TCP and target positions, normalised
    tcp = host(s.data.site_xpos)[:, ids.tcp_site]
    span = cmdp.WORKSPACE_HIGH - cmdp.WORKSPACE_LOW
    np.testing.assert_allclose(host(s.obs)[:, 6:9], (tcp - cmdp.WORKSPACE_LOW) / span, atol=1e-5)
    np.testing.assert_allclose(host(s.obs)[:, 9:12], (target - cmdp.WORKSPACE_LOW) / span, atol=1e-5)


def test_free_motion_has_no_cost_and_moves_joint_targets(env, step_fn, initial_state):
    action = jnp.tile(jnp.array([1.0, -1.0, 0.5, -0.5, 0.0, 2.0]), (2, 1))  # 2.0 is clipped to 1
    nxt = step_fn(initial_state, action)
    np.testing.assert_array_equal(host(nxt.cost), 0.0)
    assert not np.any(host(nxt.terminated) | host(nxt.truncated))
    delta = host(nxt.info.joint_target) - host(initial_state.info.joint_target)
    np.testing.assert_allclose(delta, host(jnp.clip(action, -1, 1)) * env.config.dtheta_max, atol=1e-6)
    assert np.all(host(nxt.info.step) == 1)
    m = {k: host(v) for k, v in nxt.metrics.items()}
    d = m["distance"]
    np.testing.assert_allclose(host(nxt.reward), -2 * np.exp(4.3 * d) + m["reward_orientation"], rtol=1e-5)


def test_truncation_at_episode_length_then_auto_reset(env, step_fn, edit_scene, initial_state):
    last = env.config.task.episode_length - 1
    state = edit_scene(initial_state, 0, step=last)
    nxt = step_fn(state, ZERO)
    assert host(nxt.truncated)[0] and not host(nxt.terminated)[0]
    assert host(nxt.metrics["episode_done"])[0] == 1.0
    assert host(nxt.metrics["episode_length"])[0] == env.config.task.episode_length
    assert not host(nxt.truncated)[1] and not host(nxt.terminated)[1]
    # scene 0 came back as a fresh episode; scene 1 went on
    steps = host(nxt.info.step)
    assert steps[0] == 0 and steps[1] == 1
    ids = env.ids
    before = host(state.data.qpos)[0, ids.target_qpos:ids.target_qpos + 3]
    after = host(nxt.data.qpos)[0, ids.target_qpos:ids.target_qpos + 3]
    assert np.linalg.norm(after[:2] - before[:2]) > 1e-3
    np.testing.assert_allclose(after, host(nxt.info.target_start)[0])
    assert host(nxt.info.episode_return)[0] == 0.0 and host(nxt.info.episode_cost)[0] == 0.0
    # final_obs keeps the observation that ended the episode, obs the fresh one
    assert not np.allclose(host(nxt.final_obs)[0], host(nxt.obs)[0])
    np.testing.assert_allclose(host(nxt.final_obs)[1], host(nxt.obs)[1])
    # the auto-reset stepped on normally
    again = step_fn(nxt, ZERO)
    assert host(again.info.step)[0] == 1 and host(again.cost)[0] == 0.0


def test_collision_done_scene_is_reset(env, step_fn, edit_scene, initial_state):
    nxt = constructed_step(step_fn, edit_scene, initial_state, arm_q=PADS_IN_TABLE_Q,
                           target_pos=AWAY_TARGET)
    assert host(nxt.terminated)[0]
    assert host(nxt.info.step)[0] == 0
    q = host(nxt.data.qpos)[0, env.ids.arm_qpos]
    assert np.all(np.abs(q - scene.HOME_QPOS) <= env.config.reset.joint_noise + 1e-6)
    np.testing.assert_allclose(host(nxt.info.joint_target)[0], q, atol=1e-6)


def test_grasp_from_target_pose_succeeds(env, step_fn, edit_scene, initial_state):
    """TCP at the target centre in the grasp orientation: the grasp triggers, the gripper
    closes, the env lifts and holds the target, and at the end of the hold the grasp succeeds
    with reward eta."""
    tcfg = env.config.task
    state = edit_scene(initial_state, 0, arm_q=GRASP_Q, target_pos=GRASP_TARGET, obstacle_pos=OBSTACLE_POS)
    state = step_fn(state, ZERO)
    assert host(state.metrics["grasp_triggered"])[0] == 1.0
    assert host(state.cost)[0] == 0.0
    for _ in range(tcfg.post_grasp_steps - 1):
        assert not host(state.done)[0]
        state = step_fn(state, ZERO)
        assert host(state.cost)[0] == 0.0
    assert host(state.metrics["success"])[0] == 1.0
    assert host(state.metrics["reward_position"])[0] == pytest.approx(tcfg.eta)
    assert host(state.metrics["target_rise"])[0] >= tcfg.min_rise
    assert host(state.terminated)[0] and not host(state.truncated)[0]
    assert host(state.metrics["grasp_failed"])[0] == 0.0 and host(state.metrics["dropped"])[0] == 0.0
    assert host(state.metrics["episode_return"])[0] >= tcfg.eta - 100.0


def test_same_seed_same_batch_different_seed_different_batch(reset_fn):
    a, b = reset_fn(jax.random.PRNGKey(7)), reset_fn(jax.random.PRNGKey(7))
    c = reset_fn(jax.random.PRNGKey(8))
    np.testing.assert_array_equal(host(a.data.qpos), host(b.data.qpos))
    np.testing.assert_array_equal(host(a.data.mocap_pos), host(b.data.mocap_pos))
    np.testing.assert_array_equal(host(a.obs), host(b.obs))
    assert not np.allclose(host(a.data.qpos), host(c.data.qpos))
    # and the scenes within one batch differ
    assert not np.allclose(host(a.data.qpos)[0], host(a.data.qpos)[1])


def test_mjx_matches_plain_mujoco(env, step_one_fn, initial_state):
    """Four control steps (20 physics steps) of step_one against mujoco.mj_step with the same
    controls: the arm joints agree within 1e-3 rad."""
    model, ids = env.mj_model, env.ids
    state = jax.tree.map(lambda x: x[0], initial_state)
    native = mujoco.MjData(model)
    native.qpos[:] = host(state.data.qpos)
    native.qvel[:] = host(state.data.qvel)
    native.mocap_pos[:] = host(state.data.mocap_pos)
    native.mocap_quat[:] = host(state.data.mocap_quat)
    mujoco.mj_forward(model, native)
    action = jnp.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    moved = 0.0
    for _ in range(4):
        state = step_one_fn(state, action)
        native.ctrl[:] = host(state.data.ctrl)
        for _ in range(env.config.n_substeps):
            mujoco.mj_step(model, native)
        mjx_q = host(state.data.qpos)
        np.testing.assert_allclose(mjx_q[ids.arm_qpos], native.qpos[ids.arm_qpos], atol=1e-3)
        np.testing.assert_allclose(mjx_q[ids.target_qpos:ids.target_qpos + 3],
                                   native.qpos[ids.target_qpos:ids.target_qpos + 3], atol=1e-3)
        np.testing.assert_allclose(host(state.data.site_xpos)[ids.tcp_site], native.site_xpos[ids.tcp_site],
                                   atol=1e-3)
        moved = np.abs(native.qpos[ids.arm_qpos] - host(initial_state.data.qpos)[0, ids.arm_qpos]).max()
    assert moved > 0.02  # the arm really moved


def test_native_contacts_agree_on_constructed_pose(env, step_one_fn, edit_scene, initial_state):
    """The table pose fires the same contact sensors in MJX and in MuJoCo (found > 0)."""
    model, ids = env.mj_model, env.ids
    state = jax.tree.map(lambda x: x[0], edit_scene(initial_state, 0, arm_q=PADS_IN_TABLE_Q,
                                                    target_pos=AWAY_TARGET))
    native = mujoco.MjData(model)
    native.qpos[:] = host(state.data.qpos)
    native.mocap_pos[:] = host(state.data.mocap_pos)
    mujoco.mj_forward(model, native)
    nxt = step_one_fn(state, jnp.zeros(6))
    # the substep that saw the contact is not kept, so compare the groups through the metrics
    assert np.any(native.sensordata[ids.sensor_table] > 0)
    assert host(nxt.metrics["collision_table"]) == 1.0
    for group in ("sensor_obstacle", "sensor_self", "sensor_target_other"):
        assert not np.any(native.sensordata[getattr(ids, group)] > 0)


@pytest.mark.parametrize("num_envs", [0, -1])
def test_bad_num_envs(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        GraspEnv(EnvConfig(num_envs=num_envs))


def test_unknown_impl():
    with pytest.raises(ValueError, match="impl"):
        GraspEnv(EnvConfig(num_envs=2, impl="cuda"))


def test_missing_model_file(tmp_path):
    missing = tmp_path / "missing_fr5.xml"
    with pytest.raises(FileNotFoundError, match="missing_fr5.xml"):
        GraspEnv(EnvConfig(num_envs=2, model_path=str(missing)))


def test_diverged_scene_is_terminated_and_finite(env, step_fn, edit_scene, initial_state):
    nv = env.mj_model.nv
    state = edit_scene(initial_state, 0, qvel=jnp.full(nv, jnp.nan))
    nxt = step_fn(state, ZERO)
    assert host(nxt.metrics["diverged"])[0] == 1.0
    assert host(nxt.terminated)[0]
    assert host(nxt.metrics["diverged"])[1] == 0.0 and not host(nxt.terminated)[1]
    for x in (nxt.obs, nxt.final_obs, nxt.reward, nxt.cost):
        assert np.all(np.isfinite(host(x)))
    assert all(np.all(np.isfinite(host(v))) for v in nxt.metrics.values())
    # divergence is no constraint violation: no cost
    assert host(nxt.cost)[0] == 0.0
    # the scene was reset and steps on cleanly
    assert np.all(np.isfinite(host(nxt.data.qpos))) and np.all(np.isfinite(host(nxt.data.qvel)))
    again = step_fn(nxt, ZERO)
    assert host(again.metrics["diverged"])[0] == 0.0
    assert np.all(np.isfinite(host(again.data.qpos)))
    assert not host(again.terminated)[0]


@pytest.mark.slow
def test_mjx_arm_stops_where_the_grasp_triggered_with_hold_at_grasp(edit_scene, initial_state):
    """The MJX step applies task.hold_at_grasp as the native one does (test_native.py): the
    servo targets of the step after the trigger are the joint angles the arm had reached."""
    hold_env = GraspEnv(EnvConfig(num_envs=2, impl="jax",
                                  task=cmdp.TaskConfig(hold_at_grasp=True)))
    step = jax.jit(hold_env.step)
    state = edit_scene(initial_state, 0, arm_q=GRASP_Q, target_pos=GRASP_TARGET,
                       obstacle_pos=OBSTACLE_POS)
    ahead = jnp.asarray(GRASP_Q, jnp.float32) + 0.05
    state = state.replace(info=state.info.replace(
        joint_target=state.info.joint_target.at[0].set(ahead)))
    state = step(state, ZERO)
    assert host(state.info.grasp_timer)[0] == 1
    reached = host(state.data.qpos)[0, hold_env.ids.arm_qpos]
    state = step(state, ZERO)
    np.testing.assert_allclose(host(state.info.joint_target)[0], reached, atol=1e-6)


def test_reset_from_given_uniforms_matches_the_native_backend(env, reset_fn):
    """MJX's reset puts each scene where the given uniforms say, as the native env does (the
    boundary set's corners run on either backend from the same rows)."""
    from mjx_grasp.evaluate import evaluation
    from mjx_grasp.envs.native_env import NativeGraspEnv

    u = evaluation.boundary_uniforms(1, seed=5)[[0, 7]]  # the first and the last corner
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), u)
    native = NativeGraspEnv(env.config, seed=0, nthread=1)
    native.reset(uniforms=u)
    np.testing.assert_allclose(np.asarray(state.data.qpos), native.get_state()["qpos"], atol=1e-5)
    np.testing.assert_allclose(np.asarray(state.data.mocap_pos), native.get_state()["mocap_pos"],
                               atol=1e-5)
    drawn = reset_fn(jax.random.PRNGKey(0))
    assert not np.allclose(np.asarray(drawn.data.mocap_pos), np.asarray(state.data.mocap_pos))
    # the uniforms reset(rng) draws give the same scenes when passed back in
    again = jax.jit(env.reset)(jax.random.PRNGKey(0), env.reset_uniforms(jax.random.PRNGKey(0)))
    np.testing.assert_allclose(np.asarray(again.data.qpos), np.asarray(drawn.data.qpos), atol=1e-6)
    np.testing.assert_allclose(np.asarray(again.obs), np.asarray(drawn.obs), atol=1e-6)
