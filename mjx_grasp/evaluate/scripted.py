"""A classical grasp controller that drives the env through its normal action interface.

It shows the task is solvable under the env's action scale (EnvConfig.dtheta_max) and reset
ranges. Per control step and scene:
  1. phase "approach": move the TCP to a pre-grasp point pregrasp_height above the target
     centre in the grasp orientation (task.GRASP_ROTATION);
  2. phase "descend" (once the measured TCP is within switch_distance of that point): move
     straight down to the target centre, slowly (descent_step per step), where the env closes
     the gripper.
The Cartesian error (position, capped at max_linear_step per step, and orientation as a
rotation vector) is mapped to a joint increment by damped least squares on the Jacobian of
scene.tcp_pose, taken at the commanded joint targets; the increment is scaled down as a whole
(keeping its direction) so no joint exceeds dtheta_max, and the action is increment / dtheta_max.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import scene
from mjx_grasp import task as cmdp
from mjx_grasp.envs.env import EnvState, GraspEnv

APPROACH, DESCEND = 0, 1


@dataclasses.dataclass(frozen=True)
class ScriptedConfig:
    pregrasp_height: float = 0.10  # m above the target centre: the pad tips clear the obstacle
    switch_distance: float = 0.01  # measured TCP this close to the pre-grasp point: descend
    max_linear_step: float = 0.02  # m of position error fed to the solver per step (approach)
    descent_step: float = 0.005  # the same while descending: slow, so the servo lag stays small
    rotation_weight: float = 0.2  # m of position error per rad of orientation error
    damping: float = 0.02  # damped least squares lambda (in m)
    aim_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, world: aim off the target centre


@struct.dataclass
class ControllerState:
    phase: jax.Array  # APPROACH or DESCEND, per scene


def init_controller(num_envs: int) -> ControllerState:
    return ControllerState(phase=jnp.zeros((num_envs,), jnp.int32))


def _rotation_error(rot, rot_des):
    """Rotation vector (world frame, small-angle form) that turns rot towards rot_des."""
    return 0.5 * jnp.sum(jnp.cross(rot.T, rot_des.T), axis=0)


def _pose_jacobian(arm_q, chain):
    """(6, 6) Jacobian of [TCP position, TCP orientation] w.r.t. the arm joints."""
    pose = lambda q: scene.tcp_pose(q, chain)
    pos_jac, rot_jac = jax.jacfwd(pose)(arm_q)  # (3, 6), (3, 3, 6)
    rot = pose(arm_q)[1]
    # angular velocity of joint j: vee(dR/dq_j R^T)
    w = jnp.einsum("ikj,lk->jil", rot_jac, rot)  # (6 joints, 3, 3)
    ang_jac = jnp.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=0)
    return jnp.concatenate([pos_jac, ang_jac], axis=0)


def controller_step(chain, dtheta_max: float, cfg: ScriptedConfig, phase, joint_target,
                    tcp_measured, target_pos, episode_step):
    """One scene: (action in [-1, 1]^6, next phase)."""
    phase = jnp.where(episode_step == 0, APPROACH, phase)
    target_pos = target_pos + jnp.asarray(cfg.aim_offset, target_pos.dtype)
    pregrasp = target_pos + jnp.array([0.0, 0.0, cfg.pregrasp_height])
    at_pregrasp = jnp.linalg.norm(tcp_measured - pregrasp) < cfg.switch_distance
    phase = jnp.where(at_pregrasp, DESCEND, phase)
    goal = jnp.where(phase == DESCEND, target_pos, pregrasp)

    tcp, rot = scene.tcp_pose(joint_target, chain)
    # descending, the error is read from the measured TCP, so the servos' lag is corrected too
    pos_err = goal - jnp.where(phase == DESCEND, tcp_measured, tcp)
    norm = jnp.linalg.norm(pos_err)
    cap = jnp.where(phase == DESCEND, cfg.descent_step, cfg.max_linear_step)
    pos_err = pos_err * jnp.minimum(1.0, cap / jnp.maximum(norm, 1e-9))
    rot_err = _rotation_error(rot, jnp.asarray(cmdp.GRASP_ROTATION, rot.dtype))
    err = jnp.concatenate([pos_err, cfg.rotation_weight * rot_err])
    weights = jnp.array([1.0, 1.0, 1.0] + [cfg.rotation_weight] * 3)
    jac = _pose_jacobian(joint_target, chain) * weights[:, None]
    dq = jac.T @ jnp.linalg.solve(jac @ jac.T + cfg.damping**2 * jnp.eye(6), err)
    action = dq / dtheta_max
    action = action / jnp.maximum(1.0, jnp.max(jnp.abs(action)))
    return action, phase


def make_policy(env: GraspEnv, cfg: ScriptedConfig = ScriptedConfig()):
    """Batched policy: (ControllerState, EnvState) -> (actions (num_envs, 6), ControllerState)."""
    ids, chain, dtheta_max = env.ids, env.chain, env.config.dtheta_max

    def one(phase, state: EnvState):
        tcp = state.data.site_xpos[ids.tcp_site]
        target = state.data.qpos[ids.target_qpos:ids.target_qpos + 3]
        return controller_step(chain, dtheta_max, cfg, phase, state.info.joint_target, tcp, target,
                               state.info.step)

    def policy(ctrl: ControllerState, state: EnvState):
        action, phase = jax.vmap(one)(ctrl.phase, state)
        return action, ControllerState(phase=phase)

    return policy


def native_policy(env, cfg: ScriptedConfig = ScriptedConfig()):
    """The controller as a policy of a NativeGraspEnv, `policy(obs) -> actions`, for
    evaluation.evaluate_native: it reads the scenes' joint targets, joint angles, target
    positions and episode clocks from the env (the observation alone does not hold them)."""
    ids, dtheta_max = env.ids, env.config.dtheta_max
    chain = env.chain
    step_fn = jax.jit(jax.vmap(lambda phase, jt, tcp, target, t: controller_step(
        chain, dtheta_max, cfg, phase, jt, tcp, target, t)))
    phase = np.zeros(env.num_envs, np.int32)

    def policy(_obs):
        nonlocal phase
        qpos = env.get_state()["qpos"]
        tcp = scene.tcp_pose(qpos[:, ids.arm_qpos], chain)[0]
        target = qpos[:, ids.target_qpos:ids.target_qpos + 3]
        action, phase = step_fn(phase, np.float32(env.joint_target), np.float32(tcp),
                                np.float32(target), env.step_count)
        return np.asarray(action, np.float64)

    return policy


ROLLOUT_KEYS = ("episode_done", "success", "grasp_triggered", "grasp_failed", "dropped", "collision_table",
                "collision_obstacle", "collision_self", "collision_target", "target_knocked",
                "constraint_violation", "diverged", "episode_length", "episode_return", "episode_cost",
                "target_rise")


def rollout(env: GraspEnv, cfg: ScriptedConfig, state: EnvState, num_steps: int):
    """num_steps control steps of the batched env under the controller (lax.scan).

    Returns the final state and a dict of per-step metrics (ROLLOUT_KEYS plus "truncated"),
    each (num_steps, num_envs).
    """
    policy = make_policy(env, cfg)

    def body(carry, _):
        ctrl, s = carry
        action, ctrl = policy(ctrl, s)
        s = env.step(s, action)
        out = {k: s.metrics[k] for k in ROLLOUT_KEYS}
        out["truncated"] = s.truncated.astype(jnp.float32)
        return (ctrl, s), out

    ctrl0 = init_controller(state.obs.shape[0])
    (_, state), history = jax.lax.scan(body, (ctrl0, state), None, length=num_steps)
    return state, history


def first_episode_ends(history: dict[str, np.ndarray], keys=("success", "target_rise")) -> dict:
    """Each scene's value of every key at the end of its first episode (a `rollout` history),
    with "finished" saying which scenes ended one."""
    done = np.asarray(history["episode_done"]) > 0
    finished = done.any(axis=0)
    step = done.argmax(axis=0)
    scenes = np.arange(done.shape[1])
    out = {k: np.asarray(history[k])[step, scenes] for k in keys}
    out["finished"] = finished
    return out


def native_replay(config, qpos: np.ndarray, mocap_pos: np.ndarray, cfg: ScriptedConfig = ScriptedConfig(),
                  keys=("success", "target_rise")) -> dict:
    """The controller on the native backend from the given initial states (one per scene, as
    an MJX reset drew them): each scene's first episode's end, as first_episode_ends gives it."""
    from mjx_grasp.envs.native_env import NativeGraspEnv

    env = NativeGraspEnv(dataclasses.replace(config, num_envs=len(qpos)), seed=0)
    obs = env.set_state(np.asarray(qpos, np.float64), mocap_pos=np.asarray(mocap_pos, np.float64))
    policy = native_policy(env, cfg)
    out = {k: np.zeros(len(qpos)) for k in keys}
    finished = np.zeros(len(qpos), bool)
    for _ in range(config.task.max_episode_steps):
        obs, _, _, terminated, truncated, info = env.step(policy(obs))
        first = ~finished & (terminated | truncated)
        for k in keys:
            out[k] = np.where(first, info["metrics"][k], out[k])
        finished |= first
        if finished.all():
            break
    out["finished"] = finished
    return out


def summarize(history: dict[str, np.ndarray], episodes: int) -> dict:
    """Statistics of the first `episodes` finished episodes of every scene.

    history: per-step metrics, each (num_steps, num_envs), as `rollout` returns them. Rates are
    fractions of the counted episodes ending that way.
    """
    h = {k: np.asarray(v) for k, v in history.items()}
    done = h["episode_done"] > 0
    index = np.cumsum(done, axis=0)  # episodes finished so far, including this step
    counted = done & (index <= episodes)
    # steps inside a counted episode: one of the first `episodes`, and finished in the history
    in_counted = (index - done < np.minimum(episodes, index[-1]))
    n = int(counted.sum())
    rate = lambda k: float((h[k] > 0)[counted].sum() / max(n, 1))
    success = counted & (h["success"] > 0)
    out = {
        "episodes": n,
        "episodes_requested": int(episodes * done.shape[1]),
        "success_rate": rate("success"),
        "collision_rate": {k: rate(f"collision_{k}") for k in ("table", "obstacle", "self", "target")},
        "target_knocked_rate": rate("target_knocked"),
        "constraint_violation_rate": rate("constraint_violation"),
        # the grasp triggers at most once per episode
        "grasp_triggered_rate": float(((h["grasp_triggered"] > 0) & in_counted).sum() / max(n, 1)),
        "grasp_failed_rate": rate("grasp_failed"),
        "dropped_rate": rate("dropped"),
        "truncated_rate": rate("truncated"),
        "diverged_rate": rate("diverged"),
        "mean_steps_to_success": float(h["episode_length"][success].mean()) if success.any() else None,
        "mean_episode_return": float(h["episode_return"][counted].mean()) if n else None,
        "mean_episode_cost": float(h["episode_cost"][counted].mean()) if n else None,
    }
    return out
