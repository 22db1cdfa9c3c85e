"""Shared, session-scoped env fixtures: MJX compiles slowly on CPU, so every test reuses one
GraspEnv (2 scenes, impl="jax") and one jitted reset / step / step_one."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from mjx_grasp.envs.env import EnvConfig, GraspEnv
from mjx_grasp.runs.run_files import enable_compile_cache

NUM_ENVS = 2

# JAX's persistent compilation cache, as train.py uses it: a second session on one machine skips
# the XLA compiles of the first. MJX_GRASP_TEST_CACHE='' turns it off.
enable_compile_cache(os.environ.get("MJX_GRASP_TEST_CACHE",
                                    str(Path.home() / ".cache" / "mjx_grasp" / "jax-tests")))


@pytest.fixture(scope="session")
def env() -> GraspEnv:
    return GraspEnv(EnvConfig(num_envs=NUM_ENVS, impl="jax"))


@pytest.fixture(scope="session")
def reset_fn(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="session")
def step_fn(env):
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def step_one_fn(env):
    return jax.jit(env.step_one)


@pytest.fixture(scope="session")
def initial_state(reset_fn):
    return reset_fn(jax.random.PRNGKey(0))


@pytest.fixture(scope="session")
def edit_scene(env):
    """Returns edit(state, index, ...) -> state with scene `index` of a batched state rewritten.

    arm_q sets the arm joints, their servo targets (ctrl) and info.joint_target together, so the
    arm holds that pose; target_pos moves the target (and info.target_start, so a moved target
    does not count as knocked); obstacle_pos moves the obstacle; qvel, step overwrite those.
    """
    ids = env.ids

    def edit(state, index, arm_q=None, target_pos=None, obstacle_pos=None, qvel=None, step=None):
        data, info = state.data, state.info
        qpos, ctrl, mocap = data.qpos, data.ctrl, data.mocap_pos
        if arm_q is not None:
            arm_q = jnp.asarray(arm_q, jnp.float32)
            qpos = qpos.at[index, ids.arm_qpos].set(arm_q)
            ctrl = ctrl.at[index, ids.arm_actuators].set(arm_q)
            info = info.replace(joint_target=info.joint_target.at[index].set(arm_q))
        if target_pos is not None:
            target_pos = jnp.asarray(target_pos, jnp.float32)
            qpos = qpos.at[index, ids.target_qpos:ids.target_qpos + 3].set(target_pos)
            qpos = qpos.at[index, ids.target_qpos + 3:ids.target_qpos + 7].set(jnp.array([1.0, 0, 0, 0]))
            info = info.replace(target_start=info.target_start.at[index].set(target_pos))
        if obstacle_pos is not None:
            mocap = mocap.at[index, ids.obstacle_mocap].set(jnp.asarray(obstacle_pos, jnp.float32))
        new_qvel = data.qvel
        if qvel is not None:
            new_qvel = new_qvel.at[index].set(jnp.asarray(qvel, jnp.float32))
        if step is not None:
            info = info.replace(step=info.step.at[index].set(step))
        data = data.replace(qpos=qpos, ctrl=ctrl, mocap_pos=mocap, qvel=new_qvel,
                            qacc_warmstart=jnp.zeros_like(data.qacc_warmstart))
        return state.replace(data=data, info=info)

    return edit



# ---- tiers ------------------------------------------------------------------------------------
# The quick tier (pytest -m "not slow") leaves out what compiles MJX programs beyond the shared
# env step or trains for minutes; it keeps one compiled MJX step (QUICK_MJX), the native
# backend, compiled updates on it, export and the fault suite.
MJX_FIXTURES = {"env", "reset_fn", "step_fn", "step_one_fn", "initial_state", "edit_scene",
                "shared_env"}
QUICK_MJX = {"test_free_motion_has_no_cost_and_moves_joint_targets"}
SLOW_FILES = {"test_train_cli.py", "test_multiprocess.py", "test_distributed.py", "test_brax.py",
              "test_scripted.py", "test_train.py", "test_optlayer.py", "test_offpolicy.py"}
# whole CLI runs and compiles beyond the ones the quick tier keeps (one of each kind stays); a
# name with [parameters] moves that case only
SLOW_TESTS = {"test_sharded_mode_splits_the_scenes_over_the_devices_and_matches_one",
              "test_cli_update_replaces_only_the_families_run",
              *(f"test_a_broken_newest_checkpoint_falls_back_to_the_older_intact_one[{damage}]"
                for damage in ("garble_data", "drop_manifest", "drop_digest"))}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.originalname if hasattr(item, "originalname") else item.name
        uses_mjx = bool(MJX_FIXTURES & set(getattr(item, "fixturenames", ())))
        if (item.path.name in SLOW_FILES or name in SLOW_TESTS or item.name in SLOW_TESTS
                or (uses_mjx and name not in QUICK_MJX)):
            item.add_marker(pytest.mark.slow)
        # pytest-xdist's loadgroup: one worker compiles the shared MJX env step, and a file's
        # module-scoped fixtures are built once
        item.add_marker(pytest.mark.xdist_group("mjx_env" if uses_mjx else item.path.name))
