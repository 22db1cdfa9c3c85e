"""Golden behaviour (tests/golden/, written by tests/golden/make_golden.py): a refactor must
reproduce these fixed-seed trajectories and iterations. A golden changes only in a commit that
names the intended change of behaviour (tests/golden/REASON.json)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import golden_cases

GOLDEN = Path(__file__).resolve().parent / "golden"
EVENT_KEYS = ("terminated", "truncated", "metric_success", "metric_grasp_triggered",
              "metric_grasp_failed", "metric_collision_table", "metric_collision_obstacle",
              "metric_collision_self", "metric_collision_target", "metric_target_knocked",
              "metric_constraint_violation", "metric_diverged", "metric_episode_done",
              "metric_cost_target", "metric_cost_others", "cost", "metric_episode_length")


def _compare(name: str, got: dict, rtol: float, atol: float) -> None:
    want = np.load(GOLDEN / f"{name}.npz")
    assert set(got) == set(want.files), f"{name}: keys differ: {set(got) ^ set(want.files)}"
    for k in want.files:
        if k in EVENT_KEYS:
            np.testing.assert_array_equal(got[k], want[k], err_msg=f"{name}: {k}")
        else:
            np.testing.assert_allclose(got[k], want[k], rtol=rtol, atol=atol, equal_nan=True,
                                       err_msg=f"{name}: {k}")


def test_native_trajectory_matches_golden():
    _compare("native_trajectory", golden_cases.native_trajectory(), rtol=1e-6, atol=1e-6)


def test_native_iterations_match_golden():
    _compare("native_iterations", golden_cases.native_iterations(), rtol=2e-4, atol=1e-6)


@pytest.mark.slow
def test_mjx_trajectory_matches_golden(reset_fn, step_fn, env):
    assert env.config.task == golden_cases.PAPER_TASK
    _compare("mjx_trajectory", golden_cases.mjx_trajectory(reset_fn, step_fn), rtol=1e-4,
             atol=1e-4)
