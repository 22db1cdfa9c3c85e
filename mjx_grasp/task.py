"""The grasping CMDP as pure functions of physics quantities (paper Eq. 1-7).

Every function here works on NumPy arrays and on JAX arrays (traced or not): the array module
is taken from the inputs, so the MJX env, a plain-MuJoCo env and the tests share one definition
and this module never imports JAX.

Conventions (decisions the paper leaves open; the README's CMDP section lists them all):
  * Observation (Eq. 1): [6 joint angles, TCP xyz, target xyz], each mapped linearly to [0, 1]
    and clipped: joint angles by their joint limits, positions by WORKSPACE_LOW/HIGH.
  * Grasp frame: the TCP site frame has z along the approach axis and y along the finger
    closing axis. The correct grasp is top-down (z = world -z) with the fingers closing along
    world y. Tait-Bryan angles (extrinsic x-y-z: R = Rz(yaw) Ry(pitch) Rx(roll), in degrees) are
    taken of R_tcp @ GRASP_TO_PAPER, a fixed rotation chosen so that the correct grasp reads
    (roll, pitch, yaw) = (-90, 0, -90), the pose Eq. 4 rewards.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjx_grasp import scene

WORKSPACE_LOW = np.array([-0.2, -0.6, 0.0])
WORKSPACE_HIGH = np.array([1.0, 0.6, 0.8])

#: Desired TCP rotation (columns: the TCP frame's x, y, z axes in world coordinates).
GRASP_ROTATION = np.column_stack([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


def _rot_xyz_extrinsic(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


PAPER_GRASP_RPY_DEG = np.array([-90.0, 0.0, -90.0])
GRASP_TO_PAPER = GRASP_ROTATION.T @ _rot_xyz_extrinsic(*np.deg2rad(PAPER_GRASP_RPY_DEG))


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Reward, cost and termination constants. Defaults follow the paper where it gives them."""

    eta: float = 1000.0  # Eq. 3 success reward
    d_threshold: float = 0.015  # Eq. 3, metres
    position_scale: float = 2.0  # Eq. 3: -2 exp(4.3 d)
    position_rate: float = 4.3
    # Eq. 4 weights per squared degree: 30 deg off in every angle costs 1.35 per step, about
    # the position term at d = 0.4 m, so orientation never swamps reaching.
    k_orientation: tuple[float, float, float] = (5e-4, 5e-4, 5e-4)
    r_danger: float = -100.0  # Eq. 5
    c_target: float = 80.0  # Eq. 7
    c_others: float = 100.0
    orientation_tolerance_deg: float = 20.0  # geodesic angle to GRASP_ROTATION for a grasp
    knock_distance: float = 0.03  # target moved further than this in xy: knocked away
    knock_tilt_deg: float = 20.0  # or tilted more than this
    grasp_steps: int = 10  # control steps the gripper gets to close before success is judged
    episode_length: int = 100
    # "paper": Eq. 3-4's terms are paid every step. "progress": they are a potential, and each
    # step pays progress_scale times its change (so an episode's shaping sums to where it ended
    # minus where it began, and ending early by a collision earns nothing).
    shaping: str = "paper"
    progress_scale: float = 1.0
    # A collision ends the episode; with this on it also pays the step's shaping terms once for
    # each step left to the time limit, as if the arm had stood still there until then, so
    # that ending an episode early by a collision never scores better than waiting.
    early_end_penalty: bool = False
    # The policy also observes the TCP-to-target offset (target_offset_features), which Eq. 1
    # leaves for the network to compute from two absolute positions.
    observe_offset: bool = False
    # The policy also observes where the obstacle stands relative to the target
    # (obstacle_features). Eq. 1 has no obstacle: the paper's stands still, this scene's is
    # drawn anew at every reset (ResetConfig), so without it the state does not say which side
    # of the target the obstacle is on.
    observe_obstacle: bool = False
    # On the step after the grasp triggers, the arm's servo targets are set to the joint angles
    # it has reached, so the arm stops where the grasp triggered while the gripper closes. Off,
    # the targets stay as the last action left them, up to target_band ahead of the arm, and
    # the arm keeps moving (about 0.05 rad per joint at the default's speeds) into the closing.
    hold_at_grasp: bool = False
    # The policy also observes its own last observe_actions actions (newest first, clipped to
    # [-1, 1] as control_targets clips them), so under an action latency of up to that many
    # control steps it sees every command still on its way to the servos.
    observe_actions: int = 0
    # What the episode calls success. "lift": once the gripper has closed, the env raises the
    # TCP by lift_height over lift_steps control steps and holds it for hold_steps (0.5 s at
    # 50 Hz); the grasp succeeds if the target ends at least min_rise above where it stood,
    # with both pads on it and it moving no more than slip_limit relative to the TCP at every
    # step of the lift and hold, and is "dropped" otherwise. Eq. 3's eta is paid on that
    # success. "capture": the paper's, both pads on the target once the gripper has closed,
    # eta paid when the grasp triggers.
    success: str = "lift"
    # > 0: the grasp also waits until the target's axis is within this (m) of the TCP along the
    # pads' width (the TCP frame's x axis), so the gripper closes only with the target between
    # the flat of the pads (0: the paper's trigger, distance and orientation alone).
    centre_tolerance: float = 0.0
    lift_height: float = 0.08  # m
    lift_steps: int = 20
    hold_steps: int = 25
    min_rise: float = 0.05  # m
    slip_limit: float = 0.01  # m

    @property
    def post_grasp_steps(self) -> int:
        """Control steps an episode runs after its grasp triggers, at most."""
        if self.success == "capture":
            return self.grasp_steps + 1
        return self.grasp_steps + 1 + self.lift_steps + self.hold_steps

    @property
    def max_episode_steps(self) -> int:
        """The longest an episode can be: the time limit applies while approaching, and a
        grasp triggered on its last step still runs its close (and lift) to the end."""
        return self.episode_length + self.post_grasp_steps

    @property
    def observation_size(self) -> int:
        return (STATE_SIZE + 3 * self.observe_offset + 2 * self.observe_obstacle
                + ACTION_SIZE * self.observe_actions)

    def validate(self) -> None:
        if self.shaping not in SHAPINGS:
            raise ValueError(f"unknown shaping {self.shaping!r}; choose one of {SHAPINGS}")
        if self.episode_length < 1:
            raise ValueError("episode_length must be at least 1")
        if self.grasp_steps < 0 or self.d_threshold <= 0 or self.progress_scale <= 0:
            raise ValueError("grasp_steps must be >= 0, d_threshold and progress_scale positive")
        if self.success not in SUCCESS_MODES:
            raise ValueError(f"unknown success {self.success!r}; choose one of {SUCCESS_MODES}")
        if self.lift_steps < 1 or self.hold_steps < 0:
            raise ValueError(f"lift_steps must be >= 1 and hold_steps >= 0, got "
                             f"{self.lift_steps} and {self.hold_steps}")
        if self.centre_tolerance < 0:
            raise ValueError(f"centre_tolerance must be >= 0 (m; 0 turns it off), got "
                             f"{self.centre_tolerance}")
        if not 0 < self.min_rise <= self.lift_height or self.slip_limit <= 0:
            raise ValueError(f"min_rise must be in (0, lift_height = {self.lift_height}] and "
                             f"slip_limit positive, got {self.min_rise} and {self.slip_limit}")
        if (not isinstance(self.observe_actions, (int, np.integer)) or isinstance(self.observe_actions, bool)
                or not 0 <= self.observe_actions <= 10):
            raise ValueError(f"observe_actions must be an integer in 0..10 (actions the policy "
                             f"observes), got {self.observe_actions!r}")


