"""The MJCF: loads in MuJoCo and MJX, matches the FR5 DH kinematics, starts collision-free."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mjx_grasp.envs.mjx_import import mjx

from mjx_grasp import scene
from mjx_grasp import task as cmdp

# Standard DH (a, alpha, d) of the FR5 (fr5_facts), flange 0.100 m past the j6 anchor.
FR5_DH = ((0.0, np.pi / 2, 0.152), (-0.425, 0.0, 0.0), (-0.395, 0.0, 0.0),
          (0.0, np.pi / 2, 0.102), (0.0, -np.pi / 2, 0.102), (0.0, 0.0, 0.100))


def dh_flange(q):
    t = np.eye(4)
    for (a, alpha, d), theta in zip(FR5_DH, q):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return t


@pytest.fixture(scope="module")
def model():
    return scene.load_model()


@pytest.fixture(scope="module")
def ids(model):
    return scene.scene_ids(model)


def place(model, data, ids, arm_q, obstacle_xy=(0.55, 0.0), target_xy=(0.48, 0.0)):
    mujoco.mj_resetData(model, data)
    data.qpos[ids.arm_qpos] = arm_q
    data.qpos[ids.finger_qpos] = scene.FINGER_OPEN
    data.qpos[ids.target_qpos:ids.target_qpos + 3] = [*target_xy, ids.target_half_height]
    data.qpos[ids.target_qpos + 3:ids.target_qpos + 7] = [1.0, 0.0, 0.0, 0.0]
    data.mocap_pos[ids.obstacle_mocap] = [*obstacle_xy, ids.obstacle_half_height]
    mujoco.mj_forward(model, data)


def test_model_loads_in_mujoco_and_mjx(model, ids):
    assert model.nu == 8 and len(ids.arm_qpos) == 6
    mx = mjx.put_model(model, impl="jax")
    assert mx.nq == model.nq and mx.nv == model.nv
    # every robot contact sensor belongs to exactly one cost group
    groups = [ids.sensor_table, ids.sensor_obstacle, ids.sensor_self, ids.sensor_target_other,
              ids.sensor_pad_left, ids.sensor_pad_right]
    flat = np.concatenate(groups)
    assert len(flat) == len(set(flat.tolist())) == model.nsensordata
    assert all(len(g) > 0 for g in groups)


def test_missing_model_file_names_the_path(tmp_path):
    missing = tmp_path / "no_such_model.xml"
    with pytest.raises(FileNotFoundError, match="no_such_model.xml"):
        scene.load_model(missing)


def test_flange_matches_standard_dh(model, ids):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    flange = model.site("flange").id
    for q in [np.zeros(6)] + list(rng.uniform(ids.arm_range[:, 0], ids.arm_range[:, 1], (8, 6))):
        data.qpos[ids.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        t = dh_flange(q)
        np.testing.assert_allclose(data.site_xpos[flange], t[:3, 3], atol=1e-3)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), t[:3, :3], atol=1e-3)
    data.qpos[ids.arm_qpos] = 0.0
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.site_xpos[flange], [-0.820, -0.202, 0.050], atol=1e-3)


def test_tcp_pose_matches_mujoco_site(model, ids):
    data = mujoco.MjData(model)
    chain = scene.kinematic_chain(model)
    rng = np.random.default_rng(1)
    for q in rng.uniform(ids.arm_range[:, 0], ids.arm_range[:, 1], (6, 6)):
        data.qpos[ids.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        pos, rot = scene.tcp_pose(q, chain)
        np.testing.assert_allclose(pos, data.site_xpos[ids.tcp_site], atol=1e-9)
        np.testing.assert_allclose(rot, data.site_xmat[ids.tcp_site].reshape(3, 3), atol=1e-9)
        jpos, jrot = scene.tcp_pose(jnp.asarray(q, jnp.float32), chain)
        np.testing.assert_allclose(np.asarray(jpos), data.site_xpos[ids.tcp_site], atol=1e-4)
        np.testing.assert_allclose(np.asarray(jrot), data.site_xmat[ids.tcp_site].reshape(3, 3), atol=1e-4)


def test_home_pose_points_down_above_table(model, ids):
    data = mujoco.MjData(model)
    place(model, data, ids, scene.HOME_QPOS)
    tcp = data.site_xpos[ids.tcp_site]
    assert tcp[2] > 0.25
    assert cmdp.orientation_error_deg(data.site_xmat[ids.tcp_site].reshape(3, 3)) < 5.0


@pytest.mark.parametrize("range_margin", [0.0, 0.5])
def test_resets_are_collision_free(model, ids, range_margin):
    """200 random resets plus every corner of the joint-noise box (obstacle at its range
    corners), also on the widest training ranges EnvConfig accepts: no robot contact sensor
    fires at the initial state."""
    data = mujoco.MjData(model)
    cfg = cmdp.ResetConfig(range_margin=range_margin)
    rng = np.random.default_rng(2)
    uniforms = list(rng.uniform(size=(200, cmdp.N_RESET_UNIFORMS)))
    for joints in itertools.product((0.0, 1.0), repeat=6):
        uniforms.append(np.array([*joints, *rng.integers(0, 2, 3)], dtype=float))
    robot = np.concatenate([ids.sensor_table, ids.sensor_obstacle, ids.sensor_self,
                            ids.sensor_target_other, ids.sensor_pad_left, ids.sensor_pad_right])
    for u in uniforms:
        arm_q, obstacle_xy, target_xy = cmdp.reset_from_uniforms(
            u, scene.HOME_QPOS, ids.target_radius, ids.obstacle_radius, cfg)
        assert np.all(arm_q >= ids.arm_range[:, 0]) and np.all(arm_q <= ids.arm_range[:, 1])
        place(model, data, ids, arm_q, obstacle_xy, target_xy)
        fired = [model.sensor(s).name for s in range(model.nsensor)
                 if data.sensordata[model.sensor_adr[s]] > 0 and model.sensor_adr[s] in robot]
        assert not fired, (u, fired)
        # the target touches the obstacle side (centres one radius sum apart) and stands on the table
        gap = np.linalg.norm(np.asarray(target_xy) - np.asarray(obstacle_xy))
        assert gap == pytest.approx(ids.target_radius + ids.obstacle_radius, abs=1e-9)
        assert target_xy[0] < obstacle_xy[0]


def test_the_packaged_scene_is_the_top_level_models_fr5_xml():
    from pathlib import Path

    top = Path(__file__).resolve().parent.parent / "models" / "fr5.xml"
    assert scene.MODEL_PATH.read_bytes() == top.read_bytes(), (
        "models/fr5.xml and mjx_grasp/assets/fr5.xml differ: edit one, copy it over the other")
