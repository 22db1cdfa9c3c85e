"""Training on an env stepped on the host (the native MuJoCo backend).

The policy is sampled by a jitted function, the env steps in NumPy/C (acting.HostCollector),
and the update (GAE, epochs, minibatches, multiplier, weight) stays one compiled function:
`Trainer.update`.
"""

from __future__ import annotations

import jax

from mjx_grasp.learn.acting import HostCollector as _Collector
from mjx_grasp.learn.acting import Transition, jax_act_step
from mjx_grasp.learn.train import Trainer, TrainState


class HostCollector:
    """Collects [num_steps, num_envs] rollouts from a host env with the trainer's policy."""

    def __init__(self, trainer: Trainer, env, seed: int = 0):
        self.trainer = trainer
        self.env = env
        self._collector = _Collector(env, seed=seed, stagger=trainer.config.stagger_episodes)
        self._act = jax.jit(lambda p, obs, key: trainer.act(p[0], p[1], obs, key))

    @property
    def obs(self):
        return self._collector.obs

    @obs.setter
    def obs(self, value):
        self._collector.obs = value

    def collect(self, state: TrainState) -> tuple[Transition, jax.Array]:
        n = self.trainer.config.num_steps
        act_step, rng = jax_act_step(self._act, (state.params, state.normalizer), state.rng, n)
        return self._collector.collect(act_step, n), rng
