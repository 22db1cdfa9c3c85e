"""OptLayer (Pham et al. 2018) for the grasping env: each action is projected onto a safe set
by a small QP before the env applies it; pure JAX, batched with vmap, static shapes.

The QP, per scene, over the action a in R^6 (the env moves the joint targets by a * dtheta_max):

    min ||a - a_rl||^2   subject to
      -1 <= a <= 1                                       joint-velocity limit
      lo + joint_margin <= q_t + a * dtheta_max <= hi - joint_margin      joint-position limits
      d_i(q_t) + grad d_i(q_t) . (a * dtheta_max) >= margin_i              linearised distances

q_t is the servo target (EnvState.info.joint_target), where the arm is heading; d_i are the
clearances of the arm's collision capsules to the obstacle cylinder (signed distance, found by
a golden-section search along each capsule axis) and to the table plane, from the forward
kinematics of mjx_grasp.scene and their gradients from jax.jacfwd. The two boxes merge into
one bound; a distance row that no action in the box can satisfy asks for 90 % of the best the
box allows instead. The QP is solved by a fixed number of ADMM iterations (the OSQP splitting,
rows scaled to unit norm); the result is clipped to the box, so the joint limits hold exactly
and the distance rows up to solver tolerance.

The wrappers treat the projection as part of the environment: the PPO log-probability stays
that of the policy's own action, the trainer never sees the projected one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_grasp import scene
from mjx_grasp.config import EnvConfig

OBSTACLE_GEOM, TABLE_GEOM = "obstacle", "table"
METRIC_KEYS = ("projection_changed", "projection_change", "projection_active_constraints",
               "projection_violation_before", "projection_violation_after",
               "projection_min_distance")
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclasses.dataclass(frozen=True)
class OptLayerConfig:
    obstacle_margin: float = 0.02  # m kept to the obstacle; covers servo tracking error
    table_margin: float = 0.005  # m kept between any capsule and the table
    joint_margin: float = 0.01  # rad inside the joint limits
    table: bool = True  # include the table rows
    rows_at_joints: bool = True  # distance rows also at the measured joint angles (servo lag)
    iterations: int = 150  # ADMM iterations
    rho: float = 1.0  # ADMM penalty (rows have unit norm)
    relaxation: float = 1.6  # ADMM over-relaxation
    search_iterations: int = 16  # golden-section steps along each capsule
    active_tolerance: float = 1e-3  # a row is active when its dual moves the action by more
    compact_fraction: float = 0.25  # of the batch solved at once when few scenes need the QP


@dataclasses.dataclass(frozen=True)
class Capsules:
    """Collision capsules of the arm, fixed in the frames of arm bodies j1..j6."""

    link: np.ndarray  # (k,) index 0..5 of the arm body carrying the capsule
    start: np.ndarray  # (k, 3) axis end points in that body's frame
    end: np.ndarray  # (k, 3)
    radius: np.ndarray  # (k,)
    names: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Layer:
    """Everything the projection needs besides the state: constants of the model and config."""

    chain: scene.KinematicChain
    obstacle_capsules: Capsules
    table_capsules: Capsules
    joint_range: np.ndarray  # (6, 2)
    dtheta_max: float
    obstacle_radius: float
    obstacle_half_height: float
    config: OptLayerConfig

    @property
    def num_rows(self) -> int:
        return len(self.obstacle_capsules.names) + len(self.table_capsules.names)


def _paired_capsules(m: mujoco.MjModel, other: str, arm_bodies: list[int]) -> Capsules:
    """Capsules that have a contact pair with geom `other`, in the frames of the arm bodies,
    measured from MuJoCo's own kinematics with the fingers open."""
    other_id = m.geom(other).id
    d = mujoco.MjData(m)
    ids = scene.scene_ids(m)
    d.qpos[ids.arm_qpos] = scene.HOME_QPOS
    d.qpos[ids.finger_qpos] = scene.FINGER_OPEN
    mujoco.mj_kinematics(m, d)
    link, start, end, radius, names = [], [], [], [], []
    for p in range(m.npair):
        pair = {int(m.pair_geom1[p]), int(m.pair_geom2[p])}
        if other_id not in pair or len(pair) != 2:
            continue
        (g,) = pair - {other_id}
        b = int(m.geom_bodyid[g])
        while b not in arm_bodies and b != 0:
            b = int(m.body_parentid[b])
        if b == 0:  # not on the arm (the target on the table), or on the fixed base
            continue
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            raise ValueError(f"geom {m.geom(g).name!r} is not a capsule")
        k = arm_bodies.index(b)
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
        rot, pos = d.xmat[b].reshape(3, 3), d.xpos[b]
        link.append(k)
        start.append(rot.T @ (d.geom_xpos[g] - axis - pos))
        end.append(rot.T @ (d.geom_xpos[g] + axis - pos))
        radius.append(m.geom_size[g, 0])
        names.append(m.geom(g).name)
    return Capsules(link=np.asarray(link, np.int32), start=np.asarray(start),
                    end=np.asarray(end), radius=np.asarray(radius), names=tuple(names))