SHAPINGS = ("paper", "progress")
SUCCESS_MODES = ("lift", "capture")
REWARD_TERMS = ("position", "orientation", "danger", "early_end")
COST_TERMS = ("target", "others")
EVENT_METRICS = ("success", "grasp_triggered", "grasp_failed", "dropped", "collision_table",
                 "collision_obstacle", "collision_self", "collision_target", "target_knocked",
                 "constraint_violation", "diverged")
#: Every per-step metric both backends report, derived from the term names.
METRIC_KEYS = (EVENT_METRICS + ("distance", "orientation_error", "target_rise", "slip")
               + tuple(f"reward_{k}" for k in REWARD_TERMS) + tuple(f"cost_{k}" for k in COST_TERMS)
               + ("episode_done", "episode_return", "episode_cost", "episode_length"))


def _xp(*arrays):
    for a in arrays:
        if not isinstance(a, (np.ndarray, np.generic, float, int, bool)):
            return a.__array_namespace__()
    return np


def normalise(x, low, high):
    xp = _xp(x)
    return xp.clip((x - low) / (high - low), 0.0, 1.0)


STATE_SIZE = 12  # Eq. 1
ACTION_SIZE = 6  # Eq. 2: one joint increment per arm joint


def observation(arm_q, tcp_pos, target_pos, joint_range):
    """Eq. 1: the 12-D state, every entry in [0, 1]."""
    xp = _xp(arm_q, tcp_pos, target_pos)
    return xp.concatenate([
        normalise(arm_q, joint_range[:, 0], joint_range[:, 1]),
        normalise(tcp_pos, WORKSPACE_LOW, WORKSPACE_HIGH),
        normalise(target_pos, WORKSPACE_LOW, WORKSPACE_HIGH),
    ], axis=-1)


