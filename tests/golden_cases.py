"""The cases behind the golden files in tests/golden/: fixed seeds, fixed actions, the task's
dataclass defaults (the paper's literal reward, lift-and-hold success), so a refactor that keeps behaviour reproduces them exactly (native) or to
float32 rounding (MJX). A trained policy drives scenes 0-2 (grasps and auto-resets happen);
scenes 3-5 hold one joint's action at -1 or +1 until they hit the obstacle, the table or the
arm itself, then carry on from their fresh reset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_grasp import task as cmdp
from mjx_grasp.config import METRIC_KEYS, EnvConfig

ROOT = Path(__file__).resolve().parent.parent
POLICY = ROOT / "tests" / "golden" / "policy.npz"
PAPER_TASK = cmdp.TaskConfig()


# scene -> (joint, action) held constant: obstacle, table and self-collision respectively
PUSHES = {3: (1, -1.0), 4: (1, 1.0), 5: (2, -1.0)}


def _actions(policy, obs):
    a = np.array(policy(obs))
    for scene, (joint, value) in PUSHES.items():
        if scene < len(a):
            a[scene] = 0.0
            a[scene, joint] = value
    return a


def native_trajectory(num_envs: int = 6, steps: int = 80) -> dict:
    from mjx_grasp.envs.native_env import NativeGraspEnv
    from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

    policy = NumpyPolicy.load(POLICY)
    env = NativeGraspEnv(EnvConfig(num_envs=num_envs, task=PAPER_TASK), seed=7, nthread=1)
    obs = env.reset(seed=7)
    out = {"obs0": obs}
    rec = {k: [] for k in ("obs", "reward", "cost", "terminated", "truncated", "final_obs")}
    rec.update({f"metric_{k}": [] for k in METRIC_KEYS})
    for _ in range(steps):
        obs, reward, cost, term, trunc, info = env.step(_actions(policy, obs))
        for k, v in (("obs", obs), ("reward", reward), ("cost", cost), ("terminated", term),
                     ("truncated", trunc), ("final_obs", info["final_obs"])):
            rec[k].append(v)
        for k in METRIC_KEYS:
            rec[f"metric_{k}"].append(info["metrics"][k])
    env.close()
    out.update({k: np.stack(v) for k, v in rec.items()})
    return out


CASES = {"native_trajectory": native_trajectory}


def mjx_trajectory(reset_fn=None, step_fn=None, steps: int = 50) -> dict:
    """Two scenes in MJX impl="jax" (conftest's session env): scene 0 under the policy, scene 1
    pushed into the table (PUSHES[4])."""
    import jax

    if reset_fn is None:
        from mjx_grasp.envs.env import GraspEnv

        env = GraspEnv(EnvConfig(num_envs=2, impl="jax", task=PAPER_TASK))
        reset_fn, step_fn = jax.jit(env.reset), jax.jit(env.step)
    from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

    policy = NumpyPolicy.load(POLICY)
    state = reset_fn(jax.random.PRNGKey(7))
    out = {"obs0": np.asarray(state.obs)}
    rec = {k: [] for k in ("obs", "reward", "cost", "terminated", "truncated")}
    rec.update({f"metric_{k}": [] for k in METRIC_KEYS})
    for _ in range(steps):
        a = np.array(policy(np.asarray(state.obs)), np.float32)
        a[1] = 0.0
        a[1, PUSHES[4][0]] = PUSHES[4][1]
        state = step_fn(state, a)
        for k in ("obs", "reward", "cost", "terminated", "truncated"):
            rec[k].append(np.asarray(getattr(state, k)))
        for k in METRIC_KEYS:
            rec[f"metric_{k}"].append(np.asarray(state.metrics[k]))
    out.update({k: np.stack(v) for k, v in rec.items()})
    return out


ITERATION_CONFIG = dict(num_envs=8, num_steps=64, update_epochs=2, minibatch_size=128,
                        hidden=(16, 16), total_env_steps=1024, cost_window=20_000, seed=3)


def native_iterations(iterations: int = 2) -> dict:
    """Two DWL-PPO iterations on the native backend: every metric and the actor's outputs on
    the first rollout's observations."""
    import jax

    from mjx_grasp.learn import host_rollout
    from mjx_grasp.envs.native_env import NativeGraspEnv
    from mjx_grasp.learn.train_config import TrainConfig
    from mjx_grasp.learn.train import make_train

    cfg = TrainConfig(**ITERATION_CONFIG)
    env = NativeGraspEnv(EnvConfig(num_envs=cfg.num_envs, task=PAPER_TASK), seed=cfg.seed,
                         nthread=1)
    trainer = make_train(env, cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(cfg.seed))
    collector = host_rollout.collector(trainer, env, seed=cfg.seed)
    update = jax.jit(trainer.update)
    out = {}
    probe = None
    for i in range(iterations):
        traj, rng = collector.collect_for(state)
        probe = traj.obs[0] if probe is None else probe
        state, metrics = update(state.replace(rng=rng), traj, state.env_state)
        for k, v in metrics.items():
            out[f"it{i}_{k}"] = np.asarray(v)
    out["probe_obs"] = np.asarray(probe)
    out["probe_action"] = np.asarray(trainer.policy(state.params, state.normalizer, probe))
    env.close()
    return out


CASES["mjx_trajectory"] = mjx_trajectory
CASES["native_iterations"] = native_iterations