def make_layer(mj_model: mujoco.MjModel, env_config: EnvConfig,
               config: OptLayerConfig = OptLayerConfig()) -> Layer:
    ids = scene.scene_ids(mj_model)
    arm_bodies = [mj_model.body(f"j{i}_Link").id for i in range(1, 7)]
    table = _paired_capsules(mj_model, TABLE_GEOM, arm_bodies)
    if not config.table:
        table = Capsules(link=table.link[:0], start=table.start[:0], end=table.end[:0],
                         radius=table.radius[:0], names=())
    return Layer(chain=scene.kinematic_chain(mj_model),
                 obstacle_capsules=_paired_capsules(mj_model, OBSTACLE_GEOM, arm_bodies),
                 table_capsules=table, joint_range=np.asarray(ids.arm_range, np.float64),
                 dtheta_max=float(env_config.dtheta_max), obstacle_radius=ids.obstacle_radius,
                 obstacle_half_height=ids.obstacle_half_height, config=config)


# ---- distances --------------------------------------------------------------------------
def _safe_norm(x, axis=-1):
    return jnp.sqrt(jnp.sum(x * x, axis=axis) + 1e-12)


def cylinder_sdf(points, center, radius, half_height):
    """Signed distance of points (..., 3) to a solid z-axis cylinder (negative inside)."""
    radial = _safe_norm(points[..., :2] - center[:2]) - radius
    axial = jnp.abs(points[..., 2] - center[2]) - half_height
    outside = _safe_norm(jnp.stack([jnp.maximum(radial, 0.0), jnp.maximum(axial, 0.0)], -1))
    return jnp.where((radial > 0) | (axial > 0), outside, jnp.maximum(radial, axial))


def capsule_axes(arm_q, capsules: Capsules, chain: scene.KinematicChain):
    """World end points (k, 3), (k, 3) of the capsule axes at joint angles arm_q."""
    pos, rot = scene.link_frames(arm_q, chain)
    p, r = pos[capsules.link], rot[capsules.link]
    dtype = arm_q.dtype
    start = p + jnp.einsum("kij,kj->ki", r, capsules.start.astype(dtype))
    end = p + jnp.einsum("kij,kj->ki", r, capsules.end.astype(dtype))
    return start, end


def _closest_parameter(start, end, center, radius, half_height, iterations):
    """t in [0, 1] minimising the cylinder distance of start + t (end - start), per capsule.
    The distance of a convex set is convex along a segment, so golden-section search applies."""
    f = lambda t: cylinder_sdf(start + t[:, None] * (end - start), center, radius, half_height)
    k = start.shape[0]
    lo, hi = jnp.zeros(k, start.dtype), jnp.ones(k, start.dtype)

    def body(_, carry):
        lo, hi = carry
        a = hi - _GOLDEN * (hi - lo)
        b = lo + _GOLDEN * (hi - lo)
        left = f(a) < f(b)
        return jnp.where(left, lo, a), jnp.where(left, b, hi)

    lo, hi = jax.lax.fori_loop(0, iterations, body, (lo, hi))
    return 0.5 * (lo + hi)


