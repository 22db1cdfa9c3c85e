"""experiments/reproduce.py and mjx_grasp.comparison over hand-made run directories (no
training): the statistics the report gives, each run's cost limit from its recorded config,
brax's evaluation-curve runs kept out of the training tally, and GPU-only methods skipped on a
CPU."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import reproduce  # noqa: E402

from mjx_grasp.comparison import grid, report, schedule, stats  # noqa: E402


def _write_run(runs_dir: Path, method: str, seed: int, success: list[float], cost: list[float],
               episodes: int = 10, steps_per_row: int = 2048, train_config: dict | None = None) -> None:
    out = runs_dir / grid.run_name(method, seed)
    out.mkdir(parents=True)
    with open(out / "metrics.jsonl", "w") as f:
        for i, (s, c) in enumerate(zip(success, cost)):
            f.write(json.dumps(dict(
                iteration=i, env_steps=(i + 1) * steps_per_row, episodes=episodes,
                episode_return=1000 * s - 100, episode_cost=c, success_rate=s,
                constraint_violation_rate=c / 100, episode_length=50.0, collision_table_rate=0.0,
                **{"lambda": 0.1, "weight": 0.5})) + "\n")
    summary = dict(success_rate=success[-1], mean_cost=cost[-1], collision_rate=cost[-1] / 100,
                   mean_return=900.0, mean_steps_to_success=40.0, wall_clock_s=100.0,
                   steady_steps_per_s=1000.0, card="cpu", command="x")
    (out / "summary.json").write_text(json.dumps(summary))
    if train_config is not None:
        (out / "ckpt").mkdir()
        (out / "ckpt" / "meta.json").write_text(json.dumps(dict(train_config=train_config)))


@pytest.fixture
def runs(tmp_path):
    rising = [0.0] * 5 + [0.95] * 15
    costs = [100.0] * 5 + [5.0] * 15
    for seed in (0, 1):
        _write_run(tmp_path, "dwl_ppo", seed, rising, costs)
        _write_run(tmp_path, "brax_sac", seed, [0.0, 0.5, 1.0], [100.0, 50.0, 0.0],
                   episodes=128, steps_per_row=100_000)
    return tmp_path


def test_aggregate_statistics_and_convergence(runs):
    res = stats.aggregate(["dwl_ppo", "ppo"], [0, 1], runs)
    assert set(res) == {"dwl_ppo"}  # no ppo runs: no row
    a = res["dwl_ppo"]["aggregate"]
    assert a["final_success"]["mean"] == pytest.approx(0.95) and a["final_success"]["n"] == 2
    assert a["final_cost"]["mean"] == pytest.approx(5.0)
    # 5 rows of 10 episodes at cost 100, 15 at cost 5
    assert a["training_cost"]["mean"] == pytest.approx(5 * 10 * 100 + 15 * 10 * 5)
    assert a["convergence"]["converged"] and a["convergence"]["env_steps"] == 6 * 2048


def test_evaluation_curve_runs_have_no_training_tally(runs):
    res = stats.aggregate(["brax_sac"], [0, 1], runs)
    a = res["brax_sac"]["aggregate"]
    assert a["training_cost"]["mean"] is None and a["training_episodes"]["n"] == 0
    assert a["final_reward"]["mean"] == pytest.approx(900.0)  # last row of 3: 1000 * 1 - 100
    # unsmoothed: 25 % success is first reached by the second evaluation (0.5)
    assert a["steps_to_success"]["0.25"] == 200_000


def test_report_names_brax_runs_and_marks_missing_numbers(runs, tmp_path):
    args = reproduce.parse_args(["--report-only", "--methods", "dwl_ppo,brax_sac", "--seeds", "2",
                                 "--runs-dir", str(runs)])
    res = stats.aggregate(args.method_list, [0, 1], runs)
    for run in res["brax_sac"]["runs"]:
        run["summary"].update(impl="jax", num_envs=256, brax_config=dict(
            grad_updates_per_step=32, batch_size=256, hidden=[256, 256], reward_scaling=0.01,
            min_replay_size=10_000, num_eval_envs=128, num_evals=20))
    path = tmp_path / "results.md"
    report.write_report(res, path, tmp_path / "r.json", tmp_path / "figs", total_steps=args.total_steps,
                        window=args.smooth, command=reproduce.grid_command(args))
    text = path.read_text()
    assert "SAC (brax, MJX on a GPU)" in text and "training-time tally is n/a" in text
    assert (tmp_path / "figs" / "reproduce_success.png").exists()
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["methods"]["brax_sac"]["aggregate"]["training_cost"]["mean"] is None


def test_gpu_only_methods_are_skipped_without_a_gpu(runs, capsys):
    import jax

    if jax.default_backend() == "gpu":
        pytest.skip("this machine has a GPU")
    args = reproduce.parse_args(["--methods", "brax_sac", "--seeds", "1", "--runs-dir", str(runs)])
    assert schedule.run_grid(args.method_list, [0], reproduce.grid_options(args)) == []
    assert "skipping brax_sac" in capsys.readouterr().out


def test_convergence_uses_the_sweep_points_own_cost_limit(tmp_path):
    success, cost = [0.95] * 10, [15.0] * 10  # within d_max 25, above d_max 10
    for method, limit in (("dwl_ppo", 25.0), ("dwl_ppo_d10", 10.0)):
        _write_run(tmp_path, method, 0, success, cost, train_config=dict(algorithm="dwl_ppo", cost_limit=limit))
    res = stats.aggregate(["dwl_ppo", "dwl_ppo_d10"], [0], tmp_path)
    assert res["dwl_ppo_d10"]["aggregate"]["cost_limit"] == 10.0
    assert res["dwl_ppo"]["aggregate"]["cost_limit"] == 25.0
    assert res["dwl_ppo"]["aggregate"]["convergence"]["converged"]
    assert not res["dwl_ppo_d10"]["aggregate"]["convergence"]["converged"]


def test_a_runs_recorded_cost_limit_overrides_its_methods_flags(tmp_path):
    success, cost = [0.95] * 10, [15.0] * 10  # within d_max 25, above d_max 10
    _write_run(tmp_path, "dwl_ppo", 0, success, cost, train_config=dict(algorithm="dwl_ppo", cost_limit=10.0))
    _write_run(tmp_path, "dwl_ppo_d10", 0, success, cost, train_config=dict(algorithm="dwl_ppo", cost_limit=25.0))
    _write_run(tmp_path, "td3", 0, success, cost, train_config=dict(algorithm="td3"))  # no cost limit
    res = stats.aggregate(["dwl_ppo", "dwl_ppo_d10", "td3"], [0], tmp_path)
    # dwl_ppo's flags set no --cost-limit (25), dwl_ppo_d10's set 10: the runs' configs win
    assert res["dwl_ppo"]["aggregate"]["cost_limit"] == 10.0
    assert not res["dwl_ppo"]["aggregate"]["convergence"]["converged"]
    assert not res["dwl_ppo"]["aggregate"]["convergence_per_seed"]["0"]["converged"]
    assert res["dwl_ppo_d10"]["aggregate"]["cost_limit"] == 25.0
    assert res["dwl_ppo_d10"]["aggregate"]["convergence"]["converged"]
    assert res["td3"]["aggregate"]["cost_limit"] == stats.DEFAULT_COST_LIMIT == 25.0
    # a run carried over from an earlier report keeps its record's cost limit
    records = {"dwl_ppo": dict(res["dwl_ppo"], runs=res["dwl_ppo"]["runs"])}
    carried = stats.aggregate(["dwl_ppo"], [0], tmp_path / "gone", records=records)
    assert carried["dwl_ppo"]["aggregate"]["cost_limit"] == 10.0


def test_runs_of_one_method_with_different_recorded_cost_limits_are_refused(tmp_path):
    for seed, limit in ((0, 25.0), (1, 10.0)):
        _write_run(tmp_path, "dwl_ppo", seed, [0.95] * 10, [5.0] * 10,
                   train_config=dict(algorithm="dwl_ppo", cost_limit=limit))
    with pytest.raises(ValueError, match="different cost limits"):
        stats.aggregate(["dwl_ppo"], [0, 1], tmp_path)


def test_differ_reports_welch_p_value():
    a = dict(mean=0.726, std=0.253, n=10)
    b = dict(mean=0.542, std=0.265, n=10)
    text = stats.differ(a, b)
    assert text.startswith("Welch's t-test over seeds: p = 0.1") and "significant" not in text
    assert "significant at 5 %" in stats.differ(dict(mean=1.0, std=0.1, n=10), b)
    assert stats.differ(dict(mean=1.0, std=0.0, n=1), b) == "larger than the seed spread"


def test_first_seed_trains_only_the_tail_and_reports_every_seed(runs, tmp_path, capsys):
    out = reproduce.main(["--methods", "dwl_ppo", "--seeds", "2", "--first-seed", "1",
                          "--skip-existing", "--runs-dir", str(runs),
                          "--report", str(tmp_path / "r.md"), "--json", str(tmp_path / "r.json"),
                          "--figures-dir", str(tmp_path / "fig")])
    printed = capsys.readouterr().out
    assert "dwl_ppo_s1: finished run reused" in printed and "dwl_ppo_s0" not in printed
    assert json.loads((tmp_path / "r.json").read_text())["methods"]["dwl_ppo"]["seeds"] == [0, 1]
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--seeds", "2", "--first-seed", "2"])


def test_vmap_seeds_runs_the_ppo_family_in_one_process_per_method(runs, monkeypatch):
    args = reproduce.parse_args(["--methods", "dwl_ppo,td3", "--seeds", "4", "--backend", "mjx",
                                 "--vmap-seeds", "--skip-existing", "--runs-dir", str(runs)])
    opts = reproduce.grid_options(args)
    cmd = schedule.vmapped_command("dwl_ppo", [2, 3], opts)
    assert cmd[cmd.index("--seeds") + 1] == "2,3" and "--seed" not in cmd
    assert cmd[cmd.index("--out") + 1] == str(runs / "dwl_ppo_s{seed}")
    launched = []
    monkeypatch.setattr(schedule, "launch_vmapped",
                        lambda m, seeds, o: launched.append((m, seeds)) or [])
    monkeypatch.setattr(schedule, "launch", lambda m, s, o: launched.append((m, s)) or {})
    schedule.run_grid(args.method_list, [0, 1, 2, 3], opts)
    assert ("dwl_ppo", [0, 1, 2, 3]) in launched
    assert [x for x in launched if x[0] == "td3"] == [("td3", s) for s in range(4)]
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--vmap-seeds"])


def test_vmapped_launch_reuses_finished_seeds_and_trains_the_rest(runs, monkeypatch):
    args = reproduce.parse_args(["--methods", "dwl_ppo", "--seeds", "3", "--backend", "mjx",
                                 "--vmap-seeds", "--skip-existing", "--runs-dir", str(runs)])
    calls = []

    class Done:
        returncode = 0

    monkeypatch.setattr(schedule.subprocess, "run", lambda cmd, **kw: calls.append(cmd) or Done())
    status = schedule.launch_vmapped("dwl_ppo", [0, 1, 2], reproduce.grid_options(args))
    assert [c[c.index("--seeds") + 1] for c in calls] == ["2"] and "--resume" not in calls[0]
    assert [(s["seed"], s["status"]) for s in status] == [(0, "reused"), (1, "reused"),
                                                         (2, "failed (rc 0)")]  # wrote no summary


def test_runs_gone_from_disk_enter_the_tables_through_the_earlier_records(runs, tmp_path):
    report = ["--report-only", "--methods", "dwl_ppo", "--runs-dir", str(runs), "--report",
              str(tmp_path / "r.md"), "--json", str(tmp_path / "r.json"), "--figures-dir",
              str(tmp_path / "fig")]
    first = reproduce.main(report + ["--seeds", "2"])
    assert first["figure_seeds"] == {"dwl_ppo": [0, 1]}
    fig = tmp_path / "fig" / "reproduce_success.png"
    drawn = fig.stat().st_mtime_ns
    import shutil

    shutil.rmtree(runs / "dwl_ppo_s1")
    _write_run(runs, "dwl_ppo", 2, [0.0] * 20, [100.0] * 20)
    data = reproduce.main(report + ["--seeds", "3"])
    method = data["methods"]["dwl_ppo"]
    assert method["seeds"] == [0, 1, 2]
    assert [r["carried_over"] for r in method["runs"]] == [False, True, False]
    assert method["runs"][1] == dict(first["methods"]["dwl_ppo"]["runs"][1], carried_over=True)
    assert method["aggregate"]["final_success"]["n"] == 3
    assert method["aggregate"]["final_success"]["mean"] == pytest.approx(0.95 * 2 / 3)
    # curves: the earlier report's seeds and figures, not redrawn without seed 1's log
    assert method["aggregate"]["curve_seeds"] == [0, 1] and fig.stat().st_mtime_ns == drawn
    assert data["figure_seeds"] == {"dwl_ppo": [0, 1]}
    assert "enter them through their records" in (tmp_path / "r.md").read_text()
    # no records: seed 1 is simply missing
    alone = reproduce.main(report + ["--seeds", "3", "--records", ""])
    assert alone["methods"]["dwl_ppo"]["seeds"] == [0, 2]


def test_records_of_a_method_whose_flags_changed_are_not_used(runs, tmp_path):
    out = ["--report-only", "--methods", "dwl_ppo", "--seeds", "2", "--runs-dir", str(runs),
           "--report", str(tmp_path / "r.md"), "--json", str(tmp_path / "r.json"),
           "--figures-dir", str(tmp_path / "fig")]
    data = reproduce.main(out)
    data["methods"]["dwl_ppo"]["flags"] = ["--algorithm", "ppo"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    import shutil

    shutil.rmtree(runs / "dwl_ppo_s1")
    again = reproduce.main(out + ["--records", str(tmp_path / "old.json")])
    assert again["methods"]["dwl_ppo"]["seeds"] == [0]
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(SystemExit, match="not valid JSON"):
        reproduce.main(out + ["--records", str(tmp_path / "bad.json")])
