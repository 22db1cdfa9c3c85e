"""The off-policy learners' parts (TD3, DDPG, SAC: learn/offpolicy.py): a replay buffer as a
pytree of fixed shape, the actor and critic networks, and the pure target and update maths."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mjx_grasp.learn import networks as nets_lib

SAC_LOG_STD_MIN, SAC_LOG_STD_MAX = -5.0, 2.0


@struct.dataclass
class ReplayBuffer:
    """Circular buffer of transitions on device: each field is [capacity, ...]."""

    data: dict
    insert_pos: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def buffer_init(capacity: int, example: dict) -> ReplayBuffer:
    """An empty buffer for transitions shaped like `example` (one transition, no batch axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype),
                        example)
    return ReplayBuffer(data=data, insert_pos=jnp.zeros((), jnp.int32),
                        size=jnp.zeros((), jnp.int32))


def buffer_insert(buffer: ReplayBuffer, batch: dict) -> ReplayBuffer:
    """Writes a [n, ...] batch at the insert position, wrapping around (oldest overwritten)."""
    n = jax.tree.leaves(batch)[0].shape[0]
    cap = buffer.capacity
    idx = (buffer.insert_pos + jnp.arange(n, dtype=jnp.int32)) % cap
    data = jax.tree.map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buffer.data, batch)
    return buffer.replace(data=data, insert_pos=(buffer.insert_pos + n) % cap,
                          size=jnp.minimum(buffer.size + n, cap))


def buffer_sample(buffer: ReplayBuffer, key, batch_size: int) -> dict:
    """Uniform over the filled slots (with replacement)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)


class DeterministicActor(nn.Module):
    """TD3 / DDPG: action = tanh(MLP(obs)). Same parameter tree as networks.Actor's mlp."""

    action_size: int
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        return nets_lib.MLP(self.hidden, self.action_size, out_scale=0.01, name="mlp")(obs)


class GaussianActor(nn.Module):
    """SAC: state-dependent (mean, log_std) of u; the action is tanh(u)."""

    action_size: int
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        out = nets_lib.MLP(self.hidden, 2 * self.action_size, out_scale=0.01, name="mlp")(obs)
        mean, raw = jnp.split(out, 2, axis=-1)
        log_std = SAC_LOG_STD_MIN + 0.5 * (SAC_LOG_STD_MAX - SAC_LOG_STD_MIN) * (jnp.tanh(raw) + 1)
        return mean, log_std


class QNetwork(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        for i, h in enumerate(self.hidden):
            x = nn.relu(nn.Dense(h, name=f"hidden_{i}")(x))
        return nn.Dense(1, name="out")(x)[..., 0]


def tanh_gaussian_sample(key, mean, log_std):
    """(action tanh(u), log-probability of the action) for u ~ N(mean, exp(log_std))."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    log_prob = nets_lib.gaussian_log_prob(u, mean, log_std)
    # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)), stable for large |u|
    log_prob -= jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    return jnp.tanh(u), log_prob


def smoothed_target_action(target_action, key, policy_noise: float, noise_clip: float):
    """TD3 target policy smoothing: clipped Gaussian noise on the target action, kept in [-1, 1]."""
    noise = jnp.clip(policy_noise * jax.random.normal(key, target_action.shape),
                     -noise_clip, noise_clip)
    return jnp.clip(target_action + noise, -1.0, 1.0)


def critic_target(reward, terminated, next_q, gamma: float, reward_scale: float,
                  entropy_bonus=0.0):
    """y = scale r + gamma (1 - terminated) (min_i Q_i(s', a') + bonus); next_q is [critics, B].

    With one critic the min is that critic (DDPG). Truncated steps bootstrap (terminated is
    False there) from the final observation of the episode.
    """
    next_v = jnp.min(next_q, axis=0) + entropy_bonus
    return reward_scale * reward + gamma * (1.0 - terminated.astype(jnp.float32)) * next_v


def polyak(target, online, tau: float):
    """target <- (1 - tau) target + tau online."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
