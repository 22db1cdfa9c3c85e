"""The grasping CMDP over a batch of plain (C) MuJoCo simulations, NumPy only, no JAX.

Same model, EnvConfig and semantics as mjx_grasp.envs.env.GraspEnv.step_one / step (auto-reset
included); the task math comes from mjx_grasp.task. The scenes step on a thread pool
(mujoco.batch.Batch), and everything else is vectorised NumPy over the batch.

Differences from MJX: physics in float64 (MJX impl="jax": float32), and MuJoCo's own
instability check (it resets a simulation whose qpos/qvel/qacc go bad and raises a warning
counter); a raised counter counts as divergence here, as non-finite or huge values do in MJX.
"""

from __future__ import annotations

import os
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from mjx_grasp import scene
from mjx_grasp import domain
from mjx_grasp import task as cmdp
from mjx_grasp.config import EnvConfig

# MuJoCo resets a simulation (inside the step) whose state goes bad, and counts a warning.
_BAD_STATE_WARNINGS = np.array([int(mujoco.mjtWarning.mjWARN_BADQPOS),
                                int(mujoco.mjtWarning.mjWARN_BADQVEL),
                                int(mujoco.mjtWarning.mjWARN_BADQACC),
                                int(mujoco.mjtWarning.mjWARN_BADCTRL)])


def _any_found(sensordata: np.ndarray, adr: np.ndarray) -> np.ndarray:
    if adr.size == 0:
        return np.zeros(sensordata.shape[0], dtype=bool)
    return np.any(sensordata[:, adr] > 0, axis=1)


def native_threads() -> int:
    text = os.environ.get("MJX_GRASP_NATIVE_THREADS", "0")
    if not text.isdigit():
        raise ValueError(f"MJX_GRASP_NATIVE_THREADS must be a non-negative integer, got {text!r}")
    return int(text)