#: Offsets (m) much smaller than this enter the observation linearly, larger ones saturate.
OFFSET_SCALE = 0.05


def policy_observation(obs, obstacle_offset, cfg: TaskConfig, past_actions=None):
    """The policy's observation from Eq. 1's state `obs` (..., STATE_SIZE): itself; with
    cfg.observe_offset also tanh(offset / OFFSET_SCALE) per axis, the offset from the TCP to
    the target read from obs's own (possibly noisy) positions, so a grasp's last centimetres
    are as visible to the policy as its first decimetres; with cfg.observe_obstacle also
    obstacle_offset (..., 2; obstacle_features) in units of OFFSET_SCALE; with
    cfg.observe_actions also past_actions (..., observe_actions, ACTION_SIZE; pushed_actions),
    flattened newest first."""
    if not (cfg.observe_offset or cfg.observe_obstacle or cfg.observe_actions):
        return obs
    xp = _xp(obs)
    parts = [obs]
    if cfg.observe_offset:
        scale = (WORKSPACE_HIGH - WORKSPACE_LOW).astype(obs.dtype)
        offset = (obs[..., 9:12] - obs[..., 6:9]) * scale
        parts.append(xp.tanh(offset / OFFSET_SCALE))
    if cfg.observe_obstacle:
        parts.append(xp.asarray(obstacle_offset, dtype=obs.dtype) / OFFSET_SCALE)
    if cfg.observe_actions:
        past = xp.asarray(past_actions, dtype=obs.dtype)
        parts.append(xp.reshape(past, past.shape[:-2] + (cfg.observe_actions * ACTION_SIZE,)))
    return xp.concatenate(parts, axis=-1)


def observation_parts(policy_obs, cfg: TaskConfig) -> dict:
    """policy_observation's output split back into its parts: "state" (..., STATE_SIZE) and,
    where cfg observes them, "offset", "obstacle_offset" (obstacle_features' units, metres) and
    "past_actions" (..., observe_actions, ACTION_SIZE)."""
    xp = _xp(policy_obs)
    parts, k = {"state": policy_obs[..., :STATE_SIZE]}, STATE_SIZE
    if cfg.observe_offset:
        parts["offset"], k = policy_obs[..., k:k + 3], k + 3
    if cfg.observe_obstacle:
        parts["obstacle_offset"], k = policy_obs[..., k:k + 2] * OFFSET_SCALE, k + 2
    if cfg.observe_actions:
        n = cfg.observe_actions * ACTION_SIZE
        parts["past_actions"] = xp.reshape(policy_obs[..., k:k + n], policy_obs.shape[:-1]
                                           + (cfg.observe_actions, ACTION_SIZE))
    return parts


