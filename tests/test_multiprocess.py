"""Two processes (2 fake CPU devices each, 4 global) joined by jax.distributed train like one
device, and their orbax checkpoint restores in a single process on one device.

Three fresh interpreters run side by side: the two workers of the multi-process run and a
one-device reference, which afterwards restores the workers' checkpoint. Each compiles init
and the iteration once; this process only compares the arrays they write. CPU cross-process
collectives are gloo's, JAX's default (jax_cpu_collectives_implementation="gloo").
"""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

COMMON = r"""
import os, sys
sys.path.insert(0, {root!r})
import jax, numpy as np
from mjx_grasp.runs import checkpoint, distributed
from mjx_grasp.envs.env import EnvConfig, GraspEnv
from mjx_grasp.learn.train_config import TrainConfig
from mjx_grasp.learn.train import make_train

def dump(path, metrics, params, obs):
    arrays = {{"m/" + k: np.asarray(v) for k, v in metrics.items()}}
    arrays.update({{f"p/{{i}}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(params))}})
    np.savez(str(path) + ".tmp.npz", obs=np.asarray(obs), **arrays)
    os.replace(str(path) + ".tmp.npz", path)
"""

SETUP = r"""
env = GraspEnv(EnvConfig(num_envs=4))
cfg = TrainConfig(num_envs=4, num_steps=2, total_env_steps=16, update_epochs=1, num_minibatches=2)
trainer = make_train(env, cfg)
key = jax.random.PRNGKey(0)
"""

WORKER = COMMON + r"""
assert distributed.initialize_from_env()  # JAX_COORDINATOR_ADDRESS / _NUM_PROCESSES / _PROCESS_ID
from jax.experimental import multihost_utils
""" + SETUP + r"""
assert jax.process_count() == 2 and len(jax.devices()) == 4 and len(jax.local_devices()) == 2
mesh = distributed.data_mesh()

state = distributed.init_state(trainer, key, mesh)  # compiled, synced, then run
assert not state.env_state.obs.is_fully_addressable
assert len(state.env_state.obs.addressable_shards) == 2
step, state = distributed.sharded_iteration(trainer, state, mesh)
new, m = step(state)
m = jax.device_get(m)  # replicated: every process reads the global values
checkpoint.save({ckpt!r}, 1, new, meta={{"processes": 2}})
obs = multihost_utils.process_allgather(new.env_state.obs, tiled=True)
if distributed.is_primary():
    dump({out!r}, m, jax.device_get(new.params), obs)
print("OK", jax.process_index())
"""

REFERENCE = COMMON + SETUP + r"""
import time
assert jax.process_count() == 1 and len(jax.devices()) == 1
state = jax.jit(trainer.init)(key)
new, m = jax.jit(trainer.iteration)(state)
dump({out!r}, jax.device_get(m), jax.device_get(new.params), new.env_state.obs)

# Then the 2-process checkpoint (4 devices) restores here on one.
deadline = time.time() + 500
while not os.path.exists({multi!r}):
    assert time.time() < deadline, "the multi-process run wrote nothing"
    time.sleep(1)
step, restored = checkpoint.restore({ckpt!r}, state)
assert step == 1 and int(restored.iteration) == 1
assert len(restored.env_state.obs.sharding.device_set) == 1
assert checkpoint.read_meta({ckpt!r}) == {{"processes": 2}}
dump({restored!r}, {{}}, restored.params, restored.env_state.obs)
print("OK")
"""

# Builds without cross-process CPU collectives fail with one of these.
NO_COLLECTIVES = ("aren't implemented on the CPU backend", "make_gloo_tcp_collectives",
                  "Multiprocess computations aren't implemented")


TIMEOUT_S = 900  # ~3 min on 2 idle cores; generous for a loaded machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _child_env(**extra) -> dict:
    drop = ("XLA_FLAGS", "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
    env = {k: v for k, v in os.environ.items() if k not in drop and "proxy" not in k.lower()}
    env.update(JAX_PLATFORMS="cpu", **extra)
    return env


def test_two_processes_match_one_device(tmp_path):
    files = dict(root=str(ROOT), ckpt=str(tmp_path / "ckpt"), multi=str(tmp_path / "multi.npz"),
                 restored=str(tmp_path / "restored.npz"))
    address = f"localhost:{_free_port()}"
    names = ("worker0", "worker1", "reference")
    envs = [_child_env(JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i),
                       XLA_FLAGS="--xla_force_host_platform_device_count=2") for i in range(2)]
    codes = [WORKER.format(out=files["multi"], **files)] * 2
    envs.append(_child_env())
    codes.append(REFERENCE.format(out=str(tmp_path / "ref.npz"), **files))
    procs = []
    for name, code, env in zip(names, codes, envs):
        with open(tmp_path / f"{name}.log", "w") as log:
            procs.append(subprocess.Popen([sys.executable, "-c", code], stdout=log,
                                          stderr=subprocess.STDOUT, env=env))
    deadline = time.time() + TIMEOUT_S
    try:  # until all end, one fails or time is up
        while time.time() < deadline and any(p.poll() is None for p in procs):
            if any(p.poll() not in (None, 0) for p in procs):
                break
            time.sleep(1)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
    text = "\n----\n".join(f"[{name}] rc={p.returncode}\n" + (tmp_path / f"{name}.log").read_text()[-4000:]
                            for name, p in zip(names, procs))
    if any(p.returncode != 0 for p in procs[:2]) and any(s in text for s in NO_COLLECTIVES):
        pytest.skip("this JAX build has no cross-process CPU collectives (gloo)")
    assert all(p.returncode == 0 for p in procs), text

    ref, multi, restored = (np.load(tmp_path / n) for n in ("ref.npz", "multi.npz", "restored.npz"))
    metrics = [k for k in ref.files if k.startswith("m/")]
    assert metrics and sorted(metrics) == sorted(k for k in multi.files if k.startswith("m/"))
    for k in metrics:
        np.testing.assert_allclose(multi[k], ref[k], rtol=1e-4, atol=1e-5, err_msg=k)
    params = [k for k in ref.files if k.startswith("p/")]
    assert params
    for k in params:
        np.testing.assert_allclose(multi[k], ref[k], rtol=1e-5, atol=1e-6, err_msg=k)
        np.testing.assert_array_equal(restored[k], multi[k], err_msg=k)
    # Scenes are split, not duplicated: the gathered env state is the one-device one.
    np.testing.assert_allclose(multi["obs"], ref["obs"], rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(restored["obs"], multi["obs"])
