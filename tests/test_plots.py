"""What the training figure draws, read from the data it plotted."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_grasp.evaluate import plots

ROOT = Path(__file__).resolve().parent.parent
LOG = ROOT / "docs" / "results" / "gpu_h100_lift_jax_metrics.jsonl"


def test_curves_draw_the_cost_limit_of_each_iteration(tmp_path):
    rows = plots.read_jsonl(LOG)
    drawn = plots.training_curves(rows, tmp_path / "curves.png", cost_limit=25.0)
    steps, limit = drawn["cost_limit"]
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert steps.tolist() == [r["env_steps"] for r in rows]
    assert limit.tolist() == [r["cost_limit"] for r in rows]
    assert limit[0] > limit[-1]  # the default anneals d_max: a flat line would be wrong


def test_a_log_without_the_column_draws_the_given_constant_or_nothing(tmp_path):
    rows = [{"env_steps": 1000.0 * k, "episode_cost": 1.0, "episodes": 4} for k in range(1, 4)]
    steps, limit = plots.training_curves(rows, tmp_path / "a.png", cost_limit=3.0)["cost_limit"]
    assert np.all(limit == 3.0) and steps.tolist() == [1000.0, 2000.0, 3000.0]
    assert plots.training_curves(rows, tmp_path / "b.png")["cost_limit"] is None