class NativeGraspEnv:
    """`num_envs` scenes in native MuJoCo: `reset()` and `step(actions)`.

    step returns (obs, reward, cost, terminated, truncated, info); finished scenes are reset
    to fresh random initial states inside step, info["final_obs"] keeps the observation that
    ended the step and info["metrics"] holds env.METRIC_KEYS, each (num_envs,) float32.
    set_state / get_state write and read full states (tests, replaying MJX states). nthread:
    the batch's threads, 0 for one per CPU; None reads $MJX_GRASP_NATIVE_THREADS (default 0),
    so that several runs sharing one host can be given a thread each.
    """

    action_size = cmdp.ACTION_SIZE

    def __init__(self, config: EnvConfig = EnvConfig(), seed: int = 0, nthread: int | None = None):
        config.validate()
        if nthread is None:
            nthread = native_threads()
        self.config = config
        self.num_envs = n = int(config.num_envs)
        self.mj_model = scene.load_model(config.model_path)
        self.ids = scene.scene_ids(self.mj_model)
        self.chain = scene.kinematic_chain(self.mj_model)
        self._range = np.asarray(self.ids.arm_range, np.float64)
        self.rng = np.random.default_rng(seed)
        self.batch = mujoco.batch.Batch(self.mj_model, n, nthread=nthread)
        b = self.batch
        # live views of the state rows (writable) and of the derived outputs (read-only)
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._mocap_pos, self._warmstart = b.bind("mocap_pos"), b.bind("qacc_warmstart")
        self._time = b.bind("time")
        self._site_xpos = b.bind("site_xpos")  # for observations after set_state's forward
        self._site_xmat = b.bind("site_xmat")
        # per-substep records of one control step, reused across steps
        ns = config.n_substeps
        self._record = {"sensordata": np.zeros((n, ns, self.mj_model.nsensordata)),
                        "site_xpos": np.zeros((n, ns, self.mj_model.nsite, 3)),
                        "site_xmat": np.zeros((n, ns, self.mj_model.nsite, 9))}
        self._qpos0 = self.mj_model.qpos0.copy()
        # episode bookkeeping, one entry per scene
        self.step_count = np.zeros(n, np.int32)
        self.grasp_timer = np.zeros(n, np.int32)
        self.joint_target = np.zeros((n, 6))
        self.target_start = np.zeros((n, 3))
        self.grip_offset = np.zeros((n, 3))
        self.potential = np.zeros((n, 2))
        self.episode_return = np.zeros(n)
        self.episode_cost = np.zeros(n)
        self.observation_size = config.task.observation_size
        self._obs = np.zeros((n, self.observation_size), np.float32)
        self._all = np.arange(n)
        self._needs_reset = True
        # domain randomisation (config.randomize): each scene's draw and its action delay line
        rand = config.randomize
        self._domain_u = np.zeros((n, domain.N_DOMAIN_UNIFORMS)) if rand.enabled else None
        self._action_queue = np.zeros((n, rand.max_latency, self.action_size))
        self._latency = np.zeros(n, np.int32)
        self._past_actions = np.zeros((n, config.task.observe_actions, self.action_size))
        self._scene_fields = {}
        if rand.physics:
            self._masks = domain.field_masks(self.mj_model)
            self._scene_fields = {k: b.expand(k) for k in self._masks}

    # ---- state ----------------------------------------------------------------------------
    def _observe(self, ids: np.ndarray) -> np.ndarray:
        """Eq. 1's state of scenes `ids` (len(ids), 12), noise-free."""
        arm_q = self._qpos[ids][:, self.ids.arm_qpos]
        tcp = self._site_xpos[ids, self.ids.tcp_site]
        target = self._qpos[ids, self.ids.target_qpos:self.ids.target_qpos + 3]
        return cmdp.observation(arm_q, tcp, target, self._range).astype(np.float32)

    def set_state(self, qpos, qvel=None, ctrl=None, mocap_pos=None, joint_target=None, *,
                  ids=None, target_start=None, step=0, grasp_timer=0, grip_offset=0.0,
                  episode_return=0.0, episode_cost=0.0) -> np.ndarray:
        """Writes full states into scenes `ids` (default all); returns the obs of all scenes.

        Arrays are (len(ids), ...); missing ones default to: qvel 0, joint_target the arm
        joint angles, ctrl the joint targets with open fingers, mocap_pos unchanged,
        target_start the target's position. The solver warm start is zeroed, as at reset.
        """
        ids = self._all if ids is None else np.atleast_1d(np.asarray(ids, np.int64))
        k, i = len(ids), self.ids
        for name, value in (("qpos", qpos), ("qvel", qvel), ("ctrl", ctrl),
                            ("mocap_pos", mocap_pos), ("joint_target", joint_target)):
            if value is not None and not np.all(np.isfinite(value)):
                raise ValueError(f"set_state: {name} holds NaN or inf; MuJoCo would reset the "
                                 "scene to its default pose")
        qpos = np.broadcast_to(np.asarray(qpos, np.float64), (k, self.mj_model.nq))
        if joint_target is None:
            joint_target = qpos[:, i.arm_qpos]
        joint_target = np.broadcast_to(np.asarray(joint_target, np.float64), (k, 6))
        if ctrl is None:
            ctrl = np.zeros((k, self.mj_model.nu))
            ctrl[:, i.arm_actuators] = joint_target
            ctrl[:, i.finger_actuators] = scene.FINGER_OPEN
        self._qpos[ids] = qpos
        self._qvel[ids] = 0.0 if qvel is None else qvel
        self._ctrl[ids] = ctrl
        if mocap_pos is not None:
            self._mocap_pos[ids] = np.reshape(mocap_pos, (k, self.mj_model.nmocap, 3))
        self._warmstart[ids] = 0.0
        self._time[ids] = 0.0
        self._past_actions[ids] = 0.0
        self.joint_target[ids] = joint_target
        self.target_start[ids] = (qpos[:, i.target_qpos:i.target_qpos + 3]
                                  if target_start is None else target_start)
        self.step_count[ids] = step
        self.grasp_timer[ids] = grasp_timer
        self.grip_offset[ids] = grip_offset
        self.episode_return[ids] = episode_return
        self.episode_cost[ids] = episode_cost
        # kinematics only: the TCP site for the observation and the shaping potential
        warnings_before = self.batch.warning[ids][:, _BAD_STATE_WARNINGS, 1].copy()
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_POS)
        bad = np.any(self.batch.warning[ids][:, _BAD_STATE_WARNINGS, 1] != warnings_before, axis=1)
        if bad.any():
            raise ValueError(f"set_state: MuJoCo found the state of scene(s) {ids[bad].tolist()} "
                             "unstable (values beyond 1e10) and reset them")
        self._obs[ids] = self._policy_obs(self._observe(ids), noisy=False, ids=ids)
        tcp = self._site_xpos[ids, i.tcp_site]
        tcp_rot = self._site_xmat[ids, i.tcp_site].reshape(-1, 3, 3)
        self.potential[ids] = cmdp.initial_bookkeeping(
            tcp, tcp_rot, qpos[:, i.target_qpos:i.target_qpos + 3], joint_target,
            self.config.task)["potential"]
        self._needs_reset = False
        return self._obs.copy()

    def observations(self) -> np.ndarray:
        """The scenes' current observations (num_envs, 12) float32."""
        return self._obs.copy()

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the physics state and episode bookkeeping of every scene."""
        return dict(qpos=self._qpos.copy(), qvel=self._qvel.copy(), ctrl=self._ctrl.copy(),
                    mocap_pos=self._mocap_pos.copy(), joint_target=self.joint_target.copy(),
                    target_start=self.target_start.copy(), grip_offset=self.grip_offset.copy(),
                    step=self.step_count.copy(),
                    grasp_timer=self.grasp_timer.copy(), potential=self.potential.copy(),
                    episode_return=self.episode_return.copy(),
                    episode_cost=self.episode_cost.copy())

    # ---- checkpoints ----------------------------------------------------------------------
    _BOOK = ("step_count", "grasp_timer", "joint_target", "target_start", "grip_offset",
             "potential", "episode_return", "episode_cost", "_obs")

    def packed_state(self) -> dict[str, np.ndarray]:
        """Everything the next steps depend on, bit for bit: each scene's MuJoCo integration
        state (mjSTATE_INTEGRATION, warm start included), the episode bookkeeping, the latest
        observations and the reset generator's state. Every array is uint32 (float64 viewed as
        pairs of words), so a JAX checkpoint without float64 keeps it exact."""
        words = lambda a: np.ascontiguousarray(a).view(np.uint32).reshape(self.num_envs, -1)
        packed = {"physics": words(self.batch.state)}
        packed.update({k.strip("_"): words(getattr(self, k)) for k in self._BOOK})
        st = self.rng.bit_generator.state
        if st["bit_generator"] != "PCG64":
            raise TypeError(f"cannot pack a {st['bit_generator']} generator (PCG64 expected)")
        big = [st["state"]["state"], st["state"]["inc"]]
        packed["generator"] = np.array(
            [(x >> (32 * k)) & 0xFFFFFFFF for x in big for k in range(4)]
            + [st["has_uint32"], st["uinteger"] & 0xFFFFFFFF], np.uint32)
        packed["needs_reset"] = np.array([self._needs_reset], np.uint32)
        if self._domain_u is not None:
            packed["domain"] = words(self._domain_u)
            packed["action_queue"] = words(self._action_queue)
        if self.config.task.observe_actions:
            packed["past_actions"] = words(self._past_actions)
        return packed

    def load_packed_state(self, packed: dict) -> np.ndarray:
        """Restores packed_state's output exactly; returns the observations."""
        packed = {k: np.asarray(v, np.uint32) for k, v in packed.items()}
        as_type = lambda words, like: np.ascontiguousarray(words).view(like.dtype).reshape(like.shape)
        if packed["physics"].size * 4 != self.batch.state.nbytes:
            raise ValueError("the packed state is of another scene count or model")
        self.batch.state[:] = as_type(packed["physics"], self.batch.state)
        for k in self._BOOK:
            setattr(self, k, as_type(packed[k.strip("_")], getattr(self, k)).copy())
        g = [int(x) for x in packed["generator"]]
        join = lambda words: sum(w << (32 * k) for k, w in enumerate(words))
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = {
            "bit_generator": "PCG64", "state": {"state": join(g[0:4]), "inc": join(g[4:8])},
            "has_uint32": g[8], "uinteger": g[9]}
        self._needs_reset = bool(packed["needs_reset"][0])
        if self._domain_u is not None:
            if "domain" not in packed:
                raise ValueError("the packed state has no domain-randomisation draws; it was "
                                 "written by an env without config.randomize")
            self._domain_u = as_type(packed["domain"], self._domain_u).copy()
            self._action_queue = as_type(packed["action_queue"], self._action_queue).copy()
            self._apply_domain(self._all)
        if self.config.task.observe_actions:
            if "past_actions" not in packed:
                raise ValueError("the packed state has no past actions; it was written by an env "
                                 "whose policy did not observe them (task.observe_actions)")
            self._past_actions = as_type(packed["past_actions"], self._past_actions).copy()
        return self._obs.copy()

    def _reset_ids(self, ids: np.ndarray, uniforms: np.ndarray | None = None) -> None:
        """Fresh initial states (task.reset_from_uniforms) for scenes `ids`, from `uniforms`
        (len(ids), N_RESET_UNIFORMS) or else from the env's generator."""
        i, k = self.ids, len(ids)
        u = uniforms
        if u is None:
            u = self.rng.random((k, cmdp.N_RESET_UNIFORMS))
            if self.config.reset.edge_fraction > 0:
                u = cmdp.edge_biased(u, self.rng.random(u.shape), self.config.reset.edge_fraction)
            if self.config.reset.corner_fraction > 0:
                u = cmdp.cornered(u, self.rng.random(k), self.config.reset.corner_fraction)
        arm_q, obstacle_xy, target_xy = cmdp.reset_from_uniforms(
            u, scene.HOME_QPOS, i.target_radius, i.obstacle_radius, self.config.reset)
        qpos = np.tile(self._qpos0, (k, 1))
        qpos[:, i.arm_qpos] = arm_q
        qpos[:, i.finger_qpos] = scene.FINGER_OPEN
        qpos[:, i.target_qpos + 2] = i.target_half_height
        qpos[:, i.target_qpos + 3:i.target_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
        if self._domain_u is not None:
            self._domain_u[ids] = self.rng.random((k, domain.N_DOMAIN_UNIFORMS))
            draw = self._apply_domain(ids)
            self._action_queue[ids] = 0.0
            target_xy = domain.target_standoff(target_xy, obstacle_xy, draw["standoff"])
        qpos[:, i.target_qpos:i.target_qpos + 2] = target_xy
        mocap = self._mocap_pos[ids].copy()
        mocap[:, i.obstacle_mocap, :2] = obstacle_xy
        mocap[:, i.obstacle_mocap, 2] = i.obstacle_half_height
        self.set_state(qpos, mocap_pos=mocap, ids=ids)
        if self.config.randomize.observation_noise:
            self._obs[ids] = self._policy_obs(self._observe(ids), noisy=True, ids=ids)

    def _apply_domain(self, ids: np.ndarray) -> dict:
        """Writes scenes `ids`' model fields and latency from their domain uniforms; returns
        the draw."""
        draw = domain.domain_from_uniforms(self._domain_u[ids], self.config.randomize)
        if self._scene_fields:
            for name, values in domain.scaled_fields(self._masks, draw).items():
                self._scene_fields[name][ids] = values
        self._latency[ids] = draw["latency"]
        return draw

    def _policy_obs(self, obs: np.ndarray, noisy: bool, ids: np.ndarray) -> np.ndarray:
        """The policy's observation of scenes `ids` from their Eq. 1 state obs (len(ids), 12):
        with observation noise where `noisy`, then task.policy_observation."""
        if noisy:
            normal = self.rng.standard_normal(obs.shape)
            obs = domain.noisy_observation(obs, normal, self.config.randomize)
        if self.config.randomize.observation_bias:
            bias = domain.domain_from_uniforms(self._domain_u[ids], self.config.randomize)
            obs = domain.biased_observation(obs, bias["target_bias"])
        i = self.ids
        obstacle = cmdp.obstacle_features(self._mocap_pos[ids, i.obstacle_mocap, :2],
                                          self._qpos[ids, i.target_qpos:i.target_qpos + 3])
        return cmdp.policy_observation(obs, obstacle, self.config.task,
                                       self._past_actions[ids]).astype(np.float32)

    def domain_draws(self) -> dict[str, np.ndarray] | None:
        """Each scene's current domain draw (domain.domain_from_uniforms), or None without
        randomisation."""
        if self._domain_u is None:
            return None
        return domain.domain_from_uniforms(self._domain_u, self.config.randomize)

    def reset(self, seed: int | None = None, uniforms=None) -> np.ndarray:
        """Resets every scene; returns the observations (num_envs, 12) float32.

        `uniforms` (num_envs, task.N_RESET_UNIFORMS) in [0, 1] fixes the initial states (for
        example evaluation.boundary_uniforms); scenes reset later draw from the generator."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if uniforms is not None:
            uniforms = np.asarray(uniforms, np.float64)
            if uniforms.shape != (self.num_envs, cmdp.N_RESET_UNIFORMS):
                raise ValueError(f"uniforms must be ({self.num_envs}, {cmdp.N_RESET_UNIFORMS}), "
                                 f"got {uniforms.shape}")
            if not np.all((uniforms >= 0.0) & (uniforms <= 1.0)):
                raise ValueError("uniforms must lie in [0, 1]")
        self._reset_ids(self._all, uniforms)
        return self._obs.copy()

    def stagger(self) -> None:
        """Spreads the scenes' episode clocks over the time limit (task.staggered_clock)."""
        self.step_count = cmdp.staggered_clock(self.rng.random(self.num_envs), self.config.task)

    # ---- one control step -----------------------------------------------------------------
    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("call reset() (or set_state) before step()")
        i, cfg, tcfg = self.ids, self.config, self.config.task
        actions = np.asarray(actions, np.float64)
        if actions.shape != (self.num_envs, self.action_size):
            raise ValueError(f"actions must be ({self.num_envs}, {self.action_size}), "
                             f"got {actions.shape}")
        approaching = self.grasp_timer == 0
        if tcfg.observe_actions:
            self._past_actions = cmdp.pushed_actions(self._past_actions, actions)
        if cfg.randomize.max_latency:
            actions, self._action_queue = domain.delayed_action(self._action_queue, actions,
                                                                self._latency)
        lift = None
        if tcfg.success == "lift":
            lifting = np.flatnonzero(cmdp.lift_phase(self.grasp_timer, tcfg))
            lift = np.zeros_like(self.joint_target)
            if lifting.size:
                lift[lifting] = cmdp.lift_increment(self.joint_target[lifting], self.chain, tcfg)
        joint_target, finger = cmdp.control_targets(
            self.joint_target, self._qpos[:, i.arm_qpos], actions, approaching, self._range,
            cfg.dtheta_max, cfg.target_band, cmdp.arm_holds(self.grasp_timer, cfg.task), lift)
        self._ctrl[:, i.arm_actuators] = joint_target
        self._ctrl[:, i.finger_actuators] = finger[:, None]

        warnings_before = self.batch.warning[:, _BAD_STATE_WARNINGS, 1].copy()
        rec = self.batch.rollout(cfg.n_substeps, record=tuple(self._record), out=self._record)
        found = rec["sensordata"].max(axis=1)  # contact "found" OR-ed over the substeps
        sensordata = rec["sensordata"][:, -1]

        qpos, qvel = self._qpos, self._qvel
        warned = np.any(self.batch.warning[:, _BAD_STATE_WARNINGS, 1] != warnings_before, axis=1)
        diverged = warned | ~(np.all(np.isfinite(qpos), axis=1) & np.all(np.abs(qvel) < 1e3, axis=1))
        clean = np.nan_to_num if diverged.any() else (lambda x: x)
        t = i.target_qpos
        readout = {
            "arm_q": clean(qpos[:, i.arm_qpos]),
            "tcp_pos": clean(rec["site_xpos"][:, -1, i.tcp_site]),
            "tcp_rot": clean(rec["site_xmat"][:, -1, i.tcp_site].reshape(-1, 3, 3)),
            "target_pos": clean(qpos[:, t:t + 3]), "target_quat": clean(qpos[:, t + 3:t + 7]),
            "hit_table": _any_found(found, i.sensor_table),
            "hit_obstacle": _any_found(found, i.sensor_obstacle),
            "hit_self": _any_found(found, i.sensor_self),
            "hit_target": _any_found(found, i.sensor_target_other),
            "holding": _any_found(sensordata, i.sensor_pad_left)
            & _any_found(sensordata, i.sensor_pad_right),
            "diverged": diverged, "approaching": approaching,
        }
        book = {"step": self.step_count, "grasp_timer": self.grasp_timer,
                "joint_target": joint_target, "target_start": self.target_start,
                "grip_offset": self.grip_offset, "potential": self.potential,
                "episode_return": self.episode_return,
                "episode_cost": self.episode_cost}
        with np.errstate(over="ignore"):  # exp of a diverged scene's distance
            out, book = cmdp.post_physics_step(readout, book, tcfg, self._range)
        self.step_count = book["step"].astype(np.int32)
        self.grasp_timer = book["grasp_timer"].astype(np.int32)
        self.joint_target = joint_target
        self.grip_offset = book["grip_offset"]
        self.potential = book["potential"]
        self.episode_return = book["episode_return"]
        self.episode_cost = book["episode_cost"]
        f = lambda x: np.asarray(x, np.float32)
        with np.errstate(over="ignore"):  # a diverged scene's terms may overflow float32
            metrics = {k: f(v) for k, v in out["metrics"].items()}
        obs = self._policy_obs(f(out["obs"]), noisy=cfg.randomize.observation_noise,
                               ids=self._all)
        reward, cost = out["reward"], out["cost"]
        terminated, truncated, done = out["terminated"], out["truncated"], out["done"]

        self._obs = obs
        final_obs = obs.copy()
        done_ids = np.flatnonzero(done)
        if done_ids.size:
            self._reset_ids(done_ids)
        info = {"metrics": metrics, "final_obs": final_obs}
        return (self._obs.copy(), f(reward), f(cost), terminated, truncated, info)

    def close(self) -> None:
        self.batch = None
