"""A fixed-seed learning regression test: the default learner on the native backend, 2,048
scenes, 3 M env steps (two thirds of the default budget), seed 320, on the lift-and-hold task
(on the capture task before it, 2 M steps sufficed). Native runs repeat exactly for a seed on
one machine; other CPUs may round differently, hence the margin. The policy judged is the one the
run keeps (its best periodic evaluation), as the main command's."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import train as train_cli  # noqa: E402


@pytest.mark.slow
def test_default_learner_lifts_and_holds_after_three_million_steps(tmp_path):
    train_cli.main(["--seed", "320", "--total-steps", "3000000", "--eval-episodes", "200",
                    "--boundary-episodes", "0", "--backend", "native",
                    "--num-envs", "2048", "--out", str(tmp_path / "run"), "--no-progress"])
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["episodes"] == 200
    assert summary["success_rate"] >= 0.85, summary["success_rate"]
    assert summary["collision_rate"] <= 0.05, summary["collision_rate"]
