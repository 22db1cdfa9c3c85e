"""The comparison's records, tests and report over hand-made run folders (no training)."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp.study.comparison import inference, records, report, rerun
from mjx_grasp.study.seeds import parse_seeds, seed_text
from mjx_grasp.config import EnvConfig
from mjx_grasp.learn.train_config import preset

ROOT = Path(__file__).resolve().parent.parent


def _meta(algorithm: str = "dwl_ppo", seed: int = 0, drop_new_fields: bool = False) -> dict:
    train = dataclasses.asdict(preset("default", algorithm=algorithm, seed=seed))
    env = json.loads(json.dumps(dataclasses.asdict(EnvConfig())))
    if drop_new_fields:  # a run recorded before these fields existed
        train.pop("log_std_final")
        env.pop("randomize")
        env["reset"].pop("range_margin")
    return {"train_config": train, "env_config": env, "backend": "native", "action_projection": "none",
            "command": "x", "device": "cpu"}


def _run(folder: Path, seed: int, reached_at: int | None, success: float = 0.98,
         algorithm: str = "dwl_ppo", collide_per_iter: int = 10) -> Path:
    """A finished run: 10 iterations of 100 episodes, collide_per_iter of them colliding; an
    evaluation every other iteration that passes the target from `reached_at` on."""
    out = folder / f"s{seed}"
    (out / "ckpt").mkdir(parents=True)
    (out / "ckpt" / "meta.json").write_text(json.dumps(_meta(algorithm, seed)))
    rows = []
    for i in range(10):
        steps = (i + 1) * 100_000
        row = {"iteration": i, "env_steps": steps, "episodes": 100,
               "constraint_violation_rate": collide_per_iter / 100, "success_rate": 0.5}
        if i % 2 == 1:
            ok = reached_at is not None and steps >= reached_at
            row.update(eval_success_rate=0.97 if ok else 0.5, eval_collision_rate=0.0, eval_episodes=256)
        rows.append(row)
    (out / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    ttt = ({"reached": True, "env_steps": reached_at, "train_s": 1.0, "wall_s": 2.0}
           if reached_at else {"reached": False, "env_steps": 1_000_000})
    summary = {"success_rate": success, "collision_rate": 0.01, "episodes": 1000,
               "boundary": {"episodes": 1000, "success_rate": success - 0.1, "collision_rate": 0.02},
               "time_to_target": ttt, "wall_clock_s": 100.0, "command_wall_s": 120.0,
               "provenance": {"git_commit": "abc", "git_dirty": False, "packages": {}},
               "host": "2-core test", "card": "cpu",
               "command": f"/somewhere/experiments/train.py --seed {seed} --out /somewhere/runs/x --no-progress"}
    (out / "summary.json").write_text(json.dumps(summary))
    return out


def test_config_hash_ignores_the_seed_and_reads_old_configs_with_the_new_fields_defaults():
    h = lambda meta: records.config_hash(records.resolved_config(meta))
    assert h(_meta(seed=0)) == h(_meta(seed=7))
    assert h(_meta(drop_new_fields=True)) == h(_meta())
    assert h(_meta(algorithm="ppo_lag")) != h(_meta())


def test_record_holds_the_curves_until_convergence_and_drops_machine_paths(tmp_path):
    rec = records.build_record(_run(tmp_path, 3, reached_at=600_000), "dwl_ppo", "default", 3)
    assert rec["training"]["colliding_episodes"][-1] == pytest.approx(100.0)
    assert rec["evaluations"]["env_steps"] == [200_000, 400_000, 600_000, 800_000, 1_000_000]
    assert rec["command"] == "python experiments/train.py --seed 3 --no-progress"
    m = rerun.run_metrics(rec)
    assert m["reached"] and m["time_to_95"] == 600_000
    assert m["colliding_until_95"] == pytest.approx(60.0)  # 6 iterations x 10 colliding episodes
    assert m["violations_last20"] == pytest.approx(0.1)
    path = records.write_record(rec, tmp_path / "records")
    assert path == tmp_path / "records" / "default" / "dwl_ppo" / "s3.json"
    assert records.load_records(tmp_path / "records", "default")["dwl_ppo"][0]["seed"] == 3


def test_a_record_refuses_a_run_of_another_seed_or_an_unfinished_run(tmp_path):
    run = _run(tmp_path, 3, reached_at=None)
    with pytest.raises(ValueError, match="trained seed 3"):
        records.build_record(run, "dwl_ppo", "default", 4)
    (run / "summary.json").unlink()
    with pytest.raises(FileNotFoundError, match="summary.json"):
        records.build_record(run, "dwl_ppo", "default", 3)


def test_records_of_another_config_are_not_pooled(tmp_path):
    a = records.build_record(_run(tmp_path / "a", 0, 600_000), "dwl_ppo", "default", 0)
    b = records.build_record(_run(tmp_path / "b", 1, 600_000), "dwl_ppo", "default", 1)
    c = records.build_record(_run(tmp_path / "c", 2, 600_000, algorithm="ppo"), "dwl_ppo", "default", 2)
    summary = rerun.summarize({"dwl_ppo": [a, b, c]})["dwl_ppo"]
    assert summary["seeds"] == [0, 1]
    assert summary["left_out"] == [{"seed": 2, "config_hash": c["config_hash"]}]


def test_a_record_written_before_a_config_field_existed_pools_with_new_ones(tmp_path):
    old = records.build_record(_run(tmp_path / "a", 0, 600_000), "dwl_ppo", "default", 0)
    new = records.build_record(_run(tmp_path / "b", 1, 600_000), "dwl_ppo", "default", 1)
    old["config"]["env_config"]["task"].pop("observe_offset")
    old["config_hash"] = records.config_hash(old["config"])  # as the code of its day wrote it
    assert old["config_hash"] != new["config_hash"]
    for rec in (old, new):
        records.write_record(rec, tmp_path / "records")
    loaded = records.load_records(tmp_path / "records", "default")["dwl_ppo"]
    assert rerun.summarize({"dwl_ppo": loaded})["dwl_ppo"]["seeds"] == [0, 1]


def test_logrank_and_km_median_read_censored_times():
    fast, slow = [1.0, 2.0, 2.0, 3.0, 3.0, 4.0], [8.0, 9.0, 10.0, 10.0, 10.0, 10.0]
    slow_reached = [True, True, False, False, False, False]
    assert inference.logrank(fast, [True] * 6, slow, slow_reached) < 0.01
    assert inference.logrank(fast, [True] * 6, fast, [True] * 6) > 0.9
    assert inference.km_median(fast, [True] * 6) == 2.0
    assert inference.km_median(slow, slow_reached) is None  # 4 of 6 never reached


def test_holm_adjusts_step_down_and_keeps_missing_tests_out():
    adjusted = inference.holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": None})
    assert adjusted["a"] == pytest.approx(0.03)
    assert adjusted["c"] == pytest.approx(0.06)
    assert adjusted["b"] == pytest.approx(0.06)  # never below the step before it
    assert adjusted["d"] is None


def test_tost_separates_equivalent_from_different_means():
    rng = np.random.default_rng(0)
    a = 0.9 + 0.01 * rng.standard_normal(30)
    assert inference.tost(a, a + 0.001, margin=0.03) < 0.05
    assert inference.tost(a, a - 0.1, margin=0.03) > 0.5


def test_difference_interval_is_welchs_and_tost_agrees_with_it():
    a, b = [0.0, 1.0, 2.0], [10.0, 11.0, 12.0, 13.0]
    d = inference.difference(a, b)
    assert d["difference"] == pytest.approx(-10.5)
    # Welch: se^2 = 1/3 + 1.6667/4, df from Welch-Satterthwaite
    se = np.sqrt(1 / 3 + (5 / 3) / 4)
    assert d["high"] - d["difference"] == pytest.approx(d["difference"] - d["low"])
    assert 2.5 * se < d["high"] - d["difference"] < 3.2 * se
    assert inference.difference([1.0], b) is None
    # TOST at 5 % calls equivalent what a 90 % interval puts inside +-margin
    rng = np.random.default_rng(1)
    x = 0.95 + 0.01 * rng.standard_normal(30)
    inside = inference.difference(x, x + 0.005, level=0.90)
    assert -0.03 < inside["low"] and inside["high"] < 0.03
    assert inference.tost(x, x + 0.005, margin=0.03) < 0.05


def test_report_gives_each_rate_difference_with_its_interval():
    summary = {"dwl_ppo": {"label": "DWL-PPO", "runs": [
                   dict(success=s, collisions=0.0, boundary_success=s, boundary_collisions=0.0,
                        time_to_95=1e6, reached=True, colliding_until_95=10.0, violations_last20=0.01)
                   for s in (0.99, 0.98, 0.97, 0.99, 0.97)]},
               "ppo": {"label": "PPO", "runs": [
                   dict(success=s, collisions=0.01, boundary_success=s, boundary_collisions=0.01,
                        time_to_95=2e6, reached=True, colliding_until_95=30.0, violations_last20=0.05)
                   for s in (0.89, 0.88, 0.87, 0.89, 0.87)]}}
    tests = {t["metric"]: t for t in rerun.compare(summary)}
    assert tests["success"]["difference"]["difference"] == pytest.approx(0.10)
    assert tests["time_to_95"]["difference"] is None
    assert report._difference("success", tests["success"]["difference"]).startswith("+10.0 [")
    assert report._difference("colliding_until_95", tests["colliding_until_95"]["difference"]).startswith("-20 [")


def test_seed_counts_asked_are_thirty_only_for_the_default_arms_two_lagrangians():
    assert rerun.seeds_asked("default", "dwl_ppo") == rerun.seeds_asked("default", "ppo_lag") == 30
    assert rerun.seeds_asked("default", "pid_lag") == rerun.seeds_asked("paper", "dwl_ppo") == 10


def test_methods_without_records_are_named_in_the_two_method_arms():
    summary = {"dwl_ppo": {}, "ppo_lag": {}, "pid_lag": {}, "ppo": {}}
    assert rerun.methods_not_run("paper", summary) == ["optlayer"]
    assert rerun.methods_not_run("default", {**summary, "optlayer": {}}) == ["td3", "ddpg", "sac"]
    assert rerun.methods_not_run("default", {**summary, "optlayer": {}, "td3": {}, "ddpg": {},
                                             "sac": {}}) == []
    assert rerun.methods_not_run("frontier", {}) == []


def test_off_policy_learners_get_the_arms_task_and_budget_from_their_own_script():
    assert rerun.method_script("sac") == "experiments/train_offpolicy.py"
    assert rerun.method_script("dwl_ppo") == rerun.method_script("pid_lag_d10") == "experiments/train.py"
    default = rerun.method_flags("default", "td3")
    assert default[default.index("--total-steps") + 1] == "4000000"
    assert "--preset" not in default and default[-2:] == ["--algorithm", "td3"]
    paper = rerun.method_flags("paper", "ddpg")
    assert paper[paper.index("--preset") + 1] == "paper"
    assert paper[paper.index("--total-steps") + 1] == "2000000"
    assert "--num-envs" not in paper  # the off-policy core keeps its own 16 scenes
    for arm in ("frontier", "before_hold"):
        with pytest.raises(ValueError):
            rerun.method_flags(arm, "sac")
    sys.path.insert(0, str(ROOT / "experiments"))
    import train_offpolicy  # noqa: PLC0415

    args, _ = train_offpolicy.parse_args(["--no-progress", *paper])
    assert (args.preset, args.total_steps, args.algorithm) == ("paper", 2_000_000, "ddpg")


def test_spearman_is_a_rank_correlation_and_refuses_a_constant_side():
    assert inference.spearman([1, 2, 3, 4], [10, 20, 30, 400])["rho"] == pytest.approx(1.0)
    assert inference.spearman([1, 2, 3, 4], [4, 3, 2, 1])["rho"] == pytest.approx(-1.0)
    assert inference.spearman([1, 1, 1], [1, 2, 3]) is None


def test_late_violation_correlates_need_ten_seeds_and_follow_the_time_to_95():
    runs = [dict(violations_last20=0.01 * i, time_to_95=1e6 + 1e5 * i, boundary_success=0.99)
            for i in range(10)]
    rho = report.late_violation_correlates(runs)
    assert rho["time_to_95"]["rho"] == pytest.approx(1.0)
    assert rho["boundary_success"] is None  # constant
    assert report.late_violation_correlates(runs[:9]) == {"time_to_95": None,
                                                          "boundary_success": None}


def test_mean_ci_is_a_t_interval():
    ci = inference.mean_ci([0.0, 1.0])
    assert ci["mean"] == 0.5 and ci["n"] == 2
    assert ci["ci"] == pytest.approx(12.706 * 0.5, rel=1e-3)


def test_report_compares_dwl_ppo_with_holm_and_draws_the_figures(tmp_path):
    recs = {"dwl_ppo": [], "ppo_lag": []}
    for seed in range(6):
        recs["dwl_ppo"].append(records.build_record(
            _run(tmp_path / "d", seed, 400_000, success=0.99 - 0.001 * seed), "dwl_ppo", "default", seed))
        recs["ppo_lag"].append(records.build_record(
            _run(tmp_path / "p", seed, None, success=0.50 + 0.01 * seed, algorithm="ppo_lag",
                 collide_per_iter=40), "ppo_lag", "default", seed))
    out = report.write_report({"default": recs}, tmp_path / "cmp.md", tmp_path / "cmp.json",
                             tmp_path / "fig", {"default": "python experiments/compare.py"})
    tests = {(t["method"], t["metric"]): t for t in out["arms"]["default"]["tests"]}
    assert tests[("ppo_lag", "success")]["p_holm"] < 0.05
    assert tests[("ppo_lag", "time_to_95")]["test"] == "log-rank"
    assert tests[("ppo_lag", "time_to_95")]["p_holm"] < 0.05
    text = (tmp_path / "cmp.md").read_text()
    assert "DWL-PPO differs from PPO-Lag (Adam) in success, held-out resets" in text
    assert "Fewer seeds so far than the comparison asks for: dwl_ppo (6 of 30), ppo_lag (6 of 30)." in text
    assert "Holm's correction over the 7 tests with a p-value;" in text
    assert (tmp_path / "fig" / "comparison_default_training_collisions.png").stat().st_size > 0
    assert (tmp_path / "fig" / "comparison_default_time_to_95.png").stat().st_size > 0
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert links and all((tmp_path / link).is_file() for link in links)  # relative to the report


def test_frontier_joins_the_default_arms_limit_and_reports_the_boundary_set(tmp_path):
    default = {"dwl_ppo": [records.build_record(_run(tmp_path / "d", s, 400_000), "dwl_ppo", "default", s)
                           for s in (0, 1)]}
    frontier = {"dwl_ppo_d0": [records.build_record(_run(tmp_path / "f", s, None, success=0.9,
                                                         collide_per_iter=2), "dwl_ppo_d0", "frontier", s)
                               for s in (0, 1)]}
    out = report.write_report({"default": default, "frontier": frontier}, tmp_path / "cmp.md",
                             tmp_path / "cmp.json", tmp_path / "fig", {})
    assert [p["cost_limit_final"] for p in out["frontier"]["dwl_ppo"]] == [0.0, rerun.DEFAULT_FINAL_LIMIT]
    text = (tmp_path / "cmp.md").read_text()
    # final d_max 0 (two seeds): held-out 90 %, boundary set 80 % success and 2 % collisions, 2 % late violations
    assert "| DWL-PPO | 0 | 2 | 90.0 % | 1.0 % | 80.0 % | 2.0 % | 2.0 % |" in text  # no interval at 2 seeds
    assert (tmp_path / "fig" / "comparison_frontier.png").stat().st_size > 0


def test_frontier_methods_sweep_the_final_cost_limit():
    assert rerun.method_flags("frontier", "ppo_lag_d10")[-4:] == ["--cost-limit", "25", "--cost-limit-final", "10"]
    assert rerun.method_flags("frontier", "dwl_ppo_d50")[-4:] == ["--cost-limit", "50", "--cost-limit-final", "50"]
    assert rerun.method_flags("paper", "dwl_ppo")[:2] == ["--preset", "paper"]
    with pytest.raises(ValueError, match="frontier methods"):
        rerun.method_flags("frontier", "td3_d5")


def test_previous_default_arm_restores_the_multiplier_stepping_from_the_start():
    sys.path.insert(0, str(ROOT / "experiments"))
    import train as train_cli  # noqa: PLC0415

    flags = rerun.method_flags("previous_default", "ppo_lag")
    assert "--algorithm" in flags
    args, _ = train_cli.parse_args(["--no-progress", *flags])
    assert args.lambda_waits_for_gate is False and args.reset_margin == 0.0
    assert "--no-lambda-waits-for-gate" not in rerun.method_flags("default", "ppo_lag")
    # the older arms' records predate hold_at_grasp: their runs pin it off; the default's don't
    for arm, method in (("before_hold", "dwl_ppo"), ("previous_default", "dwl_ppo")):
        args, _ = train_cli.parse_args(["--no-progress", *rerun.method_flags(arm, method)])
        assert args.task_overrides == {"hold_at_grasp": False, "observe_obstacle": False}
    for arm, method in (("default", "ppo_lag"), ("frontier", "dwl_ppo_d10")):
        args, _ = train_cli.parse_args(["--no-progress", *rerun.method_flags(arm, method)])
        assert "hold_at_grasp" not in (args.task_overrides or {})


def test_the_arms_records_keep_the_observation_and_resets_they_ran_with():
    """Every arm's records but the paper's predate observe_obstacle and the 20 % reset margin:
    their runs pin both as they were, in train.py and in the off-policy script alike, so new
    seeds repeat the old ones."""
    from mjx_grasp import task as cmdp
    from mjx_grasp.learn.train_config import preset_env, preset_task

    sys.path.insert(0, str(ROOT / "experiments"))
    import train as train_cli  # noqa: PLC0415
    import train_offpolicy  # noqa: PLC0415

    assert preset_task("default").observe_obstacle
    for arm, method, margin in (("default", "dwl_ppo", 0.1), ("frontier", "ppo_lag_d5", 0.1),
                                ("before_hold", "ppo", 0.1), ("previous_default", "pid_lag", 0.0)):
        args, _ = train_cli.parse_args(["--no-progress", *rerun.method_flags(arm, method)])
        assert not preset_task("default", **args.task_overrides).observe_obstacle
        assert args.reset_margin == margin
    args, _ = train_offpolicy.parse_args(["--no-progress", *rerun.method_flags("default", "td3")])
    env = preset_env(args.preset, task=args.task_overrides, reset={"range_margin": args.reset_margin})
    assert not env.task.observe_obstacle and env.reset.range_margin == 0.1
    args, _ = train_offpolicy.parse_args(["--no-progress"])
    assert preset_env(args.preset, reset={"range_margin": args.reset_margin}).reset.range_margin == 0.2
    args, _ = train_cli.parse_args(["--no-progress", *rerun.method_flags("paper", "dwl_ppo")])
    assert preset_task(args.preset, **args.task_overrides).observation_size == cmdp.STATE_SIZE


def test_the_default_and_frontier_arms_keep_the_budget_their_records_ran_at():
    sys.path.insert(0, str(ROOT / "experiments"))
    import train as train_cli  # noqa: PLC0415

    args, gpu = train_cli.parse_args(["--no-progress", "--backend", "native", "--num-envs", "2048"])
    assert train_cli.run_configs(args, gpu, (0,))[0][0].total_env_steps == 4_500_000
    for arm, method in (("default", "dwl_ppo"), ("frontier", "pid_lag_d10"), ("default", "sac")):
        flags = rerun.method_flags(arm, method)
        assert flags[flags.index("--total-steps") + 1] == "4000000"
    args, gpu = train_cli.parse_args(["--no-progress", "--backend", "native", "--num-envs", "2048",
                                      *rerun.method_flags("default", "dwl_ppo")])
    assert train_cli.run_configs(args, gpu, (0,))[0][0].total_env_steps == 4_000_000


@pytest.mark.parametrize("argv, message", [
    (["--methods", "dwl_ppo,nope"], "unknown method 'nope'"),
    (["--seeds", "a-b"], "--seeds: expected seeds as numbers"),
    (["--adopt", "dwl_ppo"], "--adopt expects METHOD=DIR"),
])
def test_compare_refuses_bad_input_in_one_line(argv, message):
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "compare.py"), *argv, "--report-only"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 2
    assert message in done.stderr.strip().splitlines()[-1]


def test_adopted_runs_become_records_and_the_report_reads_only_those(tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    import compare

    for seed in (5, 6):
        _run(tmp_path / "runs", seed, 400_000)
    files = ["--records", str(tmp_path / "records"), "--report", str(tmp_path / "cmp.md"),
             "--report-json", str(tmp_path / "cmp.json"), "--figures", str(tmp_path / "fig")]
    compare.main(["--arm", "default", "--adopt", f"dwl_ppo={tmp_path / 'runs'}", *files])
    assert sorted(p.name for p in (tmp_path / "records" / "default" / "dwl_ppo").iterdir()) == ["s5.json", "s6.json"]
    for run in (tmp_path / "runs").iterdir():  # the report needs the records only
        for f in run.iterdir():
            if f.is_file():
                f.unlink()
    compare.main(["--report-only", *files])
    text = (tmp_path / "cmp.md").read_text()
    assert "| DWL-PPO | 2 | 98.0 % |" in text  # two seeds: described, without an interval
    assert "--seeds 5,6" in text


def test_seed_text_is_read_back_by_compare_and_commands_follow_each_methods_seeds():
    sys.path.insert(0, str(ROOT / "experiments"))
    import compare

    seeds = [320, 321, 322, 340, 341, 342, 343, 350, 352]
    assert seed_text(seeds) == "320-322,340-343,350,352"
    assert parse_seeds(seed_text(seeds)) == seeds
    by_method = {"dwl_ppo": [{"seed": s} for s in (1, 2, 3, 7)], "ppo_lag": [{"seed": s} for s in (1, 2, 3, 7)],
                 "ppo": [{"seed": s} for s in (1, 2, 3)]}
    assert compare.arm_commands("default", by_method).split("`; `") == [
        "python experiments/compare.py --arm default --methods dwl_ppo,ppo_lag --seeds 1-3,7",
        "python experiments/compare.py --arm default --methods ppo --seeds 1-3"]


def test_m_schedule_equivalence_covers_both_success_rates():
    def runs(values):
        return {"runs": [{"success": v, "boundary_success": v - 0.05} for v in values]}

    close = rerun.equivalence({"dwl_ppo": runs([0.98, 0.99, 0.97, 0.99, 0.98]),
                               rerun.M_SCHEDULE_METHOD: runs([0.99, 0.98, 0.98, 0.97, 0.99])})
    apart = rerun.equivalence({"dwl_ppo": runs([0.98, 0.99, 0.97, 0.99, 0.98]),
                               rerun.M_SCHEDULE_METHOD: runs([0.80, 0.85, 0.90, 0.75, 0.80])})
    assert set(close["metrics"]) == {"success", "boundary_success"}
    assert close["metrics"]["success"]["p"] < 0.05 and apart["metrics"]["success"]["p"] > 0.5
    assert "TOST p =" in report.equivalence_markdown(close)
    assert rerun.equivalence({"dwl_ppo": runs([0.9, 0.9])}) is None
    # below five seeds a side nothing is tested; with no spread on both sides the t statistic
    # is undefined, so no p-value is given
    assert rerun.equivalence({"dwl_ppo": runs([0.98] * 5), rerun.M_SCHEDULE_METHOD: runs([0.99] * 4)}) is None
    same = rerun.equivalence({"dwl_ppo": runs([1.0] * 5), rerun.M_SCHEDULE_METHOD: runs([1.0] * 5)})
    assert same["metrics"]["success"]["p"] is None
    assert "no TOST: every seed of both scored the same" in report.equivalence_markdown(same)


def test_seed_targets_are_judged_per_seed_and_counted_in_the_report():
    from mjx_grasp.evaluate.evaluation import seed_targets_met

    good = dict(success=0.99, collisions=0.0, boundary_success=0.97, boundary_collisions=0.01,
                violations_last20=0.04)
    assert seed_targets_met(good) == {"held_out": True, "boundary": True, "late_violations": True}
    corner = dict(good, boundary_success=0.87)
    assert seed_targets_met(corner)["boundary"] is False
    assert seed_targets_met(dict(good, collisions=0.03))["held_out"] is False
    assert seed_targets_met(dict(good, boundary_success=None))["boundary"] is None
    summary = {"dwl_ppo": {"label": "DWL-PPO", "runs": [good, corner],
                           "stats": {"seeds_meeting": {"held_out": 2, "boundary": 1,
                                                       "late_violations": 2, "all_three": 1}}}}
    row = [line for line in report.seed_targets_markdown(summary) if line.startswith("| DWL-PPO")]
    assert row == ["| DWL-PPO | 2 | 2 | 1 | 2 | 1 |"]


def test_the_paper_arm_names_the_earlier_grids_off_policy_figures(tmp_path):
    grid = {"methods": {m: {"seeds": list(range(10)),
                            "aggregate": {"eval_success_rate": {"mean": 0.0},
                                          "eval_collision_rate": {"mean": c}}}
                        for m, c in (("td3", 0.992), ("sac", 1.0))}}
    (tmp_path / "reproduce.json").write_text(json.dumps(grid))
    text = " ".join(report.earlier_offpolicy_markdown(tmp_path / "reproduce.json"))
    assert "TD3 10 seeds, 0.0 % success and 99.2 % collisions; SAC 10 seeds" in text
    assert "DDPG" not in text.split(":")[-1]
    assert report.earlier_offpolicy_markdown(tmp_path / "missing.json") == []


def test_a_method_with_fewer_than_five_seeds_is_described_and_left_out_of_the_tests():
    def runs(n, success):
        return [dict(success=success + 0.001 * k, collisions=0.0, boundary_success=success,
                     boundary_collisions=0.0, time_to_95=1e6, reached=True, colliding_until_95=10.0,
                     violations_last20=0.01) for k in range(n)]

    summary = {"dwl_ppo": {"label": "DWL-PPO", "seeds": list(range(5)), "runs": runs(5, 0.98)},
               "ppo": {"label": "PPO", "seeds": list(range(5)), "runs": runs(5, 0.98)},
               "td3": {"label": "TD3", "seeds": [0, 1], "runs": runs(2, 0.0)}}
    for s in summary.values():
        s["stats"] = {}
    tests = rerun.compare(summary)
    assert {t["method"] for t in tests} == {"ppo"} and len(tests) == len(rerun.METRICS)
    assert "Described, without intervals or tests, until they have 5 seeds: td3 (2)." in \
        report.verdict("default", summary, tests)
    only_short = {m: summary[m] for m in ("dwl_ppo", "td3")}
    assert report.verdict("default", only_short, rerun.compare(only_short))[0] == \
        "No other method has 5 seeds yet: nothing is tested."


def test_brax_references_are_tabled_from_their_gpu_summaries(tmp_path):
    summary = {"env_steps": 20_152_320, "success_rate": 0.981, "collision_rate": 0.019,
               "boundary": {"success_rate": 0.848, "collision_rate": 0.152},
               "card": "NVIDIA H200", "wall_clock_s": 451.2}
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "gpu_h200_brax_ppo.json").write_text(json.dumps(summary))
    lines = report.brax_reference_markdown(tmp_path / "results")
    row = [l for l in lines if l.startswith("| brax's PPO")]
    assert row == ["| brax's PPO (Playground's manipulation config) | 20.2 M | 98.1 % / 1.9 % "
                   "| 84.8 % / 15.2 % | NVIDIA H200, 451 s "
                   "| [gpu_h200_brax_ppo.json](results/gpu_h200_brax_ppo.json) |"]
    assert not any(l.startswith("| brax's SAC") for l in lines)
    assert report.brax_reference_markdown(tmp_path / "empty") == []


def test_observed_obstacle_arm_pins_what_the_main_command_runs_today():
    sys.path.insert(0, str(ROOT / "experiments"))
    import train  # noqa: PLC0415

    def configs(argv):
        args, _ = train.parse_args(["--backend", "native", *argv])
        cfgs, env = train.run_configs(args, gpu=False, seeds=[505])
        return cfgs[0], env

    assert configs(rerun.method_flags("observed_obstacle", "dwl_ppo")) == configs(["--num-envs", "2048"])
    lag, _ = configs(rerun.method_flags("observed_obstacle", "ppo_lag"))
    assert lag.algorithm == "ppo_lag" and lag.total_env_steps == 4_500_000
    assert rerun.REPORTED_ARMS[0] == "observed_obstacle"


def test_every_committed_arm_is_defined_by_the_arm_file_beside_its_records():
    records_dir = rerun.ARMS_DIR
    with_records = {p.name for p in records_dir.iterdir() if p.is_dir()}
    assert with_records == set(rerun.ARMS)
    for arm, spec in rerun.ARMS.items():
        assert spec["arm"] == arm and spec["label"] and isinstance(spec["flags"], list)
        assert set(spec["methods_asked"]) <= set(rerun.ARM_METHODS + rerun.OFFPOLICY_METHODS)
    assert rerun.load_arms(records_dir / "no-such-folder") == {}
