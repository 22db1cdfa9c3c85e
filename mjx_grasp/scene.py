"""The FR5 grasping scene: where the MJCF lives and the names and ids the task needs."""

from __future__ import annotations

import dataclasses
import importlib.resources
import os
from pathlib import Path

import mujoco
import numpy as np

#: The scene, shipped inside the package (models/fr5.xml at the top level is the same file,
#: tests/test_model.py keeps the two equal).
MODEL_PATH = Path(str(importlib.resources.files("mjx_grasp").joinpath("assets", "fr5.xml")))

ARM_JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")
FINGER_JOINTS = ("finger_left", "finger_right")
#: The fingertip pads: each finger's flat face is two capsules, along its upper and lower edges.
PAD_GEOMS = {"left": ("pad_left_upper", "pad_left_lower"),
             "right": ("pad_right_upper", "pad_right_lower")}
PADS = PAD_GEOMS["left"] + PAD_GEOMS["right"]
#: Folded pose above the table, TCP about (0.30, 0.00, 0.35) m pointing down.
HOME_QPOS = np.array([0.347, -1.072, -1.827, -1.813, 1.571, -1.224])
FINGER_OPEN = 0.04
FINGER_CLOSED = 0.0


@dataclasses.dataclass(frozen=True)
class SceneIds:
    """Static indices into the model, computed once from names."""

    arm_qpos: np.ndarray  # (6,) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (6,) dof addresses of the arm joints
    arm_range: np.ndarray  # (6, 2) joint limits
    finger_qpos: np.ndarray  # (2,)
    target_qpos: int  # first qpos address of the target free joint (xyz, then quat)
    target_dof: int
    arm_actuators: np.ndarray  # (6,)
    finger_actuators: np.ndarray  # (2,)
    tcp_site: int
    target_body: int
    obstacle_mocap: int
    target_radius: float
    target_half_height: float
    obstacle_radius: float
    obstacle_half_height: float
    # Contact-sensor addresses in sensordata, grouped by cost term.
    sensor_table: np.ndarray
    sensor_obstacle: np.ndarray
    sensor_self: np.ndarray
    sensor_target_other: np.ndarray  # a non-pad robot geom touches the target
    sensor_pad_left: np.ndarray  # a left pad geom touches the target
    sensor_pad_right: np.ndarray


def model_path(path: str | os.PathLike | None = None) -> Path:
    path = Path(path) if path is not None else MODEL_PATH
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    return path


def load_model(path: str | os.PathLike | None = None) -> mujoco.MjModel:
    """Loads the MJCF; raises FileNotFoundError naming the path if it is missing."""
    return mujoco.MjModel.from_xml_path(str(model_path(path)))


def _robot_geoms(m: mujoco.MjModel) -> set[int]:
    root = m.body("base_link").id
    robot = set()
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        while b != 0 and b != root:
            b = m.body_parentid[b]
        if b == root:
            robot.add(g)
    return robot


def scene_ids(m: mujoco.MjModel) -> SceneIds:
    jid = [m.joint(n).id for n in ARM_JOINTS]
    fid = [m.joint(n).id for n in FINGER_JOINTS]
    robot = _robot_geoms(m)
    pads = {m.geom(n).id for n in PADS}
    table, obstacle, target = (m.geom(n).id for n in ("table", "obstacle", "target"))
    groups: dict[str, list[int]] = {k: [] for k in ("table", "obstacle", "self", "target", "pl", "pr")}
    for s in range(m.nsensor):
        if m.sensor_type[s] != mujoco.mjtSensor.mjSENS_CONTACT:
            continue
        if m.sensor_objtype[s] != mujoco.mjtObj.mjOBJ_GEOM or m.sensor_reftype[s] != mujoco.mjtObj.mjOBJ_GEOM:
            raise ValueError(f"contact sensor {m.sensor(s).name!r} must match geom1 and geom2")
        g1, g2 = int(m.sensor_objid[s]), int(m.sensor_refid[s])
        other = {g1, g2} - robot
        adr = int(m.sensor_adr[s])
        if not other:
            groups["self"].append(adr)
        elif other == {table}:
            groups["table"].append(adr)
        elif other == {obstacle}:
            groups["obstacle"].append(adr)
        elif other == {target}:
            pad = ({g1, g2} & pads)
            if not pad:
                groups["target"].append(adr)
            elif pad & {m.geom(n).id for n in PAD_GEOMS["left"]}:
                groups["pl"].append(adr)
            else:
                groups["pr"].append(adr)
    arr = lambda k: np.asarray(groups[k], dtype=np.int32)
    tgt_joint = m.body("target").jntadr[0]
    return SceneIds(
        arm_qpos=m.jnt_qposadr[jid].astype(np.int32),
        arm_dof=m.jnt_dofadr[jid].astype(np.int32),
        arm_range=m.jnt_range[jid].copy(),
        finger_qpos=m.jnt_qposadr[fid].astype(np.int32),
        target_qpos=int(m.jnt_qposadr[tgt_joint]),
        target_dof=int(m.jnt_dofadr[tgt_joint]),
        arm_actuators=np.array([m.actuator(f"a{i + 1}").id for i in range(6)], dtype=np.int32),
        finger_actuators=np.array([m.actuator(n).id for n in FINGER_JOINTS], dtype=np.int32),
        tcp_site=m.site("tcp").id,
        target_body=m.body("target").id,
        obstacle_mocap=int(m.body_mocapid[m.body("obstacle").id]),
        target_radius=float(m.geom_size[target, 0]),
        target_half_height=float(m.geom_size[target, 1]),
        obstacle_radius=float(m.geom_size[obstacle, 0]),
        obstacle_half_height=float(m.geom_size[obstacle, 1]),
        sensor_table=arr("table"),
        sensor_obstacle=arr("obstacle"),
        sensor_self=arr("self"),
        sensor_target_other=arr("target"),
        sensor_pad_left=arr("pl"),
        sensor_pad_right=arr("pr"),
    )


