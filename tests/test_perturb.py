"""Perturbations for the robustness evaluation (mjx_grasp.evaluate.perturb, experiments/robustness.py)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp import scene
from mjx_grasp.evaluate import evaluation, perturb
from mjx_grasp import task as cmdp
from mjx_grasp.config import EnvConfig, env_config_from_dict, evaluation_config
from mjx_grasp.envs.native_env import NativeGraspEnv
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

ROOT = Path(__file__).resolve().parent.parent
POLICY = ROOT / "policies" / "dwl_ppo.npz"
sys.path.insert(0, str(ROOT / "experiments"))


def uniforms(n, seed=30000):
    return np.random.default_rng(seed).random((n, cmdp.N_RESET_UNIFORMS))


@pytest.fixture(scope="module")
def policy():
    return NumpyPolicy.load(POLICY)


class ZeroPolicy:
    """Zero actions, recording what it saw (no normaliser unless obs_std is given)."""

    def __init__(self, obs_std=None):
        if obs_std is not None:
            self.obs_std = np.asarray(obs_std)
        self.seen = []

    def __call__(self, obs):
        self.seen.append(np.array(obs, np.float64))
        return np.zeros((len(obs), 6))


def test_target_offset_is_read_from_the_noisy_observation():
    import dataclasses

    seen = ZeroPolicy()
    cfg = EnvConfig(num_envs=8)
    cfg = dataclasses.replace(cfg, task=dataclasses.replace(cfg.task, observe_offset=True))
    perturb.evaluate(seen, cfg, perturb.Perturbation("obs_noise_target", 0.05), uniforms(8))
    obs = np.concatenate(seen.seen)
    assert obs.shape[1] == 15
    np.testing.assert_allclose(obs, cmdp.policy_observation(obs[:, :12], None, cfg.task),
                               atol=1e-6)


def test_noise_has_the_set_scale_on_its_part_only():
    """The std is the magnitude itself in the observation's units, on every entry of its part."""
    for family, cols in perturb.NOISE_COLUMNS.items():
        for magnitude in (0.01, 0.05):
            clean, noisy = ZeroPolicy(), ZeroPolicy()
            cfg = EnvConfig(num_envs=8)
            perturb.evaluate(clean, cfg, perturb.NOMINAL, uniforms(8))
            perturb.evaluate(noisy, cfg, perturb.Perturbation(family, magnitude), uniforms(8))
            diff = np.stack(noisy.seen) - np.stack(clean.seen)  # zero actions: same states
            other = np.ones(12, bool)
            other[cols] = False
            assert np.all(diff[..., other] == 0.0)
            part = diff[..., cols].reshape(-1, diff[..., cols].shape[-1])
            np.testing.assert_allclose(part.std(axis=0), magnitude, rtol=0.1)
            np.testing.assert_allclose(part.mean(axis=0), 0.0, atol=0.1 * magnitude)


def test_noise_does_not_depend_on_the_policy_normaliser():
    p = perturb.Perturbation("obs_noise_target", 0.02)
    seen = []
    for obs_std in (None, np.full(12, 1e-3), np.linspace(0.01, 0.12, 12)):
        policy = ZeroPolicy(obs_std)
        perturb.evaluate(policy, EnvConfig(num_envs=4), p, uniforms(4), seed=7)
        seen.append(np.stack(policy.seen))
    assert all(np.array_equal(seen[0], s) for s in seen[1:])


def test_noise_units_follow_the_observation_scaling():
    model = scene.load_model()
    ids = scene.scene_ids(model)
    units = perturb.noise_units(model)
    np.testing.assert_allclose(units[:6], ids.arm_range[:, 1] - ids.arm_range[:, 0])
    np.testing.assert_allclose(units[9:], [1.2, 1.2, 0.8])
    # one unit of magnitude per entry is a change of 1 in Eq. 1 (inside the clipping range)
    q = ids.arm_range.mean(axis=1)
    tcp, target = np.array([0.5, 0.0, 0.3]), np.array([0.55, 0.05, 0.05])
    base = cmdp.observation(q, tcp, target, ids.arm_range)
    moved = cmdp.observation(q + 0.01 * units[:6], tcp, target + 0.01 * units[9:], ids.arm_range)
    np.testing.assert_allclose((moved - base)[perturb.NOISE_COLUMNS["obs_noise_joints"]], 0.01)
    np.testing.assert_allclose((moved - base)[perturb.NOISE_COLUMNS["obs_noise_target"]], 0.01)