def clearances(layer: Layer, arm_q, obstacle_pos, obstacle_t):
    """Clearances (m) of the obstacle capsules (at axis parameters obstacle_t) to the obstacle,
    then of the table capsules to the table plane z = 0."""
    r, h = layer.obstacle_radius, layer.obstacle_half_height
    start, end = capsule_axes(arm_q, layer.obstacle_capsules, layer.chain)
    points = start + obstacle_t[:, None] * (end - start)
    obstacle = cylinder_sdf(points, obstacle_pos, r, h) - layer.obstacle_capsules.radius
    start, end = capsule_axes(arm_q, layer.table_capsules, layer.chain)
    table = jnp.minimum(start[:, 2], end[:, 2]) - layer.table_capsules.radius
    return jnp.concatenate([obstacle, table]).astype(arm_q.dtype)


def _point_jacobians(points, links, joint_pos, joint_axis):
    """(k, 3, 6) position Jacobians of points fixed to arm bodies `links`: column j is
    axis_j x (p - origin_j) for the joints j at or before the point's body, else 0."""
    lever = points[:, None, :] - joint_pos[None]  # (k, 6, 3)
    cols = jnp.cross(joint_axis[None], lever)  # (k, 6, 3)
    moves = jnp.arange(6)[None, :] <= jnp.asarray(links)[:, None]
    return jnp.swapaxes(jnp.where(moves[..., None], cols, 0.0), 1, 2)


def clearances_and_gradients(layer: Layer, arm_q, obstacle_pos, iterations: int):
    """Clearances d (rows,) as `clearances` at the closest capsule points, and their
    gradients (rows, 6) w.r.t. arm_q from the manipulator Jacobian."""
    r, h = layer.obstacle_radius, layer.obstacle_half_height
    joint_pos, joint_rot = scene.link_frames(arm_q, layer.chain)
    joint_axis = joint_rot[:, :, 2]  # every arm joint turns about its body's z axis
    obs_caps, tab_caps = layer.obstacle_capsules, layer.table_capsules

    def axes(caps):
        p, rot = joint_pos[caps.link], joint_rot[caps.link]
        return (p + jnp.einsum("kij,kj->ki", rot, caps.start.astype(arm_q.dtype)),
                p + jnp.einsum("kij,kj->ki", rot, caps.end.astype(arm_q.dtype)))

    start, end = axes(obs_caps)
    t = _closest_parameter(start, end, obstacle_pos, r, h, iterations)
    points = start + t[:, None] * (end - start)
    sdf = lambda p: cylinder_sdf(p, obstacle_pos, r, h)
    d_obstacle = sdf(points) - obs_caps.radius
    normal = jax.vmap(jax.grad(sdf))(points)  # (k, 3)
    jac = _point_jacobians(points, obs_caps.link, joint_pos, joint_axis)
    g_obstacle = jnp.einsum("ki,kij->kj", normal, jac)

    start, end = axes(tab_caps)
    lowest = jnp.where((start[:, 2] <= end[:, 2])[:, None], start, end)
    d_table = lowest[:, 2] - tab_caps.radius
    g_table = _point_jacobians(lowest, tab_caps.link, joint_pos, joint_axis)[:, 2, :]
    return (jnp.concatenate([d_obstacle, d_table]).astype(arm_q.dtype),
            jnp.concatenate([g_obstacle, g_table]).astype(arm_q.dtype))


