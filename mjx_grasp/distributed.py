"""Data-parallel training over the devices of a host with jax.sharding.

The scenes (every leaf of the env state, leading axis num_envs) are split over a 1-D mesh
axis "data"; params, optimiser states, multiplier and normaliser are replicated. The same
compiled iteration then runs under GSPMD: batch means in the losses and the episode-cost
estimate J_c become cross-device reductions, so gradients and the multiplier's input are
averaged over all scenes exactly as on one device (up to reduction order).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"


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


def shard_state(state, mesh: Mesh):
    return jax.device_put(state, state_shardings(state, mesh))


def sharded_iteration(trainer, state, mesh: Mesh):
    """The trainer's iteration compiled for `mesh`, and the state placed on it."""
    check_divisible(trainer.config.num_envs, mesh)
    shardings = state_shardings(state, mesh)
    step = jax.jit(trainer.iteration, in_shardings=(shardings,),
                   out_shardings=(shardings, NamedSharding(mesh, PartitionSpec())))
    return step, jax.device_put(state, shardings)