def test_noise_draws_are_the_same_for_every_policy():
    p = perturb.Perturbation("obs_noise_target", 0.01)
    a = perturb.noise_generator(30000, p).standard_normal(5)
    b = perturb.noise_generator(30000, p).standard_normal(5)
    other = perturb.Perturbation("obs_noise_target", 0.02)
    c = perturb.noise_generator(30000, other).standard_normal(5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_delay_line():
    delay = perturb.ActionDelay(2, (1, 6))
    out = [delay.push(np.full((1, 6), t + 1.0))[0, 0] for t in range(5)]
    assert out == [0.0, 0.0, 1.0, 2.0, 3.0]


@pytest.mark.parametrize("k", [1, 3])
def test_latency_applies_the_action_of_k_steps_before(k, monkeypatch):
    applied = []
    step = perturb.PerturbedGraspEnv.step

    def recording_step(self, actions):
        applied.append(np.array(actions))
        return step(self, actions)

    monkeypatch.setattr(perturb.PerturbedGraspEnv, "step", recording_step)
    outputs = []

    class CountingPolicy(ZeroPolicy):
        def __call__(self, obs):
            a = np.full((len(obs), 6), 0.01 * (len(outputs) + 1))
            outputs.append(a)
            return a

    perturb.evaluate(CountingPolicy(), EnvConfig(num_envs=2),
                     perturb.Perturbation("latency", k), uniforms(2))
    applied, outputs = np.stack(applied), np.stack(outputs)
    assert np.all(applied[:k] == 0.0)
    assert np.array_equal(applied[k:], outputs[:-k])


def test_a_policy_observing_its_actions_sees_the_commanded_ones_under_latency():
    import dataclasses

    cfg = EnvConfig(num_envs=2)
    cfg = dataclasses.replace(cfg, task=dataclasses.replace(cfg.task, observe_actions=3))
    outputs, seen = [], []

    def counting(obs):
        seen.append(cmdp.observation_parts(np.asarray(obs), cfg.task)["past_actions"][:, :, 0])
        outputs.append(0.01 * (len(outputs) + 1))
        return np.full((len(obs), 6), outputs[-1])

    perturb.evaluate(counting, cfg, perturb.Perturbation("obs_noise_target", 0.05), uniforms(2))  # noise and past actions together
    np.testing.assert_allclose(seen[4], np.broadcast_to(outputs[1:4][::-1], (2, 3)), atol=1e-7)
    start = len(seen)
    perturb.evaluate(counting, cfg, perturb.Perturbation("latency", 2), uniforms(2))
    t = start + 4  # the fifth step: its last three outputs, not the three the env applied
    np.testing.assert_allclose(seen[t], np.broadcast_to(outputs[t - 3:t][::-1], (2, 3)), atol=1e-7)
    np.testing.assert_array_equal(seen[start], 0.0)


def one_step_motion(p: perturb.Perturbation) -> np.ndarray:
    env = perturb.make_env(EnvConfig(num_envs=1), p)
    env.reset(uniforms=np.full((1, cmdp.N_RESET_UNIFORMS), 0.5))
    q0 = env.get_state()["qpos"][0, env.ids.arm_qpos]
    env.step(np.ones((1, 6)))
    return env.get_state()["qpos"][0, env.ids.arm_qpos] - q0


def test_servo_gain_changes_the_response_to_the_same_action():
    nominal = np.abs(one_step_motion(perturb.NOMINAL))
    low = np.abs(one_step_motion(perturb.Perturbation("servo_gain", 0.5)))
    high = np.abs(one_step_motion(perturb.Perturbation("servo_gain", 1.5)))
    assert np.all(low < nominal) and np.all(high > nominal)
    env = perturb.make_env(EnvConfig(num_envs=1), perturb.Perturbation("servo_gain", 0.5))
    model = env.batch.get_model(0)
    ref = scene.load_model()
    arm = scene.scene_ids(ref).arm_actuators
    np.testing.assert_allclose(model.actuator_gainprm[arm, 0], 0.5 * ref.actuator_gainprm[arm, 0])
    np.testing.assert_allclose(model.actuator_biasprm[arm, 1], 0.5 * ref.actuator_biasprm[arm, 1])
    np.testing.assert_array_equal(model.actuator_biasprm[arm, 2], ref.actuator_biasprm[arm, 2])
    fingers = scene.scene_ids(ref).finger_actuators
    np.testing.assert_array_equal(model.actuator_gainprm[fingers], ref.actuator_gainprm[fingers])


def test_model_edits_land_in_the_batch():
    ref = scene.load_model()
    ids = scene.scene_ids(ref)

    def get(family, m):
        env = perturb.make_env(EnvConfig(num_envs=1), perturb.Perturbation(family, m))
        return env.batch.get_model(0)

    target = ref.body("target").id
    m = get("target_mass", 4.0)
    assert m.body_mass[target] == pytest.approx(4 * ref.body_mass[target])
    np.testing.assert_allclose(m.body_inertia[target], 4 * ref.body_inertia[target])
    m = get("joint_damping", 1.5)
    np.testing.assert_allclose(m.dof_damping[ids.arm_dof], 1.5 * ref.dof_damping[ids.arm_dof])
    np.testing.assert_array_equal(m.dof_damping[ids.target_dof:], ref.dof_damping[ids.target_dof:])
    m = get("friction", 0.5)
    pads = {ref.geom(n).id for n in scene.PADS}
    for p in range(ref.npair):
        pair = {ref.pair_geom1[p], ref.pair_geom2[p]}
        scale = 0.5 if ref.geom("target").id in pair and pair & pads else 1.0
        np.testing.assert_allclose(m.pair_friction[p], scale * ref.pair_friction[p])
    g = ref.geom("target").id
    m = get("target_radius", 0.004)
    assert m.geom_size[g, 0] == pytest.approx(ref.geom_size[g, 0] + 0.004)
    assert m.geom_rbound[g] > ref.geom_rbound[g]


@pytest.mark.parametrize("delta", [-0.004, 0.004])
def test_radius_edit_resets_the_target_touching_the_obstacle(delta):
    env = perturb.make_env(EnvConfig(num_envs=4), perturb.Perturbation("target_radius", delta))
    env.reset(uniforms=uniforms(4))
    i = env.ids
    assert i.target_radius == pytest.approx(0.02 + delta)
    start = env.get_state()
    gap = np.linalg.norm(start["qpos"][:, i.target_qpos:i.target_qpos + 2]
                         - start["mocap_pos"][:, i.obstacle_mocap, :2], axis=1)
    np.testing.assert_allclose(gap, i.target_radius + i.obstacle_radius, atol=1e-12)
    for _ in range(10):
        env.step(np.zeros((4, 6)))
    moved = env.get_state()["qpos"][:, i.target_qpos:i.target_qpos + 2] - \
        start["qpos"][:, i.target_qpos:i.target_qpos + 2]
    assert np.abs(moved).max() < 5e-4  # touching, not pushed out of an overlap


@pytest.mark.parametrize("standoff", [0.002, 0.01])
def test_standoff_moves_the_target_away_from_the_obstacle(standoff):
    n = 8
    near = perturb.make_env(EnvConfig(num_envs=n))
    far = perturb.make_env(EnvConfig(num_envs=n), perturb.Perturbation("standoff", standoff))
    near.reset(uniforms=uniforms(n))
    far.reset(uniforms=uniforms(n))
    i = far.ids
    gap = lambda e: np.linalg.norm(e.get_state()["qpos"][:, i.target_qpos:i.target_qpos + 2]
                                   - e.get_state()["mocap_pos"][:, i.obstacle_mocap, :2], axis=1)
    np.testing.assert_allclose(gap(far) - gap(near), standoff, atol=1e-12)
    np.testing.assert_allclose(far.get_state()["target_start"][:, :2],
                               far.get_state()["qpos"][:, i.target_qpos:i.target_qpos + 2])


@pytest.mark.parametrize("beyond", [0.01, 0.05])
def test_beyond_box_resets_on_the_outline_of_the_grown_box(beyond):
    n = 64
    cfg = EnvConfig(num_envs=n)
    p = perturb.Perturbation("beyond_box", beyond)
    env = perturb.make_env(cfg, p)
    env.reset(uniforms=perturb.reset_uniforms(p, uniforms(n), cfg.reset))
    xy = env.get_state()["mocap_pos"][:, env.ids.obstacle_mocap, :2]
    np.testing.assert_allclose(perturb.box_distance(xy, cfg.reset), beyond, atol=1e-12)
    assert len(np.unique(np.round(xy, 6), axis=0)) == n


def assert_same(a: dict, b: dict):
    for k in b:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_nominal_and_zero_magnitudes_are_bit_identical_to_evaluate_native(policy):
    n = 16
    cfg = evaluation_config(env_config_from_dict(policy.config["env_config"]), n)
    u = uniforms(n)
    ref = evaluation.evaluate_native(NativeGraspEnv(cfg, seed=5), policy, seed=5, uniforms=u)
    cases = [perturb.NOMINAL] + [perturb.Perturbation(f, perturb.IDENTITY[fam.kind])
                                 for f, fam in perturb.FAMILIES.items()]
    for p in cases:
        assert_same(perturb.evaluate(policy, cfg, p, u, seed=5), ref)
    # the edited-model path itself (an MjSpec compiled without edits, set into the batch)
    model = perturb.perturbed_spec(perturb.NOMINAL).compile()
    env = perturb.PerturbedGraspEnv(cfg, seed=5, model=model)
    assert_same(evaluation.evaluate_native(env, policy, seed=5, uniforms=u), ref)


# ---- the command line ---------------------------------------------------------------------------

def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "experiments" / "robustness.py"), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.mark.parametrize("args", [
    ["--episodes", "0"],
    ["--families", "latency,wind"],
    ["--seed", "-1"],
    ["--compare", "nope.npz"],
    ["--update"],  # no report to update
])
def test_cli_refuses_bad_input(args, tmp_path):
    out = tmp_path / "r.json"
    proc = run_cli(str(POLICY), *args, "--out-json", str(out), "--figures", str(tmp_path))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("robustness.py: error:")
    assert not out.exists() and not list(tmp_path.glob("*.png"))


