"""What the default learner keeps invariant across batch sizes, and the statistics around it
(no MJX, no env: quick)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mjx_grasp import task as cmdp
from mjx_grasp.evaluate import evaluation
from mjx_grasp.runs.loop import _finite_or_none, progress_line
from mjx_grasp.learn.train_config import CAP_FULL_SUCCESS, TrainConfig, lambda_steps, preset
from mjx_grasp.learn.train import episode_stats


@pytest.mark.parametrize("small,large", [(64, 2048), (64, 16384)])
def test_default_schedule_is_set_in_samples(small, large):
    a, b = preset("default", num_envs=small), preset("default", num_envs=large)
    assert a.sgd_steps_per_env_step == pytest.approx(b.sgd_steps_per_env_step)
    assert a.sgd_batch == b.sgd_batch
    assert a.update_epochs == b.update_epochs
    # Below 2,048 scenes the rollout lengthens so that the batch does not shrink.
    assert a.batch_size == preset("default", num_envs=2048).batch_size <= b.batch_size
    # The multiplier: steps are counted per env step (exactly, over a run).
    for cfg in (a, b):
        steps = sum(int(lambda_steps(i * cfg.batch_size, cfg.batch_size, cfg.lambda_update_every))
                    for i in range(cfg.num_iterations))
        assert steps == cfg.num_iterations * cfg.batch_size // cfg.lambda_update_every
    assert a.cost_window == b.cost_window > 0


def test_default_rollout_keeps_a_batch_of_32768_samples_below_2048_scenes():
    for n, steps in ((64, 512), (256, 128), (100, 328), (2048, 16), (16384, 16)):
        c = preset("default", num_envs=n)
        assert c.num_steps == steps and c.batch_size >= 2048 * 16
        assert c.num_iterations == 138
    assert preset("default", num_envs=64, num_steps=16).num_steps == 16  # an explicit one is kept


def test_default_beyond_2048_scenes_keeps_the_updates_and_multiplier_steps_per_update():
    tuned = preset("default", num_envs=2048)
    assert (tuned.total_env_steps, tuned.lambda_update_every) == (4_500_000, 20_000)
    for n in (64, 512):  # at or below the tuned batch nothing scales
        c = preset("default", num_envs=n)
        assert (c.total_env_steps, c.lambda_update_every) == (4_500_000, 20_000)
    for n in (4096, 16384):
        c = preset("default", num_envs=n)
        assert c.num_iterations == tuned.num_iterations == 138
        assert c.lambda_steps_per_iteration == pytest.approx(tuned.lambda_steps_per_iteration)
    big = preset("default", num_envs=16384)
    assert (big.total_env_steps, big.lambda_update_every) == (36_000_000, 160_000)
    # An explicit budget or cadence is kept; the cadence still follows the batch.
    short = preset("default", num_envs=16384, total_env_steps=8_000_000)
    assert (short.total_env_steps, short.lambda_update_every) == (8_000_000, 160_000)
    assert preset("default", num_envs=16384, lambda_update_every=20_000).lambda_update_every == 20_000
    longer_rollouts = preset("default", num_envs=2048, num_steps=32)
    assert longer_rollouts.lambda_steps_per_iteration == pytest.approx(tuned.lambda_steps_per_iteration)
    assert preset("paper", num_envs=16384).lambda_update_every == 20_000  # the paper's, literally


def test_lambda_steps_count_multiples_crossed():
    assert lambda_steps(0, 1024, 20_000) == 0
    assert lambda_steps(19_456, 1024, 20_000) == 1
    assert lambda_steps(0, 65_536, 20_000) == 3
    assert lambda_steps(65_536, 65_536, 20_000) == 3  # 65,536 -> 131,072 crosses 80k, 100k, 120k


def test_paper_preset_is_table_1():
    cfg = preset("paper", num_envs=64)
    assert cfg.batch_size == 64 * 312 and abs(cfg.batch_size - 20_000) < 64
    assert cfg.update_epochs == 40 and abs(cfg.sgd_batch - 64) <= 1
    assert (cfg.learning_rate, cfg.gamma, cfg.gae_lambda, cfg.clip, cfg.entropy_coef) == (
        3e-4, 0.99, 0.95, 0.2, 0.0)
    assert (cfg.cost_limit, cfg.lambda_init, cfg.lambda_lr) == (25.0, 0.001, 0.035)
    assert cfg.hidden == (64, 64)
    assert not cfg.lambda_waits_for_gate and preset("default").lambda_waits_for_gate
    from mjx_grasp.learn.train_config import preset_task

    assert preset_task("paper") == cmdp.TaskConfig(success="capture")  # the literal reward
    assert preset_task("default").early_end_penalty
    from mjx_grasp.learn.train_config import preset_reset

    assert preset_reset("paper").range_margin == 0.0 and preset_reset("default").range_margin == 0.2


def test_every_learner_trains_on_the_default_presets_env():
    from mjx_grasp.learn.train_config import preset_env, preset_reset, preset_task

    env = preset_env("default", num_envs=8, impl="jax")
    assert (env.task, env.reset, env.num_envs) == (preset_task("default"), preset_reset("default"), 8)


def test_minibatch_size_drops_the_remainder_instead_of_refusing():
    cfg = TrainConfig(num_envs=100, num_steps=16, minibatch_size=512)
    cfg.validate()
    assert cfg.minibatches == 3 and cfg.sgd_batch == 512
    tiny = TrainConfig(num_envs=4, num_steps=16, minibatch_size=512)
    assert tiny.minibatches == 1 and tiny.sgd_batch == 64


@pytest.mark.parametrize("field,value", [("minibatch_size", -1), ("cost_window", -5),
                                         ("lr_schedule", "cosine"), ("m0", 1.5), ("mf", -2.0),
                                         ("learning_rate", -1.0), ("lambda_lr", -0.1),
                                         ("cost_advantage", "scale"), ("gate_deadline", 1.5)])
def test_bad_learner_fields_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value}).validate()


def test_episode_statistics_are_nan_without_finished_episodes():
    from mjx_grasp.learn.acting import ROLLOUT_METRICS

    zeros = {k: np.zeros((4, 3), np.float32) for k in ROLLOUT_METRICS}
    stats = {k: float(v) for k, v in episode_stats(zeros).items()}
    assert stats["episodes"] == 0
    for k in ("episode_return", "episode_cost", "success_rate", "constraint_violation_rate"):
        assert np.isnan(stats[k]), k
    row = _finite_or_none({**stats, "env_steps": 64.0})
    assert row["episode_return"] is None and json.loads(json.dumps(row))["episodes"] == 0
    line = progress_line({**stats, "env_steps": 64, "steps_per_s": 10.0}, "")
    assert "R        -" in line and "0.0" not in line.split("|")[2]


def test_staggered_clock_spreads_over_the_episode():
    u = np.linspace(0.0, 0.999, 1000)
    steps = cmdp.staggered_clock(u, cmdp.TaskConfig())
    assert steps.dtype == np.int32 and steps.min() == 0 and steps.max() == 99
    assert len(np.unique(steps)) == 100


def test_time_to_target_first_evaluation_meeting_both_bars():
    rows = [{"env_steps": 1e5, "wall_s": 10.0},
            {"env_steps": 2e5, "wall_s": 20.0, "eval_success_rate": 0.97, "eval_collision_rate": 0.02,
             "eval_total_s": 1.0},
            {"env_steps": 3e5, "wall_s": 30.0, "eval_success_rate": 0.96, "eval_collision_rate": 0.01,
             "eval_total_s": 2.0},
            {"env_steps": 4e5, "wall_s": 40.0, "eval_success_rate": 0.99, "eval_collision_rate": 0.0,
             "eval_total_s": 3.0}]
    t = evaluation.time_to_target(rows)
    assert t["reached"] and t["env_steps"] == 300_000 and t["wall_s"] == 30.0 and t["train_s"] == 28.0
    censored = evaluation.time_to_target(rows[:2])
    assert not censored["reached"] and censored["env_steps"] == 200_000


def test_boundary_uniforms_cover_every_corner():
    u = evaluation.boundary_uniforms(5, seed=1)
    assert u.shape == (40, cmdp.N_RESET_UNIFORMS)
    assert set(map(tuple, u[:, 6:9])) == {(x, y, a) for x in (0.0, 1.0) for y in (0.0, 1.0)
                                          for a in (0.0, 1.0)}
    assert set(np.unique(u[:, :6])) == {0.0, 1.0}
    arm_q, obstacle_xy, _ = cmdp.reset_from_uniforms(u, np.zeros(6), 0.02, 0.05, cmdp.ResetConfig())
    np.testing.assert_allclose(np.abs(arm_q), 0.15)
    assert set(np.round(obstacle_xy[:, 0], 6)) == {0.48, 0.62}


def test_select_policy_takes_the_best_safe_evaluation_and_the_latest_on_ties():
    from mjx_grasp.evaluate.evaluation import select_policy

    row = lambda steps, s, c: {"env_steps": steps, "eval_success_rate": s, "eval_collision_rate": c}
    rows = [row(1, 0.50, 0.0), {"env_steps": 2}, row(3, 0.99, 0.02), row(4, 0.97, 0.01),
            row(5, 0.90, 0.0), row(6, 0.97, 0.0)]
    assert select_policy(rows)["env_steps"] == 6  # 0.99 collides too often; 4 and 6 tie
    assert select_policy(rows, collisions=0.05)["env_steps"] == 3
    assert select_policy([row(1, 1.0, 0.5), {"env_steps": 2}]) is None  # none safe: last iterate
    # safe but far from what the run reached (an early policy that avoids everything): the last
    # iterate instead
    stayed_clear = [row(1, 0.0, 0.0), row(2, 0.40, 0.0), row(3, 0.96, 0.02), row(4, 0.95, 0.03)]
    assert select_policy(stayed_clear) is None
    assert select_policy(stayed_clear + [row(5, 0.50, 0.0)])["env_steps"] == 5
    assert select_policy([row(1, 0.0, 0.0), row(2, 0.0, 0.0)]) is None


def test_select_policy_prefers_evaluations_safe_at_the_edges_ranked_by_both_sets():
    from mjx_grasp.evaluate.evaluation import select_policy

    def row(steps, s, c, bs, bc):
        return {"env_steps": steps, "eval_success_rate": s, "eval_collision_rate": c,
                "eval_boundary_success_rate": bs, "eval_boundary_collision_rate": bc}

    # the last evaluation lost a corner of the boundary set; the one before it solved them all
    forgot = [row(1, 0.90, 0.0, 0.50, 0.0), row(2, 1.0, 0.0, 1.0, 0.0), row(3, 1.0, 0.0, 0.875, 0.0)]
    assert select_policy(forgot)["env_steps"] == 2
    # more boundary success does not buy boundary collisions over the target, nor held-out ones
    rows = [row(1, 0.97, 0.0, 0.80, 0.0), row(2, 0.99, 0.0, 1.0, 0.05), row(3, 0.99, 0.02, 1.0, 0.0)]
    assert select_policy(rows)["env_steps"] == 1
    # none safe at the edges: held-out success alone decides, as without the boundary set
    rows = [row(1, 0.97, 0.0, 0.80, 0.05), row(2, 0.99, 0.0, 1.0, 0.05)]
    assert select_policy(rows)["env_steps"] == 2
    # ties go to the latest
    assert select_policy([row(1, 1.0, 0.0, 1.0, 0.0), row(2, 1.0, 0.0, 1.0, 0.0)])["env_steps"] == 2

def test_log_std_cap_tightens_on_the_cost_limit_schedule():
    timed = TrainConfig(log_std_final=-2.0, cost_limit_final=2.0, cost_limit_anneal=0.5)
    assert float(timed.log_std_cap_at(0.0)) == pytest.approx(-0.5)
    assert float(timed.log_std_cap_at(0.25)) == pytest.approx(-1.25)
    assert float(timed.log_std_cap_at(0.9)) == pytest.approx(-2.0)
    assert float(timed.cost_limit_at(0.25)) == pytest.approx(13.5)
    gated = preset("default", log_std_final=-2.0)
    assert float(gated.log_std_cap_at(0.6, -1.0)) == pytest.approx(-0.5)  # gate still shut
    assert float(gated.log_std_cap_at(0.4, 0.3)) == pytest.approx(-0.5 - 1.5 * 0.1 / 0.25)
    assert float(gated.log_std_cap_at(0.9, 0.3)) == pytest.approx(-2.0)
    assert float(gated.cost_limit_at(0.9, 0.3)) == pytest.approx(gated.cost_limit_final) == 4.0


def test_log_std_cap_by_success_follows_the_training_success_rate_not_the_clock():
    cfg = preset("default", log_std_final=-2.0, log_std_cap_by="success")
    gate = cfg.cost_limit_gate
    for progress in (0.1, 0.9):  # the clock does not move it
        assert float(cfg.log_std_cap_at(progress, 0.05, success=gate / 2)) == pytest.approx(-0.5)
        half = (gate + CAP_FULL_SUCCESS) / 2
        assert float(cfg.log_std_cap_at(progress, 0.05, success=half)) == pytest.approx(-1.25)
        assert float(cfg.log_std_cap_at(progress, 0.05, success=0.99)) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="log_std_cap_by"):
        TrainConfig(log_std_cap_by="clock").validate()


def test_no_log_std_cap_clears_a_cap_and_a_state_std_actor_takes_none():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    from train import parse_args, run_configs

    def log_std_final(*flags):
        args, gpu = parse_args(["--backend", "native", *flags])
        cfgs, _ = run_configs(args, gpu, (0,))
        return cfgs[0].log_std_final

    assert log_std_final("--log-std-final", "-2") == -2.0
    assert log_std_final("--no-log-std-cap") is None
    assert log_std_final("--state-std") is None
    with pytest.raises(SystemExit):
        parse_args(["--no-log-std-cap", "--log-std-final", "-2"])


def test_lambda_update_every_reaches_the_config_and_sets_the_steps_per_iteration():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
    from train import parse_args, run_configs

    def cfg(*flags):
        args, gpu = parse_args(["--backend", "native", "--num-envs", "16384", *flags])
        return run_configs(args, gpu, (0,))[0][0]

    assert cfg().lambda_update_every == 160_000 and cfg().total_env_steps == 36_000_000
    assert cfg("--num-envs", "2048").lambda_update_every == 20_000
    slow = cfg("--lambda-update-every", "262144")
    assert slow.lambda_update_every == 262_144 and slow.lambda_steps_per_iteration == 1.0