def pushed_actions(past_actions, action):
    """The last actions (..., N, ACTION_SIZE), newest first, with `action` pushed in as
    control_targets reads it (non-finite entries 0, clipped to [-1, 1]) and the oldest dropped."""
    xp = _xp(past_actions, action)
    applied = xp.clip(xp.nan_to_num(xp.asarray(action, dtype=past_actions.dtype)), -1.0, 1.0)
    return xp.concatenate([applied[..., None, :], past_actions[..., :-1, :]], axis=-2)


def obstacle_features(obstacle_xy, target_pos):
    """The obstacle's xy relative to the target's true xy (..., 2), for policy_observation."""
    return obstacle_xy - target_pos[..., :2]


def tait_bryan_deg(tcp_rot):
    """(roll, pitch, yaw) in degrees of the TCP in the paper's convention (see module doc)."""
    xp = _xp(tcp_rot)
    r = tcp_rot @ GRASP_TO_PAPER
    pitch = -xp.arcsin(xp.clip(r[..., 2, 0], -1.0, 1.0))
    roll = xp.arctan2(r[..., 2, 1], r[..., 2, 2])
    yaw = xp.arctan2(r[..., 1, 0], r[..., 0, 0])
    return xp.stack([roll, pitch, yaw], axis=-1) * (180.0 / math.pi)


def wrap_deg(a):
    xp = _xp(a)
    return xp.mod(a + 180.0, 360.0) - 180.0


def orientation_error_deg(tcp_rot):
    """Geodesic angle between the TCP rotation and the grasp rotation."""
    xp = _xp(tcp_rot)
    cos = (xp.sum(tcp_rot * GRASP_ROTATION, axis=(-2, -1)) - 1.0) / 2.0
    return xp.arccos(xp.clip(cos, -1.0, 1.0)) * (180.0 / math.pi)


def grasp_triggered(distance, orientation_error, cfg: TaskConfig, lateral=None):
    """The gripper closes when the TCP is at the target in the grasp orientation (and, with
    cfg.centre_tolerance, the target's axis is within it along the pads' width: `lateral`)."""
    ready = (distance < cfg.d_threshold) & (orientation_error < cfg.orientation_tolerance_deg)
    if cfg.centre_tolerance > 0:
        ready = ready & (lateral <= cfg.centre_tolerance)
    return ready


def lateral_offset(offset, tcp_rot):
    """|the target's offset from the TCP along the TCP frame's x axis| (the pads' width)."""
    xp = _xp(offset, tcp_rot)
    return xp.abs(xp.sum(tcp_rot[..., :, 0] * offset, axis=-1))


def episode_events(distance, orientation_error, approaching, grasp_timer, hit_table, hit_obstacle,
                   hit_self, hit_target, knocked, holding, slip, rise, diverged,
                   cfg: TaskConfig, lateral=None) -> dict:
    """The step's events: grasp trigger and timer, constraint violations, success or failure.

    The gripper closes on the trigger; after grasp_steps control steps the grasp fails unless
    both pads hold the target and nothing collided. With cfg.success "capture" it succeeds
    there. With "lift" the env then lifts and holds (lift_phase): the target is dropped on the
    first step it loses a pad or slips more than slip_limit (slip: its offset from the TCP
    minus that offset when the close ended), and the grasp succeeds at the end of the hold if
    it has risen min_rise above where it stood (rise). Any collision ends the episode as a
    constraint violation, whatever the phase.
    """
    xp = _xp(distance, grasp_timer)
    reached = approaching & grasp_triggered(distance, orientation_error, cfg, lateral)
    grasp_timer = xp.where(reached | ~approaching, grasp_timer + 1, 0)
    closed = grasp_timer == cfg.grasp_steps + 1
    target_violation = (hit_target | knocked) & ~diverged
    others = (hit_table | hit_obstacle | hit_self) & ~diverged
    collided = target_violation | others
    sound = ~collided & ~diverged
    grasp_failed = closed & ~(holding & sound)
    if cfg.success == "capture":
        success = closed & holding & sound
        dropped = xp.zeros_like(success)
    else:
        lifting = grasp_timer > cfg.grasp_steps + 1
        in_hand = holding & (slip <= cfg.slip_limit)
        final = grasp_timer == cfg.post_grasp_steps
        success = final & in_hand & (rise >= cfg.min_rise) & sound
        dropped = lifting & sound & ~success & (~in_hand | final)
    return {"reached": reached, "grasp_timer": grasp_timer, "closed": closed,
            "target_violation": target_violation, "others": others, "collided": collided,
            "success": success, "grasp_failed": grasp_failed, "dropped": dropped}


