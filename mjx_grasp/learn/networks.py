"""Actor, reward critic and cost critic (flax), and the observation normaliser."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0
INIT_LOG_STD = -0.5


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        for i, h in enumerate(self.hidden):
            x = nn.tanh(nn.Dense(h, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)),
                                 name=f"hidden_{i}")(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale),
                        name="out")(x)


class Actor(nn.Module):
    """Diagonal Gaussian over pre-squash actions u; the action is tanh(u), inside [-1, 1].

    The log-std is one parameter per action, or with state_std a second head of the MLP (its
    last action_size outputs, offset by init_log_std), so that the noise can shrink where it
    costs collisions and stay where it explores."""

    action_size: int
    hidden: Sequence[int] = (64, 64)
    init_log_std: float = INIT_LOG_STD
    state_std: bool = False

    @nn.compact
    def __call__(self, obs):
        if self.state_std:
            out = MLP(self.hidden, 2 * self.action_size, out_scale=0.01, name="mlp")(obs)
            mean, log_std = out[..., :self.action_size], self.init_log_std + out[..., self.action_size:]
        else:
            mean = MLP(self.hidden, self.action_size, out_scale=0.01, name="mlp")(obs)
            log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                                 (self.action_size,))
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class Critic(nn.Module):
    hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, 1, name="mlp")(obs)[..., 0]


def gaussian_log_prob(u, mean, log_std):
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * (1.0 + jnp.log(2.0 * jnp.pi)), axis=-1)


@struct.dataclass
class NormalizerState:
    """Running mean and variance of observations (parallel Welford)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def normalizer_init(size: int) -> NormalizerState:
    return NormalizerState(mean=jnp.zeros(size), var=jnp.ones(size), count=jnp.array(1e-4))


def normalizer_update(state: NormalizerState, batch) -> NormalizerState:
    batch = batch.reshape(-1, batch.shape[-1])
    n = batch.shape[0]
    b_mean, b_var = jnp.mean(batch, 0), jnp.var(batch, 0)
    total = state.count + n
    delta = b_mean - state.mean
    mean = state.mean + delta * n / total
    m2 = state.var * state.count + b_var * n + delta**2 * state.count * n / total
    return NormalizerState(mean=mean, var=m2 / total, count=total)


def normalize(state: NormalizerState, obs, enabled: bool):
    if not enabled:
        return obs
    return jnp.clip((obs - state.mean) / jnp.sqrt(state.var + 1e-8), -10.0, 10.0)


@struct.dataclass
class Networks:
    actor: Actor = struct.field(pytree_node=False)
    reward_critic: Critic = struct.field(pytree_node=False)
    cost_critic: Critic = struct.field(pytree_node=False)


def make_networks(obs_size: int, action_size: int, hidden: Sequence[int] = (64, 64),
                  state_std: bool = False) -> Networks:
    hidden = tuple(hidden)
    return Networks(actor=Actor(action_size, hidden, state_std=state_std), reward_critic=Critic(hidden),
                    cost_critic=Critic(hidden))


def init_params(nets: Networks, rng, obs_size: int) -> dict:
    ka, kr, kc = jax.random.split(rng, 3)
    dummy = jnp.zeros((1, obs_size))
    return {
        "actor": nets.actor.init(ka, dummy)["params"],
        "reward_critic": nets.reward_critic.init(kr, dummy)["params"],
        "cost_critic": nets.cost_critic.init(kc, dummy)["params"],
    }


def mean_head(actor_params) -> tuple[dict, jax.Array]:
    """(the MLP's parameters reduced to the mean head, a log-std for reference): a state_std
    actor's std head is dropped (its bias stands for the log-std), so that exported policies
    look the same either way."""
    mlp = actor_params["mlp"]
    if "log_std" in actor_params:
        return mlp, actor_params["log_std"]
    out = mlp["out"]
    act = out["kernel"].shape[-1] // 2
    head = {"kernel": out["kernel"][:, :act], "bias": out["bias"][:act]}
    return {**mlp, "out": head}, INIT_LOG_STD + out["bias"][act:]


def deterministic_action(nets: Networks, actor_params, obs):
    mean, _ = nets.actor.apply({"params": actor_params}, obs)
    return jnp.tanh(mean)
