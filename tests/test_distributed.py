"""Data-parallel training over 4 fake CPU devices gives the one-device result.

XLA_FLAGS must be set before JAX starts, so the check runs in a fresh interpreter.
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
sys.path.insert(0, {root!r})
import jax, numpy as np
from mjx_grasp.runs import checkpoint, distributed
from mjx_grasp.envs.env import EnvConfig, GraspEnv
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

assert len(jax.devices()) == 4
env = GraspEnv(EnvConfig(num_envs=4))
cfg = TrainConfig(num_envs=4, num_steps=2, total_env_steps=16, update_epochs=1, num_minibatches=2)
trainer = make_train(env, cfg)
state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
single, m_single = jax.jit(trainer.iteration)(state)

mesh = distributed.data_mesh()
step, sharded_state = distributed.sharded_iteration(trainer, state, mesh)
sharded, m_sharded = step(sharded_state)
assert sharded.env_state.obs.sharding.spec == jax.sharding.PartitionSpec("data")
assert len(sharded.env_state.obs.sharding.device_set) == 4
for k in m_single:
    np.testing.assert_allclose(m_sharded[k], m_single[k], rtol=1e-4, atol=1e-5, err_msg=k)
for a, b in zip(jax.tree.leaves(single.params), jax.tree.leaves(sharded.params)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)

# A checkpoint written from 4 devices restores onto one.
checkpoint.save({ckpt!r}, 1, sharded)
_, restored = checkpoint.restore({ckpt!r}, state)
assert len(restored.env_state.obs.sharding.device_set) == 1
for a, b in zip(jax.tree.leaves(restored.params), jax.tree.leaves(sharded.params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

try:
    distributed.check_divisible(6, mesh)
except ValueError as e:
    assert "divisible" in str(e)
else:
    raise AssertionError("6 envs over 4 devices must be refused")
print("OK")
"""


def test_four_fake_devices_match_one(tmp_path):
    code = SCRIPT.format(root=str(ROOT), ckpt=str(tmp_path / "ckpt"))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=1500)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "OK" in proc.stdout
