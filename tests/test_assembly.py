"""Run assembly: the env each backend builds (backends.make_env) and the way a run iterates,
starts, saves and resumes (assembly.choose_mode, assembly.assemble)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_grasp.evaluate import plots
from mjx_grasp.envs import optlayer
from mjx_grasp.runs import assembly, checkpoint
from mjx_grasp.learn.acting import ROLLOUT_METRICS
from mjx_grasp.envs.backends import BACKENDS, Env, HostEnv, JaxEnv, make_env
from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.env import GraspEnv
from mjx_grasp.envs.native_env import NativeGraspEnv
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

ROOT = Path(__file__).resolve().parent.parent


# ---- make_env -------------------------------------------------------------------------------

def test_native_backend_builds_a_seeded_host_env():
    cfg = EnvConfig(num_envs=3)
    env = make_env("native", cfg, seed=7)
    assert type(env) is NativeGraspEnv and env.config == cfg
    assert isinstance(env, HostEnv) and not isinstance(env, JaxEnv)
    np.testing.assert_array_equal(env.reset(), NativeGraspEnv(cfg, seed=7).reset())
    assert not np.array_equal(env.reset(), make_env("native", cfg, seed=8).reset())


def test_mjx_backend_builds_a_jax_env_of_the_configs_impl():
    env = make_env("mjx", EnvConfig(num_envs=2, impl="jax"))
    assert type(env) is GraspEnv and env.config.impl == "jax"
    assert isinstance(env, JaxEnv) and not isinstance(env, HostEnv)


@pytest.mark.parametrize("backend,wrapper,inner", [
    ("native", optlayer.OptLayerNativeEnv, NativeGraspEnv),
    ("mjx", optlayer.OptLayerEnv, GraspEnv),
])
def test_optlayer_wraps_either_backend_and_keeps_its_protocol(backend, wrapper, inner):
    plain = make_env(backend, EnvConfig(num_envs=2))
    env = make_env(backend, EnvConfig(num_envs=2), action_projection="optlayer")
    assert type(env) is wrapper and type(env.env) is inner
    assert isinstance(env, Env)
    assert isinstance(env, HostEnv) == isinstance(plain, HostEnv)
    assert isinstance(env, JaxEnv) == isinstance(plain, JaxEnv)


def test_make_env_refuses_unknown_names():
    with pytest.raises(ValueError, match="unknown backend 'brax'.*'mjx', 'native'"):
        make_env("brax", EnvConfig(num_envs=1))
    with pytest.raises(ValueError, match="unknown action projection 'clip'.*'none', 'optlayer'"):
        make_env("native", EnvConfig(num_envs=1), action_projection="clip")
    assert BACKENDS == ("mjx", "native")


# ---- choose_mode ----------------------------------------------------------------------------

@pytest.mark.parametrize("inputs,mode", [
    (dict(backend="native"), "native"),
    (dict(backend="native", num_devices=4), "native"),  # plain MuJoCo steps on the host
    (dict(backend="mjx"), "single"),
    (dict(backend="mjx", impl="warp"), "single"),
    (dict(backend="mjx", num_devices=4), "sharded"),
    (dict(backend="mjx", num_devices=4, num_processes=2), "sharded"),
    (dict(backend="mjx", num_devices=4, shardable=False), "single"),  # off-policy
    (dict(backend="mjx", num_seeds=3), "seeds"),
    (dict(backend="mjx", num_seeds=3, impl="jax"), "seeds"),
    (dict(backend="mjx", num_seeds=1, num_devices=2), "sharded"),
])
def test_choose_mode(inputs, mode):
    assert assembly.choose_mode(**inputs) == mode


@pytest.mark.parametrize("inputs,message", [
    (dict(backend="native", num_seeds=2), "--seeds vmaps the seeds inside one compiled iteration, "
                                          "which needs --backend mjx"),
    (dict(backend="mjx", num_seeds=2, impl="warp"), "--seeds needs --impl jax"),
    (dict(backend="native", impl="jax"), "--impl jax selects an MJX implementation"),
    (dict(backend="native", num_processes=2), "multi-process training needs --backend mjx"),
    (dict(backend="mjx", num_seeds=2, num_devices=2),
     "--seeds vmaps the seeds on one device, and this run sees 2 in 1 process(es)"),
    (dict(backend="mjx", num_seeds=2, num_devices=4, num_processes=2), "sees 4 in 2 process"),
    (dict(backend="gpu"), "unknown backend 'gpu'"),
    (dict(backend="mjx", impl="cuda"), "unknown impl 'cuda'"),
])
def test_choose_mode_refuses_with_one_line(inputs, message):
    with pytest.raises(ValueError) as e:
        assembly.choose_mode(**inputs)
    assert message in str(e.value) and "\n" not in str(e.value)


# ---- assemble -------------------------------------------------------------------------------

@struct.dataclass
class ToyState:
    obs: jax.Array
    clock: jax.Array
    reward: jax.Array
    cost: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_obs: jax.Array
    metrics: dict

    @property
    def done(self):
        return self.terminated | self.truncated


class ToyEnv:
    """A JAX env that compiles in moments: observations on a fixed orbit, reward
    -(a_0 - obs_0)^2, every episode truncated after 4 steps."""

    jax_native = True
    observation_size, action_size = 2, 1

    def __init__(self, num_envs: int):
        self.config = EnvConfig(num_envs=num_envs)

    def reset(self, rng):
        n = self.config.num_envs
        obs = jax.random.uniform(rng, (n, 2))
        zeros = jnp.zeros(n)
        return ToyState(obs=obs, clock=jnp.zeros(n, jnp.int32), reward=zeros, cost=zeros,
                        terminated=zeros > 0, truncated=zeros > 0, final_obs=obs,
                        metrics={k: zeros for k in ROLLOUT_METRICS})

    def stagger(self, state, rng):
        return state

    def step(self, state, action):
        reward = -(action[:, 0] - state.obs[:, 0]) ** 2
        clock = state.clock + 1
        done = clock >= 4
        moved = jnp.mod(state.obs * 1.7 + 0.31, 1.0)
        metrics = {k: jnp.zeros_like(reward) for k in ROLLOUT_METRICS}
        metrics.update(episode_done=done.astype(jnp.float32), episode_return=reward,
                       episode_length=clock.astype(jnp.float32))
        return ToyState(obs=moved, clock=jnp.where(done, 0, clock), reward=reward,
                        cost=jnp.zeros_like(reward), terminated=jnp.zeros_like(done),
                        truncated=done, final_obs=moved, metrics=metrics)


def toy_trainer(num_envs: int = 4):
    cfg = TrainConfig(num_envs=num_envs, num_steps=4, total_env_steps=64, update_epochs=1,
                      num_minibatches=2, hidden=(8, 8))
    return make_train(ToyEnv(num_envs), cfg)


def build(mode, learner, env, tmp_path, seeds=(0,), resume=False):
    dirs = [tmp_path / f"s{seed}" for seed in seeds]
    for d in dirs:
        d.mkdir(exist_ok=True)
    metas = [{"train_config": {"seed": seed}} for seed in seeds]
    return assembly.assemble(mode, learner, env, seeds=list(seeds), run_dirs=dirs, metas=metas,
                             resume=resume, match={"train_config": None})


def run_iterations(run, dirs, n: int, state=None):
    """n iterations as training_loop runs them: a metrics row and a save after each."""
    state = run.state if state is None else state
    start = int(np.ravel(state.iteration)[0])
    for i in range(start, start + n):
        state, metrics = run.iterate(state)
        for k, d in enumerate(dirs):
            row = jax.tree.map(lambda x: float(x[k] if np.ndim(x) else x), metrics)
            with open(d / "metrics.jsonl", "a") as f:
                f.write(json.dumps({"iteration": i, "env_steps": row["env_steps"]}) + "\n")
        run.save(i + 1, state)
    return state


def test_single_mode_starts_from_the_seed_and_resumes_from_the_newest_checkpoint(tmp_path):
    trainer = toy_trainer()
    run = build("single", trainer, trainer.env, tmp_path, seeds=(3,))
    fresh = jax.jit(trainer.init)(jax.random.PRNGKey(3))
    for a, b in zip(jax.tree.leaves(run.state), jax.tree.leaves(fresh)):
        np.testing.assert_array_equal(a, b)
    state = run_iterations(run, [tmp_path / "s3"], 2)
    assert checkpoint.latest_step(tmp_path / "s3" / "ckpt") == 2

    again = build("single", trainer, trainer.env, tmp_path, seeds=(3,), resume=True)
    assert int(again.state.iteration) == 2
    for a, b in zip(jax.tree.leaves(again.state.params), jax.tree.leaves(state.params)):
        np.testing.assert_array_equal(a, b)


def test_seeds_mode_stacks_one_state_per_seed_and_resumes_from_their_common_step(tmp_path,
                                                                                   capsys):
    trainer = toy_trainer()
    run = build("seeds", trainer, trainer.env, tmp_path, seeds=(0, 1))
    assert "seeds 0, 1 vmapped in one compiled iteration" in capsys.readouterr().out
    init = jax.jit(trainer.init)
    for k, seed in enumerate((0, 1)):
        one = init(jax.random.PRNGKey(seed))
        for a, b in zip(jax.tree.leaves(run.state), jax.tree.leaves(one)):
            np.testing.assert_array_equal(a[k], b)
    dirs = [tmp_path / "s0", tmp_path / "s1"]
    run_iterations(run, dirs, 2)
    checkpoint.delete_after(tmp_path / "s1" / "ckpt", 1)  # killed between the seeds' saves

    again = build("seeds", trainer, trainer.env, tmp_path, seeds=(0, 1), resume=True)
    assert again.state.iteration.tolist() == [1, 1]
    for d in dirs:
        assert [r["iteration"] for r in plots.read_jsonl(d / "metrics.jsonl")] == [0]
        assert checkpoint.all_steps(d / "ckpt") == [1]


def test_native_mode_checkpoints_the_host_env_and_resumes_it_exactly(tmp_path):
    cfg = TrainConfig(num_envs=2, num_steps=4, total_env_steps=32, update_epochs=1,
                      num_minibatches=1, hidden=(8, 8), stagger_episodes=True)
    env = NativeGraspEnv(EnvConfig(num_envs=2), seed=5, nthread=1)
    trainer = make_train(env, cfg)
    run = build("native", trainer, env, tmp_path, seeds=(5,))
    state = run_iterations(run, [tmp_path / "s5"], 1)
    saved = {k: v.copy() for k, v in env.packed_state().items()}  # views of the live state
    run_iterations(run, [tmp_path / "s5"], 1, state)  # the env moves on past the checkpoint
    checkpoint.delete_after(tmp_path / "s5" / "ckpt", 1)

    other = NativeGraspEnv(EnvConfig(num_envs=2), seed=5, nthread=1)
    again = build("native", make_train(other, cfg), other, tmp_path, seeds=(5,), resume=True)
    assert int(again.state.iteration) == 1
    for k, v in other.packed_state().items():
        np.testing.assert_array_equal(v, saved[k], err_msg=k)


def test_assemble_refuses_an_env_of_the_other_kind_and_a_seed_count_off_its_mode(tmp_path):
    trainer = toy_trainer()
    with pytest.raises(ValueError, match="mode 'native' cannot step a ToyEnv"):
        build("native", trainer, trainer.env, tmp_path)
    with pytest.raises(ValueError, match="mode 'seeds' with 1 seed"):
        build("seeds", trainer, trainer.env, tmp_path)
    with pytest.raises(ValueError, match="mode 'single' with 2 seed"):
        build("single", trainer, trainer.env, tmp_path, seeds=(0, 1))


SHARDED = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
sys.path[:0] = [{root!r}, {tests!r}]
from pathlib import Path
import jax, numpy as np
from mjx_grasp.runs import assembly
import test_assembly as t

trainer = t.toy_trainer()
mode = assembly.choose_mode("mjx", num_devices=len(jax.devices()))
assert mode == "sharded", mode
run = t.build(mode, trainer, trainer.env, Path({tmp!r}))
assert len(run.state.env_state.obs.sharding.device_set) == 2
state, sharded = run.iterate(run.state)
single, reference = jax.jit(trainer.iteration)(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
for k in reference:
    np.testing.assert_allclose(sharded[k], reference[k], rtol=1e-4, atol=1e-6, err_msg=k)
run.save(1, state)
print("OK")
"""


def test_sharded_mode_splits_the_scenes_over_the_devices_and_matches_one(tmp_path):
    code = SHARDED.format(root=str(ROOT), tests=str(ROOT / "tests"), tmp=str(tmp_path))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "[mjx_grasp] data-parallel over 2 devices in 1 process(es)" in proc.stdout
    assert proc.stdout.strip().endswith("OK")
    assert checkpoint.latest_step(tmp_path / "s0" / "ckpt") == 1


def test_default_impl_is_warp_for_one_seed_on_a_gpu_where_it_is_installed():
    from mjx_grasp.runs.assembly import default_impl

    assert default_impl("mjx", "gpu", "single", False, warp_available=True) == "warp"
    assert default_impl("mjx", "gpu", "single", False, warp_available=False) == "jax"
    assert default_impl("mjx", "gpu", "seeds", False, warp_available=True) == "jax"
    assert default_impl("mjx", "gpu", "sharded", False, warp_available=True) == "jax"
    # randomised physics runs on impl jax only
    assert default_impl("mjx", "gpu", "single", True, warp_available=True) == "jax"
    assert default_impl("mjx", "cpu", "single", False, warp_available=True) == "jax"
    assert default_impl("native", "gpu", "native", False, warp_available=True) is None
