"""task.py on NumPy arrays: observation, reward, cost and knock-over checks (paper Eq. 1-7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp import task as cmdp

CFG = cmdp.TaskConfig()
JOINT_RANGE = np.array([[-3.0543, 3.0543], [-4.6251, 1.4835], [-2.8274, 2.8274],
                        [-4.6251, 1.4835], [-3.0543, 3.0543], [-3.0543, 3.0543]])


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_observation_is_12d_in_unit_box():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(JOINT_RANGE[:, 0] - 1.0, JOINT_RANGE[:, 1] + 1.0)
        tcp = rng.uniform(-2.0, 2.0, 3)
        target = rng.uniform(-2.0, 2.0, 3)
        obs = cmdp.observation(q, tcp, target, JOINT_RANGE)
        assert obs.shape == (12,)
        assert np.all(obs >= 0.0) and np.all(obs <= 1.0)
    obs = cmdp.observation(JOINT_RANGE[:, 0], cmdp.WORKSPACE_LOW, cmdp.WORKSPACE_HIGH, JOINT_RANGE)
    np.testing.assert_allclose(obs, [0.0] * 6 + [0.0] * 3 + [1.0] * 3)
    mid = cmdp.observation(JOINT_RANGE.mean(1), (cmdp.WORKSPACE_LOW + cmdp.WORKSPACE_HIGH) / 2,
                           cmdp.WORKSPACE_LOW, JOINT_RANGE)
    np.testing.assert_allclose(mid, [0.5] * 9 + [0.0] * 3)


def test_batched_observation():
    q = np.zeros((4, 6))
    obs = cmdp.observation(q, np.zeros((4, 3)), np.zeros((4, 3)), JOINT_RANGE)
    assert obs.shape == (4, 12)


def test_target_offset_is_appended_only_when_asked_and_saturates():
    q = JOINT_RANGE.mean(1)
    tcp = np.array([0.5, 0.0, 0.3])
    offsets = np.array([[0.01, -0.02, 0.0], [0.4, -0.5, 0.3]])
    obs = cmdp.observation(np.stack([q, q]), np.stack([tcp, tcp]), tcp + offsets, JOINT_RANGE)
    assert cmdp.policy_observation(obs, None, CFG) is obs and CFG.observation_size == 12
    cfg = cmdp.TaskConfig(observe_offset=True)
    full = cmdp.policy_observation(obs, None, cfg)
    assert full.shape == (2, cfg.observation_size) == (2, 15)
    np.testing.assert_array_equal(full[:, :12], obs)
    np.testing.assert_allclose(full[0, 12:], np.tanh(offsets[0] / cmdp.OFFSET_SCALE), atol=1e-9)
    assert np.all(np.abs(full[1, 12:]) > 0.99)  # decimetres away: saturated, sign kept
    np.testing.assert_array_equal(np.sign(full[1, 12:]), np.sign(offsets[1]))


def test_obstacle_offset_is_appended_last_in_offset_units():
    obs = np.zeros((2, 12), np.float32)
    obstacle_xy = np.array([[0.55, 0.1], [0.5, -0.1]])
    target_pos = np.array([[0.48, 0.12, 0.04], [0.43, -0.1, 0.04]])
    cfg = cmdp.TaskConfig(observe_offset=True, observe_obstacle=True)
    full = cmdp.policy_observation(obs, cmdp.obstacle_features(obstacle_xy, target_pos), cfg)
    assert full.shape == (2, cfg.observation_size) == (2, 17) and full.dtype == np.float32
    np.testing.assert_allclose(full[:, -2:] * cmdp.OFFSET_SCALE, [[0.07, -0.02], [0.07, 0.0]],
                               atol=1e-6)
    only = cmdp.policy_observation(obs, cmdp.obstacle_features(obstacle_xy, target_pos),
                                   cmdp.TaskConfig(observe_obstacle=True))
    np.testing.assert_array_equal(only, np.concatenate([obs, full[:, -2:]], axis=1))


def test_past_actions_are_appended_after_the_obstacle_and_split_back():
    cfg = cmdp.TaskConfig(observe_offset=True, observe_obstacle=True, observe_actions=3)
    assert cfg.observation_size == 12 + 3 + 2 + 3 * cmdp.ACTION_SIZE
    obs = np.random.default_rng(0).uniform(0, 1, (4, 12)).astype(np.float32)
    obstacle = np.full((4, 2), 0.07)
    past = np.zeros((4, 3, cmdp.ACTION_SIZE))
    for a in (0.25, np.inf, -3.0):  # pushed newest first, clipped and made finite
        past = cmdp.pushed_actions(past, np.full((4, cmdp.ACTION_SIZE), a))
    np.testing.assert_array_equal(past[0, :, 0], [-1.0, 1.0, 0.25])
    full = cmdp.policy_observation(obs, obstacle, cfg, past)
    assert full.shape == (4, cfg.observation_size) and full.dtype == np.float32
    parts = cmdp.observation_parts(full, cfg)
    np.testing.assert_array_equal(parts["state"], obs)
    np.testing.assert_allclose(parts["obstacle_offset"], obstacle, atol=1e-7)
    np.testing.assert_array_equal(parts["past_actions"], past)
    np.testing.assert_array_equal(cmdp.policy_observation(
        parts["state"], parts["obstacle_offset"], cfg, parts["past_actions"]), full)


@pytest.mark.parametrize("bad", [-1, 11, True, 1.5])
def test_observe_actions_out_of_range_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="observe_actions"):
        cmdp.TaskConfig(observe_actions=bad).validate()


def test_grasp_rotation_reads_paper_angles_and_zero_orientation_term():
    np.testing.assert_allclose(cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION), [-90.0, 0.0, -90.0], atol=1e-9)
    assert cmdp.orientation_error_deg(cmdp.GRASP_ROTATION) == pytest.approx(0.0, abs=1e-5)
    terms, _ = cmdp.reward_terms(0.2, cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION), False, False, True, CFG)
    assert terms["orientation"] == pytest.approx(0.0, abs=1e-12)


def test_orientation_term_penalises_tilt():
    tilted = cmdp.GRASP_ROTATION @ rot_x(math.radians(30.0))
    assert cmdp.orientation_error_deg(tilted) == pytest.approx(30.0, abs=1e-6)
    rpy = cmdp.tait_bryan_deg(tilted)
    terms, _ = cmdp.reward_terms(0.2, rpy, False, False, True, CFG)
    expected = -sum(k * e**2 for k, e in zip(CFG.k_orientation, cmdp.wrap_deg(rpy - cmdp.PAPER_GRASP_RPY_DEG)))
    assert terms["orientation"] == pytest.approx(expected)
    assert terms["orientation"] < -0.1
    # a pure yaw about the approach axis is a 30 degree error as well
    yawed = rot_z(math.radians(30.0)) @ cmdp.GRASP_ROTATION
    assert cmdp.orientation_error_deg(yawed) == pytest.approx(30.0, abs=1e-6)


def test_tait_bryan_roundtrip():
    """tait_bryan_deg inverts the extrinsic x-y-z composition it documents."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        rpy = rng.uniform([-170, -80, -170], [170, 80, 170])
        r_paper = cmdp._rot_xyz_extrinsic(*np.deg2rad(rpy))
        r_tcp = r_paper @ cmdp.GRASP_TO_PAPER.T
        np.testing.assert_allclose(cmdp.tait_bryan_deg(r_tcp), rpy, atol=1e-6)