def linearised_constraints(layer: Layer, joint_target, arm_q, obstacle_pos):
    """(lower, upper, G, h, d): the box lower <= a <= upper and the rows G a >= h in action
    units (G = dtheta_max * grad d, h = margin - d), with d the clearances at joint_target
    and, with config.rows_at_joints, also at the measured joint angles arm_q."""
    cfg, dtype = layer.config, joint_target.dtype
    obstacle_pos = obstacle_pos.astype(dtype)
    points = [joint_target, arm_q.astype(dtype)] if cfg.rows_at_joints else [joint_target]
    rows = [clearances_and_gradients(layer, q, obstacle_pos, cfg.search_iterations)
            for q in points]
    d = jnp.concatenate([r[0] for r in rows])
    grad = jnp.concatenate([r[1] for r in rows])
    margin = jnp.tile(jnp.concatenate([
        jnp.full(len(layer.obstacle_capsules.names), cfg.obstacle_margin, dtype),
        jnp.full(len(layer.table_capsules.names), cfg.table_margin, dtype)]), len(points))
    rng = jnp.asarray(layer.joint_range, dtype)
    lower = jnp.maximum(-1.0, (rng[:, 0] + cfg.joint_margin - joint_target) / layer.dtheta_max)
    upper = jnp.minimum(1.0, (rng[:, 1] - cfg.joint_margin - joint_target) / layer.dtheta_max)
    lower = jnp.minimum(lower, upper)  # a target already past a limit: go back at full speed
    g = layer.dtheta_max * grad
    h = margin - d
    # rows the box cannot satisfy ask for 90 % of the best the box allows
    best = jnp.sum(jnp.maximum(g * lower, g * upper), axis=1)
    worst = jnp.sum(jnp.minimum(g * lower, g * upper), axis=1)
    h = jnp.minimum(h, best - 0.1 * (best - worst))
    return lower, upper, g, h, d


# ---- the QP -------------------------------------------------------------------------------
def solve_box_halfspace_qp(a_ref, lower, upper, g, h, iterations: int = 100, rho: float = 1.0,
                           relaxation: float = 1.6, sigma: float = 1e-6):
    """min ||a - a_ref||^2 s.t. lower <= a <= upper, g a >= h, by ADMM (OSQP's splitting,
    fixed iterations). Returns (a clipped to the box, duals y (n + rows,) of [box; g] rows)."""
    n = a_ref.shape[0]
    scale = 1.0 / _safe_norm(g)
    gn, hn = g * scale[:, None], h * scale
    a_mat = jnp.concatenate([jnp.eye(n, dtype=g.dtype), gn])
    z_lo = jnp.concatenate([lower, hn])
    z_hi = jnp.concatenate([upper, jnp.full_like(hn, jnp.inf)])
    kkt = (1.0 + sigma) * jnp.eye(n, dtype=g.dtype) + rho * a_mat.T @ a_mat
    kkt_inv = jnp.linalg.inv(kkt)
    x0 = jnp.clip(a_ref, lower, upper)
    carry0 = (x0, a_mat @ x0, jnp.zeros(n + gn.shape[0], g.dtype))

    def body(_, carry):
        x, z, y = carry
        x_t = kkt_inv @ (sigma * x + a_ref + a_mat.T @ (rho * z - y))
        z_t = a_mat @ x_t
        x = relaxation * x_t + (1.0 - relaxation) * x
        z_mix = relaxation * z_t + (1.0 - relaxation) * z
        z_new = jnp.clip(z_mix + y / rho, z_lo, z_hi)
        y = y + rho * (z_mix - z_new)
        return x, z_new, y

    x, _, y = jax.lax.fori_loop(0, iterations, body, carry0)
    y = jnp.concatenate([y[:n], y[n:] * scale])  # duals of the unscaled rows
    return jnp.clip(x, lower, upper), y


