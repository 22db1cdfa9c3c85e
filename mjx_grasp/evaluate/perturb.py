"""Perturbations of the grasping task for robustness evaluation, NumPy and plain MuJoCo only.

One perturbation at a time (a family and a magnitude, FAMILIES), evaluated on the native
backend with fixed reset uniforms:

  * obs_noise_joints, obs_noise_target: i.i.d. Gaussian noise, drawn every control step, added
    to the joint-angle part (entries 0-5) or the target-position part (entries 9-11) of the
    observation the policy sees (the TCP part, 6-8, and the env itself are untouched). The
    magnitude is the std itself, the same for every entry, in the observation's own normalised
    units: Eq. 1 (task.observation) maps each joint angle by its limits and each position by the
    workspace box to [0, 1], so a std of 0.01 is 1 % of each joint's range, or 1.2 cm in x and y
    and 0.8 cm in z of the target (noise_units gives one unit per entry in radians / metres). It
    does not depend on any policy (not on a policy's normaliser obs_std), so every policy sees
    the same noise. Noisy observations are not clipped to [0, 1].
  * target_bias: the observed target position off by a per-episode error, drawn once per scene
    from a Gaussian of std `magnitude` metres in x and in y (z exact), as a camera's
    calibration error would be; the offset entries (observe_offset) are read from it.
  * latency: the action applied at control step t is the one the policy computed at t - k; the
    first k steps apply the zero action (the arm holds its servo targets).
  * servo_gain: kp of the six arm position servos (gainprm[0] and biasprm[1]) scaled, kv kept.
  * joint_damping: the six arm joints' damping scaled.
  * friction: the friction of the pad-target contact pairs scaled (all five coefficients). All
    contacts in the scene are explicit <pair>s, which take their own friction (default 1), not
    the geoms' friction attribute; the target's pairs with the table and the obstacle are kept.
  * target_mass: the target's mass and inertia scaled.
  * target_radius: the target cylinder's radius changed (metres); the reset places it touching
    the obstacle at its new radius (the env reads the radius from the edited model).
  * standoff: the target reset this far (metres) off the obstacle, radially away from its axis.
  * beyond_box: the obstacle (and the target standing against it) reset outside the training
    box: every obstacle centre lies on the outline of the box grown by the magnitude (metres)
    on each side, so each scene is exactly that far beyond the box (in x and y at the corners);
    the place along the outline comes from the obstacle-x uniform, the rest of the reset is
    unchanged. The target's arc around the obstacle stays as in training.

Magnitude IDENTITY[kind] (0, or a scale of 1) leaves the task untouched: evaluate() is then
bit for bit evaluation.evaluate_native.

Success is the task's own (evaluation.summarize): grasp, lift and hold.
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Callable

import mujoco
import mujoco.batch
import numpy as np

from mjx_grasp import scene
from mjx_grasp import domain
from mjx_grasp import task as cmdp
from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv


@dataclasses.dataclass(frozen=True)
class Family:
    kind: str  # noise | bias | latency | scale | offset | standoff | beyond
    magnitudes: tuple
    moderate: float
    unit: str
    label: str


IDENTITY = {"noise": 0.0, "bias": 0.0, "latency": 0, "scale": 1.0, "offset": 0.0,
            "standoff": 0.0, "beyond": 0.0}

FAMILIES = {
    "obs_noise_joints": Family("noise", (0.005, 0.01, 0.02, 0.05), 0.01,
                               "std in obs units (x joint range)",
                               "observation noise on the joint angles"),
    "obs_noise_target": Family("noise", (0.005, 0.01, 0.02, 0.05), 0.01,
                               "std in obs units (x workspace size)",
                               "observation noise on the target position"),
    "target_bias": Family("bias", (0.002, 0.005, 0.01), 0.005, "m, std in x and in y",
                          "per-episode error in the observed target position"),
    "latency": Family("latency", (1, 2, 3), 2, "control steps (20 ms)", "action latency"),
    "servo_gain": Family("scale", (0.5, 0.75, 1.25, 1.5), 0.75, "x kp", "arm servo gain kp"),
    "joint_damping": Family("scale", (0.5, 0.75, 1.25, 1.5), 0.75, "x damping",
                            "arm joint damping"),
    "friction": Family("scale", (0.5, 2.0), 2.0, "x friction", "pad and target friction"),
    "target_mass": Family("scale", (0.5, 2.0, 4.0), 2.0, "x mass", "target mass"),
    "target_radius": Family("offset", (-0.004, -0.002, 0.002, 0.004), -0.002, "m",
                            "target radius change"),
    "standoff": Family("standoff", (0.002, 0.005, 0.010), 0.005, "m",
                       "target standing off the obstacle"),
    "beyond_box": Family("beyond", (0.01, 0.025, 0.05), 0.025, "m",
                         "obstacle beyond the training box"),
}
NOISE_COLUMNS = domain.NOISE_COLUMNS
ARM_ACTUATORS = tuple(f"a{i + 1}" for i in range(6))


def _found(sensordata: np.ndarray, adr: np.ndarray) -> np.ndarray:
    return np.any(sensordata[:, adr] > 0, axis=1) if adr.size else np.zeros(len(sensordata), bool)


@dataclasses.dataclass(frozen=True)
class Perturbation:
    family: str | None = None  # None: nominal
    magnitude: float = 0.0

    def __post_init__(self):
        if self.family is not None and self.family not in FAMILIES:
            raise ValueError(f"unknown perturbation family {self.family!r}; choose from "
                             f"{', '.join(FAMILIES)}")

    @property
    def kind(self) -> str | None:
        return FAMILIES[self.family].kind if self.family else None

    @property
    def is_nominal(self) -> bool:
        return self.family is None or self.magnitude == IDENTITY[self.kind]


NOMINAL = Perturbation()


# ---- model edits ----------------------------------------------------------------------------

def edit_spec(spec: mujoco.MjSpec, p: Perturbation) -> None:
    """Applies a model family's edit to an MjSpec of models/fr5.xml (other families: none)."""
    if p.is_nominal:
        return
    m = p.magnitude
    if p.family == "servo_gain":
        for name in ARM_ACTUATORS:
            a = spec.actuator(name)
            a.gainprm[0] *= m
            a.biasprm[1] *= m
    elif p.family == "joint_damping":
        for name in scene.ARM_JOINTS:
            spec.joint(name).damping = spec.joint(name).damping * m
    elif p.family == "friction":
        for pair in spec.pairs:
            names = {pair.geomname1, pair.geomname2}
            if "target" in names and names & set(scene.PADS):
                pair.friction = pair.friction * m
    elif p.family == "target_mass":
        body = spec.body("target")
        body.mass *= m
        body.inertia = body.inertia * m
    elif p.family == "target_radius":
        geom = spec.geom("target")
        if geom.size[0] + m <= 0:
            raise ValueError(f"target radius {geom.size[0]} + {m} is not positive")
        geom.size[0] += m


