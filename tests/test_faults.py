"""The fault suite: what a kill, a corrupt file, a bad flag or a non-finite number does to a run.

Tiny native runs (8 scenes, 4 iterations of 128 env steps) in this process, seconds each. Each
test names the fault it guards against; tests/test_train_cli.py does the same for MJX runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import train as train_cli  # noqa: E402

from mjx_grasp.evaluate import plots  # noqa: E402
from mjx_grasp.runs import checkpoint  # noqa: E402
from mjx_grasp.study import reselection  # noqa: E402
from mjx_grasp.runs.export import export_from_run  # noqa: E402
from mjx_grasp.envs.native_env import NativeGraspEnv  # noqa: E402
from mjx_grasp.config import EnvConfig  # noqa: E402
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy, PolicyFileError  # noqa: E402

TINY = ["--num-envs", "8", "--num-steps", "16", "--minibatch-size", "64", "--update-epochs", "2",
        "--total-steps", "512", "--checkpoint-every", "1", "--eval-every", "256",
        "--eval-during", "4", "--eval-boundary-during", "8", "--eval-episodes", "8",
        "--boundary-episodes", "8", "--hidden", "16,16", "--no-progress"]
TIMING = {"wall_s", "steps_per_s", "eval_s", "eval_total_s"}


@pytest.fixture(scope="session", autouse=True)
def compile_cache(tmp_path_factory):
    """One persistent JAX compilation cache for every tiny run: each run traces its own
    trainer, but the XLA programs compile once."""
    TINY.extend(["--compile-cache", str(tmp_path_factory.mktemp("jax_cache"))])


def tiny_run(out: Path, *extra: str):
    return train_cli.main(["--out", str(out), *TINY, *extra])


def rows_without_timing(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING}
            for r in plots.read_jsonl(out / "metrics.jsonl")]


class Killed(Exception):
    """Stands in for a kill: raised from inside the run."""


def kill_after_collects(monkeypatch, n: int) -> None:
    """The run dies when it starts collecting its (n+1)-th rollout."""
    from mjx_grasp.learn.acting import HostCollector

    real = HostCollector.collect_for
    calls = {"n": 0}

    def collect(self, state):
        calls["n"] += 1
        if calls["n"] > n:
            raise Killed()
        return real(self, state)

    monkeypatch.setattr(HostCollector, "collect_for", collect)


def killed_run(out: Path, monkeypatch, n: int) -> None:
    """A tiny run into `out` killed when it starts its (n+1)-th rollout."""
    kill_after_collects(monkeypatch, n)
    with pytest.raises(Killed):
        tiny_run(out)
    monkeypatch.undo()


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """One uninterrupted tiny run: the reference for every resumed one."""
    out = tmp_path_factory.mktemp("straight") / "run"
    tiny_run(out)
    return out


def assert_same_run(a: Path, b: Path) -> None:
    assert rows_without_timing(a) == rows_without_timing(b)
    pa, pb = np.load(a / "policy.npz"), np.load(b / "policy.npz")
    for k in pa.files:
        if k != "config_json":
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)


# ---- kills and resumes ------------------------------------------------------------------------

def test_native_kill_and_resume_equals_an_uninterrupted_run(straight, tmp_path, monkeypatch):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 2)
    assert checkpoint.latest_step(out / "ckpt") == 2
    tiny_run(out, "--resume")
    assert_same_run(straight, out)


def test_kill_during_the_first_save_then_resume_starts_fresh_without_duplicate_rows(
        straight, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    real_save = checkpoint.save

    def dies_before_digest(directory, step, state, meta=None):
        real_save(directory, step, state, meta)
        Path(directory, f"{step}.intact.json").unlink()  # killed before the digest was written
        raise Killed()

    monkeypatch.setattr(checkpoint, "save", dies_before_digest)
    with pytest.raises(Killed):
        tiny_run(out)
    monkeypatch.undo()
    assert len(plots.read_jsonl(out / "metrics.jsonl")) == 1
    tiny_run(out, "--resume")
    assert "starting fresh" in capsys.readouterr().out
    iterations = [r["iteration"] for r in plots.read_jsonl(out / "metrics.jsonl")]
    assert iterations == [0, 1, 2, 3]
    assert_same_run(straight, out)


@pytest.mark.parametrize("damage", ["truncate_data", "garble_data", "drop_manifest", "drop_digest"])
def test_a_broken_newest_checkpoint_falls_back_to_the_older_intact_one(
        straight, tmp_path, monkeypatch, capsys, damage):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 3)
    newest = out / "ckpt" / "3"
    data = max((p for p in newest.rglob("*") if p.is_file() and p.parent.name == "d"),
               key=lambda p: p.stat().st_size)
    if damage == "truncate_data":
        data.write_bytes(data.read_bytes()[:20])
    elif damage == "garble_data":
        raw = bytearray(data.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        data.write_bytes(bytes(raw))
    elif damage == "drop_manifest":
        next(newest.rglob("manifest.ocdbt")).unlink()
    else:
        (out / "ckpt" / "3.intact.json").unlink()
    capsys.readouterr()
    tiny_run(out, "--resume")
    printed = capsys.readouterr()
    skipped = [line for line in printed.out.splitlines() if "skipping checkpoint" in line]
    assert len(skipped) == 1 and "ckpt/3" in skipped[0]
    assert "resumed from" in printed.out and "/2 (iteration 2)" in printed.out
    assert "Traceback" not in printed.out + printed.err
    assert len(printed.err.splitlines()) < 5  # no orbax log flood
    assert_same_run(straight, out)


def test_half_written_last_metrics_line_is_dropped_on_resume(straight, tmp_path, monkeypatch):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 2)
    with open(out / "metrics.jsonl", "a") as f:
        f.write('{"iteration": 2, "env_st')
    tiny_run(out, "--resume")
    assert_same_run(straight, out)


def test_corrupt_meta_json_is_one_clear_error(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 1)
    (out / "ckpt" / "meta.json").write_text("{not json")
    with pytest.raises(SystemExit) as e:
        tiny_run(out, "--resume")
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "meta.json is corrupt" in err


@pytest.mark.parametrize("flags, named", [
    (("--task", "shaping=progress"), "task.shaping 'paper' -> 'progress'"),
    (("--reset-margin", "0.5"), "reset.range_margin 0.2 -> 0.5"),
    (("--seed", "5"), "seed 0 -> 5")])
def test_resume_with_changed_settings_is_refused_naming_each_field(tmp_path, monkeypatch, capsys,
                                                                  flags, named):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 1)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        tiny_run(out, "--resume", *flags)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err


def test_an_existing_run_is_never_overwritten_silently(straight, tmp_path, capsys):
    out = tmp_path / "run"
    tiny_run(out)
    before = (out / "metrics.jsonl").read_text()
    with pytest.raises(SystemExit) as e:
        tiny_run(out)
    assert e.value.code == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "metrics.jsonl").read_text() == before
    tiny_run(out, "--overwrite")
    assert_same_run(straight, out)


def test_resume_into_an_empty_directory_says_it_starts_fresh(straight, tmp_path, capsys):
    out = tmp_path / "fresh"
    tiny_run(out, "--resume")
    assert "starting fresh" in capsys.readouterr().out
    assert_same_run(straight, out)


def test_summary_records_time_to_target_and_provenance(straight):
    summary = json.loads((straight / "summary.json").read_text())
    t = summary["time_to_target"]
    assert t["success"] == 0.95 and t["collisions"] == 0.01 and t["evaluations"] == 2
    assert t["reached"] is False and t["env_steps"] == 512  # censored at the budget
    prov = summary["provenance"]
    assert prov["packages"]["jax"] and prov["packages"]["mujoco"] and prov["host"]
    assert "git_commit" in prov and "boundary" in summary
    assert summary["training_violations"]["episodes"] >= 0


def test_policy_npz_is_the_snapshot_of_the_selected_evaluation(straight):
    from mjx_grasp.runs import run_evaluation

    summary = json.loads((straight / "summary.json").read_text())
    chosen = summary["policy_selection"]
    evals = [r for r in plots.read_jsonl(straight / "metrics.jsonl") if r.get("eval_success_rate") is not None]
    assert [r["env_steps"] for r in evals] == [256, 512]
    for r in evals:  # every evaluated policy was kept, with its boundary-set figures
        assert run_evaluation.snapshot_path(straight, r["env_steps"]).is_file()
        assert 0.0 <= r["eval_boundary_success_rate"] <= 1.0
        assert 0.0 <= r["eval_boundary_collision_rate"] <= 1.0
    assert chosen["rule"] == "best" and chosen["env_steps"] in (256, 512)
    kept = np.load(straight / "policy.npz")
    last = np.load(straight / "policy_last.npz")
    same = all(np.array_equal(kept[k], last[k]) for k in kept.files if k != "config_json")
    assert same == chosen["last_iterate"]
    assert json.loads(str(kept["config_json"]))["policy_selection"] == chosen


def test_reselect_repeats_the_boundary_validation_of_training_from_the_snapshots(straight, tmp_path):
    import shutil

    run = tmp_path / straight.name
    shutil.copytree(straight, run)
    rows = plots.read_jsonl(run / "metrics.jsonl")
    trained = {r["env_steps"]: r for r in rows if r.get("eval_boundary_success_rate") is not None}
    keys = ("eval_boundary_success_rate", "eval_boundary_collision_rate")
    (run / "metrics.jsonl").write_text("".join(
        json.dumps({k: v for k, v in r.items() if k not in keys}) + "\n" for r in rows))
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    out = reselection.reselect(run, scratch, episodes=8)
    assert [v["env_steps"] for v in out["validation"]] == sorted(trained)
    for v in out["validation"]:  # the NumPy policy on the same resets as the trainer's
        assert all(v[k] == trained[v["env_steps"]][k] for k in keys)
    summary = json.loads((straight / "summary.json").read_text())
    kept = out["rules"]["held_out_and_boundary"]
    assert kept["env_steps"] == out["recorded"] == summary["policy_selection"]["env_steps"]
    assert kept["boundary_success"] == summary["boundary"]["success_rate"]
    held_out_rule = out["rules"]["held_out"]
    assert held_out_rule["env_steps"] in trained
    assert 0.0 <= held_out_rule["success"] <= 1.0


def test_select_last_keeps_the_last_iterate(tmp_path):
    tiny_run(tmp_path / "run", "--select", "last")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["policy_selection"] == {"rule": "last", "env_steps": 512, "last_iterate": True}


# ---- export ---------------------------------------------------------------------------------

def test_export_works_on_a_native_run(straight, tmp_path):
    path, step = export_from_run(straight, tmp_path / "again.npz")
    assert step == 4
    a, b = NumpyPolicy.load(path), NumpyPolicy.load(straight / "policy_last.npz")
    obs = np.random.default_rng(0).uniform(0, 1, (5, a.observation_size))
    np.testing.assert_array_equal(a(obs), b(obs))


def test_export_cli_on_a_folder_without_checkpoints_is_one_line(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "export.py"), str(tmp_path)],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "no ckpt/" in done.stderr


# ---- flags ------------------------------------------------------------------------------------

BAD_FLAGS = [
    (["--checkpoint-every", "0"], "checkpoint-every"),
    (["--eval-episodes", "-3"], "eval-episodes"),
    (["--eval-episodes", "0"], "eval-episodes"),
    (["--m0", "1.5"], "m0"),
    (["--mf", "-2"], "mf (--mf)"),
    (["--cost-limit", "-5"], "cost-limit"),
    (["--learning-rate", "-1"], "learning_rate"),
    (["--lambda-lr", "-0.1"], "lambda_lr"),
    (["--impl", "warp"], "--impl warp"),
    (["--num-envs", "0"], "num-envs"),
    (["--eval-boundary-during", "-8"], "eval-boundary-during"),
    (["--total-steps", "0"], "total-steps"),
    (["--task", "eta=abc"], "--task eta"),
    (["--task", "nothing=1"], "NAME=VALUE"),
    (["--no-randomize", "--randomize-set", "servo_gain=0.5,1.5"], "--no-randomize"),
    (["--randomize", "--randomize-set", "wind=1"], "NAME=VALUE"),
    (["--randomize", "--randomize-set", "servo_gain=0.5"], "2 comma-separated numbers"),
    (["--randomize", "--randomize-set", "servo_gain=1.5,0.5"], "randomize.servo_gain"),
    (["--randomize", "--randomize-set", "max_latency=20"], "max_latency"),
]


@pytest.mark.parametrize("flags,named", BAD_FLAGS)
def test_bad_flags_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, flags, named):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--out", str(out), "--no-progress", *flags])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert named in err[-1] and "Traceback" not in "\n".join(err)
    assert not out.exists()


def test_the_banner_says_what_runs(tmp_path, capsys):
    tiny_run(tmp_path / "run")
    banner = next(line for line in capsys.readouterr().out.splitlines() if "[mjx_grasp]" in line)
    assert "8 envs" in banner and "backend native" in banner and "'cpu'" not in banner


# ---- non-finite numbers -----------------------------------------------------------------------

def _policy_file(tmp_path: Path, straight: Path, **changes) -> Path:
    data = dict(np.load(straight / "policy.npz"))
    data.update(changes)
    path = tmp_path / "p.npz"
    np.savez(path, **data)
    return path


def test_a_policy_with_nan_weights_is_refused_at_load(straight, tmp_path):
    kernel = np.load(straight / "policy.npz")["hidden_0_kernel"].copy()
    kernel[0, 0] = np.nan
    with pytest.raises(PolicyFileError, match="non-finite"):
        NumpyPolicy.load(_policy_file(tmp_path, straight, hidden_0_kernel=kernel))


@pytest.mark.parametrize("change,match", [
    (dict(obs_mean=np.zeros(11, np.float32)), "obs_mean"),
    (dict(hidden_1_kernel=np.zeros((15, 16), np.float32)), "do not chain"),
    (dict(hidden_0_bias=np.zeros(3, np.float32)), "layer 0"),
])
def test_a_malformed_policy_is_refused_at_load(straight, tmp_path, change, match):
    with pytest.raises(PolicyFileError, match=match):
        NumpyPolicy.load(_policy_file(tmp_path, straight, **change))


def test_non_finite_actions_count_as_failures_not_as_safe_episodes():
    from mjx_grasp.evaluate import evaluation

    env = NativeGraspEnv(EnvConfig(num_envs=4), seed=0, nthread=1)
    summary = evaluation.summarize(evaluation.evaluate_native(
        env, lambda obs: np.full((len(obs), 6), np.nan), seed=0))
    assert summary["nonfinite_action_rate"] == 1.0 and summary["success_rate"] == 0.0


def test_a_bad_state_is_refused_and_a_diverging_step_is_divergence_without_cost():
    env = NativeGraspEnv(EnvConfig(num_envs=2), seed=1, nthread=1)
    env.reset(seed=1)
    st = env.get_state()
    qpos = st["qpos"].copy()
    qpos[0, 0] = np.nan
    with pytest.raises(ValueError, match="qpos holds NaN"):
        env.set_state(qpos, mocap_pos=st["mocap_pos"])
    qvel = np.zeros_like(st["qvel"])
    qvel[0] = 3e9  # finite, but the physics blows up within the step
    env.set_state(st["qpos"], qvel=qvel, mocap_pos=st["mocap_pos"])
    obs, reward, cost, terminated, truncated, info = env.step(np.zeros((2, 6)))
    m = info["metrics"]
    assert m["diverged"][0] == 1 and terminated[0] and cost[0] == 0 and reward[0] == 0
    assert m["constraint_violation"][0] == 0 and m["collision_table"][0] == 0
    assert m["success"][0] == 0 and m["diverged"][1] == 0


def test_training_that_goes_non_finite_stops_with_one_line(tmp_path, monkeypatch, capsys):
    from mjx_grasp.learn import losses

    real = losses.dwl_ppo_loss

    def poisoned(*args, **kwargs):
        loss, metrics = real(*args, **kwargs)
        return loss * np.nan, {**metrics, "policy_loss": metrics["policy_loss"] * np.nan}

    monkeypatch.setattr(losses, "dwl_ppo_loss", poisoned)
    with pytest.raises(SystemExit) as e:
        tiny_run(tmp_path / "run")
    assert e.value.code == 1
    assert "training diverged at iteration 1" in capsys.readouterr().err


# ---- installs and messages --------------------------------------------------------------------

def test_no_warp_import_noise():
    done = subprocess.run([sys.executable, "-c", "import mjx_grasp.envs.env, mjx_grasp.envs.brax_env"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0
    assert "Failed to import" not in done.stdout + done.stderr


def test_cuda_extra_follows_the_jax_pin():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    jax_pin = next(d for d in project["dependencies"] if d.startswith("jax"))
    cuda = project["optional-dependencies"]["cuda"]
    assert cuda == [jax_pin.replace("jax", "jax[cuda12]", 1)]


def test_evaluate_writes_under_runs_not_beside_the_policy():
    import evaluate

    out = evaluate.default_out(ROOT / "policies" / "dwl_ppo.npz")
    assert out == ROOT / "runs" / "eval" / "dwl_ppo"
    assert evaluate.default_out(ROOT / "runs" / "x" / "policy.npz") == ROOT / "runs" / "eval" / "x"


def test_a_second_run_on_a_live_run_folder_is_refused_naming_the_holder(tmp_path):
    import subprocess
    import sys
    import textwrap

    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from mjx_grasp.runs import run_evaluation, run_folder
        run_folder.lock_run_dir(__import__("pathlib").Path({str(out)!r}))
        print("locked", flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        second = subprocess.run([sys.executable, str(ROOT / "experiments" / "train.py"),
                                 "--backend", "native", "--num-envs", "8", "--num-steps", "64",
                                 "--total-steps", "512", "--out", str(out)],
                                capture_output=True, text=True, timeout=300)
        assert second.returncode == 2
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and f"pid {holder.pid}" in lines[0], second.stderr
    finally:
        holder.kill()
        holder.wait()
    # the holder gone, its lock went with it
    from mjx_grasp.runs import run_folder
    run_folder.lock_run_dir(out)
    assert (out / ".lock").read_text().strip() == str(os.getpid())


@pytest.mark.parametrize("kind", ["file", "unwritable"])
def test_an_out_that_is_a_file_or_unwritable_is_one_line_before_any_work(tmp_path, kind):
    import subprocess
    import sys

    blocker = tmp_path / "taken"
    blocker.write_text("not a folder")
    # a file itself, or a folder that cannot be made (below a file: unwritable even for root)
    out = blocker if kind == "file" else blocker / "run"
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "train.py"), "--backend",
                        "native", "--num-envs", "8", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(out) in r.stderr


def test_export_writes_beside_the_kept_policy_and_replaces_it_only_when_asked(straight, tmp_path):
    kept = (straight / "policy.npz").read_bytes()
    path, step = export_from_run(straight)
    assert path == straight / f"policy_ckpt{step}.npz"
    assert (straight / "policy.npz").read_bytes() == kept
    meta = json.loads(str(np.load(path)["config_json"]))
    assert meta["policy_selection"]["rule"] == "checkpoint"
    with pytest.raises(ValueError, match="--replace"):
        export_from_run(straight, straight / "policy.npz")
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(straight, copy)
    export_from_run(copy, copy / "policy.npz", replace=True)
    assert json.loads(str(np.load(copy / "policy.npz")["config_json"]))["policy_selection"][
        "checkpoint_step"] == step
    path.unlink()


# ---- nothing destructive, continuing on purpose, one-line interruptions ----------------------

def test_resume_with_every_checkpoint_unreadable_sets_them_aside_and_starts_fresh(
        straight, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 2)
    for digest in (out / "ckpt").glob("*.intact.json"):
        digest.write_bytes(b"\xd2\xff not text")
    old_rows = (out / "metrics.jsonl").read_text()
    capsys.readouterr()
    tiny_run(out, "--resume")
    printed = capsys.readouterr().out
    assert "starting fresh" in printed and "kept as ckpt.unreadable-" in printed
    assert "intact.json is corrupt" in printed  # the digest named, no decode traceback
    (ckpt_aside,) = out.glob("ckpt.unreadable-*")
    (metrics_aside,) = out.glob("metrics.jsonl.unreadable-*")
    assert sorted(p.name for p in ckpt_aside.iterdir() if p.name.isdigit()) == ["1", "2"]
    assert metrics_aside.read_text() == old_rows
    assert_same_run(straight, out)


def test_a_broken_newest_checkpoint_is_moved_aside_not_deleted(straight, tmp_path, monkeypatch,
                                                              capsys):
    out = tmp_path / "run"
    killed_run(out, monkeypatch, 3)
    (out / "ckpt" / "3.intact.json").write_text("{}")
    tiny_run(out, "--resume")
    assert "broken checkpoints 3 are kept" in capsys.readouterr().out
    (aside,) = out.glob("ckpt.unreadable-*")
    assert (aside / "3").is_dir() and (aside / "3.intact.json").is_file()
    assert_same_run(straight, out)


def test_a_finished_run_continues_for_longer_on_purpose(straight, tmp_path, capsys):
    out = tmp_path / "run"
    tiny_run(out)
    capsys.readouterr()
    tiny_run(out, "--resume", "--total-steps", "1024")
    assert "continuing to 1,024 env steps (was 512)" in capsys.readouterr().out
    rows = rows_without_timing(out)
    assert [r["iteration"] for r in rows] == list(range(8))
    assert rows[:4] == rows_without_timing(straight)  # the first budget's iterations unchanged
    final = rows[3]["cost_limit"]
    assert all(r["cost_limit"] == final for r in rows[4:])  # schedules stay at their end
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 1024
    meta = checkpoint.read_meta(out / "ckpt")["train_config"]
    assert (meta["total_env_steps"], meta["schedule_env_steps"]) == (1024, 512)
    # resumed again at that budget: nothing left to train, nothing logged twice
    tiny_run(out, "--resume", "--total-steps", "1024")
    assert len(rows_without_timing(out)) == 8


def test_a_budget_that_ends_before_the_checkpoint_is_one_line(straight, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(straight, out)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        tiny_run(out, "--resume", "--total-steps", "256")
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ends at or before the checkpoint" in err


def test_ctrl_c_is_one_line_saying_where_to_resume(straight, tmp_path, monkeypatch, capsys):
    from mjx_grasp.learn.acting import HostCollector

    out = tmp_path / "run"
    real = HostCollector.collect_for
    calls = {"n": 0}

    def collect(self, state):
        calls["n"] += 1
        if calls["n"] > 2:
            raise KeyboardInterrupt
        return real(self, state)

    monkeypatch.setattr(HostCollector, "collect_for", collect)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        tiny_run(out)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "interrupted" in err and "ckpt/2" in err
    assert "--resume" in err
    monkeypatch.undo()
    tiny_run(out, "--resume")
    assert_same_run(straight, out)


def test_a_full_disk_at_a_save_is_one_line_and_the_older_checkpoints_stay(straight, tmp_path,
                                                                          monkeypatch, capsys):
    import errno

    out = tmp_path / "run"
    real_save = checkpoint.save

    def save(directory, step, state, meta=None):
        if step == 3:
            raise RuntimeError("orbax save failed") from OSError(errno.ENOSPC, "No space left on device")
        return real_save(directory, step, state, meta)

    monkeypatch.setattr(checkpoint, "save", save)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        tiny_run(out)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no space left" in err and "ckpt/2" in err
    monkeypatch.undo()
    assert checkpoint.latest_step(out / "ckpt") == 2
    capsys.readouterr()
    tiny_run(out, "--resume")
    assert "first iteration after the resume at iteration 2" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from_iteration"] == 2
    assert summary["first_iteration_end_s"] == plots.read_jsonl(out / "metrics.jsonl")[2]["wall_s"]
    assert_same_run(straight, out)


def _tensorboard_steps(tb: Path, tag: str) -> list[int]:
    """The steps of `tag` in every event file of tb/ (TFRecord framing, tensorboardX's protos)."""
    import struct

    from tensorboardX.proto import event_pb2

    steps = []
    for path in sorted(tb.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        at = 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at:at + 8])
            event = event_pb2.Event.FromString(data[at + 12:at + 12 + length])
            at += 12 + length + 4
            steps += [event.step for v in event.summary.value if v.tag == tag]
    return steps