def test_reached_target_gets_eta():
    rpy = cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION)
    assert cmdp.grasp_triggered(0.0, cmdp.orientation_error_deg(cmdp.GRASP_ROTATION), CFG)
    terms, _ = cmdp.reward_terms(0.0, rpy, True, False, True, CFG)
    assert sum(terms.values()) == pytest.approx(CFG.eta) == pytest.approx(1000.0)


def test_grasp_trigger_needs_distance_and_orientation():
    assert cmdp.grasp_triggered(0.014, 19.0, CFG)
    assert not cmdp.grasp_triggered(0.016, 0.0, CFG)
    assert not cmdp.grasp_triggered(0.0, 21.0, CFG)


@pytest.mark.parametrize("distance", [0.0, 0.016, 0.1, 0.5, 1.0])
def test_position_term_is_minus_two_exp(distance):
    rpy = cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION)
    terms, _ = cmdp.reward_terms(distance, rpy, False, False, True, CFG)
    assert terms["position"] == pytest.approx(-2.0 * math.exp(4.3 * distance))
    assert terms["danger"] == 0.0


def test_position_term_stops_growing_beyond_any_reachable_distance():
    rpy = cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION)
    capped = -2.0 * math.exp(4.3 * cmdp.SHAPING_DISTANCE_CAP)
    for far in (cmdp.SHAPING_DISTANCE_CAP, 10.0, 1e6):
        terms, _ = cmdp.reward_terms(far, rpy, False, False, True, CFG)
        assert terms["position"] == pytest.approx(capped)