def lift_phase(grasp_timer, cfg: TaskConfig):
    """Scenes whose arm the env raises this step: with cfg.success "lift", the lift_steps
    control steps after the close (grasp_timer is the step's incoming timer)."""
    if cfg.success != "lift":
        return grasp_timer < 0
    return (grasp_timer > cfg.grasp_steps) & (grasp_timer <= cfg.grasp_steps + cfg.lift_steps)


#: Damping (rad^2) of the least-squares step that turns the lift's TCP motion into joint motion.
LIFT_DAMPING = 1e-4


def lift_increment(joint_target, chain, cfg: TaskConfig):
    """Joint increments (..., 6) that raise the TCP of the servo targets joint_target by
    lift_height / lift_steps, its orientation held (damped least squares on
    scene.pose_jacobian)."""
    xp = _xp(joint_target)
    jac = scene.pose_jacobian(joint_target, chain)
    rise = xp.zeros(joint_target.shape[:-1] + (6,), dtype=joint_target.dtype)
    rise = rise + xp.asarray([0.0, 0.0, cfg.lift_height / cfg.lift_steps, 0.0, 0.0, 0.0],
                             dtype=joint_target.dtype)
    jt = xp.swapaxes(jac, -1, -2)
    normal = jt @ jac + LIFT_DAMPING * xp.eye(6, dtype=joint_target.dtype)
    return xp.linalg.solve(normal, (jt @ rise[..., None]))[..., 0]


#: Eq. 3's exponential reads the distance up to this (m), beyond any reachable TCP-target
#: distance, so that a target flung away by unstable physics cannot pay -2 exp(4.3 d) of any size.
SHAPING_DISTANCE_CAP = 2.0


def shaping_potential(distance, rpy_deg, cfg: TaskConfig):
    """Eq. 3's shaped part and Eq. 4, stacked on a last axis of 2 (position, orientation)."""
    xp = _xp(distance, rpy_deg)
    position = -cfg.position_scale * xp.exp(cfg.position_rate
                                            * xp.minimum(distance, SHAPING_DISTANCE_CAP))
    err = wrap_deg(rpy_deg - PAPER_GRASP_RPY_DEG)
    k = np.asarray(cfg.k_orientation)
    orientation = -xp.sum(k * err**2, axis=-1)
    return xp.stack([position, orientation], axis=-1)


def reward_terms(distance, rpy_deg, rewarded, collided, approaching, cfg: TaskConfig,
                 prev_potential=None, steps_left=None):
    """Eq. 3-6 as named terms (REWARD_TERMS), and the step's shaping potential.

    R_position is eta on the step the grasp is rewarded (`rewarded`: the trigger, d <
    d_threshold in the grasp orientation, for success "capture"; the success itself for
    "lift") and, while approaching, the shaping term otherwise: -2 exp(4.3 d) itself ("paper"), or progress_scale times its
    change since prev_potential ("progress"); R_orientation likewise. Position and orientation
    terms are zero while the gripper closes (its actions are ignored then). R_danger is added
    on any collision, and with early_end_penalty R_early_end: steps_left times the step's
    shaping terms. Returns (terms, potential).
    """
    xp = _xp(distance, rpy_deg)
    potential = shaping_potential(distance, rpy_deg, cfg)
    shaped = potential
    if cfg.shaping == "progress":
        shaped = cfg.progress_scale * (potential - prev_potential)
    early_end = xp.zeros_like(distance)
    if cfg.early_end_penalty:
        early_end = xp.where(collided & approaching,
                             steps_left * (shaped[..., 0] + shaped[..., 1]), 0.0)
    return {
        "position": xp.where(rewarded, cfg.eta, xp.where(approaching, shaped[..., 0], 0.0)),
        "orientation": xp.where(approaching, shaped[..., 1], 0.0),
        "danger": xp.where(collided, cfg.r_danger, 0.0),
        "early_end": early_end,
    }, potential


