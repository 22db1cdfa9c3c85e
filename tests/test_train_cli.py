"""experiments/train.py end to end on the native backend: outputs, --resume, refusals."""

import importlib.util
import json
from pathlib import Path

import pytest

from mjx_grasp.checkpoint import CheckpointError
from mjx_grasp.numpy_policy import NumpyPolicy

ROOT = Path(__file__).resolve().parent.parent


def _train_main():
    spec = importlib.util.spec_from_file_location("train_cli", ROOT / "experiments" / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


FLAGS = ["--backend", "native", "--num-envs", "4", "--num-steps", "8", "--num-minibatches", "2",
         "--eval-episodes", "4", "--checkpoint-every", "2", "--no-progress", "--compile-cache", ""]


def test_native_run_resumes_and_refuses_another_configuration(tmp_path):
    main = _train_main()
    half = main(FLAGS + ["--total-steps", "64", "--out", str(tmp_path)])  # 2 iterations
    assert half["env_steps"] == 64 and half["backend"] == "native"
    for name in ("metrics.jsonl", "policy.npz", "evaluation.json", "summary.json", "curves.png"):
        assert (tmp_path / name).exists(), name
    assert NumpyPolicy.load(tmp_path / "policy.npz").action_size == 6

    with pytest.raises(CheckpointError, match="different training configuration"):
        main(FLAGS + ["--total-steps", "128", "--learning-rate", "1e-3", "--out", str(tmp_path),
                      "--resume"])
    with pytest.raises(CheckpointError, match="action_projection"):
        main(FLAGS + ["--total-steps", "64", "--action-projection", "optlayer",
                      "--out", str(tmp_path), "--resume"])

    # The same flags with a larger budget are another config too (total steps set the schedule),
    # so a resume continues the identical run: a finished run trains no further.
    again = main(FLAGS + ["--total-steps", "64", "--out", str(tmp_path), "--resume"])
    assert again["env_steps"] == 64
    rows = [json.loads(l) for l in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1]


def test_vmapped_seeds_refuse_the_native_backend_and_an_out_without_seed(tmp_path):
    main = _train_main()
    with pytest.raises(SystemExit):
        main(["--backend", "native", "--seeds", "0-1", "--out", str(tmp_path / "s{seed}")])
    with pytest.raises(SystemExit):
        main(["--backend", "mjx", "--seeds", "0-1", "--out", str(tmp_path / "same")])
    with pytest.raises(SystemExit):
        main(["--backend", "mjx", "--seeds", "1,1"])