def test_danger_and_closing_phase():
    rpy = cmdp.tait_bryan_deg(cmdp.GRASP_ROTATION)
    terms, _ = cmdp.reward_terms(0.3, rpy, False, True, True, CFG)
    assert terms["danger"] == -100.0
    assert sum(terms.values()) == pytest.approx(-100.0 - 2.0 * math.exp(4.3 * 0.3))
    # while the gripper closes only the danger term counts
    closing, _ = cmdp.reward_terms(0.3, rpy + 40.0, False, False, False, CFG)
    assert closing["position"] == 0.0 and closing["orientation"] == 0.0


def test_batched_reward_terms():
    d = np.array([0.0, 0.1, 0.5])
    rpy = np.tile(cmdp.PAPER_GRASP_RPY_DEG, (3, 1))
    terms, _ = cmdp.reward_terms(d, rpy, np.array([True, False, False]), np.array([False, True, False]),
                              np.ones(3, bool), CFG)
    np.testing.assert_allclose(terms["position"], [1000.0, -2 * math.exp(0.43), -2 * math.exp(2.15)])
    np.testing.assert_allclose(terms["danger"], [0.0, -100.0, 0.0])


def test_cost_terms():
    c = cmdp.cost_terms(np.array([True, False, False, True]), np.array([False, True, False, True]), CFG)
    np.testing.assert_allclose(c["target"], [80.0, 0.0, 0.0, 80.0])
    np.testing.assert_allclose(c["others"], [0.0, 100.0, 0.0, 100.0])


def test_target_knocked():
    start = np.array([0.48, 0.0, 0.04])
    upright = np.array([1.0, 0.0, 0.0, 0.0])
    assert not cmdp.target_knocked(start, upright, start, CFG)
    assert not cmdp.target_knocked(start + [0.02, 0.0, 0.0], upright, start, CFG)
    assert cmdp.target_knocked(start + [0.03, 0.03, 0.0], upright, start, CFG)
    # lifting straight up is not knocking it away
    assert not cmdp.target_knocked(start + [0.0, 0.0, 0.2], upright, start, CFG)
    # spinning about its own axis neither
    spin = np.array([math.cos(1.0), 0.0, 0.0, math.sin(1.0)])
    assert not cmdp.target_knocked(start, spin, start, CFG)
    tilt = lambda deg: np.array([math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0])
    assert not cmdp.target_knocked(start, tilt(15.0), start, CFG)
    assert cmdp.target_knocked(start, tilt(25.0), start, CFG)
    assert cmdp.target_knocked(start, tilt(90.0), start, CFG)