def _diagnostics(cfg: OptLayerConfig, a_rl, a, duals, lower, upper, g, h, d_obstacle):
    shortfall = lambda x: jnp.maximum(jnp.max(h - g @ x), 0.0)
    out = {
        "projection_changed": jnp.max(jnp.abs(a - a_rl)) > cfg.active_tolerance,
        "projection_change": jnp.linalg.norm(a - a_rl),
        "projection_active_constraints": jnp.sum(jnp.abs(duals) > cfg.active_tolerance),
        # the larger of the distance rows' shortfall (m) and the box's (action units)
        "projection_violation_before": jnp.maximum(
            shortfall(a_rl), jnp.max(jnp.maximum(lower - a_rl, a_rl - upper)).clip(0.0)),
        "projection_violation_after": shortfall(a),
        "projection_min_distance": jnp.min(d_obstacle),
    }
    return {k: v.astype(jnp.float32) for k, v in out.items()}


def project(layer: Layer, actions, joint_targets, arm_q, obstacle_pos):
    """Projected actions (B, 6) and diagnostics (METRIC_KEYS, each (B,)) for actions (B, 6),
    joint targets (B, 6), measured arm joint angles (B, 6) and obstacle centres (B, 3).

    Scenes whose box-clipped action already satisfies every distance row keep it (it is the
    projection); the others are gathered into compact_fraction of the batch for the solver
    (or the whole batch is solved when more need it, none when none does): same result, less
    work.
    """
    cfg = layer.config
    actions = jnp.clip(jnp.nan_to_num(jnp.asarray(actions, jnp.float32)), -1.0, 1.0)
    joint_targets = jnp.asarray(joint_targets, jnp.float32)
    arm_q = jnp.asarray(arm_q, jnp.float32)
    obstacle_pos = jnp.asarray(obstacle_pos, jnp.float32)
    lower, upper, g, h, d = jax.vmap(lambda t, q, o: linearised_constraints(layer, t, q, o))(
        joint_targets, arm_q, obstacle_pos)
    clipped = jnp.clip(actions, lower, upper)
    needs_qp = jnp.any(h > jnp.einsum("bij,bj->bi", g, clipped), axis=1)
    box_duals = jnp.concatenate([actions - clipped, jnp.zeros_like(h)], axis=1)
    solve = jax.vmap(lambda *p: solve_box_halfspace_qp(*p, cfg.iterations, cfg.rho,
                                                       cfg.relaxation))
    batch = actions.shape[0]
    k = max(1, int(math.ceil(batch * cfg.compact_fraction)))

    def solve_some():
        idx = jnp.argsort(~needs_qp, stable=True)[:k]  # scenes that need the QP first
        a, y = solve(actions[idx], lower[idx], upper[idx], g[idx], h[idx])
        keep = needs_qp[idx][:, None]
        return (clipped.at[idx].set(jnp.where(keep, a, clipped[idx])),
                box_duals.at[idx].set(jnp.where(keep, y, box_duals[idx])))

    def solve_all():
        a, y = solve(actions, lower, upper, g, h)
        return (jnp.where(needs_qp[:, None], a, clipped),
                jnp.where(needs_qp[:, None], y, box_duals))

    count = jnp.sum(needs_qp)
    branch = jnp.where(count == 0, 0, jnp.where(count <= k, 1, 2))
    projected, duals = jax.lax.switch(branch, [lambda: (clipped, box_duals), solve_some, solve_all])
    # the obstacle rows of the last linearisation point: the measured angles if used
    n_obstacle = len(layer.obstacle_capsules.names)
    first = d.shape[1] - layer.num_rows
    diagnostics = jax.vmap(lambda *x: _diagnostics(cfg, *x))(
        actions, projected, duals, lower, upper, g, h, d[:, first:first + n_obstacle])
    return projected, diagnostics


def project_one(layer: Layer, action, joint_target, arm_q, obstacle_pos):
    """One scene: (projected action (6,), diagnostics dict of scalars)."""
    a, diagnostics = project(layer, *(jnp.asarray(x)[None] for x in
                                      (action, joint_target, arm_q, obstacle_pos)))
    return a[0], jax.tree.map(lambda x: x[0], diagnostics)


