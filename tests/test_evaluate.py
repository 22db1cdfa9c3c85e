"""The shipped policy, evaluated in plain MuJoCo with NumPy alone."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = """
import sys
sys.path.insert(0, {exp!r})
import evaluate
report = evaluate.main([{policy!r}, "--episodes", "32", "--backend", "native", "--out", {out!r}])
assert "jax" not in sys.modules, "the plain-MuJoCo evaluation imported JAX"
"""


def test_shipped_policy_grasps_in_plain_mujoco_without_jax(tmp_path):
    code = SCRIPT.format(exp=str(ROOT / "experiments"), policy=str(ROOT / "policies" / "dwl_ppo.npz"),
                         out=str(tmp_path))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True)
    report = json.loads((tmp_path / "evaluation.json").read_text())
    native = report["native"]
    assert native["episodes"] == 32
    assert native["success_rate"] >= 0.8
    assert native["mean_cost"] <= 25.0
    assert (tmp_path / "errors_native.png").is_file()


def test_missing_policy_is_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "evaluate.py"),
                           str(tmp_path / "nope.npz"), "--episodes", "4"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0
    assert "nope.npz" in proc.stderr


def test_video_of_the_first_episodes_without_jax(tmp_path):
    """--video replays the first episodes offscreen; where no GL context exists it says so."""
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "evaluate.py"),
                           str(ROOT / "policies" / "dwl_ppo.npz"), "--episodes", "2", "--video",
                           "--video-episodes", "1", "--frames", "--gif", "--out", str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if "no frames or video" in proc.stdout:
        import pytest

        pytest.skip("no offscreen GL context on this machine")
    report = json.loads((tmp_path / "evaluation.json").read_text())
    video = Path(report["video"])
    assert video.suffix in (".mp4", ".gif") and video.stat().st_size > 10_000
    assert report["frames"] and all(Path(f).is_file() for f in report["frames"])
    from PIL import Image

    with Image.open(report["gif"]) as gif:  # half size, every second frame
        assert gif.size == (320, 240) and gif.n_frames > 10


def test_video_falls_back_to_gif_without_ffmpeg(tmp_path, monkeypatch):
    import numpy as np
    from PIL import Image

    from mjx_grasp.evaluate import render

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now raises ImportError
    frames = [np.full((48, 64, 3), 40 * k, np.uint8) for k in range(5)]
    path = render.write_video(frames, tmp_path / "clip.mp4", fps=50)
    assert path.suffix == ".gif"
    with Image.open(path) as im:
        assert im.n_frames == 5 and im.size == (64, 48)


def test_episode_outcome_names_what_ended_it():
    import numpy as np

    from mjx_grasp.evaluate import render
    from mjx_grasp.evaluate.evaluation import COLLISION_KINDS

    res = {"success": np.array([1, 0, 0])}
    for k in COLLISION_KINDS:
        res[k] = np.zeros(3)
    res["collision_obstacle"][1] = 1
    assert [render.episode_outcome(res, i) for i in range(3)] == [
        "success", "collision: obstacle", "no grasp"]


def test_corner_rates_follow_the_boundary_sets_corner_order():
    import numpy as np

    from mjx_grasp.evaluate import evaluation
    from mjx_grasp.task import ResetConfig

    u = evaluation.boundary_uniforms(4, seed=0)
    far_left_low = (u[:, 6] == 1) & (u[:, 7] == 0) & (u[:, 8] == 0)  # x high, y low, arc low
    result = {"success": (~far_left_low).astype(float)}
    result.update({k: np.zeros(len(u)) for k in evaluation.COLLISION_KINDS})
    result["collision_obstacle"][:4] = 1.0  # the first corner's episodes
    rows = evaluation.corner_rates(result, ResetConfig())
    assert len(rows) == 8
    failed = [r for r in rows if r["success_rate"] == 0.0]
    assert [(r["obstacle_x"], r["obstacle_y"], r["target_arc_deg"]) for r in failed] == [(0.62, -0.15, -20.0)]
    assert rows[0]["collision_rate"] == 1.0 and all(r["collision_rate"] == 0.0 for r in rows[1:])


def test_action_noise_samples_the_training_policy_on_its_training_ranges(tmp_path):
    """--action-noise 1 --training-ranges: the training policy's own sampling, on the widened
    ranges its file records; a negative scale is refused before any work."""
    import pytest

    sys.path.insert(0, str(ROOT / "experiments"))
    import evaluate

    policy = str(ROOT / "policies" / "dwl_ppo.npz")
    quiet = evaluate.main([policy, "--episodes", "64", "--out", str(tmp_path / "a")])
    noisy = evaluate.main([policy, "--episodes", "64", "--action-noise", "1", "--training-ranges",
                           "--out", str(tmp_path / "b")])
    assert noisy["action_noise"] == 1.0 and noisy["range_margin"] > 0
    assert "action_noise" not in quiet
    assert noisy["native"]["mean_return"] != quiet["native"]["mean_return"]
    # the shipped policy trained with the arm stopping at the grasp, and is evaluated so
    assert quiet["hold_at_grasp"] is True and "collision_while_closing_rate" in quiet["native"]
    drift = evaluate.main([policy, "--episodes", "64", "--no-hold-at-grasp", "--out",
                           str(tmp_path / "c")])
    assert drift["hold_at_grasp"] is False
    with pytest.raises(SystemExit):
        evaluate.main([policy, "--episodes", "8", "--action-noise", "-1"])


def test_collisions_after_the_grasp_triggered_count_as_while_closing():
    """Scene 0 triggers at step 1 and collides at step 3 (closing); scene 1 collides at step 2
    without a trigger; scene 2 triggers in a second episode only, after a collision in its first."""
    from types import SimpleNamespace

    import numpy as np

    from mjx_grasp.evaluate import evaluation

    t, n = 6, 3
    trig, coll, done = (np.zeros((t, n)) for _ in range(3))
    trig[1, 0], coll[3, 0], done[3, 0] = 1, 1, 1
    coll[2, 1], done[2, 1] = 1, 1
    coll[1, 2], done[1, 2], trig[3, 2] = 1, 1, 1
    metrics = {k: np.zeros((t, n)) for k in evaluation.COLLISION_KINDS + (
        "diverged", "success", "distance", "orientation_error")}
    metrics.update(grasp_triggered=trig, constraint_violation=coll, collision_obstacle=coll)
    traj = SimpleNamespace(done=done, metrics=metrics, cost=coll * 100, reward=np.zeros((t, n)),
                           action=np.zeros((t, n, 6)))
    out = evaluation.first_episodes(traj)
    np.testing.assert_array_equal(out["collision_while_closing"], [1, 0, 0])
    summary = evaluation.summarize(out)
    assert summary["collision_while_closing_rate"] == 1 / 3 and summary["collision_rate"] == 1.0


def test_a_native_evaluation_stops_when_every_first_episode_has_ended_and_reads_the_same():
    import numpy as np

    from mjx_grasp.evaluate import evaluation
    from mjx_grasp.learn.acting import EVAL_METRICS, HostCollector
    from mjx_grasp.config import env_config_from_dict, evaluation_config
    from mjx_grasp.envs.native_env import NativeGraspEnv
    from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

    policy = NumpyPolicy.load(ROOT / "policies" / "dwl_ppo.npz")
    cfg = evaluation_config(env_config_from_dict(policy.config["env_config"]), 16)
    horizon = cfg.task.episode_length
    early = evaluation.evaluate_native(NativeGraspEnv(cfg, seed=3), policy, seed=3)

    def act_step(_t, obs):
        action = np.asarray(policy(obs))
        return action, np.zeros(len(obs)), action

    full = evaluation.first_episodes(HostCollector(NativeGraspEnv(cfg, seed=3), seed=3).collect(
        act_step, horizon, EVAL_METRICS))
    steps = len(early["active_trace"])
    assert steps == early["length"].max() < horizon  # the grasps end well before truncation
    assert not full["active_trace"][steps:].any()
    for k, v in full.items():
        np.testing.assert_array_equal(early[k], v[:steps] if k.endswith("_trace") else v,
                                      err_msg=k)

    still = lambda obs: np.zeros((len(obs), NativeGraspEnv.action_size))  # never grasps: every episode runs to the horizon
    idle = evaluation.evaluate_native(NativeGraspEnv(cfg, seed=3), still, seed=3)
    assert len(idle["active_trace"]) == horizon and (idle["length"] == horizon).all()
