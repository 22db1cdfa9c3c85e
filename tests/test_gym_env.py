"""The Gymnasium-style vector env (native backend): API contract over a short episode."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp.envs import gym_env
from mjx_grasp import task as cmdp
from mjx_grasp.config import METRIC_KEYS, EnvConfig

N, EPISODE = 4, 6


@pytest.fixture()
def venv():
    cfg = dataclasses.replace(EnvConfig(num_envs=N), task=cmdp.TaskConfig(episode_length=EPISODE))
    env = gym_env.GraspVectorEnv(cfg, nthread=1)
    yield env
    env.close()


def test_spaces(venv):
    assert venv.num_envs == N
    assert venv.single_observation_space.shape == (12,)
    assert venv.single_action_space.shape == (6,)
    assert venv.observation_space.shape == (N, 12)
    assert venv.action_space.shape == (N, 6)
    for space, lo, hi in ((venv.observation_space, 0, 1), (venv.action_space, -1, 1)):
        assert space.dtype == np.float32
        assert np.all(space.low == lo) and np.all(space.high == hi)
    assert str(venv.metadata["autoreset_mode"]).lower().endswith("samestep") or \
        getattr(venv.metadata["autoreset_mode"], "value", None) == "SameStep"


def test_episode_contract_and_autoreset(venv):
    obs, info = venv.reset(seed=0)
    assert isinstance(info, dict)
    assert obs.shape == (N, 12) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs)
    venv.action_space.seed(1)
    ended = np.zeros(N, bool)
    for k in range(EPISODE):
        actions = venv.action_space.sample()
        assert venv.action_space.contains(actions)
        obs, reward, cost, terminated, truncated, info = venv.step_with_cost(actions)
        assert obs.shape == (N, 12) and obs.dtype == np.float32
        assert venv.observation_space.contains(obs)
        for x in (reward, cost):
            assert x.shape == (N,) and x.dtype == np.float32 and np.all(np.isfinite(x))
        assert np.all(cost >= 0)
        for flag in (terminated, truncated):
            assert flag.shape == (N,) and flag.dtype == np.bool_
        assert not np.any(terminated & truncated)
        assert set(METRIC_KEYS) <= set(info)
        assert info["final_obs"].shape == (N, 12)
        np.testing.assert_array_equal(info["_final_obs"], terminated | truncated)
        live = ~(terminated | truncated)
        np.testing.assert_array_equal(info["final_obs"][live], obs[live])
        if k < EPISODE - 1:
            assert not truncated.any()
            ended |= terminated
    # scenes still in their first episode end at the step limit and restart in the same step
    done = terminated | truncated
    assert done[~ended].all() and truncated[~ended & ~terminated].all()
    assert not np.allclose(info["final_obs"][done], obs[done])
    obs, reward, cost, terminated, truncated, info = venv.step_with_cost(np.zeros((N, 6), np.float32))
    np.testing.assert_array_equal(info["episode_length"][done], 1)


def test_seeded_reset_repeats(venv):
    a, _ = venv.reset(seed=7)
    b, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(a, b)


def test_fallback_box():
    box = gym_env.Box(-1.0, 1.0, (3, 2), seed=0)
    x = box.sample()
    assert x.shape == (3, 2) and x.dtype == np.float32 and box.contains(x)
    assert not box.contains(np.full((3, 2), 2.0, np.float32))
    assert not box.contains(np.zeros((2, 2), np.float32))


def test_gymnasium_spaces_when_installed(venv):
    import gymnasium
    assert isinstance(venv.observation_space, gymnasium.spaces.Box)
    assert isinstance(venv.single_action_space, gymnasium.spaces.Box)


def test_gymnasium_five_tuple_carries_the_cost_in_info(venv):
    venv.reset(seed=3)
    out = venv.step(np.zeros((N, 6), np.float32))
    assert len(out) == 5
    obs, reward, terminated, truncated, info = out
    assert info["cost"].shape == (N,) and np.all(info["cost"] >= 0)


#: gymnasium's vector wrappers that take a SAME_STEP env (the README names them); its
#: observation wrappers (NormalizeObservation, TransformObservation, ...) want NEXT_STEP.
SAME_STEP_WRAPPERS = ("ClipAction", "RescaleAction", "TransformAction", "RecordEpisodeStatistics",
                      "NormalizeReward", "ClipReward", "TransformReward", "DictInfoToList")


def test_the_wrappers_the_readme_names_take_it_and_observation_wrappers_say_why_not():
    import gymnasium.wrappers.vector as wrappers

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    args = {"RescaleAction": (-2.0, 2.0), "ClipReward": (-1.0, 1.0),
            "TransformAction": (lambda a: a,), "TransformReward": (lambda r: r,)}
    for name in SAME_STEP_WRAPPERS:
        assert f"`{name}`" in readme, name
        env = getattr(wrappers, name)(gym_env.GraspVectorEnv(EnvConfig(num_envs=2), nthread=1),
                                      *args.get(name, ()))
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    with pytest.raises(ValueError, match="NEXT_STEP"):
        wrappers.NormalizeObservation(gym_env.GraspVectorEnv(EnvConfig(num_envs=2), nthread=1))


def test_gymnasium_vector_wrappers_take_it():
    import gymnasium
    from gymnasium.wrappers.vector import ClipAction, RecordEpisodeStatistics

    cfg = dataclasses.replace(EnvConfig(num_envs=N), task=cmdp.TaskConfig(episode_length=EPISODE))
    env = gym_env.GraspVectorEnv(cfg, nthread=1)
    assert isinstance(env, gymnasium.vector.VectorEnv)
    wrapped = RecordEpisodeStatistics(ClipAction(env))
    wrapped.reset(seed=0)
    finished = 0
    for _ in range(EPISODE):
        obs, reward, terminated, truncated, info = wrapped.step(np.full((N, 6), 3.0, np.float32))
        if "episode" in info:
            finished += int(info["_episode"].sum())
            assert np.all(info["episode"]["l"][info["_episode"]] >= 1)
    assert finished >= 1  # every first episode ends at the step limit of EPISODE steps
    wrapped.close()
    assert env.closed


def test_closed_env_says_so():
    env = gym_env.GraspVectorEnv(EnvConfig(num_envs=2), nthread=1)
    env.close()
    env.close()  # twice is fine
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((2, 6), np.float32))


def test_non_finite_actions_are_refused_naming_the_scenes(venv):
    venv.reset(seed=0)
    actions = np.zeros((N, 6))
    actions[2, 1] = np.nan
    actions[3, 0] = np.inf
    with pytest.raises(ValueError, match=r"scene\(s\) \[2, 3\]"):
        venv.step(actions)
    venv.step(np.zeros((N, 6)))  # the env is still usable
