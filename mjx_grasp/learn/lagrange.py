"""The Lagrange multiplier (Eq. 12) and the dynamic weight m(t) (Eq. 14).

Methods for the multiplier:
  * "dual_ascent": Eq. 12 read literally, lambda <- max(0, lambda + lr (J_c - d_max)).
  * "adam": lambda is a parameter stepped by Adam on the loss -lambda (J_c - d_max) and then
    projected onto lambda >= 0, as OmniSafe and SafePO do (the paper's Table 1 values are
    OmniSafe's PPOLag defaults).
  * "pid": the PID Lagrangian of Stooke et al. (2020), lambda = max(0, Kp e + Ki sum(e) + Kd de).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

METHODS = ("dual_ascent", "adam", "pid")
ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8


@struct.dataclass
class LagrangeState:
    value: jax.Array  # lambda >= 0
    adam_m: jax.Array
    adam_v: jax.Array
    adam_t: jax.Array
    pid_integral: jax.Array
    pid_prev_cost: jax.Array


def init(lambda_init: float) -> LagrangeState:
    z = jnp.zeros(())
    return LagrangeState(value=jnp.asarray(lambda_init, jnp.float32), adam_m=z, adam_v=z,
                         adam_t=z, pid_integral=z, pid_prev_cost=z)


def update(state: LagrangeState, episode_cost, cost_limit: float, lr: float, method: str,
           pid_gains=(0.1, 0.01, 0.01)) -> LagrangeState:
    """One multiplier step given the estimate J_c of the mean episode cost."""
    gap = episode_cost - cost_limit
    if method == "dual_ascent":
        return state.replace(value=jnp.maximum(0.0, state.value + lr * gap))
    if method == "adam":
        grad = -gap  # d/d lambda of the loss -lambda (J_c - d_max)
        t = state.adam_t + 1.0
        m = ADAM_B1 * state.adam_m + (1 - ADAM_B1) * grad
        v = ADAM_B2 * state.adam_v + (1 - ADAM_B2) * grad**2
        step = lr * (m / (1 - ADAM_B1**t)) / (jnp.sqrt(v / (1 - ADAM_B2**t)) + ADAM_EPS)
        return state.replace(value=jnp.maximum(0.0, state.value - step), adam_m=m, adam_v=v,
                             adam_t=t)
    if method == "pid":
        kp, ki, kd = pid_gains
        integral = jnp.maximum(0.0, state.pid_integral + gap)
        derivative = jnp.maximum(0.0, episode_cost - state.pid_prev_cost)
        value = jnp.maximum(0.0, kp * gap + ki * integral + kd * derivative)
        return state.replace(value=value, pid_integral=integral, pid_prev_cost=episode_cost)
    raise ValueError(f"unknown multiplier method {method!r}; choose one of {METHODS}")


def dynamic_weight(progress, m0: float, mf: float):
    """Eq. 14: m(t) = m0 + (mf - m0) t / T, with progress = t / T in [0, 1]."""
    return m0 + (mf - m0) * jnp.clip(progress, 0.0, 1.0)