@dataclasses.dataclass(frozen=True)
class KinematicChain:
    """The arm as fixed transforms and z-axis hinges, for a TCP position without a physics call."""

    body_pos: np.ndarray  # (6, 3): arm bodies j1..j6, relative to their parents
    body_rot: np.ndarray  # (6, 3, 3)
    tool_pos: np.ndarray  # (3,): TCP in the j6 frame
    tool_rot: np.ndarray  # (3, 3)


def kinematic_chain(m: mujoco.MjModel) -> KinematicChain:
    def rot(q):
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, q)
        return r.reshape(3, 3)

    bodies = [m.body(f"j{i}_Link").id for i in range(1, 7)]
    for b in bodies:
        j = m.body_jntadr[b]
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or not np.allclose(m.jnt_axis[j], [0, 0, 1]) \
                or not np.allclose(m.jnt_pos[j], 0):
            raise ValueError("arm joints must be z-axis hinges at their body origins")
    base_pos = m.body_pos[m.body("base_link").id]
    pos = m.body_pos[bodies].copy()
    pos[0] = pos[0] + base_pos
    gripper = m.body("gripper_base").id
    site = m.site("tcp").id
    g_rot, s_rot = rot(m.body_quat[gripper]), rot(m.site_quat[site])
    return KinematicChain(
        body_pos=pos,
        body_rot=np.stack([rot(m.body_quat[b]) for b in bodies]),
        tool_pos=m.body_pos[gripper] + g_rot @ m.site_pos[site],
        tool_rot=g_rot @ s_rot,
    )


def link_frames(arm_q, chain: KinematicChain):
    """World positions (..., 6, 3) and rotations (..., 6, 3, 3) of the arm bodies j1..j6 at
    joint angles arm_q (..., 6), NumPy or JAX: each body frame after its joint's rotation."""
    xp = np if isinstance(arm_q, np.ndarray) else arm_q.__array_namespace__()
    dtype = arm_q.dtype
    batch = arm_q.shape[:-1]
    pos = xp.zeros(batch + (3,), dtype=dtype)
    r = xp.broadcast_to(xp.eye(3, dtype=dtype), batch + (3, 3))
    positions, rotations = [], []
    for i in range(6):
        pos = pos + r @ chain.body_pos[i].astype(dtype)
        c, s = xp.cos(arm_q[..., i]), xp.sin(arm_q[..., i])
        zero, one = xp.zeros_like(c), xp.ones_like(c)
        rz = xp.stack([xp.stack([c, -s, zero], axis=-1), xp.stack([s, c, zero], axis=-1),
                       xp.stack([zero, zero, one], axis=-1)], axis=-2)
        r = r @ chain.body_rot[i].astype(dtype) @ rz
        positions.append(pos)
        rotations.append(r)
    return xp.stack(positions, axis=-2), xp.stack(rotations, axis=-3)


def tcp_pose(arm_q, chain: KinematicChain):
    """TCP position (..., 3) and rotation (..., 3, 3) for joint angles arm_q (..., 6), NumPy
    or JAX."""
    positions, rotations = link_frames(arm_q, chain)
    pos, r = positions[..., -1, :], rotations[..., -1, :, :]
    return pos + r @ chain.tool_pos.astype(arm_q.dtype), r @ chain.tool_rot.astype(arm_q.dtype)


def pose_jacobian(arm_q, chain: KinematicChain, step: float = 1e-3):
    """(..., 6, 6) Jacobian of [TCP position, TCP rotation vector] w.r.t. the arm joints, by
    central differences of tcp_pose (NumPy or JAX, batched)."""
    xp = np if isinstance(arm_q, np.ndarray) else arm_q.__array_namespace__()
    offsets = step * xp.eye(6, dtype=arm_q.dtype)
    q = arm_q[..., None, :]
    p_plus, r_plus = tcp_pose(q + offsets, chain)  # (..., 6 joints, 3), (..., 6, 3, 3)
    p_minus, r_minus = tcp_pose(q - offsets, chain)
    dp = (p_plus - p_minus) / (2 * step)
    w = (r_plus - r_minus) @ xp.swapaxes(tcp_pose(arm_q, chain)[1], -1, -2)[..., None, :, :] / (2 * step)
    dw = xp.stack([w[..., 2, 1], w[..., 0, 2], w[..., 1, 0]], axis=-1)
    return xp.swapaxes(xp.concatenate([dp, dw], axis=-1), -1, -2)