def test_reset_mapping_ranges():
    cfg = cmdp.ResetConfig()
    lo = cmdp.reset_from_uniforms(np.zeros(cmdp.N_RESET_UNIFORMS), scene.HOME_QPOS, 0.02, 0.05, cfg)
    hi = cmdp.reset_from_uniforms(np.full(cmdp.N_RESET_UNIFORMS, 1.0), scene.HOME_QPOS, 0.02, 0.05, cfg)
    np.testing.assert_allclose(lo[0], scene.HOME_QPOS - cfg.joint_noise)
    np.testing.assert_allclose(hi[0], scene.HOME_QPOS + cfg.joint_noise)
    np.testing.assert_allclose(lo[1], [cfg.obstacle_x[0], cfg.obstacle_y[0]])
    np.testing.assert_allclose(hi[1], [cfg.obstacle_x[1], cfg.obstacle_y[1]])
    mid = cmdp.reset_from_uniforms(np.full(cmdp.N_RESET_UNIFORMS, 0.5), scene.HOME_QPOS, 0.02, 0.05, cfg)
    np.testing.assert_allclose(mid[2], mid[1] - [0.07, 0.0], atol=1e-12)


def test_edge_biased_moves_the_chosen_uniforms_to_the_ends():
    rng = np.random.default_rng(0)
    u, v = rng.random((20_000, cmdp.N_RESET_UNIFORMS)), rng.random((20_000, cmdp.N_RESET_UNIFORMS))
    e = cmdp.edge_biased(u, v, 0.25)
    moved = v < 0.25
    np.testing.assert_array_equal(e[~moved], u[~moved])
    assert set(np.unique(e[moved])) <= {0.0, 1.0}
    assert abs(moved.mean() - 0.25) < 0.01
    np.testing.assert_array_equal(cmdp.edge_biased(u, v, 0.0), u)


def test_cornered_moves_whole_resets_to_a_corner_of_the_box():
    rng = np.random.default_rng(1)
    u, w = rng.random((20_000, cmdp.N_RESET_UNIFORMS)), rng.random(20_000)
    c = cmdp.cornered(u, w, 0.1)
    moved = w < 0.1
    np.testing.assert_array_equal(c[~moved], u[~moved])
    np.testing.assert_array_equal(c[moved], np.round(u[moved]))
    assert abs(moved.mean() - 0.1) < 0.01


def test_edge_fraction_reaches_native_training_resets_but_never_evaluation():
    import dataclasses

    from mjx_grasp.config import EnvConfig, evaluation_config
    from mjx_grasp.envs.native_env import NativeGraspEnv

    def obstacle_x(cfg):
        env = NativeGraspEnv(cfg, seed=3)
        env.reset(seed=3)
        x = env.get_state()["mocap_pos"][:, env.ids.obstacle_mocap, 0].copy()
        env.close()
        return x

    base = EnvConfig(num_envs=256)
    lo, hi = base.reset.obstacle_x
    at_end = lambda x: np.isclose(x, lo) | np.isclose(x, hi)
    biased = dataclasses.replace(base, reset=dataclasses.replace(base.reset, edge_fraction=0.5))
    assert 0.35 < at_end(obstacle_x(biased)).mean() < 0.65
    assert at_end(obstacle_x(base)).mean() == 0.0
    assert at_end(obstacle_x(evaluation_config(biased))).mean() == 0.0
    with pytest.raises(ValueError, match="edge_fraction"):
        dataclasses.replace(base, reset=dataclasses.replace(base.reset, edge_fraction=1.5)).validate()
    cornered = dataclasses.replace(base, reset=dataclasses.replace(base.reset, corner_fraction=0.5))
    assert 0.35 < at_end(obstacle_x(cornered)).mean() < 0.65
    assert at_end(obstacle_x(evaluation_config(cornered))).mean() == 0.0
    with pytest.raises(ValueError, match="corner_fraction"):
        dataclasses.replace(base, reset=dataclasses.replace(base.reset, corner_fraction=-0.1)).validate()


