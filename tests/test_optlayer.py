"""OptLayer: the batched QP projection of mjx_grasp.envs.optlayer and its env wrappers.

Distances are checked against MuJoCo's own geom distance, gradients against jax.jacfwd, and
QP solutions against scipy's SLSQP. The MJX wrapper compiles one reset and one step of the
2-scene GraspEnv of conftest (about a minute on a CPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp.envs import optlayer
from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv

QP_TOL = 1e-3  # action units (dtheta_max per unit: 3.5e-5 rad)
ROW_TOL = 1e-5  # metres of linearised distance shortfall


@pytest.fixture(scope="module")
def model():
    return scene.load_model()


@pytest.fixture(scope="module")
def layer(model):
    return optlayer.make_layer(model, EnvConfig())


@pytest.fixture(scope="module")
def project_fn(layer):
    return jax.jit(lambda *args: optlayer.project(layer, *args))


@pytest.fixture(scope="module")
def constraints_fn(layer):
    return jax.jit(jax.vmap(lambda t, q, o: optlayer.linearised_constraints(layer, t, q, o)))


@pytest.fixture(scope="module")
def geometry_fn(layer):
    """(arm angles, obstacle centre) -> (middle of the left finger's axis, clearances), jitted."""
    k = layer.obstacle_capsules.names.index("finger_left")

    def fn(q, centre):
        start, end = optlayer.capsule_axes(q, layer.obstacle_capsules, layer.chain)
        return 0.5 * (start[k] + end[k]), optlayer.clearances_and_gradients(layer, q, centre, 16)[0]

    return jax.jit(fn)


def near_obstacle_state(geometry_fn, layer, rng, gap=0.03):
    """Arm angles near HOME and an obstacle centre (the mocap cylinder lifted off the table)
    whose side is `gap` m from the left finger's middle, on a random side, with every capsule
    clear of the margins (so the QP is feasible)."""
    k = layer.obstacle_capsules.names.index("finger_left")
    reach = layer.obstacle_radius + layer.obstacle_capsules.radius[k] + gap
    n = len(layer.obstacle_capsules.names)
    while True:
        q = scene.HOME_QPOS + rng.uniform(-0.15, 0.15, 6)
        point, _ = geometry_fn(jnp.float32(q), jnp.zeros(3, jnp.float32))
        angle = rng.uniform(0, 2 * np.pi)
        centre = np.asarray(point) + reach * np.array([np.cos(angle), np.sin(angle), 0.0])
        _, clear = geometry_fn(jnp.float32(q), jnp.float32(centre))
        if np.min(clear[:n]) > layer.config.obstacle_margin + 2e-3 \
                and np.min(clear[n:]) > layer.config.table_margin + 2e-3:
            return q, centre


def scipy_projection(a, lower, upper, g, h):
    from scipy.optimize import minimize

    res = minimize(lambda x: np.sum((x - a) ** 2), np.clip(a, lower, upper),
                   jac=lambda x: 2 * (x - a), bounds=list(zip(lower, upper)),
                   constraints=[dict(type="ineq", fun=lambda x: g @ x - h, jac=lambda x: g)],
                   method="SLSQP", options=dict(ftol=1e-12, maxiter=500))
    assert res.success, res.message
    return res.x


def test_capsules_and_clearances_match_mujoco(model, layer):
    ids = scene.scene_ids(model)
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    obstacle = model.geom("obstacle").id
    for _ in range(20):
        q = scene.HOME_QPOS + rng.uniform(-0.5, 0.5, 6)
        centre = np.array([rng.uniform(0.35, 0.6), rng.uniform(-0.2, 0.2), ids.obstacle_half_height])
        d.qpos[ids.arm_qpos], d.qpos[ids.finger_qpos] = q, scene.FINGER_OPEN
        d.mocap_pos[ids.obstacle_mocap] = centre
        mujoco.mj_kinematics(model, d)
        clear, _ = optlayer.clearances_and_gradients(
            layer, jnp.asarray(q, jnp.float32), jnp.asarray(centre, jnp.float32), 16)
        caps = layer.obstacle_capsules
        for k, name in enumerate(caps.names):
            g = model.geom(name).id
            want = mujoco.mj_geomDistance(model, d, g, obstacle, 1.0, None)
            assert abs(float(clear[k]) - want) < 1e-4, name
        for k, name in enumerate(layer.table_capsules.names):
            g = model.geom(name).id
            half = d.geom_xmat[g].reshape(3, 3)[2, 2] * model.geom_size[g, 1]
            want = d.geom_xpos[g, 2] - abs(half) - model.geom_size[g, 0]
            assert abs(float(clear[len(caps.names) + k]) - want) < 1e-5, name


def test_analytic_gradients_match_jacfwd(layer):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = jnp.asarray(scene.HOME_QPOS + rng.uniform(-0.5, 0.5, 6), jnp.float32)
        centre = jnp.asarray([0.5, rng.uniform(-0.2, 0.2), 0.06], jnp.float32)
        clear, grad = optlayer.clearances_and_gradients(layer, q, centre, 16)
        start, end = optlayer.capsule_axes(q, layer.obstacle_capsules, layer.chain)
        t = optlayer._closest_parameter(start, end, centre, layer.obstacle_radius,
                                        layer.obstacle_half_height, 16)
        fn = lambda x: optlayer.clearances(layer, x, centre, t)
        np.testing.assert_allclose(clear, fn(q), atol=1e-6)
        np.testing.assert_allclose(grad, jax.jacfwd(fn)(q), atol=1e-5)


def test_feasible_action_is_unchanged(layer, project_fn):
    rng = np.random.default_rng(2)
    n = 16
    q = scene.HOME_QPOS + rng.uniform(-0.15, 0.15, (n, 6))
    centre = np.c_[rng.uniform(0.48, 0.62, n), rng.uniform(-0.15, 0.15, n), np.full(n, 0.06)]
    actions = rng.uniform(-1, 1, (n, 6))
    a, diag = project_fn(actions, q, q, centre)
    assert np.all(np.asarray(diag["projection_violation_before"]) == 0)
    np.testing.assert_allclose(a, actions, atol=1e-6)
    assert np.all(np.asarray(diag["projection_changed"]) == 0)


def test_joint_limit_is_enforced(model, layer, project_fn):
    lo, hi = layer.joint_range[:, 0], layer.joint_range[:, 1]
    margin, step = layer.config.joint_margin, layer.dtheta_max
    q = scene.HOME_QPOS.copy()
    q[0] = hi[0] - margin - 0.5 * step  # half a full step left before j1's upper limit
    q[5] = lo[5] + margin + 0.2 * step
    action = np.array([1.0, 0.3, -0.2, 0.1, 0.0, -1.0])
    far = np.array([0.55, 0.0, 0.06])  # obstacle far from this pose: only the box acts
    a, _ = project_fn(action[None], q[None], q[None], far[None])
    a = np.asarray(a[0])
    np.testing.assert_allclose(a[0], 0.5, atol=1e-4)
    np.testing.assert_allclose(a[5], -0.2, atol=1e-4)
    np.testing.assert_allclose(a[1:5], action[1:5], atol=1e-5)
    # the env would now put the target exactly at the limit less the margin
    np.testing.assert_allclose(q[0] + a[0] * step, hi[0] - margin, atol=1e-5)


def test_obstacle_rows_hold_and_match_scipy(model, layer, project_fn, constraints_fn, geometry_fn):
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        q, centre = near_obstacle_state(geometry_fn, layer, rng)
        lower, upper, g, h, d = map(np.asarray, constraints_fn(*(x[None] for x in (q, q, centre))))
        # the action that closes the gap fastest (steepest descent of the nearest row)
        nearest = int(np.argmin(d[0, :len(layer.obstacle_capsules.names)]))
        action = -np.sign(g[0, nearest])
        if np.max(h[0] - g[0] @ np.clip(action, lower[0], upper[0])) <= 1e-4:
            continue
        a, diag = project_fn(action[None], q[None], q[None], centre[None])
        a = np.asarray(a[0], np.float64)
        assert float(diag["projection_violation_before"][0]) > 0
        assert float(diag["projection_violation_after"][0]) < ROW_TOL
        assert np.all(g[0] @ a - h[0] >= -ROW_TOL)
        assert np.all(a >= lower[0] - 1e-6) and np.all(a <= upper[0] + 1e-6)
        assert float(diag["projection_active_constraints"][0]) >= 1
        np.testing.assert_allclose(a, scipy_projection(action, lower[0], upper[0], g[0], h[0]),
                                   atol=QP_TOL)
        checked += 1
    assert checked >= 10


def test_projection_keeps_the_real_arm_off_the_obstacle(model, layer, geometry_fn):
    """Native env, the arm stepped straight at the obstacle: without the layer it hits, with
    the layer it stops outside (physics, not the linearisation)."""
    ids = scene.scene_ids(model)
    rng = np.random.default_rng(4)
    q, centre = near_obstacle_state(geometry_fn, layer, rng, gap=0.04)
    qpos = model.qpos0.copy()
    qpos[ids.arm_qpos], qpos[ids.finger_qpos] = q, scene.FINGER_OPEN
    qpos[ids.target_qpos:ids.target_qpos + 3] = (0.2, -0.4, ids.target_half_height)  # out of reach
    mocap = np.zeros((1, model.nmocap, 3))
    mocap[0, ids.obstacle_mocap] = centre
    _, _, g, _, d = map(np.asarray, optlayer.linearised_constraints(
        layer, jnp.float32(q), jnp.float32(q), jnp.float32(centre)))
    towards = -np.sign(g[int(np.argmin(d[:len(layer.obstacle_capsules.names)]))])[None]
    hits = []
    for wrapped in (False, True):
        env = NativeGraspEnv(EnvConfig(num_envs=1), seed=0, nthread=1)
        env = optlayer.wrap(env) if wrapped else env
        env.set_state(qpos[None], mocap_pos=mocap)
        hit = 0.0
        for _ in range(20):
            _, _, _, term, trunc, info = env.step(towards)
            hit = max(hit, float(info["metrics"]["collision_obstacle"][0]))
            if term[0] or trunc[0]:
                break
        hits.append(hit)
        if wrapped:
            assert env.summary()["projection_changed"] > 0
    assert hits == [1.0, 0.0]


def test_batched_equals_per_sample(model, layer, project_fn, geometry_fn):
    rng = np.random.default_rng(5)
    states = [near_obstacle_state(geometry_fn, layer, rng) for _ in range(8)]
    q = np.stack([s[0] for s in states])
    jt = q + rng.uniform(-0.02, 0.02, q.shape)
    centre = np.stack([s[1] for s in states])
    actions = rng.uniform(-1, 1, (8, 6))
    a_batch, d_batch = project_fn(actions, jt, q, centre)
    assert np.asarray(d_batch["projection_changed"]).sum() >= 1
    one = jax.jit(lambda *x: optlayer.project_one(layer, *x))
    for i in range(8):
        a_i, d_i = one(actions[i], jt[i], q[i], centre[i])
        np.testing.assert_allclose(a_batch[i], a_i, atol=1e-5)
        for k in optlayer.METRIC_KEYS:
            np.testing.assert_allclose(d_batch[k][i], d_i[k], atol=1e-5, err_msg=k)
    # the compacted path (few scenes need the QP) gives what solving every scene gives
    full = jax.jit(lambda *x: optlayer.project(dataclasses.replace(
        layer, config=dataclasses.replace(layer.config, compact_fraction=1.0)), *x))
    np.testing.assert_allclose(full(actions, jt, q, centre)[0], a_batch, atol=1e-6)


def test_native_and_mjx_wrappers_agree(layer, env, reset_fn, edit_scene, geometry_fn):
    """The same state (arm, targets, obstacle) projects to the same action in both wrappers,
    and the MJX wrapper's step applies the projected action."""
    ids = env.ids
    rng = np.random.default_rng(6)
    wrapped = optlayer.OptLayerEnv(env)
    assert wrapped.jax_native and wrapped.config is env.config
    assert (wrapped.observation_size, wrapped.action_size) == (env.observation_size, env.action_size)
    key = jax.random.PRNGKey(0)
    assert set(optlayer.METRIC_KEYS) <= set(jax.eval_shape(wrapped.reset, key).metrics)
    state = reset_fn(key)  # conftest's compiled reset, plus the wrapper's metrics
    zeros = jnp.zeros(env.config.num_envs, jnp.float32)
    state = state.replace(metrics={**state.metrics, **{k: zeros for k in optlayer.METRIC_KEYS}})
    for i in range(env.config.num_envs):
        q, centre = near_obstacle_state(geometry_fn, layer, rng)
        state = edit_scene(state, i, arm_q=q, obstacle_pos=centre)
    _, _, g, _, d = map(np.asarray, jax.jit(jax.vmap(
        lambda t, q, o: optlayer.linearised_constraints(layer, t, q, o)))(
        state.info.joint_target, state.data.qpos[:, ids.arm_qpos],
        state.data.mocap_pos[:, ids.obstacle_mocap]))
    n_obs = len(layer.obstacle_capsules.names)
    nearest = np.argmin(d[:, :n_obs], axis=1)
    actions = -np.sign(g[np.arange(len(g)), nearest])  # straight at the obstacle
    a_mjx, diag_mjx = jax.jit(wrapped.project_state)(state, jnp.asarray(actions, jnp.float32))
    assert np.all(np.asarray(diag_mjx["projection_changed"]) == 1)

    native = optlayer.wrap(NativeGraspEnv(EnvConfig(num_envs=env.config.num_envs), nthread=1))
    native.set_state(np.asarray(state.data.qpos, np.float64),
                     mocap_pos=np.asarray(state.data.mocap_pos, np.float64),
                     joint_target=np.asarray(state.info.joint_target, np.float64))
    a_native, diag_native = native.project_actions(actions)
    np.testing.assert_allclose(a_native, a_mjx, atol=1e-4)
    for k in optlayer.METRIC_KEYS:
        np.testing.assert_allclose(diag_native[k], diag_mjx[k], atol=1e-4, err_msg=k)

    nxt = jax.jit(wrapped.step)(state, jnp.asarray(actions, jnp.float32))
    want = np.clip(np.asarray(state.info.joint_target) + np.asarray(a_mjx) * env.config.dtheta_max,
                   *layer.joint_range.T)
    np.testing.assert_allclose(nxt.info.joint_target, want, atol=1e-5)
    np.testing.assert_allclose(nxt.metrics["projection_change"], diag_mjx["projection_change"],
                               atol=1e-6)
