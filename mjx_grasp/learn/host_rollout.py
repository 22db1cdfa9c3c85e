"""Training on an env stepped on the host (the native MuJoCo backend).

The policy is sampled by a jitted function, the env steps in NumPy/C (acting.HostCollector),
and the update (GAE, epochs, minibatches, multiplier, weight) stays one compiled function:
`Trainer.update`.
"""

from __future__ import annotations

import jax

from mjx_grasp.learn.acting import HostCollector, HostPolicy
from mjx_grasp.learn.train import Trainer


def host_policy(trainer: Trainer) -> HostPolicy:
    """The trainer's sampling policy, for acting.HostCollector.collect_for."""
    act = jax.jit(lambda p, obs, key: trainer.act(p[0], p[1], obs, key))
    return HostPolicy(act, lambda state: (state.params, state.normalizer), trainer.config.num_steps)


def collector(trainer: Trainer, env, seed: int = 0) -> HostCollector:
    """The collector of [num_steps, num_envs] rollouts from host env `env` with the trainer's
    policy (episodes staggered as the trainer's config asks)."""
    return HostCollector(env, seed=seed, stagger=trainer.config.stagger_episodes,
                         policy=host_policy(trainer))