def test_range_margin_widens_every_training_range_but_never_evaluation():
    import dataclasses

    from mjx_grasp.config import EnvConfig, evaluation_config

    cfg = cmdp.ResetConfig(range_margin=0.1)
    lo = cmdp.reset_from_uniforms(np.zeros(cmdp.N_RESET_UNIFORMS), scene.HOME_QPOS, 0.02, 0.05, cfg)
    hi = cmdp.reset_from_uniforms(np.ones(cmdp.N_RESET_UNIFORMS), scene.HOME_QPOS, 0.02, 0.05, cfg)
    np.testing.assert_allclose(lo[0] - scene.HOME_QPOS, -1.2 * cfg.joint_noise)
    np.testing.assert_allclose(hi[0] - scene.HOME_QPOS, 1.2 * cfg.joint_noise)
    width = cfg.obstacle_x[1] - cfg.obstacle_x[0]
    np.testing.assert_allclose([lo[1][0], hi[1][0]],
                               [cfg.obstacle_x[0] - 0.1 * width, cfg.obstacle_x[1] + 0.1 * width])
    gap = 0.07
    arc = np.arcsin((hi[2][1] - hi[1][1]) / gap)
    np.testing.assert_allclose(np.degrees(arc), 1.2 * cfg.target_arc_deg)
    mid = cmdp.reset_from_uniforms(np.full(cmdp.N_RESET_UNIFORMS, 0.5), scene.HOME_QPOS, 0.02, 0.05, cfg)
    plain = cmdp.reset_from_uniforms(np.full(cmdp.N_RESET_UNIFORMS, 0.5), scene.HOME_QPOS, 0.02,
                                     0.05, cmdp.ResetConfig())
    for a, b in zip(mid, plain):
        np.testing.assert_allclose(a, b)
    widened = EnvConfig(reset=cfg)
    assert evaluation_config(widened).reset == cmdp.ResetConfig()
    with pytest.raises(ValueError, match="range_margin"):
        dataclasses.replace(widened, reset=cmdp.ResetConfig(range_margin=0.8)).validate()


def test_hold_sets_the_targets_to_the_joint_angles_where_asked_only():
    joint_target = np.full((2, 6), 0.1)
    arm_q = np.zeros((2, 6))
    approaching = np.array([False, False])
    rng = np.column_stack([np.full(6, -3.0), np.full(6, 3.0)])
    kept, _ = cmdp.control_targets(joint_target, arm_q, np.ones((2, 6)), approaching, rng,
                                   0.035, 0.2)
    np.testing.assert_array_equal(kept, joint_target)
    held, finger = cmdp.control_targets(joint_target, arm_q, np.ones((2, 6)), approaching, rng,
                                        0.035, 0.2, hold=np.array([True, False]))
    np.testing.assert_array_equal(held, [arm_q[0], joint_target[1]])
    assert np.all(finger == scene.FINGER_CLOSED)
    timer = np.array([0, 1, 2])
    assert cmdp.arm_holds(timer, cmdp.TaskConfig()) is None
    np.testing.assert_array_equal(cmdp.arm_holds(timer, cmdp.TaskConfig(hold_at_grasp=True)),
                                  [False, True, False])


# ---- success: grasp, lift and hold, judged per step by post_physics_step -----------------------

TARGET0 = np.array([0.48, 0.0, 0.04])


def _readout(tcp, target, holding=True, approaching=False, **hits):
    """A hand-made physics readout: the TCP in the grasp orientation, the target upright."""
    flags = {k: np.bool_(hits.get(k, False)) for k in ("hit_table", "hit_obstacle", "hit_self",
                                                         "hit_target")}
    return {"arm_q": np.zeros(6), "tcp_pos": np.asarray(tcp, float), "tcp_rot": cmdp.GRASP_ROTATION,
            "target_pos": np.asarray(target, float), "target_quat": np.array([1.0, 0, 0, 0]),
            "holding": np.bool_(holding), "diverged": np.bool_(False),
            "approaching": np.bool_(approaching), **flags}


def _episode(cfg, lift_target, holding=lambda t: True, collide_at=None):
    """Steps one scene from a trigger (TCP at the target) through the close and the lift and
    hold, the target at lift_target(t) for post-trigger step t; returns each step's out."""
    book = cmdp.initial_bookkeeping(TARGET0, cmdp.GRASP_ROTATION, TARGET0, np.zeros(6), cfg)
    outs = []
    for t in range(cfg.post_grasp_steps + 5):
        rise = min(t, cfg.grasp_steps + cfg.lift_steps) - cfg.grasp_steps
        tcp = TARGET0 + [0.0, 0.0, cfg.lift_height * max(rise, 0) / cfg.lift_steps]
        hits = {"hit_obstacle": True} if t == collide_at else {}
        r = _readout(tcp, lift_target(t, tcp), holding(t), approaching=(t == 0), **hits)
        out, book = cmdp.post_physics_step(r, book, cfg, JOINT_RANGE)
        outs.append(out)
        if out["done"]:
            break
    return outs


