"""Evaluate a trained policy over N episodes, in MJX and/or in plain MuJoCo without JAX.

    python experiments/evaluate.py policies/dwl_ppo.npz --episodes 1000 --backend native
    python experiments/evaluate.py runs/dwl_ppo_s0 --backend both --episodes 256

POLICY is a policy.npz (experiments/export.py) or a run directory (its policy.npz, or else its
latest checkpoint). The native backend runs the NumPy policy on mujoco.batch and never imports
JAX. Reports success rate, mean episode cost, collision rate by kind and steps to success as
JSON and text, plots position and orientation error over one successful episode (paper Fig. 5)
and, where an offscreen GL context exists, saves frames of that grasp (--frames, Fig. 6) and a
video of the first few evaluation episodes (--video: MP4 with the `video` extra, else GIF).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if {"--video", "--frames", "--gif"} & set(sys.argv):
    os.environ.setdefault("MUJOCO_GL", "egl")  # read once, when mujoco is first imported

import numpy as np  # noqa: E402

from mjx_grasp.evaluate import evaluation, plots  # noqa: E402
from mjx_grasp.config import (BACKENDS, IMPLS, EnvConfig)
from mjx_grasp.errors import CheckpointError  # noqa: E402
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy, PolicyFileError  # noqa: E402


def resolve_policy(path: Path) -> Path:
    if path.is_file():
        return path
    if (path / "policy.npz").is_file():
        return path / "policy.npz"
    if (path / "ckpt").is_dir():
        from mjx_grasp.runs.export import export_from_run

        out, _ = export_from_run(path, path / "policy.npz")
        return out
    raise FileNotFoundError(f"no policy.npz or checkpoint found at {path}")


def default_out(policy_path: Path) -> Path:
    """runs/eval/<run name or policy file name>: outputs stay out of the tracked tree."""
    name = policy_path.parent.name if policy_path.name == "policy.npz" else policy_path.stem
    return ROOT / "runs" / "eval" / name


def env_config_for(policy: NumpyPolicy, num_envs: int) -> EnvConfig:
    return evaluation.policy_env_config(policy, num_envs)


def first_success(result: dict):
    idx = np.flatnonzero(result["success"] > 0)
    if idx.size == 0:
        return None, None, None
    i = int(idx[0])
    steps = int(result["length"][i])
    return i, result["distance_trace"][:steps, i], result["orientation_trace"][:steps, i]


def report_backend(name: str, res: dict, title: str, out: Path, report: dict):
    """Summary to the report and stdout, and the error plot of the first successful grasp."""
    summary = evaluation.summarize(res)
    report[name] = summary
    print(evaluation.format_summary(summary, title))
    i, dist, orient = first_success(res)
    if i is not None:
        plots.error_traces(dist, orient, out / f"errors_{name}.png", dt=0.02,
                           title=f"position and orientation error, one successful grasp ({name})")
    return i


def render_outputs(res: dict, grasp_index, args, out: Path, report: dict):
    """--frames: PNGs of the first successful grasp; --video: the first --video-episodes
    episodes of the evaluation, in order (not picked), each captioned with its outcome."""
    from mjx_grasp.evaluate import render

    try:
        renderer = render.EpisodeRenderer(args.model_path)
    except render.RenderUnavailable as e:
        print(f"[evaluate] no frames or video: {e}")
        return
    try:
        if args.frames and grasp_index is not None:
            report["frames"] = render.save_frames(renderer, res["qpos_trace"], res["mocap_pos_initial"],
                                                  grasp_index, int(res["length"][grasp_index]), out)
        if args.video:
            frames = []
            for i in range(min(args.video_episodes, len(res["success"]))):
                caption = f"episode {i + 1}: {render.episode_outcome(res, i)}"
                frames += render.episode_clip(renderer, res["qpos_trace"], res["mocap_pos_initial"],
                                              i, int(res["length"][i]), caption)
            fps = round(1.0 / res["control_dt"]) if "control_dt" in res else 50
            path = render.write_video(frames, out / "episodes", fps)
            report["video"] = str(path)
            print(f"[evaluate] wrote {path} ({len(frames)} frames, {fps} fps)")
        if args.gif and grasp_index is not None:
            fps = round(1.0 / res["control_dt"]) if "control_dt" in res else 50
            clip = render.episode_clip(renderer, res["qpos_trace"], res["mocap_pos_initial"],
                                       grasp_index, int(res["length"][grasp_index]),
                                       f"episode {grasp_index + 1}: success", hold=25)
            path = render.write_gif(clip, out / "grasp", fps)
            report["gif"] = str(path)
            print(f"[evaluate] wrote {path} (the first successful episode, half size)")
    finally:
        renderer.close()


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=Path)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--backend", choices=BACKENDS + ("both",), default="native")
    p.add_argument("--impl", choices=IMPLS, default="jax", help="MJX implementation")
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default runs/eval/<policy name>)")
    p.add_argument("--boundary", action="store_true",
                   help="evaluate on the boundary set instead (8 corners of the reset ranges x "
                        "joints at +-joint_noise; --episodes is rounded to a multiple of 8)")
    p.add_argument("--boundary-variants", action="store_true",
                   help="with --boundary, also evaluate its corners with the joints at home and "
                        "its joint signs at the centre of the box (evaluation.boundary_variants)")
    p.add_argument("--frames", action="store_true",
                   help="render frames of one successful grasp (native backend); offscreen GL "
                        "through MUJOCO_GL (egl unless set; osmesa needs libosmesa6)")
    p.add_argument("--video", action="store_true",
                   help="write episodes.mp4 (with the `video` extra; else episodes.gif) of the first "
                        "--video-episodes evaluation episodes, rendered offscreen (native backend)")
    p.add_argument("--video-episodes", type=int, default=4)
    p.add_argument("--gif", action="store_true",
                   help="write grasp.gif: the first successful episode, half size, every second "
                        "frame (the README's picture)")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SCALE",
                   help="sample actions as in training, with the policy's log-std times SCALE "
                        "(1: the training policy's own noise; native backend)")
    p.add_argument("--training-ranges", action="store_true",
                   help="draw resets from the ranges the policy trained on (widened by its "
                        "recorded reset margin) instead of the nominal ones")
    p.add_argument("--hold-at-grasp", action=argparse.BooleanOptionalAction, default=None,
                   help="the arm stops where the grasp triggered (task.hold_at_grasp) or keeps "
                        "servoing to its last targets (--no-hold-at-grasp); default: as the "
                        "policy trained")
    args = p.parse_args(argv)
    if args.action_noise < 0:
        p.error(f"--action-noise is a scale of the policy's noise, >= 0; got {args.action_noise}")
    if args.action_noise and args.backend != "native":
        p.error("--action-noise runs on the native backend")
    if args.episodes <= 0:
        p.error(f"--episodes must be positive, got {args.episodes}")
    if args.video and args.video_episodes <= 0:
        p.error(f"--video-episodes must be positive, got {args.video_episodes}")
    if (args.video or args.frames) and args.backend == "mjx":
        p.error("--video and --frames render the native backend's episodes: use --backend native or both")
    if args.boundary_variants and not args.boundary:
        p.error("--boundary-variants goes with --boundary")
    if args.boundary:
        if args.backend != "native":
            p.error("--boundary runs on the native backend")
        args.episodes = max(8, 8 * round(args.episodes / 8))
    try:
        policy_path = resolve_policy(args.policy)
        policy = NumpyPolicy.load(policy_path)
    except (FileNotFoundError, PolicyFileError, CheckpointError, ValueError) as e:
        p.exit(2, f"evaluate.py: error: {e}\n")
    out = args.out or default_out(policy_path)
    out.mkdir(parents=True, exist_ok=True)
    cfg = env_config_for(policy, args.episodes)
    misfit = evaluation.policy_fit_error(policy, policy_path, cfg)
    if misfit:
        p.exit(2, f"evaluate.py: error: {misfit}\n")
    report = {"policy": str(policy_path), "episodes": args.episodes}
    if args.hold_at_grasp is not None:
        cfg = dataclasses.replace(cfg, task=dataclasses.replace(cfg.task,
                                                                hold_at_grasp=args.hold_at_grasp))
    report["hold_at_grasp"] = cfg.task.hold_at_grasp
    if args.training_ranges:
        margin = ((policy.config.get("env_config") or {}).get("reset") or {}).get("range_margin", 0.0)
        cfg = dataclasses.replace(cfg, reset=dataclasses.replace(cfg.reset, range_margin=margin))
        report["range_margin"] = margin

    if args.backend in ("native", "both"):
        from mjx_grasp.envs.native_env import NativeGraspEnv

        env = NativeGraspEnv(cfg, seed=args.seed)
        uniforms = evaluation.boundary_uniforms(args.episodes // 8, args.seed) if args.boundary else None
        actor = policy
        if args.action_noise:
            try:
                actor = policy.with_training_noise(args.action_noise, args.seed)
            except ValueError as e:
                p.exit(2, f"evaluate.py: error: {e}\n")
            report["action_noise"] = args.action_noise
        res = evaluation.evaluate_native(env, actor, seed=args.seed,
                                         record_qpos=args.frames or args.video or args.gif, uniforms=uniforms)
        i = report_backend("native", res, f"plain MuJoCo (NumPy policy, no JAX), {args.episodes} "
                           "episodes:", out, report)
        if uniforms is not None:
            report["native"]["corners"] = evaluation.corner_rates(res, cfg.reset)
            print("  per corner of the boundary set:\n" + evaluation.format_corners(report["native"]["corners"]))
        if uniforms is not None and args.boundary_variants:
            report["variants"] = {}
            for name, u in evaluation.boundary_variants(uniforms).items():
                venv = NativeGraspEnv(cfg, seed=args.seed)
                vres = evaluation.evaluate_native(venv, policy, seed=args.seed, uniforms=u)
                venv.close()
                report["variants"][name] = {**evaluation.summarize(vres),
                                            "corners": evaluation.corner_rates(vres, cfg.reset)}
                v = report["variants"][name]
                print(f"  {name}: success {v['success_rate']:.3f}, collisions "
                      f"{v['collision_rate']:.3f}; per corner:\n" + evaluation.format_corners(v["corners"]))
        if args.frames or args.video or args.gif:
            res["control_dt"] = float(env.mj_model.opt.timestep) * cfg.n_substeps
            args.model_path = cfg.model_path
            render_outputs(res, i, args, out, report)
        env.close()

    if args.backend in ("mjx", "both"):
        import jax
        import jax.numpy as jnp

        from mjx_grasp.envs.env import GraspEnv

        layers = [(jnp.asarray(k, jnp.float32), jnp.asarray(b, jnp.float32)) for k, b in policy.layers]
        mean, std = jnp.asarray(policy.obs_mean, jnp.float32), jnp.asarray(policy.obs_std, jnp.float32)

        def jax_policy(obs):
            x = jnp.clip((obs - mean) / std, -10.0, 10.0) if policy.normalize_obs else obs
            for k, b in layers[:-1]:
                x = jnp.tanh(x @ k + b)
            return jnp.tanh(x @ layers[-1][0] + layers[-1][1])

        env = GraspEnv(dataclasses.replace(cfg, impl=args.impl))
        res = evaluation.evaluate_mjx(env, jax_policy, jax.random.PRNGKey(args.seed))
        report_backend("mjx", res, f"MJX impl={args.impl}, {args.episodes} episodes:", out, report)

    (out / "evaluation.json").write_text(json.dumps(report, indent=2))
    print(f"[evaluate] wrote {out / 'evaluation.json'}")
    return report


if __name__ == "__main__":
    main()
