"""The grasping CMDP stepped in MJX over a batch of scenes (impl="jax" or impl="warp").

Physics lives here; the task math (observation, reward, cost, termination) comes from
mjx_grasp.task, shared with the other backends.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mjx_grasp.envs.mjx_import import WARP_INSTALL_HINT, mjx, warp_installed

from mjx_grasp import scene
from mjx_grasp import domain
from mjx_grasp import task as cmdp
from mjx_grasp.config import IMPLS, METRIC_KEYS, EnvConfig  # noqa: F401  (re-exported)


@struct.dataclass
class EpisodeInfo:
    rng: jax.Array
    step: jax.Array  # control steps taken in this episode
    grasp_timer: jax.Array  # 0 while approaching, then control steps since the gripper closed
    joint_target: jax.Array  # (6,) position-servo targets
    target_start: jax.Array  # (3,) where the target stood at reset
    grip_offset: jax.Array  # (3,) target minus TCP when the gripper finished closing
    potential: jax.Array  # (2,) shaping potential after the last step (task.shaping_potential)
    episode_return: jax.Array
    episode_cost: jax.Array
    # config.randomize: the scene's draw (domain.domain_from_uniforms) and its delay line
    # "action_queue"; task.observe_actions: "past_actions" (task.pushed_actions). Empty without
    # either, so it adds no leaves then.
    domain: dict


@struct.dataclass
class EnvState:
    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    cost: jax.Array
    terminated: jax.Array  # success, constraint violation, failed grasp or divergence
    truncated: jax.Array  # the step limit, distinct from termination
    final_obs: jax.Array  # observation that ended the step, before any auto-reset
    info: EpisodeInfo
    metrics: dict[str, jax.Array]

    @property
    def done(self) -> jax.Array:
        return self.terminated | self.truncated


BOOK_KEYS = ("step", "grasp_timer", "joint_target", "target_start", "grip_offset", "potential",
             "episode_return", "episode_cost")


def strong_float32(book: dict) -> dict:
    """Bookkeeping with strong dtypes: floats as float32, counters as int32."""
    return {k: jnp.asarray(v, jnp.int32 if k in ("step", "grasp_timer") else jnp.float32)
            for k, v in book.items()}


def _any_found(sensordata, adr):
    if adr.size == 0:
        return jnp.zeros((), dtype=bool)
    return jnp.any(sensordata[adr] > 0)


def _reset_draw(rng):
    """(the scene's rng to carry on, the reset's key, its reset uniforms) from a scene's rng."""
    rng, key = jax.random.split(rng)
    return rng, key, jax.random.uniform(key, (cmdp.N_RESET_UNIFORMS,))