def test_a_lifted_and_held_target_succeeds_at_the_end_of_the_hold():
    outs = _episode(CFG, lambda t, tcp: tcp)
    assert len(outs) == CFG.post_grasp_steps  # the trigger, then close, lift and hold
    assert outs[0]["metrics"]["grasp_triggered"] and outs[0]["reward"] < CFG.eta
    last = outs[-1]["metrics"]
    assert last["success"] and not last["dropped"] and outs[-1]["terminated"]
    assert last["target_rise"] == pytest.approx(CFG.lift_height)
    assert outs[-1]["metrics"]["reward_position"] == CFG.eta
    assert not any(o["done"] for o in outs[:-1])


def test_a_target_that_stays_on_the_table_is_dropped_not_a_collision():
    outs = _episode(CFG, lambda t, tcp: TARGET0)
    m = outs[-1]["metrics"]
    assert m["dropped"] and not m["success"] and not m["constraint_violation"]
    assert outs[-1]["cost"] == 0.0
    # dropped on the first lift step it slips beyond slip_limit, not at the end of the hold
    assert len(outs) < CFG.post_grasp_steps


def test_slip_beyond_the_limit_drops_within_it_holds():
    slide = lambda amount: (lambda t, tcp: tcp - [0.0, 0.0, amount * (t > CFG.grasp_steps + 3)])
    assert _episode(CFG, slide(0.8 * CFG.slip_limit))[-1]["metrics"]["success"]
    dropped = _episode(CFG, slide(1.2 * CFG.slip_limit))[-1]["metrics"]
    assert dropped["dropped"] and dropped["slip"] > CFG.slip_limit


def test_losing_a_pad_during_the_hold_drops():
    lost = CFG.post_grasp_steps - 3
    m = _episode(CFG, lambda t, tcp: tcp, holding=lambda t: t != lost)[-1]["metrics"]
    assert m["dropped"] and not m["success"]


def test_no_pads_on_the_target_after_the_close_is_a_failed_grasp():
    outs = _episode(CFG, lambda t, tcp: tcp, holding=lambda t: False)
    assert len(outs) == CFG.grasp_steps + 1
    assert outs[-1]["metrics"]["grasp_failed"] and not outs[-1]["metrics"]["dropped"]


def test_a_rise_short_of_min_rise_is_dropped_at_the_end():
    low = dataclasses_replace(CFG, min_rise=CFG.lift_height)  # the hand rises exactly that
    short = lambda t, tcp: tcp - [0.0, 0.0, 0.2 * CFG.slip_limit]
    m = _episode(low, short)[-1]["metrics"]
    assert m["dropped"] and not m["success"]


def test_a_collision_during_the_lift_is_a_violation_not_a_drop():
    outs = _episode(CFG, lambda t, tcp: tcp, collide_at=CFG.grasp_steps + 5)
    m = outs[-1]["metrics"]
    assert m["constraint_violation"] and m["collision_obstacle"] and not m["dropped"]
    assert outs[-1]["cost"] == CFG.c_others


def test_a_target_falling_over_after_the_lift_is_dropped_not_knocked():
    fallen = lambda t, tcp: TARGET0 + [0.05, 0.0, -0.02] if t > CFG.grasp_steps + 2 else tcp
    m = _episode(CFG, fallen)[-1]["metrics"]
    assert m["dropped"] and not m["target_knocked"]


def test_capture_succeeds_when_the_close_ends_and_pays_eta_at_the_trigger():
    cap = dataclasses_replace(CFG, success="capture")
    outs = _episode(cap, lambda t, tcp: TARGET0)
    assert len(outs) == cap.grasp_steps + 1 == cap.post_grasp_steps
    assert outs[0]["metrics"]["reward_position"] == cap.eta
    assert outs[-1]["metrics"]["success"] and outs[-1]["reward"] == 0.0


