"""The scripted grasp controller solves the task through the normal env step (CPU, 2 scenes)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import scene
from mjx_grasp.evaluate import scripted
from mjx_grasp import task as cmdp
from mjx_grasp.envs.native_env import NativeGraspEnv


def test_pose_jacobian_matches_finite_differences(env):
    q = jnp.asarray(scene.HOME_QPOS, jnp.float32) + 0.1
    jac = np.asarray(scripted._pose_jacobian(q, env.chain))
    eps = 1e-3
    q64 = np.asarray(q, np.float64)
    pos0, rot0 = scene.tcp_pose(q64, env.chain)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        pos1, rot1 = scene.tcp_pose(q64 + dq, env.chain)
        np.testing.assert_allclose(jac[:3, j], (pos1 - pos0) / eps, atol=2e-3)
        w = (rot1 @ rot0.T - np.eye(3)) / eps  # skew(omega)
        np.testing.assert_allclose(jac[3:, j], [w[2, 1], w[0, 2], w[1, 0]], atol=2e-3)


def test_summarize_counts_first_episodes():
    # 2 scenes, 6 steps: scene 0 succeeds at step 2, then collides at step 5 (not counted);
    # scene 1 is truncated at step 4
    z = np.zeros((6, 2))
    h = {k: z.copy() for k in scripted.ROLLOUT_KEYS + ("truncated",)}
    h["episode_done"][[1, 4], 0] = 1
    h["success"][1, 0] = 1
    h["grasp_triggered"][0, 0] = 1
    h["collision_obstacle"][4, 0] = h["constraint_violation"][4, 0] = 1
    h["episode_done"][3, 1] = h["truncated"][3, 1] = 1
    h["episode_length"][:, 0] = [1, 2, 1, 2, 3, 1]
    h["episode_length"][:, 1] = [1, 2, 3, 4, 1, 2]
    out = scripted.summarize(h, episodes=1)
    assert out["episodes"] == 2
    assert out["success_rate"] == 0.5
    assert out["truncated_rate"] == 0.5
    assert out["collision_rate"]["obstacle"] == 0.0
    assert out["grasp_triggered_rate"] == 0.5
    assert out["mean_steps_to_success"] == 2.0
    out2 = scripted.summarize(h, episodes=2)
    assert out2["episodes"] == 3 and out2["collision_rate"]["obstacle"] == 1 / 3


def test_scripted_controller_grasps_lifts_and_holds_every_scene_as_native_does(env, reset_fn,
                                                                               step_fn):
    policy = jax.jit(scripted.make_policy(env))
    state = reset_fn(jax.random.PRNGKey(11))
    start = jax.device_get(state)
    ctrl = scripted.init_controller(env.config.num_envs)
    finished = np.zeros(env.config.num_envs, bool)
    success = np.zeros(env.config.num_envs, bool)
    rise = np.zeros(env.config.num_envs)
    phases = []
    for _ in range(env.config.task.max_episode_steps):
        action, ctrl = policy(ctrl, state)
        assert np.all(np.abs(np.asarray(action)) <= 1.0 + 1e-6)
        phases.append(np.asarray(ctrl.phase))
        state = step_fn(state, action)
        m = {k: np.asarray(v) for k, v in state.metrics.items()}
        first = ~finished & (m["episode_done"] > 0)
        success |= first & (m["success"] > 0)
        rise = np.where(first, m["target_rise"], rise)
        assert not np.any(first & (m["constraint_violation"] > 0)), m
        finished |= first
        if finished.all():
            break
    assert success.all(), "every scene grasps, lifts and holds its target within one episode"
    assert np.all(rise >= env.config.task.min_rise)
    # the same initial states on the native backend: the target ends the hold at the same height
    native = NativeGraspEnv(env.config, seed=0, nthread=1)
    obs = native.set_state(np.asarray(start.data.qpos, np.float64),
                           mocap_pos=np.asarray(start.data.mocap_pos, np.float64))
    native_policy = scripted.native_policy(native)
    ended = np.zeros(env.config.num_envs, bool)
    native_rise = np.zeros(env.config.num_envs)
    for _ in range(env.config.task.max_episode_steps):
        obs, _, _, terminated, truncated, info = native.step(native_policy(obs))
        first = ~ended & (terminated | truncated)
        assert np.all(info["metrics"]["success"][first] > 0)
        native_rise = np.where(first, info["metrics"]["target_rise"], native_rise)
        ended |= first
        if ended.all():
            break
    assert ended.all()
    np.testing.assert_allclose(native_rise, rise, atol=0.005)
    # it went through the pre-grasp point before descending
    phases = np.stack(phases)
    assert np.all(phases[0] == scripted.APPROACH) and np.all(phases.max(0) == scripted.DESCEND)


def test_rotation_error_is_zero_at_grasp_rotation():
    r = jnp.asarray(cmdp.GRASP_ROTATION, jnp.float32)
    np.testing.assert_allclose(np.asarray(scripted._rotation_error(r, r)), 0.0, atol=1e-7)


def test_first_episode_ends_reads_each_scene_at_its_first_done():
    z = np.zeros((5, 3))
    h = {"episode_done": z.copy(), "success": z.copy(), "target_rise": z.copy()}
    h["episode_done"][[1, 3], 0] = 1  # scene 0 ends twice: the first end counts
    h["success"][1, 0], h["target_rise"][1, 0] = 1, 0.07
    h["target_rise"][3, 0] = 0.02
    h["episode_done"][4, 1] = 1  # scene 1 ends at the last step; scene 2 never
    out = scripted.first_episode_ends(h)
    np.testing.assert_array_equal(out["finished"], [True, True, False])
    np.testing.assert_allclose(out["target_rise"][:2], [0.07, 0.0])
    np.testing.assert_array_equal(out["success"][:2], [1, 0])
