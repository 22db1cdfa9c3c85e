"""The native MuJoCo backend: its own contract, and parity with the MJX env (impl="jax").

Parity: the native env takes the MJX env's exact state (qpos, qvel, ctrl, mocap, episode info)
and the same actions; both then step and must agree on observations, rewards, costs, flags and
metrics within PARITY_* below. Physics differ slightly (MJX float32, C float64): the target
settles into the table differently for a few steps after a reset (about 3e-4 m) and is squeezed
slightly differently by the closing fingers (about 1e-3 m). With actuator forces at their
forcerange limits MJX's implicitfast integrator departs further from C's (several mrad within
10 substeps at 0.2 rad servo error), so the scenarios keep the servos below saturation.
The MJX env and its jitted functions come from conftest's session fixtures.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp import task as cmdp
from mjx_grasp.config import METRIC_KEYS, EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv

# Measured worst cases over the rollout below, on CPU: obs 8.7e-4 (target y while the fingers
# squeeze it), else <= 3.6e-4 (target settling); reward 0.017 absolute, 1.1e-3 relative;
# distance 2.8e-4 m; orientation error 0.05 deg. Costs, flags and event metrics agree exactly.
PARITY_OBS_ATOL = 1.5e-3  # normalised observation units
PARITY_REWARD_ATOL, PARITY_REWARD_RTOL = 0.05, 2e-3
PARITY_DISTANCE_ATOL = 1e-3  # metres
PARITY_ORIENTATION_ATOL = 0.25  # degrees
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXACT_METRICS = ("success", "grasp_triggered", "grasp_failed", "collision_table",
                 "collision_obstacle", "collision_self", "collision_target", "target_knocked",
                 "constraint_violation", "diverged", "reward_danger", "cost_target",
                 "cost_others", "episode_done", "episode_cost", "episode_length")


def small_env(num_envs=3, **kw) -> NativeGraspEnv:
    return NativeGraspEnv(EnvConfig(num_envs=num_envs, **kw), seed=0, nthread=1)


def tcp_ik(m, q0, pos, rot=cmdp.GRASP_ROTATION, iters=100):
    """Arm angles putting the TCP at pos with rotation rot (damped least squares; tests only)."""
    ids = scene.scene_ids(m)
    d = mujoco.MjData(m)
    q = np.array(q0, float)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(iters):
        d.qpos[ids.arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        x, r = d.site_xpos[ids.tcp_site], d.site_xmat[ids.tcp_site].reshape(3, 3)
        err = np.concatenate([pos - x, 0.5 * sum(np.cross(r[:, k], rot[:, k]) for k in range(3))])
        mujoco.mj_jacSite(m, d, jp, jr, ids.tcp_site)
        jac = np.vstack([jp, jr])[:, ids.arm_dof]
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
    assert np.linalg.norm(err) < 1e-6
    return q


# ---- native contract ---------------------------------------------------------------------

def test_import_pulls_no_jax():
    code = "import mjx_grasp.envs.native_env, mjx_grasp.envs.gym_env, sys; assert 'jax' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_reset_and_step_contract():
    env = small_env()
    obs = env.reset()
    assert obs.shape == (3, 12) and obs.dtype == np.float32
    assert np.all((obs >= 0) & (obs <= 1))
    rng = np.random.default_rng(0)
    obs, reward, cost, terminated, truncated, info = env.step(rng.uniform(-1, 1, (3, 6)))
    assert obs.shape == (3, 12) and obs.dtype == np.float32
    for x in (reward, cost):
        assert x.shape == (3,) and x.dtype == np.float32 and np.all(np.isfinite(x))
    assert terminated.dtype == bool and truncated.dtype == bool
    assert set(info["metrics"]) == set(METRIC_KEYS)
    assert all(v.shape == (3,) and v.dtype == np.float32 for v in info["metrics"].values())
    assert info["final_obs"].shape == (3, 12)
    with pytest.raises(ValueError):
        env.step(np.zeros((2, 6)))


def test_thread_count_comes_from_the_environment_variable(monkeypatch):
    monkeypatch.setenv("MJX_GRASP_NATIVE_THREADS", "1")
    one = NativeGraspEnv(EnvConfig(num_envs=4))
    assert one.batch.nthread == 1
    two = NativeGraspEnv(EnvConfig(num_envs=4), nthread=2)
    actions = np.random.default_rng(0).uniform(-1, 1, (5, 4, 6))
    np.testing.assert_array_equal(one.reset(), two.reset())
    for a in actions:  # the thread count does not change the physics
        np.testing.assert_array_equal(one.step(a)[0], two.step(a)[0])
    monkeypatch.setenv("MJX_GRASP_NATIVE_THREADS", "one")
    with pytest.raises(ValueError, match="MJX_GRASP_NATIVE_THREADS"):
        NativeGraspEnv(EnvConfig(num_envs=2))


def test_reset_is_seeded_and_in_distribution():
    a, b = small_env(), small_env()
    np.testing.assert_array_equal(a.reset(seed=3), b.reset(seed=3))
    assert not np.array_equal(a.reset(seed=3), a.reset(seed=4))
    st, ids, rc = a.get_state(), a.ids, a.config.reset
    arm = st["qpos"][:, ids.arm_qpos]
    assert np.all(np.abs(arm - scene.HOME_QPOS) <= rc.joint_noise + 1e-12)
    obstacle = st["mocap_pos"][:, ids.obstacle_mocap]
    target = st["qpos"][:, ids.target_qpos:ids.target_qpos + 3]
    gap = np.linalg.norm(obstacle[:, :2] - target[:, :2], axis=1)
    np.testing.assert_allclose(gap, ids.target_radius + ids.obstacle_radius)
    np.testing.assert_array_equal(st["joint_target"], arm)
    np.testing.assert_array_equal(st["step"], 0)


def test_truncation_and_autoreset():
    cfg = dataclasses.replace(EnvConfig(num_envs=2), task=cmdp.TaskConfig(episode_length=4))
    env = NativeGraspEnv(cfg, seed=1, nthread=1)
    env.reset()
    total = np.zeros(2)
    for k in range(4):
        obs, reward, cost, terminated, truncated, info = env.step(np.zeros((2, 6)))
        total += reward
        assert not terminated.any()
        assert truncated.all() == (k == 3)
    m = info["metrics"]
    np.testing.assert_array_equal(m["episode_length"], 4)
    np.testing.assert_array_equal(m["episode_done"], 1)
    np.testing.assert_allclose(m["episode_return"], total, rtol=1e-5)
    assert not np.allclose(obs, info["final_obs"])  # obs is the fresh episode's
    np.testing.assert_array_equal(env.step_count, 0)
    np.testing.assert_array_equal(env.episode_return, 0)


def test_divergence_terminates_without_reward_or_cost(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to the working directory
    env = small_env(num_envs=2)
    env.reset()
    st = env.get_state()
    qvel = np.zeros_like(st["qvel"])
    qvel[0, env.ids.target_dof + 2] = 5e3  # beyond the env's |qvel| < 1e3 bound
    env.set_state(st["qpos"], qvel, st["ctrl"], st["mocap_pos"], st["joint_target"])
    # beyond MuJoCo's own limit: mj_step resets the scene and counts a warning
    env.batch.bind("qvel")[1, env.ids.arm_dof[0]] = 1e11
    obs, reward, cost, terminated, truncated, info = env.step(np.zeros((2, 6)))
    np.testing.assert_array_equal(info["metrics"]["diverged"], 1)
    np.testing.assert_array_equal(reward, 0)
    np.testing.assert_array_equal(cost, 0)
    assert terminated.all() and not truncated.any()
    assert np.all(np.isfinite(obs)) and np.all(np.abs(env.get_state()["qvel"]) < 1e3)


def test_set_state_round_trip():
    env = small_env(num_envs=2)
    env.reset(seed=5)
    st = env.get_state()
    other = small_env(num_envs=2)
    obs = other.set_state(st["qpos"], st["qvel"], st["ctrl"], st["mocap_pos"], st["joint_target"])
    np.testing.assert_allclose(obs, env.reset(seed=5), atol=1e-6)
    a = np.random.default_rng(2).uniform(-1, 1, (2, 6))
    env.set_state(st["qpos"], st["qvel"], st["ctrl"], st["mocap_pos"], st["joint_target"])
    out_a, out_b = env.step(a), other.step(a)
    np.testing.assert_array_equal(out_a[0], out_b[0])
    np.testing.assert_array_equal(out_a[1], out_b[1])


# ---- parity with the MJX env -------------------------------------------------------------

def _sync(native, state, ids=None):
    """Copies scenes `ids` (default all) of a batched MJX state into the native env."""
    sel = slice(None) if ids is None else ids
    g = lambda x: np.asarray(x)[sel]
    d, info = state.data, state.info
    return native.set_state(g(d.qpos), g(d.qvel), g(d.ctrl), g(d.mocap_pos), g(info.joint_target),
                            ids=ids, target_start=g(info.target_start), step=g(info.step),
                            grasp_timer=g(info.grasp_timer), episode_return=g(info.episode_return),
                            episode_cost=g(info.episode_cost))


def _pose(state, ids, index, arm_q, joint_target):
    """The MJX state with scene `index`'s arm at arm_q, servoing towards joint_target."""
    import jax.numpy as jnp

    qpos, ctrl = np.array(state.data.qpos), np.array(state.data.ctrl)
    jt = np.array(state.info.joint_target)
    qpos[index, ids.arm_qpos] = arm_q
    ctrl[index, ids.arm_actuators] = joint_target
    jt[index] = joint_target
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    data = state.data.replace(qpos=f32(qpos), ctrl=f32(ctrl),
                              qvel=state.data.qvel.at[index].set(0.0),
                              qacc_warmstart=state.data.qacc_warmstart.at[index].set(0.0))
    return state.replace(data=data, info=state.info.replace(joint_target=f32(jt)))


