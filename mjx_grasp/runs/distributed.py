"""Data-parallel training over the devices of a host with jax.sharding.

The scenes (every leaf of the env state, leading axis num_envs) are split over a 1-D mesh
axis "data"; params, optimiser states, multiplier and normaliser are replicated. The same
compiled iteration then runs under GSPMD: batch means in the losses and the episode-cost
estimate J_c become cross-device reductions, so gradients and the multiplier's input are
averaged over all scenes exactly as on one device (up to reduction order).

Across hosts the same code runs in every process (one per host) after `initialize_from_env()`:
the mesh spans jax.devices() of all processes, every process materialises only its own
devices' shards, and the replicated metrics are readable in each process.
"""

from __future__ import annotations

import itertools
import os

import jax
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"
_barrier_ids = itertools.count()


def initialize_from_env(coordinator_address: str | None = None, num_processes: int | None = None,
                        process_id: int | None = None, **kwargs) -> bool:
    """Joins a multi-process run via jax.distributed.initialize; call before any JAX computation.

    Does nothing (returns False) unless a coordinator address is given or one of
    JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID is set. JAX reads
    JAX_COORDINATOR_ADDRESS itself but not the other two, which are passed on here; whatever
    stays unset is left to JAX's cluster detection (SLURM, Open MPI, ...).
    """
    env = {k: os.environ.get(k) for k in
           ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")}
    if coordinator_address is None and num_processes is None and process_id is None \
            and not any(env.values()):
        return False
    if jax.distributed.is_initialized():
        return True
    if num_processes is None and env["JAX_NUM_PROCESSES"]:
        num_processes = int(env["JAX_NUM_PROCESSES"])
    if process_id is None and env["JAX_PROCESS_ID"]:
        process_id = int(env["JAX_PROCESS_ID"])
    jax.distributed.initialize(coordinator_address, num_processes, process_id, **kwargs)
    return True


def is_primary() -> bool:
    """True in process 0, the one that logs and writes host-side outputs."""
    return jax.process_index() == 0


def synced(jitted):
    """`jitted` itself in one process. Across processes: compiled ahead of its first call, which
    runs once every process has compiled it (otherwise one process waits at the first collective
    while another still compiles, and gloo, JAX's CPU collectives, gives up after 30 s)."""
    if jax.process_count() == 1:
        return jitted
    compiled = {}

    def call(*args):
        if "exe" not in compiled:
            compiled["exe"] = jitted.lower(*args).compile()
            ocp.multihost.sync_global_processes(
                f"mjx_grasp compiled {next(_barrier_ids)}", timeout=3600,
                processes=set(range(jax.process_count())))
        return compiled["exe"](*args)

    return call


def data_mesh(devices=None) -> Mesh:
    devices = list(devices if devices is not None else jax.devices())
    return Mesh(np.array(devices), (AXIS,))


def state_shardings(state, mesh: Mesh):
    """Shardings for a TrainState: env state split over scenes, the rest replicated."""
    replicated = NamedSharding(mesh, PartitionSpec())
    by_scene = NamedSharding(mesh, PartitionSpec(AXIS))
    shardings = jax.tree.map(lambda _: replicated, state)
    env = jax.tree.map(lambda x: by_scene if getattr(x, "ndim", 0) >= 1 else replicated,
                       state.env_state)
    return shardings.replace(env_state=env)


def check_divisible(num_envs: int, mesh: Mesh) -> None:
    n = mesh.devices.size
    if num_envs % n:
        raise ValueError(f"num_envs={num_envs} must be divisible by the number of devices ({n})")


def sharded_init(trainer, key, mesh: Mesh):
    """jit(trainer.init) with outputs in state_shardings: each process computes and holds only
    its own devices' shards (needed across processes, cheaper on one). `key` gives the shape."""
    check_divisible(trainer.config.num_envs, mesh)
    shardings = state_shardings(jax.eval_shape(trainer.init, key), mesh)
    return synced(jax.jit(trainer.init, out_shardings=shardings))


def init_state(trainer, key, mesh: Mesh):
    return sharded_init(trainer, key, mesh)(key)


def sharded_iteration(trainer, state, mesh: Mesh):
    """The trainer's iteration compiled for `mesh`, and the state placed on it (a no-op for a
    state from init_state or restored like one; across processes the state must be such)."""
    check_divisible(trainer.config.num_envs, mesh)
    shardings = state_shardings(state, mesh)
    step = synced(jax.jit(trainer.iteration, in_shardings=(shardings,),
                          out_shardings=(shardings, NamedSharding(mesh, PartitionSpec()))))
    return step, jax.device_put(state, shardings)