MODEL_FAMILIES = ("servo_gain", "joint_damping", "friction", "target_mass", "target_radius")


def perturbed_spec(p: Perturbation, model_path=None) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(scene.model_path(model_path)))
    edit_spec(spec, p)
    return spec


def perturbed_model(p: Perturbation, model_path=None) -> mujoco.MjModel | None:
    """The scene compiled with p's edit, or None where p edits no model."""
    if p.is_nominal or p.family not in MODEL_FAMILIES:
        return None
    return perturbed_spec(p, model_path).compile()


# ---- observations, actions, resets -----------------------------------------------------------

def noise_units(model: mujoco.MjModel | None = None) -> np.ndarray:
    """What one unit of noise magnitude is per observation entry (12,), from Eq. 1's scaling:
    each arm joint's range (rad, entries 0-5), then the workspace box's size (m) for the TCP
    (6-8) and the target (9-11). `model`: the scene (default models/fr5.xml)."""
    from mjx_grasp import task

    model = scene.load_model() if model is None else model
    joint_range = np.diff(scene.scene_ids(model).arm_range, axis=1)[:, 0]
    box = task.WORKSPACE_HIGH - task.WORKSPACE_LOW
    return np.concatenate([joint_range, box, box])


def target_bias(rng: np.random.Generator, n: int, std: float) -> np.ndarray:
    """Per-scene errors (n, 2) of the observed target x and y, in observation units, for a
    std of `std` metres."""
    return domain.target_bias_units(rng.standard_normal((n, 2)), std)