def _rollout(state, native, step_fn, actions, log):
    """Steps both backends through `actions`, appending per-step outputs; returns the MJX state."""
    import jax.numpy as jnp

    for a in actions:
        state = step_fn(state, jnp.asarray(a, jnp.float32))
        out = native.step(a)
        log.append(dict(mjx=state, native=out))
        done = np.asarray(state.terminated | state.truncated)
        if done.any():  # the backends draw different fresh states: continue from MJX's
            ids = np.flatnonzero(done)
            obs = _sync(native, state, ids)
            np.testing.assert_allclose(obs[ids], np.asarray(state.obs)[ids], atol=1e-5)
    return state


PHASE_A = cmdp.TaskConfig().post_grasp_steps + 2


@pytest.fixture(scope="module")
def parity_log(env, reset_fn, step_fn):
    """Two phases of 10 control steps on the conftest env's 2 scenes.

    A (PHASE_A steps): scene 0 from reset with random actions; scene 1 at a grasp pose (TCP
       4 mm above the target centre, grasp orientation): the grasp triggers, the fingers close,
       the env lifts and holds, success.
    B (10 steps): scene 0 just above the table and servoing into it; scene 1 beside the
       obstacle and servoing into it: collisions, costs, termination, auto-reset.
    """
    import jax

    assert env.config.num_envs == 2
    m, ids = env.mj_model, env.ids
    native = NativeGraspEnv(dataclasses.replace(env.config), seed=0, nthread=1)
    state = reset_fn(jax.random.PRNGKey(0))
    target = np.asarray(state.info.target_start[1])
    q = tcp_ik(m, scene.HOME_QPOS, target + [0, 0, 0.004])
    state = _pose(state, ids, 1, q, q)
    _sync(native, state)
    rng = np.random.default_rng(0)
    actions = np.zeros((PHASE_A, 2, 6))
    actions[:, 0] = rng.uniform(-1, 1, (PHASE_A, 6))
    log = []
    state = _rollout(state, native, step_fn, actions, log)

    q = tcp_ik(m, scene.HOME_QPOS, np.array([0.32, -0.25, 0.020]))
    state = _pose(state, ids, 0, q, tcp_ik(m, q, np.array([0.32, -0.25, 0.005])))
    o = np.asarray(state.data.mocap_pos[1, ids.obstacle_mocap])
    q = tcp_ik(m, scene.HOME_QPOS, o + [0, -0.118, 0.03])
    state = _pose(state, ids, 1, q, tcp_ik(m, q, o + [0, -0.10, 0.03]))
    _sync(native, state)
    _rollout(state, native, step_fn, np.zeros((10, 2, 6)), log)
    return log


