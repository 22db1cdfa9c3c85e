"""The Lagrange multiplier (Eq. 12: dual ascent, Adam, PID) and the dynamic weight m(t) (Eq. 14)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp.learn import lagrange

LIMIT = 25.0
LR = 0.035
HIGH, LOW = 40.0, 10.0  # episode costs above and below the limit


def _run(state, costs, method, lr=LR, limit=LIMIT):
    values = []
    for c in costs:
        state = lagrange.update(state, c, limit, lr, method)
        values.append(float(state.value))
    return state, np.array(values)


@pytest.mark.parametrize("method", lagrange.METHODS)
def test_one_step_rises_above_limit_falls_below(method):
    start = lagrange.init(1.0)
    up = lagrange.update(start, HIGH, LIMIT, LR, method)
    down = lagrange.update(start, LOW, LIMIT, LR, method)
    assert float(up.value) > 1.0
    assert 0.0 <= float(down.value) < 1.0


@pytest.mark.parametrize("method", lagrange.METHODS)
def test_sustained_violation_keeps_raising_the_multiplier(method):
    _, values = _run(lagrange.init(0.5), [HIGH] * 10, method)
    assert np.all(values > 0.5)
    assert values[-1] > values[0]
    # After the first step (PID's derivative kick) every further violating step raises lambda.
    assert np.all(np.diff(values[1:]) > 0)


@pytest.mark.parametrize("method", lagrange.METHODS)
def test_satisfied_constraint_drives_multiplier_down_to_zero_never_below(method):
    state, rising = _run(lagrange.init(0.5), [HIGH] * 10, method)
    peak = rising[-1]
    _, falling = _run(state, [LOW] * 200, method)
    assert np.all(falling >= 0.0)
    assert falling[-1] < peak
    assert falling[-1] == 0.0
    # Once it has turned (Adam's momentum may carry it up a few steps first), it never rises
    # again while the constraint holds.
    turn = int(np.argmax(falling))
    assert np.all(np.diff(falling[turn:]) <= 0.0)


@pytest.mark.parametrize("method", lagrange.METHODS)
def test_far_below_limit_clips_at_zero(method):
    state = lagrange.update(lagrange.init(0.01), 0.0, 1000.0, 1.0, method)
    assert float(state.value) == 0.0


@pytest.mark.parametrize("lam,cost,limit,lr", [
    (0.001, 40.0, 25.0, 0.035),
    (0.5, 30.0, 25.0, 0.1),
    (2.0, 10.0, 25.0, 0.035),
    (0.3, 0.0, 25.0, 0.035),  # would go negative: clipped to exactly 0
    (1.25, 25.0, 25.0, 0.5),  # on the limit: unchanged
])
def test_dual_ascent_is_eq12_exactly(lam, cost, limit, lr):
    state = lagrange.update(lagrange.init(lam), cost, limit, lr, "dual_ascent")
    expected = np.maximum(np.float32(0.0), np.float32(lam) + np.float32(lr * (cost - limit)))
    assert state.value.dtype == jnp.float32
    assert float(state.value) == float(expected)


def test_dual_ascent_sequence_with_float32_costs_matches_recursion():
    """As the trainer calls it: J_c a float32 array, the limit and lr Python floats."""
    costs = np.array([40.0, 31.5, 12.25, 0.0, 0.0, 0.0, 26.0, 100.0], np.float32)
    lam, lr, limit = 0.2, 0.035, 25.0
    state = lagrange.init(lam)
    expected = np.float32(lam)
    for c in costs:
        state = lagrange.update(state, jnp.asarray(c), limit, lr, "dual_ascent")
        expected = np.maximum(np.float32(0.0),
                              expected + np.float32(lr) * (c - np.float32(limit)))
        assert float(state.value) == float(expected)


def test_adam_first_step_moves_by_the_learning_rate():
    """Bias-corrected Adam's first step is lr * sign(gradient) (up to eps)."""
    up = lagrange.update(lagrange.init(1.0), HIGH, LIMIT, LR, "adam")
    down = lagrange.update(lagrange.init(1.0), LOW, LIMIT, LR, "adam")
    np.testing.assert_allclose(float(up.value), 1.0 + LR, rtol=1e-6)
    np.testing.assert_allclose(float(down.value), 1.0 - LR, rtol=1e-6)


def test_unknown_method_raises():
    with pytest.raises(ValueError, match="unknown multiplier method"):
        lagrange.update(lagrange.init(0.1), 30.0, 25.0, 0.1, "sgd")


@pytest.mark.parametrize("m0,mf", [(0.2, 0.8), (0.9, 0.3)])
def test_dynamic_weight_endpoints_linear_and_clipped(m0, mf):
    assert float(lagrange.dynamic_weight(0.0, m0, mf)) == pytest.approx(m0, abs=1e-7)
    assert float(lagrange.dynamic_weight(1.0, m0, mf)) == pytest.approx(mf, abs=1e-7)
    t = np.linspace(0.0, 1.0, 11)
    w = np.asarray(lagrange.dynamic_weight(jnp.asarray(t), m0, mf))
    np.testing.assert_allclose(w, m0 + (mf - m0) * t, atol=1e-6)
    np.testing.assert_allclose(np.diff(w, 2), 0.0, atol=1e-6)  # linear
    outside = np.asarray(lagrange.dynamic_weight(jnp.array([-3.0, -0.1, 1.1, 7.0]), m0, mf))
    np.testing.assert_allclose(outside, [m0, m0, mf, mf], atol=1e-7)


def test_pid_gains_scale_the_multiplier():
    """PID: one step from rest over a gap e gives Kp e + Ki e + Kd (cost - 0); scaling the gains
    scales lambda."""
    s0 = lagrange.init(0.0)
    cost, limit = 100.0, 25.0
    for gains in ((0.1, 0.01, 0.01), (0.003, 0.0003, 0.0003)):
        lam = float(lagrange.update(s0, cost, limit, 0.0, "pid", gains).value)
        kp, ki, kd = gains
        assert lam == pytest.approx(kp * 75.0 + ki * 75.0 + kd * 100.0, rel=1e-6)
    assert float(lagrange.update(s0, cost, limit, 0.0, "pid", (0.0, 0.0, 0.0)).value) == 0.0
