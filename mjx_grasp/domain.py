"""Domain randomisation of the training scenes, as pure functions shared by every backend.

Each scene draws its own physics and sensing at every reset, from N_DOMAIN_UNIFORMS uniforms
in [0, 1) that the backend draws with its own generator:

  * servo_gain: kp of the six arm position servos scaled (gainprm[0] and biasprm[1], kv kept);
  * joint_damping: the six arm joints' damping scaled;
  * friction: the pad-target contact pairs' friction scaled (all five coefficients);
  * target_mass: the target's mass and inertia scaled, and its inverse weights
    (body_invweight0, dof_invweight0: the constraint solver's scaling) divided by the same
    factor, which for a free body is exactly what mj_setConst would compute;
  * standoff: the target reset this far (m) off the obstacle, radially away from its axis;
  * latency: the action applied at control step t is the one computed at t - k, k drawn per
    episode from 0..max_latency; an episode's first k steps apply the zero action.

and, per episode, an error in the observed target x and y (Gaussian, std obs_bias_target metres,
as perturb.py's target_bias family), and, every control step, Gaussian noise of std
obs_noise_joints (entries 0-5) and
obs_noise_target (entries 9-11) on the observation, in the observation's normalised units (as
perturb.py's families of the same names). The same definitions as perturb.py's families, so a
policy trained over a range is evaluated on the same quantities. Every function works on NumPy
and on JAX arrays (the array module comes from the inputs), one scene or a batch.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_grasp import scene
from mjx_grasp.task import WORKSPACE_HIGH, WORKSPACE_LOW, _xp

SCALES = ("servo_gain", "joint_damping", "friction", "target_mass")
N_DOMAIN_UNIFORMS = len(SCALES) + 4  # the scales, then standoff, latency, two for target_bias


@dataclasses.dataclass(frozen=True)
class RandomizeConfig:
    """Ranges (low, high) drawn uniformly per scene at every reset; the defaults change
    nothing. ROBUST is the range `train.py --randomize` trains over."""

    servo_gain: tuple[float, float] = (1.0, 1.0)
    joint_damping: tuple[float, float] = (1.0, 1.0)
    friction: tuple[float, float] = (1.0, 1.0)
    target_mass: tuple[float, float] = (1.0, 1.0)
    standoff: tuple[float, float] = (0.0, 0.0)  # metres
    max_latency: int = 0  # control steps
    obs_noise_joints: float = 0.0  # std in observation units
    obs_noise_target: float = 0.0
    obs_bias_target: float = 0.0  # m: std in x and in y of a per-episode error of the target

    @property
    def physics(self) -> bool:
        """Whether any model field differs between scenes."""
        return any(tuple(getattr(self, k)) != (1.0, 1.0) for k in SCALES)

    @property
    def observation_noise(self) -> bool:
        return self.obs_noise_joints > 0 or self.obs_noise_target > 0

    @property
    def observation_bias(self) -> bool:
        return self.obs_bias_target > 0

    @property
    def enabled(self) -> bool:
        return (self.physics or self.observation_noise or self.observation_bias
                or self.max_latency > 0 or tuple(self.standoff) != (0.0, 0.0))

    def validate(self) -> None:
        for k in SCALES + ("standoff",):
            low, high = getattr(self, k)
            lowest = 0.0 if k == "standoff" else 1e-3
            if not lowest <= low <= high:
                raise ValueError(f"randomize.{k} must be a range (low, high) with "
                                 f"{lowest} <= low <= high, got {(low, high)}")
        if not isinstance(self.max_latency, (int, np.integer)) or not 0 <= self.max_latency <= 10:
            raise ValueError(f"randomize.max_latency must be an integer in 0..10 control steps, "
                             f"got {self.max_latency!r}")
        if self.obs_noise_joints < 0 or self.obs_noise_target < 0 or self.obs_bias_target < 0:
            raise ValueError("randomize.obs_noise_joints, obs_noise_target and obs_bias_target "
                             "are stds, >= 0")


#: What `train.py --randomize` draws from: every range covers its family's moderate
#: perturbation (docs/robustness.md).
ROBUST = RandomizeConfig(servo_gain=(0.6, 1.4), joint_damping=(0.6, 1.4), friction=(0.5, 2.0),
                         target_mass=(0.5, 3.0), standoff=(0.0, 0.006), max_latency=2,
                         obs_noise_joints=0.01, obs_noise_target=0.01, obs_bias_target=0.005)


def domain_from_uniforms(u, cfg: RandomizeConfig) -> dict:
    """N_DOMAIN_UNIFORMS uniforms in [0, 1) (last axis) -> one scene's (or a batch's) draw:
    each of SCALES, standoff (m) and latency (int32 control steps)."""
    xp = _xp(u)
    out = {}
    for i, k in enumerate(SCALES + ("standoff",)):
        low, high = getattr(cfg, k)
        out[k] = low + u[..., i] * (high - low)
    k = len(SCALES) + 1
    latency = xp.floor(u[..., k] * (cfg.max_latency + 1))
    out["latency"] = xp.clip(latency, 0, cfg.max_latency).astype(xp.int32)
    # Box-Muller: two uniforms -> two independent standard normals
    radius = xp.sqrt(-2.0 * xp.log(1.0 - u[..., k + 1]))
    angle = 2.0 * np.pi * u[..., k + 2]
    normal = xp.stack([radius * xp.cos(angle), radius * xp.sin(angle)], axis=-1)
    out["target_bias"] = target_bias_units(normal, cfg.obs_bias_target)
    return out


def target_bias_units(normal, std_m: float):
    """Standard normals (..., 2) -> a target x, y error of std std_m metres, in observation
    units (Eq. 1 scales positions by the workspace box)."""
    return normal * (std_m / (WORKSPACE_HIGH - WORKSPACE_LOW)[:2])


def field_masks(model) -> dict:
    """Which entries of each randomised model field of `model` (an MjModel of models/fr5.xml) a
    scale multiplies (1 there, 0 elsewhere), with the nominal values: field -> (nominal, mask,
    scale name, power of the scale)."""
    ids = scene.scene_ids(model)
    gain = np.zeros_like(model.actuator_gainprm)
    gain[ids.arm_actuators, 0] = 1.0
    bias = np.zeros_like(model.actuator_biasprm)
    bias[ids.arm_actuators, 1] = 1.0
    damping = np.zeros_like(model.dof_damping)
    damping[ids.arm_dof] = 1.0
    friction = np.zeros_like(model.pair_friction)
    friction[pad_target_pairs(model)] = 1.0
    mass = np.zeros_like(model.body_mass)
    mass[ids.target_body] = 1.0
    inertia = np.zeros_like(model.body_inertia)
    inertia[ids.target_body] = 1.0
    body_weight = np.zeros_like(model.body_invweight0)
    body_weight[ids.target_body] = 1.0
    dof_weight = np.zeros_like(model.dof_invweight0)
    dof_weight[ids.target_dof:ids.target_dof + 6] = 1.0
    subtree = np.zeros_like(model.body_subtreemass)
    subtree[ids.target_body] = 1.0
    return {
        "actuator_gainprm": (model.actuator_gainprm.copy(), gain, "servo_gain", 1),
        "actuator_biasprm": (model.actuator_biasprm.copy(), bias, "servo_gain", 1),
        "dof_damping": (model.dof_damping.copy(), damping, "joint_damping", 1),
        "pair_friction": (model.pair_friction.copy(), friction, "friction", 1),
        "body_mass": (model.body_mass.copy(), mass, "target_mass", 1),
        "body_inertia": (model.body_inertia.copy(), inertia, "target_mass", 1),
        "body_invweight0": (model.body_invweight0.copy(), body_weight, "target_mass", -1),
        "dof_invweight0": (model.dof_invweight0.copy(), dof_weight, "target_mass", -1),
        "dof_M0": (model.dof_M0.copy(), dof_weight, "target_mass", 1),
        "body_subtreemass": (model.body_subtreemass.copy(), subtree, "target_mass", 1),
    }


def pad_target_pairs(model) -> np.ndarray:
    """Indices of the contact pairs between a gripper pad and the target."""
    target = model.geom("target").id
    pads = {model.geom(n).id for n in scene.PADS}
    return np.array([p for p in range(model.npair)
                     if {int(model.pair_geom1[p]), int(model.pair_geom2[p])} in
                     ({target, pad} for pad in pads)], np.int64)


def scaled_fields(masks: dict, draw: dict, dtype=None) -> dict:
    """The randomised model fields of one scene (scalars in `draw`) or of a batch ((K,) each:
    fields (K, ...)): nominal * (1 + (scale ** power - 1) * mask)."""
    out = {}
    for name, (nominal, mask, scale, power) in masks.items():
        s = draw[scale]
        xp = _xp(s)
        s = xp.asarray(s)[(...,) + (None,) * nominal.ndim] ** power
        nominal_x, mask_x = (xp.asarray(a if dtype is None else a.astype(dtype))
                             for a in (nominal, mask))
        out[name] = nominal_x * (1.0 + (s - 1.0) * mask_x)
    return out


def target_standoff(target_xy, obstacle_xy, standoff):
    """The target's xy moved `standoff` metres further from the obstacle's axis."""
    xp = _xp(target_xy, standoff)
    away = target_xy - obstacle_xy
    away = away / xp.linalg.norm(away, axis=-1, keepdims=True)
    return target_xy + xp.asarray(standoff)[..., None] * away


#: The observation entries each noise family perturbs (Eq. 1: joints, TCP, target).
NOISE_COLUMNS = {"obs_noise_joints": slice(0, 6), "obs_noise_target": slice(9, 12)}


def noise_std(cfg: RandomizeConfig) -> np.ndarray:
    """The observation noise's std per entry (12,): joints, none on the TCP, the target."""
    std = np.zeros(12)
    for family, columns in NOISE_COLUMNS.items():
        std[columns] = getattr(cfg, family)
    return std


