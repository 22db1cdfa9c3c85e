"""Extra cost per step of the OptLayer projection (mjx_grasp.envs.optlayer), on JAX's default device.

1. The projection alone, jitted, on a batch: "reset" states (the env's initial distribution,
   uniform random actions: few scenes need the QP) and "contact" states (every scene's gripper
   2.5 cm from the obstacle and the action driving straight at it: nearly all need the QP).
2. One env control step with and without the projection: the native backend (host stepping,
   the jitted projection called per step) and, with --backends mjx, the MJX env (a lax.scan of
   random-action steps; compiling takes minutes on a CPU).

    python experiments/bench_optlayer.py                          # CPU: native, 64 and 2048 envs
    python experiments/bench_optlayer.py --backends native mjx --num-envs 2048 --out bench.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from mjx_grasp import scene  # noqa: E402
from mjx_grasp.envs import optlayer  # noqa: E402
from mjx_grasp import task as cmdp  # noqa: E402
from mjx_grasp.config import BACKENDS, EnvConfig  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def reset_states(layer, n: int, rng):
    """Actions, joint targets = angles, obstacle centres as the env samples them."""
    ids = scene.scene_ids(scene.load_model())
    u = rng.random((n, cmdp.N_RESET_UNIFORMS))
    arm_q, obstacle_xy, _ = cmdp.reset_from_uniforms(u, scene.HOME_QPOS, ids.target_radius,
                                                     ids.obstacle_radius, EnvConfig().reset)
    centre = np.c_[obstacle_xy, np.full(n, ids.obstacle_half_height)]
    return rng.uniform(-1, 1, (n, 6)), arm_q, arm_q, centre


def contact_states(layer, n: int, rng, gap: float = 0.025):
    """Obstacle (lifted mocap cylinder) `gap` m beside the left pad; action straight at it."""
    k = layer.obstacle_capsules.names.index("finger_left")
    q = scene.HOME_QPOS + rng.uniform(-0.15, 0.15, (n, 6))
    axes = jax.jit(jax.vmap(lambda x: optlayer.capsule_axes(x, layer.obstacle_capsules, layer.chain)))
    start, end = map(np.asarray, axes(jnp.asarray(q, jnp.float32)))
    angle = rng.uniform(0, 2 * np.pi, n)
    reach = layer.obstacle_radius + layer.obstacle_capsules.radius[k] + gap
    centre = 0.5 * (start[:, k] + end[:, k]) + reach * np.c_[np.cos(angle), np.sin(angle), 0 * angle]
    rows = jax.jit(jax.vmap(lambda t, x, o: optlayer.linearised_constraints(layer, t, x, o)))
    g = np.asarray(rows(*(jnp.asarray(x, jnp.float32) for x in (q, q, centre)))[2])
    return -np.sign(g[:, k]), q, q, centre


def bench_projection(layer, num_envs: int, repeats: int) -> list[dict]:
    project = jax.jit(lambda *args: optlayer.project(layer, *args))
    rows = []
    for scenario, make in (("reset", reset_states), ("contact", contact_states)):
        args = [jnp.asarray(x, jnp.float32) for x in make(layer, num_envs, np.random.default_rng(0))]
        t0 = time.perf_counter()
        _, diag = jax.block_until_ready(project(*args))
        compile_s = time.perf_counter() - t0
        s = median_time(lambda: jax.block_until_ready(project(*args)), repeats)
        rows.append({"what": "projection", "scenario": scenario, "num_envs": num_envs,
                     "compile_s": compile_s, "median_s": s, "us_per_scene": 1e6 * s / num_envs,
                     "fraction_changed": float(np.mean(diag["projection_changed"]))})
    return rows


def bench_native(num_envs: int, steps: int) -> dict:
    from mjx_grasp.envs.native_env import NativeGraspEnv

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, num_envs, 6))
    out = {"what": "env_step", "backend": "native", "num_envs": num_envs, "steps": steps}
    for name, wrap in (("plain", False), ("optlayer", True)):
        env = NativeGraspEnv(EnvConfig(num_envs=num_envs), seed=0)
        env = optlayer.wrap(env) if wrap else env
        env.reset(seed=0)
        env.step(actions[0])  # compile the projection
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        out[f"{name}_s_per_step"] = (time.perf_counter() - t0) / steps
        if wrap:
            out["fraction_changed"] = env.summary()["projection_changed"]
        env.close()
    out["extra_s_per_step"] = out["optlayer_s_per_step"] - out["plain_s_per_step"]
    out["extra_fraction"] = out["extra_s_per_step"] / out["plain_s_per_step"]
    return out


def bench_mjx(num_envs: int, steps: int, repeats: int) -> dict:
    from mjx_grasp.envs.env import GraspEnv, random_rollout

    base = GraspEnv(EnvConfig(num_envs=num_envs))
    out = {"what": "env_step", "backend": "mjx", "num_envs": num_envs, "steps": steps}
    for name, env in (("plain", base), ("optlayer", optlayer.OptLayerEnv(base))):
        state = jax.jit(env.reset)(jax.random.PRNGKey(0))
        run = jax.jit(random_rollout(env, steps))
        t0 = time.perf_counter()
        jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
        out[f"{name}_compile_s"] = time.perf_counter() - t0
        s = median_time(lambda: jax.block_until_ready(run(state, jax.random.PRNGKey(2))), repeats)
        out[f"{name}_s_per_step"] = s / steps
    out["extra_s_per_step"] = out["optlayer_s_per_step"] - out["plain_s_per_step"]
    out["extra_fraction"] = out["extra_s_per_step"] / out["plain_s_per_step"]
    return out


def main(argv=None) -> dict:
    gpu = jax.default_backend() == "gpu"
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[64, 2048])
    p.add_argument("--backends", nargs="*", choices=BACKENDS,
                   default=["native", "mjx"] if gpu else ["native"])
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--native-steps", type=int, default=200, help="control steps timed per batch")
    p.add_argument("--mjx-steps", type=int, default=None, help="(default 100 on a GPU, 5 otherwise)")
    p.add_argument("--out", default=None, help="JSON output path")
    args = p.parse_args(argv)
    layer = optlayer.make_layer(scene.load_model(), EnvConfig())
    device = jax.devices()[0]
    report = {"device": device.device_kind, "platform": device.platform,
              "cpu_count": os.cpu_count(), "config": layer.config.__dict__,
              "command": " ".join(sys.argv), "rows": []}
    for n in args.num_envs:
        report["rows"] += bench_projection(layer, n, args.repeats)
        if "native" in args.backends:
            report["rows"].append(bench_native(n, max(10, args.native_steps * 64 // n)))
        if "mjx" in args.backends:
            steps = args.mjx_steps or (100 if gpu else 5)
            report["rows"].append(bench_mjx(n, steps, max(3, args.repeats // 4)))
    print(f"device: {report['device']} ({report['platform']}, {report['cpu_count']} CPUs)")
    for r in report["rows"]:
        if r["what"] == "projection":
            print(f"projection  {r['scenario']:8s} {r['num_envs']:6d} envs: {1e3 * r['median_s']:8.3f} ms "
                  f"per batch, {r['us_per_scene']:7.2f} us per scene ({r['fraction_changed']:.0%} changed)")
        else:
            print(f"env step    {r['backend']:8s} {r['num_envs']:6d} envs: {1e3 * r['plain_s_per_step']:8.3f} ms "
                  f"plain, {1e3 * r['optlayer_s_per_step']:8.3f} ms with OptLayer "
                  f"(+{1e3 * r['extra_s_per_step']:.3f} ms, {r['extra_fraction']:+.0%})")
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)
    return report


if __name__ == "__main__":
    main()