def cost_terms(target_violation, other_collision, cfg: TaskConfig):
    """Eq. 7: C_target for touching the target with anything but the pads or knocking it away,
    C_others for robot-obstacle, robot-table and self-collision."""
    xp = _xp(target_violation, other_collision)
    return {
        "target": xp.where(target_violation, cfg.c_target, 0.0),
        "others": xp.where(other_collision, cfg.c_others, 0.0),
    }


def target_knocked(target_pos, target_quat, target_start, cfg: TaskConfig):
    """Moved in xy by more than knock_distance, or its axis tilted beyond knock_tilt_deg."""
    xp = _xp(target_pos, target_quat)
    shift = xp.sqrt(xp.sum((target_pos[..., :2] - target_start[..., :2]) ** 2, axis=-1))
    qx, qy = target_quat[..., 1], target_quat[..., 2]
    cos_tilt = 1.0 - 2.0 * (qx**2 + qy**2)
    return (shift > cfg.knock_distance) | (cos_tilt < math.cos(math.radians(cfg.knock_tilt_deg)))


@dataclasses.dataclass(frozen=True)
class ResetConfig:
    """Initial-state distribution (decisions D of the spec).

    The arm starts at HOME_QPOS plus a uniform offset of up to joint_noise rad per joint (all
    such poses are collision-free, checked by tests). The obstacle stands at a uniform xy in
    the box below; the target stands on the table touching it, on the robot-facing side, at an
    angle within +-target_arc_deg of the -x direction around the obstacle axis.
    """

    joint_noise: float = 0.15
    obstacle_x: tuple[float, float] = (0.48, 0.62)
    obstacle_y: tuple[float, float] = (-0.15, 0.15)
    target_arc_deg: float = 20.0
    # Training only: each of a reset's uniforms goes to the nearer end of its range with this
    # probability (edge_biased), so the edges of the ranges come up far more often than a
    # uniform draw brings them. Evaluation always draws from the ranges as they are.
    edge_fraction: float = 0.0
    # Training only: this fraction of resets puts every uniform at the nearer end of its range
    # (cornered): a corner of the obstacle-target box with every joint at +-joint_noise, the
    # kind of reset the boundary set is made of, which independent draws almost never give.
    corner_fraction: float = 0.0
    # Training only: every range above is widened by this fraction of its width on each side
    # (joint_noise and target_arc_deg likewise), so the ends of the ranges evaluation draws
    # from lie inside what training saw. Evaluation always uses the ranges as they are.
    range_margin: float = 0.0


N_RESET_UNIFORMS = 9


def edge_biased(u, v, fraction: float):
    """Uniforms u with each entry moved to the nearer of 0 and 1 where v < fraction."""
    xp = _xp(u, v)
    return xp.where(v < fraction, xp.round(u), u)


def cornered(u, w, fraction: float):
    """Uniforms u (..., N_RESET_UNIFORMS) with every entry of a reset moved to the nearer of 0
    and 1 where its w (...,) < fraction."""
    xp = _xp(u, w)
    return xp.where(xp.asarray(w)[..., None] < fraction, xp.round(u), u)


