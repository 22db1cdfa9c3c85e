"""Training on an env stepped on the host (the native MuJoCo backend).

The policy is sampled by a jitted function, the env steps in NumPy/C, and the update (GAE,
epochs, minibatches, multiplier, weight) stays one compiled function: `Trainer.update`.
"""

from __future__ import annotations

import jax
import numpy as np

from mjx_grasp.train import ROLLOUT_METRICS, Trainer, TrainState


class HostCollector:
    """Collects [num_steps, num_envs] rollouts from a host env with the trainer's policy."""

    def __init__(self, trainer: Trainer, env, seed: int = 0):
        self.trainer = trainer
        self.env = env
        self._act = jax.jit(trainer.act)
        self.obs = env.reset(seed=seed)
        if trainer.config.stagger_episodes:
            env.stagger()

    def collect(self, state: TrainState) -> tuple[dict, jax.Array]:
        cfg = self.trainer.config
        n, t_max = cfg.num_envs, cfg.num_steps
        rng, key = jax.random.split(state.rng)
        keys = jax.random.split(key, t_max)
        buf = {k: [] for k in ("raw_obs", "raw_action", "log_prob", "reward", "cost",
                               "terminated", "done", "final_obs")}
        mets = {k: [] for k in ROLLOUT_METRICS}
        for t in range(t_max):
            u, log_prob, action = jax.device_get(
                self._act(state.params, state.normalizer, self.obs, keys[t]))
            obs, reward, cost, terminated, truncated, info = self.env.step(np.asarray(action))
            buf["raw_obs"].append(self.obs)
            buf["raw_action"].append(u)
            buf["log_prob"].append(log_prob)
            buf["reward"].append(reward)
            buf["cost"].append(cost)
            buf["terminated"].append(terminated)
            buf["done"].append(terminated | truncated)
            buf["final_obs"].append(info["final_obs"])
            for k in ROLLOUT_METRICS:
                mets[k].append(info["metrics"][k])
            self.obs = obs
        traj = {k: np.stack(v).astype(np.bool_ if k in ("terminated", "done") else np.float32)
                for k, v in buf.items()}
        traj["metrics"] = {k: np.stack(v).astype(np.float32) for k, v in mets.items()}
        assert traj["raw_obs"].shape == (t_max, n, self.env.observation_size)
        return traj, rng