def test_parity_observations_rewards_costs(parity_log):
    for k, entry in enumerate(parity_log):
        s, (obs, reward, cost, terminated, truncated, info) = entry["mjx"], entry["native"]
        msg = f"control step {k}"
        np.testing.assert_allclose(info["final_obs"], np.asarray(s.final_obs), atol=PARITY_OBS_ATOL, err_msg=msg)
        np.testing.assert_allclose(reward, np.asarray(s.reward), atol=PARITY_REWARD_ATOL,
                                   rtol=PARITY_REWARD_RTOL, err_msg=msg)
        np.testing.assert_array_equal(cost, np.asarray(s.cost), err_msg=msg)
        np.testing.assert_array_equal(terminated, np.asarray(s.terminated), err_msg=msg)
        np.testing.assert_array_equal(truncated, np.asarray(s.truncated), err_msg=msg)


def test_parity_metrics(parity_log):
    for k, entry in enumerate(parity_log):
        mjx_m, nat_m = entry["mjx"].metrics, entry["native"][5]["metrics"]
        for key in EXACT_METRICS:
            np.testing.assert_array_equal(nat_m[key], np.asarray(mjx_m[key]), err_msg=f"{key} @ {k}")
        np.testing.assert_allclose(nat_m["distance"], np.asarray(mjx_m["distance"]),
                                   atol=PARITY_DISTANCE_ATOL)
        np.testing.assert_allclose(nat_m["orientation_error"], np.asarray(mjx_m["orientation_error"]),
                                   atol=PARITY_ORIENTATION_ATOL)
        for key in ("reward_position", "reward_orientation", "episode_return"):
            np.testing.assert_allclose(nat_m[key], np.asarray(mjx_m[key]), atol=PARITY_REWARD_ATOL,
                                       rtol=PARITY_REWARD_RTOL, err_msg=f"{key} @ {k}")