def test_tensorboard_holds_each_iteration_once_after_a_kill_and_resume(straight, tmp_path,
                                                                       monkeypatch):
    out = tmp_path / "run"
    real_save = checkpoint.save

    def save(directory, step, state, meta=None):  # checkpoints at 2 only: 3 is logged, not saved
        if step != 3:
            real_save(directory, step, state, meta)

    monkeypatch.setattr(checkpoint, "save", save)
    killed_run(out, monkeypatch, 3)
    assert _tensorboard_steps(out / "tb", "episode_return") == [128, 256, 384]
    tiny_run(out, "--resume")
    assert _tensorboard_steps(out / "tb", "episode_return") == [128, 256, 384, 512]
    assert _tensorboard_steps(straight / "tb", "episode_return") == [128, 256, 384, 512]


def test_resume_without_a_budget_takes_the_recorded_one(straight):
    from mjx_grasp.runs import run_folder
    from mjx_grasp.learn.train_config import TrainConfig

    cfg = run_folder.continued_config(TrainConfig(total_env_steps=4_500_000), straight / "ckpt", None)
    assert (cfg.total_env_steps, cfg.schedule_env_steps) == (512, None)


@pytest.mark.parametrize("records_task", [True, False])
def test_a_policy_that_does_not_fit_its_task_is_one_line(straight, tmp_path, records_task):
    """evaluate.py and robustness.py on a policy of another task version (13 inputs: neither
    its recorded task nor the default one), with and without a recorded task."""
    src = np.load(straight / "policy.npz")
    arrays = {k: src[k] for k in src.files}
    arrays["hidden_0_kernel"] = arrays["hidden_0_kernel"][:13]
    for k in ("obs_mean", "obs_var"):
        if k in arrays:
            arrays[k] = arrays[k][:13]
    if not records_task:
        meta = json.loads(str(arrays["config_json"]))
        meta.pop("env_config", None)
        arrays["config_json"] = np.array(json.dumps(meta))
    path = tmp_path / "other_task.npz"
    np.savez(path, **arrays)
    for script in ("evaluate.py", "robustness.py"):
        r = subprocess.run([sys.executable, str(ROOT / "experiments" / script), str(path),
                            "--episodes", "8", *(["--families", "latency"] if script == "robustness.py"
                                                 else [])],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 2, (script, r.stderr[-1500:])
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "maps 13 inputs" in lines[0], (script, r.stderr[-1500:])


def test_a_native_run_with_the_gpu_schedule_trains_and_records_it(tmp_path, capsys):
    out = tmp_path / "run"
    tiny_run(out, "--schedule", "gpu")
    assert "the GPU update schedule" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["update_schedule"] == "gpu"
    assert checkpoint.read_meta(out / "ckpt")["train_config"]["learning_rate"] == 6e-4
