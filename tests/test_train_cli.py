"""experiments/train.py end to end on the native backend: outputs, --resume, refusals."""

import importlib.util
import json
from pathlib import Path

import pytest

from mjx_grasp.runs import checkpoint
from mjx_grasp.runs.checkpoint import CheckpointError
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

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

    with pytest.raises(SystemExit) as refused:  # one line naming each changed field
        main(FLAGS + ["--total-steps", "128", "--learning-rate", "1e-3", "--out", str(tmp_path),
                      "--resume"])
    assert refused.value.code == 2
    with pytest.raises(CheckpointError, match="action_projection"):
        main(FLAGS + ["--total-steps", "64", "--action-projection", "optlayer",
                      "--out", str(tmp_path), "--resume"])

    # The same flags with a larger budget are another config too (total steps set the schedule),
    # so a resume continues the identical run: a finished run trains no further.
    again = main(FLAGS + ["--total-steps", "64", "--out", str(tmp_path), "--resume"])
    assert again["env_steps"] == 64
    rows = [json.loads(l) for l in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1]


def test_vmapped_seeds_write_one_run_per_seed_and_resume_together(tmp_path):
    """--seeds trains the seeds in one compiled MJX iteration; each seed's directory is an
    ordinary run, and a resume picks the newest checkpoint step every seed holds."""
    import shutil

    main = _train_main()
    flags = ["--backend", "mjx", "--seeds", "0,1", "--num-envs", "2", "--num-steps", "4",
             "--num-minibatches", "1", "--update-epochs", "1", "--total-steps", "16",
             "--eval-episodes", "2", "--checkpoint-every", "1", "--no-progress",
             "--compile-cache", str(tmp_path / "cache"), "--out", str(tmp_path / "run_s{seed}")]
    reports = main(flags)
    assert [r["env_steps"] for r in reports] == [16, 16]
    assert all(r["vmapped_seeds"] == [0, 1] for r in reports)
    rows = {s: [json.loads(l) for l in (tmp_path / f"run_s{s}" / "metrics.jsonl").read_text().splitlines()]
            for s in (0, 1)}
    assert [r["iteration"] for r in rows[0]] == [r["iteration"] for r in rows[1]] == [0, 1]
    assert rows[0][0]["value_loss"] != rows[1][0]["value_loss"]  # two seeds, two runs
    for s in (0, 1):
        meta = json.loads((tmp_path / f"run_s{s}" / "ckpt" / "meta.json").read_text())
        assert meta["train_config"]["seed"] == s
        assert NumpyPolicy.load(tmp_path / f"run_s{s}" / "policy.npz").action_size == 6

    shutil.rmtree(tmp_path / "run_s1" / "ckpt" / "2")  # as if killed between the seeds' saves
    again = main(flags + ["--resume"])
    assert [r["env_steps"] for r in again] == [16, 16]
    for s in (0, 1):
        lines = (tmp_path / f"run_s{s}" / "metrics.jsonl").read_text().splitlines()
        assert [json.loads(l)["iteration"] for l in lines] == [0, 1]
        assert checkpoint.all_steps(tmp_path / f"run_s{s}" / "ckpt") == [1, 2]


def test_vmapped_seeds_refuse_the_native_backend_and_an_out_without_seed(tmp_path):
    main = _train_main()
    with pytest.raises(SystemExit):
        main(["--backend", "native", "--seeds", "0-1", "--out", str(tmp_path / "s{seed}")])
    with pytest.raises(SystemExit):
        main(["--backend", "mjx", "--seeds", "0-1", "--out", str(tmp_path / "same")])
    with pytest.raises(SystemExit):
        main(["--backend", "mjx", "--seeds", "1,1"])