class GraspEnv:
    """Batched MJX env: `reset(rng)` and `step(state, action)` over `num_envs` scenes.

    Finished scenes are reset automatically inside `step` to a freshly sampled initial state;
    `final_obs` keeps the observation that ended the episode (for value bootstrapping on
    truncation). `reset_one` / `step_one` are the unbatched pieces (no auto-reset).
    """

    action_size = cmdp.ACTION_SIZE
    jax_native = True  # stepped inside compiled code (see train.make_train)

    def __init__(self, config: EnvConfig = EnvConfig()):
        config.validate()
        self.config = config
        self.observation_size = config.task.observation_size
        if config.impl == "warp" and not warp_installed():
            raise ValueError(WARP_INSTALL_HINT)
        if config.impl == "warp" and jax.default_backend() != "gpu":
            raise ValueError("impl='warp' needs a CUDA GPU; on this machine use impl='jax'")
        self.mj_model = scene.load_model(config.model_path)
        self.ids = scene.scene_ids(self.mj_model)
        self.chain = scene.kinematic_chain(self.mj_model)
        # This process's first device: MJX's default, jax.devices()[0], is process 0's in a
        # multi-process run.
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(self.mj_model, device=device, impl=config.impl)
        kw: dict[str, Any] = {}
        source: Any = self.mjx_model
        if config.impl == "warp":  # MJX's warp make_data takes the MjModel itself
            kw = dict(naconmax=config.num_envs * config.contacts_per_env, njmax=config.njmax)
            source = self.mj_model
        self._template = mjx.make_data(source, device=device, impl=config.impl, **kw)
        self._home = jnp.asarray(scene.HOME_QPOS, jnp.float32)
        self._range = jnp.asarray(self.ids.arm_range, jnp.float32)
        if config.randomize.physics:
            if config.impl == "warp":
                raise ValueError("randomised physics (randomize.servo_gain, joint_damping, "
                                 "friction, target_mass) runs on impl='jax' or the native "
                                 "backend, not on impl='warp'")
            self._masks = domain.field_masks(self.mj_model)

    # ---- sampling -------------------------------------------------------------------------
    def _initial(self, rng, uniforms=None):
        """A fresh initial state as the fields to write into Data, plus info and obs; from the
        given reset uniforms (task.reset_from_uniforms) where there are any."""
        ids, cfg = self.ids, self.config
        rng, key, drawn = _reset_draw(rng)
        u = drawn if uniforms is None else uniforms
        if cfg.reset.edge_fraction > 0 and uniforms is None:
            v = jax.random.uniform(jax.random.fold_in(key, 1), u.shape)
            u = cmdp.edge_biased(u, v, cfg.reset.edge_fraction)
        if cfg.reset.corner_fraction > 0 and uniforms is None:
            w = jax.random.uniform(jax.random.fold_in(key, 2), ())
            u = cmdp.cornered(u, w, cfg.reset.corner_fraction)
        arm_q, obstacle_xy, target_xy = cmdp.reset_from_uniforms(
            u, self._home, ids.target_radius, ids.obstacle_radius, cfg.reset)
        scene_domain = {}
        if cfg.randomize.enabled:
            du = jax.random.uniform(jax.random.fold_in(key, 2), (domain.N_DOMAIN_UNIFORMS,))
            scene_domain = domain.domain_from_uniforms(du, cfg.randomize)
            scene_domain["action_queue"] = jnp.zeros((cfg.randomize.max_latency, self.action_size))
            target_xy = domain.target_standoff(target_xy, obstacle_xy, scene_domain.pop("standoff"))
        if cfg.task.observe_actions:
            scene_domain["past_actions"] = jnp.zeros((cfg.task.observe_actions, self.action_size))
        target_pos = jnp.concatenate([target_xy, jnp.array([ids.target_half_height])])
        qpos = self._template.qpos
        qpos = qpos.at[ids.arm_qpos].set(arm_q)
        qpos = qpos.at[ids.finger_qpos].set(scene.FINGER_OPEN)
        qpos = qpos.at[ids.target_qpos:ids.target_qpos + 3].set(target_pos)
        qpos = qpos.at[ids.target_qpos + 3:ids.target_qpos + 7].set(jnp.array([1.0, 0, 0, 0]))
        ctrl = jnp.zeros_like(self._template.ctrl)
        ctrl = ctrl.at[ids.arm_actuators].set(arm_q).at[ids.finger_actuators].set(scene.FINGER_OPEN)
        mocap_pos = self._template.mocap_pos.at[ids.obstacle_mocap].set(
            jnp.concatenate([obstacle_xy, jnp.array([ids.obstacle_half_height])]))
        fields = dict(qpos=qpos, qvel=jnp.zeros_like(self._template.qvel), ctrl=ctrl,
                      mocap_pos=mocap_pos, qacc_warmstart=jnp.zeros_like(self._template.qacc_warmstart))
        tcp, tcp_rot = scene.tcp_pose(arm_q, self.chain)
        obs = cmdp.observation(arm_q, tcp, target_pos, self._range)
        if cfg.randomize.observation_noise:
            normal = jax.random.normal(jax.random.fold_in(key, 3), obs.shape)
            obs = domain.noisy_observation(obs, normal, cfg.randomize)
        if cfg.randomize.observation_bias:
            obs = domain.biased_observation(obs, scene_domain["target_bias"])
        obstacle = cmdp.obstacle_features(obstacle_xy, target_pos)
        obs = cmdp.policy_observation(obs, obstacle, cfg.task, scene_domain.get("past_actions"))
        book = cmdp.initial_bookkeeping(tcp, tcp_rot, target_pos, arm_q, cfg.task)
        info = EpisodeInfo(rng=rng, domain=scene_domain, **strong_float32(book))
        return fields, info, obs

    def scene_model(self, scene_domain: dict):
        """The MJX model of one scene: its randomised fields (domain.scaled_fields) in place of
        the nominal ones; the nominal model without physics randomisation."""
        if not self.config.randomize.physics:
            return self.mjx_model
        return self.mjx_model.replace(**domain.scaled_fields(self._masks, scene_domain, np.float32))

    def reset_one(self, rng, uniforms=None) -> EnvState:
        fields, info, obs = self._initial(rng, uniforms)
        data = mjx.forward(self.scene_model(info.domain), self._template.replace(**fields))
        zero = jnp.zeros(())
        false = jnp.zeros((), bool)
        metrics = {k: zero for k in METRIC_KEYS}
        return EnvState(data=data, obs=obs, reward=zero, cost=zero, terminated=false,
                        truncated=false, final_obs=obs, info=info, metrics=metrics)

    def reset_uniforms(self, rng) -> jax.Array:
        """The reset uniforms reset(rng) draws for its scenes, before any edge or corner bias."""
        return jax.vmap(lambda k: _reset_draw(k)[2])(jax.random.split(rng, self.config.num_envs))

    def reset(self, rng, uniforms=None) -> EnvState:
        """Every scene's first state; `uniforms` (num_envs, task.N_RESET_UNIFORMS) fixes where
        each starts (e.g. evaluation.boundary_uniforms), later episodes draw their own."""
        keys = jax.random.split(rng, self.config.num_envs)
        if uniforms is None:
            return jax.vmap(self.reset_one)(keys)
        return jax.vmap(self.reset_one)(keys, jnp.asarray(uniforms, jnp.float32))

    def stagger(self, state: EnvState, rng) -> EnvState:
        """The batch with its episode clocks spread over the time limit (task.staggered_clock)."""
        u = jax.random.uniform(rng, state.info.step.shape)
        return state.replace(info=state.info.replace(step=cmdp.staggered_clock(u, self.config.task)))

    # ---- one control step -----------------------------------------------------------------
    def step_one(self, state: EnvState, action) -> EnvState:
        ids, cfg = self.ids, self.config
        info, data = state.info, state.data
        approaching = info.grasp_timer == 0
        past_actions = None
        if cfg.task.observe_actions:
            past_actions = cmdp.pushed_actions(info.domain["past_actions"], action)
            info = info.replace(domain={**info.domain, "past_actions": past_actions})
        if cfg.randomize.max_latency:
            action, queue = domain.delayed_action(info.domain["action_queue"], action,
                                                  info.domain["latency"])
            info = info.replace(domain={**info.domain, "action_queue": queue})
        model = self.scene_model(info.domain)
        lift = None
        if cfg.task.success == "lift":
            lifting = cmdp.lift_phase(info.grasp_timer, cfg.task)
            lift = jnp.where(lifting, cmdp.lift_increment(info.joint_target, self.chain, cfg.task),
                             0.0)
        joint_target, finger = cmdp.control_targets(
            info.joint_target, data.qpos[ids.arm_qpos], action, approaching, self._range,
            cfg.dtheta_max, cfg.target_band, cmdp.arm_holds(info.grasp_timer, cfg.task), lift)
        ctrl = data.ctrl.at[ids.arm_actuators].set(joint_target).at[ids.finger_actuators].set(finger)
        data = data.replace(ctrl=ctrl)

        def substep(carry, _):
            d, found = carry
            d = mjx.step(model, d)
            return (d, jnp.maximum(found, d.sensordata)), None

        (data, found), _ = jax.lax.scan(substep, (data, jnp.zeros_like(data.sensordata)), None,
                                        length=cfg.n_substeps)

        diverged = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.abs(data.qvel) < 1e3))
        t = ids.target_qpos
        readout = {
            "arm_q": jnp.nan_to_num(data.qpos[ids.arm_qpos]),
            "tcp_pos": jnp.nan_to_num(data.site_xpos[ids.tcp_site]),
            "tcp_rot": jnp.nan_to_num(data.site_xmat[ids.tcp_site].reshape(3, 3)),
            "target_pos": jnp.nan_to_num(data.qpos[t:t + 3]),
            "target_quat": jnp.nan_to_num(data.qpos[t + 3:t + 7]),
            "hit_table": _any_found(found, ids.sensor_table),
            "hit_obstacle": _any_found(found, ids.sensor_obstacle),
            "hit_self": _any_found(found, ids.sensor_self),
            "hit_target": _any_found(found, ids.sensor_target_other),
            "holding": _any_found(data.sensordata, ids.sensor_pad_left)
            & _any_found(data.sensordata, ids.sensor_pad_right),
            "diverged": diverged, "approaching": approaching,
        }
        book = {k: getattr(info, k) for k in BOOK_KEYS}
        out, book = cmdp.post_physics_step(readout, {**book, "joint_target": joint_target},
                                           cfg.task, self._range)
        # strong float32: weak-typed outputs would make the next jitted step retrace
        info = info.replace(**strong_float32(book))
        metrics = {k: v.astype(jnp.float32) for k, v in out["metrics"].items()}
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        obs = out["obs"]
        if cfg.randomize.observation_noise:
            rng, key = jax.random.split(info.rng)
            obs = domain.noisy_observation(obs, jax.random.normal(key, obs.shape), cfg.randomize)
            info = info.replace(rng=rng)
        if cfg.randomize.observation_bias:
            obs = domain.biased_observation(obs, info.domain["target_bias"])
        obstacle = cmdp.obstacle_features(data.mocap_pos[ids.obstacle_mocap, :2],
                                          readout["target_pos"])
        obs = cmdp.policy_observation(obs, obstacle, cfg.task, past_actions)
        return EnvState(data=data, obs=f32(obs), reward=f32(out["reward"]),
                        cost=f32(out["cost"]), terminated=out["terminated"],
                        truncated=out["truncated"], final_obs=f32(obs), info=info,
                        metrics=metrics)

    def restart_finished(self, data, info: EpisodeInfo, obs, done):
        """Batched over scenes: those with `done` set restart from a fresh initial state drawn
        from their own info.rng. Only the Data fields an initial state sets are written (the next
        physics step recomputes the rest), so buffers without a scene axis pass through."""
        fields, fresh_info, fresh_obs = jax.vmap(self._initial)(info.rng)
        done = done.astype(bool)

        def pick(fresh, old):
            mask = done.reshape(done.shape + (1,) * (old.ndim - done.ndim))
            return jnp.where(mask, fresh, old)

        data = data.replace(**{k: pick(v, getattr(data, k)) for k, v in fields.items()})
        return data, jax.tree.map(pick, fresh_info, info), pick(fresh_obs, obs)

    def step(self, state: EnvState, action) -> EnvState:
        """Steps every scene and resets the finished ones to fresh random initial states."""
        nxt = jax.vmap(self.step_one)(state, action)
        data, info, obs = self.restart_finished(nxt.data, nxt.info, nxt.obs, nxt.done)
        return nxt.replace(data=data, info=info, obs=obs)


def random_rollout(env: GraspEnv, steps: int, observe=None):
    """(state, key) -> (state, per-step outputs): `steps` control steps with uniform random
    actions in one lax.scan; the benchmarks' raw-stepping baseline. The per-step output is
    `observe(state)` (default: episodes finished at that step)."""
    observe = observe or (lambda s: s.done.sum())

    def rollout(state, key):
        def one(s, k):
            a = jax.random.uniform(k, (env.config.num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = env.step(s, a)
            return s, observe(s)

        return jax.lax.scan(one, state, jax.random.split(key, steps))

    return rollout