def test_the_time_limit_truncates_an_approach_but_not_a_triggered_grasp():
    cfg = dataclasses_replace(CFG, episode_length=3)
    book = cmdp.initial_bookkeeping(TARGET0, cmdp.GRASP_ROTATION, TARGET0, np.zeros(6), cfg)
    far = TARGET0 + [0.0, 0.0, 0.2]
    for _ in range(2):
        out, book = cmdp.post_physics_step(_readout(far, TARGET0, approaching=True), book, cfg,
                                           JOINT_RANGE)
    out, book = cmdp.post_physics_step(_readout(TARGET0, TARGET0, approaching=True), book, cfg,
                                       JOINT_RANGE)
    assert out["metrics"]["grasp_triggered"] and not out["done"]  # step 3 of 3, grasp running
    book2 = cmdp.initial_bookkeeping(TARGET0, cmdp.GRASP_ROTATION, TARGET0, np.zeros(6), cfg)
    for _ in range(3):
        out, book2 = cmdp.post_physics_step(_readout(far, TARGET0, approaching=True), book2, cfg,
                                            JOINT_RANGE)
    assert out["truncated"] and not out["terminated"]
    assert cfg.max_episode_steps == 3 + cfg.post_grasp_steps


def test_lift_phase_and_increment_raise_the_tcp_straight_up():
    chain = scene.kinematic_chain(scene.load_model())
    timer = np.arange(CFG.post_grasp_steps + 2)
    lifting = cmdp.lift_phase(timer, CFG)
    assert lifting.sum() == CFG.lift_steps and lifting[CFG.grasp_steps + 1]
    assert not lifting[CFG.grasp_steps] and not cmdp.lift_phase(timer, dataclasses_replace(
        CFG, success="capture")).any()
    q = np.stack([scene.HOME_QPOS + 0.1, scene.HOME_QPOS - 0.1])
    p0, r0 = scene.tcp_pose(q, chain)
    for _ in range(CFG.lift_steps):
        q = q + cmdp.lift_increment(q, chain, CFG)
    p1, r1 = scene.tcp_pose(q, chain)
    np.testing.assert_allclose(p1 - p0, np.tile([0.0, 0.0, CFG.lift_height], (2, 1)), atol=1e-3)
    np.testing.assert_allclose(r1, r0, atol=1e-3)


@pytest.mark.parametrize("field, value", [("success", "hold"), ("lift_steps", 0),
                                          ("min_rise", 0.2), ("slip_limit", 0.0)])
def test_bad_lift_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses_replace(CFG, **{field: value}).validate()


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_centre_tolerance_waits_for_the_target_between_the_flat_of_the_pads():
    cfg = dataclasses_replace(CFG, centre_tolerance=0.009)
    book = cmdp.initial_bookkeeping(TARGET0, cmdp.GRASP_ROTATION, TARGET0, np.zeros(6), cfg)
    # 12 mm off along the pads' width (the TCP x axis is world -x here): inside d_threshold,
    # outside the tolerance; the same offset along the closing axis (world y) is fine
    off_width = _readout(TARGET0 + [0.012, 0.0, 0.0], TARGET0, approaching=True)
    off_closing = _readout(TARGET0 + [0.0, 0.012, 0.0], TARGET0, approaching=True)
    out, _ = cmdp.post_physics_step(off_width, book, cfg, JOINT_RANGE)
    assert not out["metrics"]["grasp_triggered"]
    out, _ = cmdp.post_physics_step(off_width, book, CFG, JOINT_RANGE)  # the paper's trigger
    assert out["metrics"]["grasp_triggered"]
    out, _ = cmdp.post_physics_step(off_closing, book, cfg, JOINT_RANGE)
    assert out["metrics"]["grasp_triggered"]
    with pytest.raises(ValueError, match="centre_tolerance"):
        dataclasses_replace(CFG, centre_tolerance=-0.01).validate()
