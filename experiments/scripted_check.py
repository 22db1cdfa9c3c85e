"""Runs the scripted grasp controller (mjx_grasp.evaluate.scripted) through the normal env and reports
how often it succeeds: evidence that the task is solvable under the env's action scale and
reset ranges.

    python experiments/scripted_check.py --num-envs 8 --episodes 1 --out scripted.json
    python experiments/scripted_check.py --backend native --num-envs 1000 --seed 123
    python experiments/scripted_check.py --backend native --boundary --seed 123
    python experiments/scripted_check.py --impl warp --num-envs 1000 --parity --out warp.json

--backend native runs the controller on plain MuJoCo (one episode per scene, held-out resets,
or with --boundary the 1,000-episode boundary set). On MJX, --boundary draws every reset at a
corner of the reset box with each joint at +-joint_noise (the boundary set's kind of reset), and
--parity replays each scene's initial state on the native backend and compares the target's
rise at the end of the hold (the task's tolerance: 5 mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path


import jax
import numpy as np

from mjx_grasp.evaluate import scripted
from mjx_grasp.config import IMPLS
from mjx_grasp.envs.env import EnvConfig, GraspEnv
from mjx_grasp.task import ResetConfig


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--episodes", type=int, default=1, help="episodes counted per scene")
    p.add_argument("--impl", choices=IMPLS, default="jax")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dtheta-max", type=float, default=EnvConfig.dtheta_max,
                   help="rad per control step for a = +-1")
    d = scripted.ScriptedConfig()
    p.add_argument("--pregrasp-height", type=float, default=d.pregrasp_height)
    p.add_argument("--max-linear-step", type=float, default=d.max_linear_step)
    p.add_argument("--descent-step", type=float, default=d.descent_step)
    p.add_argument("--backend", choices=("mjx", "native"), default="mjx")
    p.add_argument("--boundary", action="store_true",
                   help="the boundary set's resets (native) or its kind of reset (MJX)")
    p.add_argument("--parity", action="store_true",
                   help="MJX: replay the initial states on the native backend and compare")
    p.add_argument("--out", type=Path, default=None, help="JSON file for the results")
    return p.parse_args(argv)


def native_main(args, cfg) -> dict:
    from mjx_grasp.evaluate import evaluation
    from mjx_grasp.envs.native_env import NativeGraspEnv

    u = evaluation.boundary_uniforms(125) if args.boundary else None
    n = len(u) if u is not None else args.num_envs
    env = NativeGraspEnv(EnvConfig(num_envs=n, dtheta_max=args.dtheta_max), seed=args.seed)
    summary = evaluation.summarize(evaluation.evaluate_native(
        env, scripted.native_policy(env, cfg), seed=args.seed, uniforms=u))
    where = "boundary set" if args.boundary else "held-out resets"
    print(f"scripted grasp, native, {summary['episodes']} episodes ({where}): success "
          f"{summary['success_rate']:.3f}, collisions {summary['collision_rate']:.3f}, dropped "
          f"{summary.get('dropped_rate', 0.0):.3f}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"backend": "native", "boundary": args.boundary,
                                        "seed": args.seed, **summary}, indent=2))
    return summary


def parity(config, cfg, qpos, mocap_pos, history, tolerance: float = 0.005) -> dict:
    """The first episode of every scene against the same initial state on the native backend."""
    mjx_end = scripted.first_episode_ends(history)
    native_end = scripted.native_replay(config, qpos, mocap_pos, cfg)
    both = mjx_end["finished"] & native_end["finished"] & (mjx_end["success"] > 0) \
        & (native_end["success"] > 0)
    gap = np.abs(mjx_end["target_rise"] - native_end["target_rise"])[both]
    return {"scenes": int(len(qpos)), "native_success_rate": float((native_end["success"] > 0).mean()),
            "mjx_success_rate": float((mjx_end["success"] > 0).mean()),
            "both_lifted": int(both.sum()), "tolerance_m": tolerance,
            "within_tolerance_rate": float((gap <= tolerance).mean()) if both.any() else 0.0,
            "max_rise_gap_m": float(gap.max()) if both.any() else float("nan"),
            "mean_rise_gap_m": float(gap.mean()) if both.any() else float("nan")}


def main(argv=None) -> dict:
    args = parse_args(argv)
    cfg = scripted.ScriptedConfig(pregrasp_height=args.pregrasp_height,
                                  max_linear_step=args.max_linear_step,
                                  descent_step=args.descent_step)
    if args.backend == "native":
        return native_main(args, cfg)
    reset = ResetConfig(corner_fraction=1.0) if args.boundary else ResetConfig()
    config = EnvConfig(num_envs=args.num_envs, impl=args.impl, dtheta_max=args.dtheta_max,
                       reset=reset)
    env = GraspEnv(config)
    num_steps = args.episodes * config.task.max_episode_steps  # every episode ends by then

    @jax.jit
    def run(rng):
        state = env.reset(rng)
        start = (state.data.qpos, state.data.mocap_pos)
        return start, scripted.rollout(env, cfg, state, num_steps)[1]

    start = time.time()
    (qpos, mocap_pos), history = jax.device_get(run(jax.random.PRNGKey(args.seed)))
    wall = time.time() - start
    summary = scripted.summarize(history, args.episodes)
    result = {
        "num_envs": args.num_envs, "episodes_per_env": args.episodes, "impl": args.impl,
        "boundary": args.boundary, "seed": args.seed, "dtheta_max": args.dtheta_max,
        "scripted": dataclasses.asdict(cfg), "control_steps": num_steps,
        "wall_s_including_compile": wall, **summary,
    }
    if args.parity:
        result["parity"] = parity(config, cfg, qpos, mocap_pos, history)
    print(f"scripted grasp, {summary['episodes']} episodes ({args.num_envs} scenes x {args.episodes}), "
          f"impl={args.impl}, dtheta_max={args.dtheta_max} rad/step")
    print(f"  success rate        {summary['success_rate']:.3f}")
    print("  collision rate      " + ", ".join(f"{k} {v:.3f}" for k, v in summary["collision_rate"].items()))
    print(f"  target knocked      {summary['target_knocked_rate']:.3f}")
    print(f"  grasp failed        {summary['grasp_failed_rate']:.3f}")
    print(f"  truncated           {summary['truncated_rate']:.3f}")
    steps = summary["mean_steps_to_success"]
    print(f"  mean steps to success {steps:.1f}" if steps is not None else "  mean steps to success -")
    print(f"  mean episode return {summary['mean_episode_return']:.1f}, cost {summary['mean_episode_cost']:.1f}")
    if args.parity:
        par = result["parity"]
        print(f"  native replay       success {par['native_success_rate']:.3f}; rise at the end of "
              f"the hold within {par['tolerance_m'] * 1000:.0f} mm of native in "
              f"{par['within_tolerance_rate']:.3f} of the scenes both lifted (largest gap "
              f"{par['max_rise_gap_m'] * 1000:.1f} mm)")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