TARGET_XY_COLUMNS = slice(9, 11)  # Eq. 1's target x and y


def biased_observation(obs, target_bias):
    """obs (..., 12) with the per-episode target error target_bias (..., 2, observation units)
    added to the target's x and y."""
    xp = _xp(obs, target_bias)
    bias = xp.asarray(target_bias, dtype=obs.dtype)
    zero = xp.zeros(obs.shape[:-1] + (1,), dtype=obs.dtype)
    pad = [xp.broadcast_to(zero, obs.shape[:-1] + (9,)), bias,
           xp.broadcast_to(zero, obs.shape[:-1] + (obs.shape[-1] - 11,))]
    return obs + xp.concatenate(pad, axis=-1)


def noisy_observation(obs, normal, cfg: RandomizeConfig):
    """obs plus standard-normal draws `normal` (obs's shape) scaled by noise_std."""
    return obs + normal * noise_std(cfg).astype(np.float32)


def delayed_action(queue, action, latency):
    """A delay line per scene. queue (..., L, A): the last L actions, newest first; latency
    (...,) int in 0..L. Returns (the action to apply: `action` at latency 0, else the one of
    `latency` steps ago; the queue with `action` pushed)."""
    xp = _xp(queue, action)
    history = xp.concatenate([action[..., None, :], queue], axis=-2)
    index = xp.broadcast_to(xp.asarray(latency)[..., None, None], history.shape[:-2] + (1,)
                            + history.shape[-1:])
    applied = xp.take_along_axis(history, index, axis=-2)[..., 0, :]
    return applied, history[..., :-1, :]
