"""experiments/seeds.py over hand-made run folders (no training): the per-seed record, the
aggregates and targets of one table, and --combine's one row per earlier table."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import seeds  # noqa: E402
from mjx_grasp.study import seed_tables  # noqa: E402


def _summary(success: float, collisions: float, reached_at: int | None, num_envs: int = 2048) -> dict:
    return {"success_rate": success, "collision_rate": collisions, "episodes": 1000,
            "boundary": {"success_rate": success - 0.1, "collision_rate": collisions + 0.01},
            "time_to_target": ({"reached": True, "env_steps": reached_at, "train_s": 100.0}
                               if reached_at else {"reached": False}),
            "training_violations": {"rate_last": 0.1},
            "env_steps": 4_000_000, "wall_clock_s": 250.0, "command_wall_s": 300.0,
            "num_envs": num_envs, "backend": "native",
            "provenance": {"git_commit": "abc", "host": "2-core test"}}


def _table(results: Path, name: str, summaries: dict[int, dict], train_args: list[str]) -> None:
    records = []
    for seed, summary in summaries.items():
        out = results / "runs" / name / f"s{seed}"
        out.mkdir(parents=True)
        (out / "summary.json").write_text(json.dumps(summary))
        records.append(seeds.seed_record(seed, out))
    targets = {"success": 0.95, "seed_collisions": 0.02, "pooled_collisions": 0.01, "wall_s": None}
    report = {"name": name, "train_args": train_args, "jobs": 1, "host": "2-core test",
              "git_commit": "abc", "targets": targets, "seeds": records,
              "aggregate": seeds.aggregate(records, targets)}
    (results / f"seeds_{name}.json").write_text(json.dumps(report))


def test_seed_record_censors_a_seed_that_never_reached_95_percent(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(_summary(0.5, 0.0, None)))
    rec = seeds.seed_record(3, tmp_path)
    assert rec["seed"] == 3 and not rec["time_to_95_reached"]
    assert rec["time_to_95_env_steps"] is None and rec["boundary_success"] == pytest.approx(0.4)


def test_aggregate_pools_collisions_and_counts_the_seeds_on_target():
    records = [
        {"success": 0.99, "collisions": 0.0, "episodes": 1000, "time_to_95_reached": True,
         "wall_clock_s": 300.0},
        {"success": 0.96, "collisions": 0.03, "episodes": 1000, "time_to_95_reached": False,
         "wall_clock_s": 300.0},
    ]
    for r in records:
        for key in ("boundary_success", "boundary_collisions", "time_to_95_env_steps",
                    "time_to_95_train_s", "training_violation_rate_last20"):
            r[key] = None
    targets = {"success": 0.95, "seed_collisions": 0.02, "pooled_collisions": 0.01, "wall_s": None}
    agg = seeds.aggregate(records, targets)
    assert agg["pooled_collisions"] == pytest.approx(0.015)
    assert agg["seeds_meeting_target"] == 1 and not agg["all_seeds_meet_target"]
    assert agg["seeds_reaching_95"] == 1 and agg["boundary_success"] is None


def test_combine_writes_one_row_per_table_with_its_flags_and_censoring(tmp_path):
    _table(tmp_path, "default_2048", {0: _summary(0.99, 0.0, 2_000_000),
                                      1: _summary(0.97, 0.01, 3_000_000)}, [])
    _table(tmp_path, "paper_64", {0: _summary(0.2, 0.05, None, num_envs=64),
                                  1: _summary(0.98, 0.0, 1_000_000, num_envs=64)},
           ["--preset", "paper", "--num-envs", "64"])
    table = seeds.main(["--name", "both", "--results", str(tmp_path),
                        "--combine", "default_2048,paper_64", "--note", "Ran on a test host."])
    first, second = table["parts"]
    assert shlex.split(table["command"])[-1] == "Ran on a test host."  # the command reruns as written
    assert first["time_to_95_reached"] == 2
    assert first["time_to_95_env_steps_reached"][0] == pytest.approx(2_500_000)
    assert second["num_envs"] == [64] and second["time_to_95_reached"] == 1
    assert second["success_range"] == [0.2, 0.98]
    text = (tmp_path / "seeds_both.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| default_2048") or
            line.startswith("| paper_64")]
    assert len(rows) == 2 and text.rstrip().endswith("Ran on a test host.")
    assert "`--preset paper --num-envs 64`" in rows[1] and "1 of 2" in rows[1]
    assert json.loads((tmp_path / "seeds_both.json").read_text())["parts"][1]["name"] == "paper_64"


def test_combine_pools_tables_of_one_configuration_and_refuses_other_flags(tmp_path):
    _table(tmp_path, "a64", {0: _summary(1.0, 0.0, 1_000_000, num_envs=64)}, ["--num-envs", "64"])
    _table(tmp_path, "b64", {1: _summary(0.9, 0.04, None, num_envs=64),
                             2: _summary(0.98, 0.0, 2_000_000, num_envs=64)}, ["--num-envs", "64"])
    table = seeds.main(["--name", "pooled", "--results", str(tmp_path), "--combine", "a64+b64"])
    (row,) = table["parts"]
    assert row["name"] == "a64+b64" and row["seeds"] == [0, 1, 2]
    assert row["aggregate"]["pooled_collisions"] == pytest.approx(0.04 / 3)
    assert row["aggregate"]["seeds_meeting_target"] == 2
    assert row["time_to_95_reached"] == 2 and row["success_range"] == [0.9, 1.0]
    assert "| a64+b64 | `--num-envs 64` | 64 | 3 |" in (tmp_path / "seeds_pooled.md").read_text()
    _table(tmp_path, "paper64", {3: _summary(1.0, 0.0, 1_000_000, num_envs=64)},
           ["--preset", "paper", "--num-envs", "64"])
    with pytest.raises(SystemExit, match="other train.py flags"):
        seeds.main(["--name", "x", "--results", str(tmp_path), "--combine", "a64+paper64"])


def test_combine_refuses_a_missing_table_and_train_flags(tmp_path, capsys):
    with pytest.raises(SystemExit, match="no table"):
        seeds.main(["--name", "x", "--results", str(tmp_path), "--combine", "absent"])
    with pytest.raises(SystemExit):
        seeds.main(["--name", "x", "--results", str(tmp_path), "--combine", "a", "--", "--seed", "1"])
    assert "trains nothing" in capsys.readouterr().err


def test_versus_tests_each_column_and_censors_time_to_95(tmp_path):
    _table(tmp_path, "fast", {s: _summary(0.99, 0.001 * s, 1_000_000 + 10_000 * s) for s in range(4)}, [])
    _table(tmp_path, "slow", {0: _summary(0.90, 0.01, 3_000_000), 1: _summary(0.92, 0.02, None),
                              2: _summary(0.91, 0.01, 3_200_000), 3: _summary(0.89, 0.02, None)}, [])
    table = seeds.main(["--name", "fast_vs_slow", "--results", str(tmp_path), "--versus", "fast,slow"])
    assert table["seeds_a"] == [0, 1, 2, 3]
    assert table["success"]["a"]["mean"] == pytest.approx(0.99)
    assert table["success"]["b"]["mean"] == pytest.approx(0.905)
    assert table["success"]["welch_p"] < 0.01
    t = table["time_to_95"]
    assert (t["a"]["reached"], t["b"]["reached"]) == (4, 2)
    assert t["a"]["median_km"] < 1.1e6 and t["logrank_p"] < 0.05
    text = (tmp_path / "seeds_fast_vs_slow.md").read_text()
    assert "4 of 4" in text and "2 of 4" in text and "log-rank" in text
    with pytest.raises(SystemExit, match="neither a folder"):
        seeds.main(["--name", "x", "--results", str(tmp_path), "--versus", "fast,absent"])
    pooled = seeds.main(["--name", "fast_vs_both", "--results", str(tmp_path),
                         "--versus", "fast,fast+slow"])
    assert pooled["success"]["b"]["mean"] == pytest.approx((0.99 + 0.905) / 2)
    with pytest.raises(SystemExit, match="'absent' is neither"):
        seeds.main(["--name", "x", "--results", str(tmp_path), "--versus", "fast,slow+absent"])


def test_a_killed_seed_resumes_and_claims_no_whole_run_wall_clock(tmp_path, monkeypatch):
    calls = []

    def fake_run(cmd, stdout, stderr, cwd, env):
        calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        (out / "summary.json").write_text(json.dumps(_summary(0.99, 0.0, 1_000_000)))
        return type("Done", (), {"returncode": 0})()

    monkeypatch.setattr(subprocess, "run", fake_run)
    killed = tmp_path / "n" / "s1"
    killed.mkdir(parents=True)
    (killed / "metrics.jsonl").write_text('{"iteration": 0}\n')
    resumed = seeds.run_seed("n", 1, ["--num-envs", "64"], tmp_path, skip_existing=True)
    fresh = seeds.run_seed("n", 2, ["--num-envs", "64"], tmp_path, skip_existing=True)
    assert calls[0][-1] == "--resume" and "--resume" not in calls[1]
    assert resumed["wall_clock_s"] is None and fresh["wall_clock_s"] is not None
    targets = {"success": 0.95, "seed_collisions": 0.02, "pooled_collisions": 0.01, "wall_s": 300.0}
    assert seeds.aggregate([resumed, fresh], targets)["seeds_meeting_target"] == 1


def test_a_seeds_table_ends_with_its_note(tmp_path, monkeypatch):
    real_run = subprocess.run

    def fake_run(cmd, **kwargs):
        if "--out" not in cmd:  # git, for the table's provenance
            return real_run(cmd, **kwargs)
        out = Path(cmd[cmd.index("--out") + 1])
        (out / "summary.json").write_text(json.dumps(_summary(0.99, 0.0, 1_000_000)))
        return type("Done", (), {"returncode": 0})()

    monkeypatch.setattr(subprocess, "run", fake_run)
    monkeypatch.setattr(seeds, "plot_seeds", lambda *a, **k: 0)
    note = "Paused for 18 minutes: the wall-clock is not a timing."
    report = seeds.main(["--name", "noted", "--seeds", "1", "--runs", str(tmp_path / "runs"),
                         "--results", str(tmp_path), "--note", note, "--", "--num-envs", "64"])
    assert report["note"] == note
    assert json.loads((tmp_path / "seeds_noted.json").read_text())["note"] == note
    assert (tmp_path / "seeds_noted.md").read_text().rstrip().endswith(note)


def _metrics(run: Path, rates: list[float], episodes: list[int]) -> None:
    run.mkdir(parents=True)
    rows = [{"env_steps": 100_000 * (k + 1), "episodes": n, "constraint_violation_rate": c,
             **({"eval_success_rate": 0.5 + 0.1 * k} if k % 2 else {})}
            for k, (c, n) in enumerate(zip(rates, episodes))]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_violation_trace_weighs_episodes_over_a_window_of_env_steps_and_skips_empty_iterations():
    from mjx_grasp.evaluate import plots

    rows = [{"env_steps": 100_000 * (k + 1), "episodes": n, "constraint_violation_rate": c}
            for k, (c, n) in enumerate([(1.0, 10), (0.0, 0), (0.0, 30), (0.5, 20)])]
    steps, rate = plots.violation_trace(rows, window_env_steps=250_000)
    # the iteration at 200 k finished no episode: no point there, and it weighs nothing
    assert steps.tolist() == [100_000, 300_000, 400_000]
    assert rate.tolist() == pytest.approx([1.0, 10 / 40, 10 / 50])


def test_curves_plots_the_runs_of_earlier_tables_and_refuses_missing_ones(tmp_path, capsys):
    runs = tmp_path / "runs"
    _metrics(runs / "a" / "s1", [0.3, 0.1, 0.05, 0.02], [5, 8, 0, 9])
    _metrics(runs / "b" / "s2", [0.2, 0.0, 0.04, 0.01], [4, 6, 7, 9])
    out = seeds.main(["--name", "ab", "--curves", "a,b", "--runs", str(runs),
                      "--results", str(tmp_path)])
    assert out["runs"] == 2 and (tmp_path / "seeds_ab.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        seeds.main(["--name", "ac", "--curves", "a,c", "--runs", str(runs),
                    "--results", str(tmp_path)])
    assert "no runs for c" in capsys.readouterr().err


def test_aggregate_judges_the_boundary_and_late_violation_targets_where_a_seed_has_them():
    base = {"success": 1.0, "collisions": 0.0, "episodes": 1000, "time_to_95_reached": True,
            "time_to_95_env_steps": 1e6, "time_to_95_train_s": 90.0, "wall_clock_s": None}
    records = [dict(base, seed=1, boundary_success=None, boundary_collisions=None,
                    training_violation_rate_last20=0.037),
               dict(base, seed=8, boundary_success=1.0, boundary_collisions=0.0,
                    training_violation_rate_last20=0.053),
               dict(base, seed=9, boundary_success=0.9, boundary_collisions=0.0,
                    training_violation_rate_last20=0.02)]
    targets = {"success": 0.95, "seed_collisions": 0.02, "pooled_collisions": 0.01, "wall_s": None}
    agg = seeds.aggregate(records, targets)
    assert agg["seeds_meeting_target"] == 3
    assert agg["boundary_target"] == {"met": 1, "judged": 2, "missed_by": [9]}
    assert agg["late_violations_target"] == {"met": 2, "judged": 3, "missed_by": [8]}
    text = seed_tables.other_targets(agg)
    assert "boundary set" in text and "1 of 2 (missed by seed 9)" in text
    assert "late training violations <= 5.0 %: 2 of 3 (missed by seed 8)" in text


@pytest.mark.parametrize("text, seeds", [("200-203", [200, 201, 202, 203]), ("1,2,5", [1, 2, 5]),
                                         ("320-322,340,350-351", [320, 321, 322, 340, 350, 351])])
def test_one_seed_grammar_reads_what_seed_text_writes(text, seeds):
    from mjx_grasp.study.seeds import parse_seeds, seed_text

    assert parse_seeds(text) == seeds and parse_seeds(seed_text(seeds)) == sorted(seeds)


@pytest.mark.parametrize("text, named", [("5-3", "backwards"), ("1,1", "twice"), ("a", "numbers"),
                                         ("-1", "numbers"), ("", "no seeds")])
def test_bad_seeds_are_refused_by_every_command_alike(text, named, capsys):
    import train as train_cli  # noqa: PLC0415

    from mjx_grasp.study.seeds import parse_seeds

    with pytest.raises(ValueError, match=named):
        parse_seeds(text)
    for parse in (lambda: seeds.main(["--name", "x", "--seeds", text]),
                  lambda: train_cli.parse_args(["--seeds", text])):
        with pytest.raises(SystemExit):
            parse()
        assert named in capsys.readouterr().err


def test_a_seed_folder_holding_a_run_is_not_trained_over_without_skip_existing(tmp_path):
    (tmp_path / "n" / "s1").mkdir(parents=True)
    (tmp_path / "n" / "s1" / "metrics.jsonl").write_text('{"iteration": 0}\n')
    with pytest.raises(SystemExit, match="--skip-existing"):
        seeds.run_seed("n", 1, [], tmp_path, skip_existing=False)