def test_parity_every_reward_and_cost_term(parity_log):
    """Parity by construction: each term of task.REWARD_TERMS and task.COST_TERMS (the term
    definitions, not a hand list) comes out of both backends with the same values, and both
    report exactly METRIC_KEYS."""
    seen = {f"reward_{t}" for t in cmdp.REWARD_TERMS} | {f"cost_{t}" for t in cmdp.COST_TERMS}
    assert seen <= set(METRIC_KEYS)
    for k, entry in enumerate(parity_log):
        mjx_m, nat_m = entry["mjx"].metrics, entry["native"][5]["metrics"]
        assert set(nat_m) == set(mjx_m) == set(METRIC_KEYS)
        for term in cmdp.REWARD_TERMS:
            np.testing.assert_allclose(nat_m[f"reward_{term}"], np.asarray(mjx_m[f"reward_{term}"]),
                                       atol=PARITY_REWARD_ATOL, rtol=PARITY_REWARD_RTOL,
                                       err_msg=f"reward term {term} @ {k}")
        for term in cmdp.COST_TERMS:
            np.testing.assert_array_equal(nat_m[f"cost_{term}"], np.asarray(mjx_m[f"cost_{term}"]),
                                          err_msg=f"cost term {term} @ {k}")


def test_parity_rollout_covers_the_events(parity_log):
    """The scenarios above really exercise the grasp, both cost groups and auto-reset."""
    m = {key: np.stack([np.asarray(e["mjx"].metrics[key]) for e in parity_log]) for key in METRIC_KEYS}
    assert m["grasp_triggered"][:PHASE_A, 1].any() and m["success"][:PHASE_A, 1].any()
    assert m["collision_table"][PHASE_A:, 0].any() and m["collision_obstacle"][PHASE_A:, 1].any()
    assert m["episode_done"][:, 0].any() and m["episode_done"][:, 1].any()


@pytest.mark.parametrize("hold", [False, True])
def test_the_arm_stops_where_the_grasp_triggered_with_hold_at_grasp(hold):
    """A grasp pose servoing 0.05 rad further on: the grasp triggers on the first step; with
    hold_at_grasp the next step's servo targets are the joint angles the arm had reached."""
    task = cmdp.TaskConfig(hold_at_grasp=hold)
    env = NativeGraspEnv(EnvConfig(num_envs=1, task=task), seed=0, nthread=1)
    env.reset(seed=0)
    i = env.ids
    target = env._qpos[0, i.target_qpos:i.target_qpos + 3].copy()
    q = tcp_ik(env.mj_model, scene.HOME_QPOS, target + [0, 0, 0.004])
    ahead = q + 0.05
    qpos = env._qpos[:1].copy()
    qpos[0, i.arm_qpos] = q
    env.set_state(qpos, joint_target=ahead[None])
    env.step(np.zeros((1, 6)))
    assert env.grasp_timer[0] == 1
    reached = env._qpos[0, i.arm_qpos].copy()
    env.step(np.zeros((1, 6)))
    np.testing.assert_allclose(env.joint_target[0], reached if hold else ahead, atol=1e-9)