def add_noise(obs: np.ndarray, rng: np.random.Generator, columns: slice,
              std) -> np.ndarray:
    """obs (N, D) with Gaussian noise of std `std` (a scalar, or one per column of `columns`)
    added to `columns`, in the observation's own units."""
    out = np.array(obs, np.float64)
    part = out[:, columns]
    out[:, columns] = part + rng.standard_normal(part.shape) * std
    return out


class ActionDelay:
    """A k-step delay line (domain.delayed_action): push(a_t) returns a_{t-k}; zeros for the
    first k pushes."""

    def __init__(self, k: int, shape: tuple):
        if k < 0:
            raise ValueError(f"latency must be >= 0, got {k}")
        self.k = int(k)
        self._queue = np.zeros(shape[:-1] + (self.k, shape[-1]))
        self._latency = np.full(shape[:-1], self.k)

    def push(self, action) -> np.ndarray:
        if self.k == 0:
            return np.asarray(action)
        applied, self._queue = domain.delayed_action(self._queue, np.asarray(action, np.float64),
                                                     self._latency)
        return applied


def widened_reset(reset, beyond: float):
    """The ResetConfig with the obstacle box grown by `beyond` on every side."""
    (x0, x1), (y0, y1) = reset.obstacle_x, reset.obstacle_y
    return dataclasses.replace(reset, obstacle_x=(x0 - beyond, x1 + beyond),
                               obstacle_y=(y0 - beyond, y1 + beyond))


def outline_uniforms(u: np.ndarray, reset, beyond: float) -> np.ndarray:
    """Uniforms that, under widened_reset(reset, beyond), put each obstacle on the outline of the
    widened box, at arc length u[:, 6] of its perimeter (u[:, 7] unused); the rest unchanged."""
    wide = widened_reset(reset, beyond)
    (x0, x1), (y0, y1) = wide.obstacle_x, wide.obstacle_y
    w, h = x1 - x0, y1 - y0
    s = np.asarray(u[:, 6], np.float64) * 2.0 * (w + h)
    x = np.select([s < w, s < w + h, s < 2 * w + h], [x0 + s, x1, x1 - (s - w - h)], x0)
    y = np.select([s < w, s < w + h, s < 2 * w + h], [y0, y0 + (s - w), y1],
                  y1 - (s - 2 * w - h))
    out = np.array(u, np.float64)
    out[:, 6] = np.clip((x - x0) / w, 0.0, 1.0)
    out[:, 7] = np.clip((y - y0) / h, 0.0, 1.0)
    return out


def box_distance(xy: np.ndarray, reset) -> np.ndarray:
    """How far each point lies outside the obstacle box of `reset` per axis, max over x and y."""
    (x0, x1), (y0, y1) = reset.obstacle_x, reset.obstacle_y
    dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0.0)
    return np.maximum(dx, dy)


# ---- the env ---------------------------------------------------------------------------------

class PerturbedGraspEnv(NativeGraspEnv):
    """NativeGraspEnv on an edited model (`model`, same layout as the scene), with the target
    reset `standoff` metres off the obstacle."""

    def __init__(self, config: EnvConfig = EnvConfig(), seed: int = 0, nthread: int | None = None,
                 model: mujoco.MjModel | None = None, standoff: float = 0.0):
        super().__init__(config, seed, nthread)
        if model is not None:
            self.mj_model = model
            self.ids = scene.scene_ids(model)
            self.batch.set_models(model)
        self.standoff = float(standoff)

    def _reset_ids(self, ids, uniforms=None) -> None:
        super()._reset_ids(ids, uniforms)
        if self.standoff:
            i, t = self.ids, self.ids.target_qpos
            qpos, mocap = self._qpos[ids].copy(), self._mocap_pos[ids].copy()
            obstacle = mocap[:, i.obstacle_mocap, :2]
            qpos[:, t:t + 2] = domain.target_standoff(qpos[:, t:t + 2], obstacle,
                                                      np.full(len(ids), self.standoff))
            self.set_state(qpos, mocap_pos=mocap, ids=ids)