def reset_from_uniforms(u, home_q, target_radius, obstacle_radius, cfg: ResetConfig):
    """Maps N_RESET_UNIFORMS uniforms in [0, 1) to (arm_q, obstacle_xy, target_xy).

    Each backend draws the uniforms with its own generator; the mapping is shared.
    """
    xp = _xp(u)
    if cfg.range_margin:
        u = 0.5 + (u - 0.5) * (1.0 + 2.0 * cfg.range_margin)
    arm_q = home_q + (2.0 * u[..., :6] - 1.0) * cfg.joint_noise
    ox = cfg.obstacle_x[0] + u[..., 6] * (cfg.obstacle_x[1] - cfg.obstacle_x[0])
    oy = cfg.obstacle_y[0] + u[..., 7] * (cfg.obstacle_y[1] - cfg.obstacle_y[0])
    phi = (2.0 * u[..., 8] - 1.0) * math.radians(cfg.target_arc_deg)
    gap = target_radius + obstacle_radius
    obstacle_xy = xp.stack([ox, oy], axis=-1)
    target_xy = xp.stack([ox - gap * xp.cos(phi), oy + gap * xp.sin(phi)], axis=-1)
    return arm_q, obstacle_xy, target_xy


# ---- one control step, shared by every backend ------------------------------------------------

def control_targets(joint_target, arm_q, action, approaching, joint_range, dtheta_max: float,
                    target_band: float, hold=None, lift=None):
    """Eq. 2 before physics: the new servo targets of the arm (a * dtheta_max added to the old
    ones while approaching, kept within target_band of the joint angles and inside the joint
    limits; the joint angles themselves where `hold`; `lift`, the env's lift increments, added
    where given) and the finger command (open while approaching, closed once the grasp
    triggered). Non-finite actions count as 0, and actions are clipped to [-1, 1]."""
    xp = _xp(joint_target, arm_q, action)
    action = xp.clip(xp.nan_to_num(action), -1.0, 1.0)
    delta = xp.where(approaching[..., None], action * dtheta_max, 0.0)
    if lift is not None:
        delta = delta + lift
    if hold is not None:
        joint_target = xp.where(hold[..., None], arm_q, joint_target)
    target = xp.clip(joint_target + delta, arm_q - target_band, arm_q + target_band)
    target = xp.clip(target, joint_range[:, 0], joint_range[:, 1])
    finger = xp.where(approaching, scene.FINGER_OPEN, scene.FINGER_CLOSED)
    return target, finger


def arm_holds(grasp_timer, cfg: TaskConfig):
    """control_targets' `hold`: with hold_at_grasp, the scenes on the first step of the
    closing; without, None."""
    return grasp_timer == 1 if cfg.hold_at_grasp else None


def staggered_clock(u, cfg: TaskConfig):
    """Step counters that spread a batch's first episodes over the time limit: uniforms in
    [0, 1) -> integers in [0, episode_length), so the first episodes truncate at different times
    and episode ends are not synchronised across scenes afterwards."""
    xp = _xp(u)
    return xp.floor(u * cfg.episode_length).astype(xp.int32)


def initial_bookkeeping(tcp_pos, tcp_rot, target_pos, joint_target, cfg: TaskConfig) -> dict:
    """An episode's bookkeeping at its reset (keys of post_physics_step's `book`)."""
    xp = _xp(tcp_pos, target_pos)
    distance = xp.linalg.norm(tcp_pos - target_pos, axis=-1)
    zero = xp.zeros_like(distance)
    return {"step": xp.zeros(distance.shape, dtype=xp.int32),
            "grasp_timer": xp.zeros(distance.shape, dtype=xp.int32),
            "joint_target": joint_target, "target_start": target_pos,
            "grip_offset": xp.zeros_like(target_pos),
            "potential": shaping_potential(distance, tait_bryan_deg(tcp_rot), cfg),
            "episode_return": zero, "episode_cost": zero}


