"""Grasp, lift and hold on the native backend: the scripted controller holds the target, an
off-centre close or an opened gripper drops it, and the model's grip contacts are the ones
docs/model.md states."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mjx_grasp import scene
from mjx_grasp.evaluate import evaluation, scripted
from mjx_grasp import task as cmdp
from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv

ROOT = Path(__file__).resolve().parent.parent


def scripted_run(uniforms=None, n=16, cfg=scripted.ScriptedConfig(), seed=2):
    env = NativeGraspEnv(EnvConfig(num_envs=n if uniforms is None else len(uniforms)), seed=seed,
                         nthread=1)
    res = evaluation.evaluate_native(env, scripted.native_policy(env, cfg), seed=seed,
                                     uniforms=uniforms)
    env.close()
    return res


def test_the_scripted_grasp_lifts_and_holds_on_held_out_and_boundary_resets():
    for u in (None, evaluation.boundary_uniforms(2, seed=3)):
        res = scripted_run(u)
        s = evaluation.summarize(res)
        assert s["success_rate"] == 1.0 and s["collision_rate"] == 0.0, s
        assert np.all(res["max_rise"] >= cmdp.TaskConfig().min_rise)


def test_an_off_centre_close_drops_the_target():
    # 14 mm off the axis along the pads' width, away from the obstacle: the grasp triggers
    # (d < 15 mm) but the cylinder sits beyond the flat of the faces and is squeezed out
    res = scripted_run(cfg=scripted.ScriptedConfig(aim_offset=(-0.014, 0.0, 0.0)))
    s = evaluation.summarize(res)
    assert s["success_rate"] == 0.0 and s["collision_rate"] == 0.0
    assert s["dropped_rate"] >= 0.75, s


def test_an_opened_gripper_during_the_hold_drops_the_target():
    cfg = EnvConfig(num_envs=4)
    env = NativeGraspEnv(cfg, seed=4, nthread=1)
    obs = env.reset(seed=4)
    policy = scripted.native_policy(env)
    task = cfg.task
    in_hold = task.grasp_steps + task.lift_steps + 3
    for _ in range(task.max_episode_steps):
        obs, *_ = env.step(policy(obs))
        if np.any(env.grasp_timer == in_hold):
            break
    k = int(np.flatnonzero(env.grasp_timer == in_hold)[0])
    st = env.get_state()
    qpos = st["qpos"][k].copy()
    qpos[env.ids.finger_qpos] = scene.FINGER_OPEN
    ctrl = st["ctrl"][k].copy()
    env.set_state(qpos[None], qvel=st["qvel"][k][None], ctrl=ctrl[None],
                  mocap_pos=st["mocap_pos"][k][None], joint_target=st["joint_target"][k][None],
                  ids=[k], target_start=st["target_start"][k][None], step=st["step"][k],
                  grasp_timer=in_hold, grip_offset=st["grip_offset"][k][None])
    for _ in range(3):
        _, _, cost, terminated, _, info = env.step(np.zeros((4, 6)))
        if terminated[k]:
            break
    m = {key: v[k] for key, v in info["metrics"].items()}
    assert terminated[k] and m["dropped"] and not m["success"] and cost[k] == 0.0, m


def _stated_contact_classes() -> dict:
    """docs/model.md's contact-parameter table: class -> (condim, friction, solref, solimp)."""
    text = (ROOT / "docs" / "model.md").read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and re.fullmatch(r"`\w+`|main default", cells[1]):
            nums = lambda c: [float(x) for x in re.split(r"[ ,]+", c) if x]
            rows[cells[1].strip("`")] = (int(cells[2]), nums(cells[3]), nums(cells[4]), nums(cells[5]))
    return rows


def test_every_pair_has_the_contact_parameters_docs_model_states():
    stated = _stated_contact_classes()
    assert set(stated) == {"grip", "target_world", "main default"}
    m = scene.load_model()
    pads = {m.geom(n).id for n in scene.PADS}
    target, world = m.geom("target").id, {m.geom("table").id, m.geom("obstacle").id}
    counts = dict.fromkeys(stated, 0)
    for p in range(m.npair):
        pair = {int(m.pair_geom1[p]), int(m.pair_geom2[p])}
        if target in pair and pair & pads:
            cls = "grip"
        elif target in pair and pair & world:
            cls = "target_world"
        else:
            cls = "main default"
        counts[cls] += 1
        condim, friction, solref, solimp = stated[cls]
        assert m.pair_dim[p] == condim, (p, cls)
        np.testing.assert_allclose(m.pair_friction[p], friction, err_msg=cls)
        np.testing.assert_allclose(m.pair_solref[p], solref, err_msg=cls)
        np.testing.assert_allclose(m.pair_solimp[p][:3], solimp, err_msg=cls)
    assert counts["grip"] == len(scene.PADS) and counts["target_world"] == 2