def make_env(config: EnvConfig, p: Perturbation = NOMINAL, seed: int = 0,
             nthread: int | None = None) -> PerturbedGraspEnv:
    if p.kind == "beyond" and not p.is_nominal:
        config = dataclasses.replace(config, reset=widened_reset(config.reset, p.magnitude))
    standoff = p.magnitude if p.kind == "standoff" else 0.0
    return PerturbedGraspEnv(config, seed, nthread, perturbed_model(p, config.model_path),
                             standoff)


def reset_uniforms(p: Perturbation, uniforms: np.ndarray, reset) -> np.ndarray:
    """The uniforms a perturbation's resets use, from the shared ones (`reset`: the training
    ResetConfig)."""
    if p.kind == "beyond" and not p.is_nominal:
        return outline_uniforms(uniforms, reset, p.magnitude)
    return uniforms


def noise_generator(seed: int, p: Perturbation) -> np.random.Generator:
    """The noise draws of (seed, family, magnitude): the same for every policy."""
    key = [seed, zlib.crc32(p.family.encode()), int(round(p.magnitude * 1e6))]
    return np.random.default_rng(np.random.SeedSequence(key))


def evaluate(policy: Callable, config: EnvConfig, p: Perturbation, uniforms: np.ndarray,
             seed: int = 0, nthread: int | None = None) -> dict:
    """One episode per row of `uniforms` (config.num_envs rows) under perturbation p: the
    per-episode arrays of evaluation.evaluate_native. Observation noise has std p.magnitude in
    the observation's normalised units, drawn from noise_generator(seed, p): the same for every
    policy."""
    from mjx_grasp.learn.acting import EVAL_METRICS, HostCollector
    from mjx_grasp.evaluate.evaluation import first_episodes

    n = config.num_envs
    env = make_env(config, p, seed, nthread)
    u = reset_uniforms(p, uniforms, config.reset)
    delay = ActionDelay(int(p.magnitude) if p.kind == "latency" else 0, (n, env.action_size))
    noisy = p.kind == "noise" and not p.is_nominal
    if noisy:
        columns = NOISE_COLUMNS[p.family]
        std = float(p.magnitude)
        rng = noise_generator(seed, p)
    bias = None
    if p.kind == "bias" and not p.is_nominal:
        bias = target_bias(noise_generator(seed, p), n, float(p.magnitude))

    # the env records the actions it is given, which the delay line here holds back: a policy
    # that observes its past actions (task.observe_actions) sees the ones it commanded instead
    past = (np.zeros((n, config.task.observe_actions, env.action_size))
            if config.task.observe_actions else None)

    def act_step(_t, obs):
        # noise on Eq. 1's entries; the offset entries (observe_offset) are read from them and
        # the obstacle's (observe_obstacle) are kept as observed
        nonlocal past
        seen = obs
        # without latency the env's own record of past actions is the policy's: obs as it is
        if noisy or bias is not None or (past is not None and delay.k > 0):
            parts = cmdp.observation_parts(obs, config.task)
            state = add_noise(parts["state"], rng, columns, std) if noisy else parts["state"]
            if bias is not None:
                state = domain.biased_observation(np.asarray(state, np.float64), bias)
            seen = cmdp.policy_observation(state, parts.get("obstacle_offset"), config.task, past)
        action = np.asarray(policy(seen))
        if past is not None:
            past = cmdp.pushed_actions(past, action)
        return action, np.zeros(len(obs)), delay.push(action)

    collector = HostCollector(env, seed=seed, uniforms=u)
    traj = collector.collect(act_step, config.task.max_episode_steps, EVAL_METRICS,
                             until_first_episodes_end=True)
    out = first_episodes(traj)
    env.close()
    return out


def summarize(result: dict) -> dict:
    """evaluation.summarize of an evaluate() result."""
    from mjx_grasp.evaluate.evaluation import summarize as task_summary

    return task_summary(result)