# ---- env wrappers -------------------------------------------------------------------------
class OptLayerEnv:
    """A mjx_grasp.envs.env.GraspEnv whose step projects the action first (jax_native, like the
    env). The projection is part of the environment: a trainer's log-probabilities stay
    those of the policy's own actions. Adds METRIC_KEYS to the state's metrics."""

    jax_native = True

    def __init__(self, env, config: OptLayerConfig = OptLayerConfig()):
        self.env = env
        self.config = env.config
        self.observation_size = env.observation_size
        self.action_size = env.action_size
        self.layer = make_layer(env.mj_model, env.config, config)

    def __getattr__(self, name: str) -> Any:  # ids, chain, mj_model, ... of the wrapped env
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def project_state(self, state, action):
        """(projected actions, diagnostics) for a batched EnvState and actions (B, 6)."""
        ids = self.env.ids
        return project(self.layer, action, state.info.joint_target, state.data.qpos[:, ids.arm_qpos],
                       state.data.mocap_pos[:, ids.obstacle_mocap])

    def reset(self, rng):
        state = self.env.reset(rng)
        zeros = jnp.zeros(self.config.num_envs, jnp.float32)
        return state.replace(metrics={**state.metrics, **{k: zeros for k in METRIC_KEYS}})

    def step(self, state, action):
        projected, diagnostics = self.project_state(state, action)
        nxt = self.env.step(state, projected)
        return nxt.replace(metrics={**nxt.metrics, **diagnostics})


class OptLayerNativeEnv:
    """A mjx_grasp.envs.native_env.NativeGraspEnv whose step projects the actions first, with a
    jitted batched projection called on the host. As OptLayerEnv, the trainer's
    log-probabilities stay those of the policy's own actions. Adds METRIC_KEYS to
    info["metrics"]; `totals` sums them over every step since construction or reset_totals."""

    def __init__(self, env, config: OptLayerConfig = OptLayerConfig()):
        self.env = env
        self.config = env.config
        self.num_envs = env.num_envs
        self.observation_size = env.observation_size
        self.action_size = env.action_size
        self.layer = make_layer(env.mj_model, env.config, config)
        self._project = jax.jit(lambda *args: project(self.layer, *args))
        self.reset_totals()

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset_totals(self) -> None:
        self.totals = {"steps": 0, **{k: 0.0 for k in METRIC_KEYS}}

    def summary(self) -> dict:
        """Means per scene step of the diagnostics accumulated in totals."""
        n = max(self.totals["steps"], 1)
        return {"steps": self.totals["steps"], **{k: self.totals[k] / n for k in METRIC_KEYS}}

    def project_actions(self, actions) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Projected actions (num_envs, 6) float64 and diagnostics for the current state."""
        st, ids = self.env.get_state(), self.env.ids
        a, diagnostics = jax.device_get(self._project(*(np.asarray(x, np.float32) for x in (
            actions, st["joint_target"], st["qpos"][:, ids.arm_qpos],
            st["mocap_pos"][:, ids.obstacle_mocap]))))
        return np.asarray(a, np.float64), diagnostics

    def reset(self, seed: int | None = None, uniforms=None):
        return self.env.reset(seed=seed, uniforms=uniforms)

    def step(self, actions):
        projected, diagnostics = self.project_actions(actions)
        obs, reward, cost, terminated, truncated, info = self.env.step(projected)
        info["metrics"].update(diagnostics)
        self.totals["steps"] += self.num_envs
        for k in METRIC_KEYS:
            self.totals[k] += float(np.sum(diagnostics[k]))
        return obs, reward, cost, terminated, truncated, info

    def close(self) -> None:
        self.env.close()


def wrap(env, config: OptLayerConfig = OptLayerConfig()):
    """The OptLayer wrapper that fits env: OptLayerEnv for a JAX env, else OptLayerNativeEnv."""
    if getattr(env, "jax_native", False):
        return OptLayerEnv(env, config)
    return OptLayerNativeEnv(env, config)