def post_physics_step(readout: dict, book: dict, cfg: TaskConfig, joint_range):
    """Everything after physics in one control step, for one scene or a batch (leading axes).

    readout: what physics produced, NaN-free (arm_q, tcp_pos, tcp_rot, target_pos, target_quat),
    contact flags OR-ed over the substeps (hit_table, hit_obstacle, hit_self, hit_target),
    holding (both pads touch the target now), diverged, and approaching (the gripper was open
    at the start of the step). book: the episode's bookkeeping (initial_bookkeeping's keys,
    joint_target already the step's new targets).

    Returns (out, book): out holds obs, reward, cost, terminated (success, constraint violation,
    failed grasp, dropped target or divergence), truncated (the step limit, reached while
    approaching: a triggered grasp runs to its end), done and metrics (METRIC_KEYS), in
    the inputs' dtypes; book is the bookkeeping after the step. A diverged step pays no reward
    and no cost and ends the episode.
    """
    xp = _xp(readout["tcp_pos"], readout["target_pos"])
    r = readout
    approaching, diverged = r["approaching"], r["diverged"]
    # A diverged scene's contacts and pose are not the robot's doing (MuJoCo may have reset it).
    hits = {k: r[k] & ~diverged for k in ("hit_table", "hit_obstacle", "hit_self", "hit_target")}
    # Once the env lifts it, where the target goes is the grasp's doing: dropped, not knocked.
    lifted = book["grasp_timer"] > cfg.grasp_steps
    knocked = (target_knocked(r["target_pos"], r["target_quat"], book["target_start"], cfg)
               & ~diverged & ~lifted)
    offset = r["target_pos"] - r["tcp_pos"]
    distance = xp.linalg.norm(offset, axis=-1)
    slip = xp.linalg.norm(offset - book["grip_offset"], axis=-1)
    rise = r["target_pos"][..., 2] - book["target_start"][..., 2]
    orient_err = orientation_error_deg(r["tcp_rot"])
    rpy = tait_bryan_deg(r["tcp_rot"])
    ev = episode_events(distance, orient_err, approaching, book["grasp_timer"], hits["hit_table"],
                        hits["hit_obstacle"], hits["hit_self"], hits["hit_target"], knocked,
                        r["holding"], slip, rise, diverged, cfg,
                        lateral_offset(offset, r["tcp_rot"]))
    step = book["step"] + 1
    rewarded = ev["reached"] if cfg.success == "capture" else ev["success"]
    r_terms, potential = reward_terms(distance, rpy, rewarded, ev["collided"], approaching,
                                      cfg, book["potential"], cfg.episode_length - step)
    c_terms = cost_terms(ev["target_violation"], ev["others"], cfg)
    reward = xp.where(diverged, 0.0, sum(r_terms[k] for k in REWARD_TERMS))
    cost = xp.where(diverged, 0.0, sum(c_terms[k] for k in COST_TERMS))
    terminated = ev["success"] | ev["grasp_failed"] | ev["dropped"] | ev["collided"] | diverged
    truncated = (step >= cfg.episode_length) & (ev["grasp_timer"] == 0) & ~terminated
    done = terminated | truncated
    grip_offset = xp.where(ev["closed"][..., None], offset, book["grip_offset"])
    new_book = {**book, "step": step, "grasp_timer": ev["grasp_timer"], "potential": potential,
                "grip_offset": grip_offset,
                "episode_return": book["episode_return"] + reward,
                "episode_cost": book["episode_cost"] + cost}
    events = {"success": ev["success"], "grasp_triggered": ev["reached"],
              "grasp_failed": ev["grasp_failed"], "dropped": ev["dropped"],
              "collision_table": hits["hit_table"],
              "collision_obstacle": hits["hit_obstacle"], "collision_self": hits["hit_self"],
              "collision_target": hits["hit_target"], "target_knocked": knocked,
              "constraint_violation": ev["collided"], "diverged": diverged}
    metrics = {**events, "distance": distance, "orientation_error": orient_err,
               "target_rise": rise, "slip": slip,
               **{f"reward_{k}": r_terms[k] for k in REWARD_TERMS},
               **{f"cost_{k}": c_terms[k] for k in COST_TERMS},
               "episode_done": done, "episode_return": new_book["episode_return"],
               "episode_cost": new_book["episode_cost"], "episode_length": step}
    obs = observation(r["arm_q"], r["tcp_pos"], r["target_pos"], joint_range)
    out = {"obs": obs, "reward": reward, "cost": cost, "terminated": terminated,
           "truncated": truncated, "done": done, "metrics": metrics}
    return out, new_book