def test_cli_refuses_a_broken_policy_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    proc = run_cli(str(bad), "--out-json", str(tmp_path / "r.json"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "bad.npz" in proc.stderr


CLI_SCRIPT = """
import sys
sys.path.insert(0, {exp!r})
import robustness
robustness.start_provenance = lambda: None
robustness.finish_provenance = lambda child: {{}}
robustness.main([{policy!r}, "--compare", {policy2!r}, "--episodes", "4", "--families",
                 "latency", "target_mass", "--out-json", {out!r}, "--figures", {fig!r}])
assert "jax" not in sys.modules, "the robustness evaluation imported JAX"
"""


def test_cli_writes_json_and_figures_without_jax(tmp_path):
    other = tmp_path / "other.npz"
    other.write_bytes(POLICY.read_bytes())
    out = tmp_path / "r.json"
    code = CLI_SCRIPT.format(exp=str(ROOT / "experiments"), policy=str(POLICY),
                             policy2=str(other), out=str(out), fig=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["seed"] == 30000 and report["episodes"] == 4
    assert set(report["families"]) == {"latency", "target_mass"}
    rows = report["families"]["latency"]["results"]
    assert [r["magnitude"] for r in rows["dwl_ppo"]] == [1, 2, 3]
    for key in ("success_rate", "dropped_rate", "collision_rate"):
        assert all(0.0 <= r[key] <= 1.0 for r in rows["other"])
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
    assert strip(rows["dwl_ppo"]) == strip(rows["other"])  # same policy, same scenes
    assert (tmp_path / "robustness_dwl_ppo_latency.png").stat().st_size > 10_000
    assert (tmp_path / "robustness_dwl_ppo_target_mass.png").is_file()


UPDATE_SCRIPT = """
import sys
sys.path.insert(0, {exp!r})
import robustness
robustness.start_provenance = lambda: None
robustness.finish_provenance = lambda child: {{"run": {tag!r}}}
robustness.main({argv!r})
"""


def run_main(tmp_path, tag, *args):
    argv = [str(POLICY), "--episodes", "3", "--out-json", str(tmp_path / "r.json"),
            "--figures", str(tmp_path), *args]
    code = UPDATE_SCRIPT.format(exp=str(ROOT / "experiments"), tag=tag, argv=argv)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=900)


def test_cli_update_replaces_only_the_families_run(tmp_path):
    out = tmp_path / "r.json"
    proc = run_main(tmp_path, "first", "--families", "latency", "obs_noise_target")
    assert proc.returncode == 0, proc.stderr[-2000:]
    first = json.loads(out.read_text())
    assert "noise_reference" not in first
    assert first["noise_units"]["target_m_per_unit_magnitude"] == pytest.approx([1.2, 1.2, 0.8])
    # another seed: refused, nothing touched
    proc = run_main(tmp_path, "bad", "--update", "--seed", "1", "--families", "obs_noise_target")
    assert proc.returncode == 2 and "seed" in proc.stderr.strip().splitlines()[-1]
    assert json.loads(out.read_text()) == first
    proc = run_main(tmp_path, "second", "--update", "--families", "obs_noise_target",
                    "obs_noise_joints")
    assert proc.returncode == 0, proc.stderr[-2000:]
    merged = json.loads(out.read_text())
    assert list(merged["families"]) == ["obs_noise_joints", "obs_noise_target", "latency"]
    assert merged["families"]["latency"] == first["families"]["latency"]
    assert merged["nominal"] == first["nominal"]
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
    assert strip(merged["families"]["obs_noise_target"]["results"]["dwl_ppo"]) == \
        strip(first["families"]["obs_noise_target"]["results"]["dwl_ppo"])  # same draws
    assert merged["command"] == first["command"] and merged["provenance"] == {"run": "first"}
    assert [u["families"] for u in merged["updates"]] == [["obs_noise_target",
                                                           "obs_noise_joints"]]
    assert merged["updates"][0]["provenance"] == {"run": "second"}
    assert len(merged["figures"]) == 3 and len(set(merged["figures"])) == 3
    assert (tmp_path / "robustness_dwl_ppo_obs_noise_joints.png").is_file()


def test_first_below_finds_the_nearest_failing_magnitude_on_each_side():
    import importlib
    sys.path.insert(0, str(ROOT / "experiments"))
    robustness = importlib.import_module("robustness")
    rows = lambda rates: [{"magnitude": m, "success_rate": r} for m, r in rates]
    report = {"policies": {"a": "a.npz", "b": "b.npz"}, "families": {
        "servo_gain": {"identity": 1.0, "magnitudes": [0.5, 0.75, 1.25, 1.5], "results": {
            "a": rows([(0.5, 0.3), (0.75, 0.85), (1.25, 0.99), (1.5, 0.95)]),
            "b": rows([(0.5, 0.95), (0.75, 0.97), (1.25, 0.92), (1.5, 0.5)])}},
        "latency": {"identity": 0, "magnitudes": [1, 2, 3], "results": {
            "a": rows([(1, 0.8), (2, 0.1), (3, 0.0)]), "b": rows([(1, 0.96), (2, 0.93), (3, 0.2)])}},
    }}
    got = robustness.first_below(report)
    assert got["servo_gain"] == {"a": {"down": 0.75, "up": None}, "b": {"down": None, "up": 1.5}}
    assert got["latency"] == {"a": {"up": 1}, "b": {"up": 3}}
    table = robustness.first_below_table(report)
    assert "| servo_gain | up | none (to x1.5) | x1.5 |" in table


def test_target_bias_offsets_the_observed_target_xy_by_one_error_per_episode():
    cfg = EnvConfig(num_envs=64)
    seen = {}

    def recording(key):
        def policy(obs):
            seen.setdefault(key, []).append(np.array(obs))
            return np.zeros((len(obs), 6))
        return policy

    u = uniforms(64)
    perturb.evaluate(recording("nominal"), cfg, perturb.NOMINAL, u, seed=3)
    perturb.evaluate(recording("bias"), cfg, perturb.Perturbation("target_bias", 0.005), u,
                     seed=3)
    steps = min(len(seen["nominal"]), len(seen["bias"]), 5)
    diff = np.stack(seen["bias"][:steps]) - np.stack(seen["nominal"][:steps])  # (T, N, D)
    box = (cmdp.WORKSPACE_HIGH - cmdp.WORKSPACE_LOW)[:2]
    err = diff[:, :, 9:11] * box  # metres
    np.testing.assert_allclose(err, np.broadcast_to(err[0], err.shape), atol=1e-6)  # per episode
    assert 0.003 < err[0].std() < 0.007
    np.testing.assert_allclose(np.delete(diff, [9, 10], axis=-1), 0.0, atol=1e-6)
