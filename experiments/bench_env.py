"""Env control steps/s with random actions, impl jax and warp, several batch sizes, one GPU.

Each configuration runs in its own process so that its peak GPU memory is its own. Plain
MuJoCo's single-core rate on the same scene is the reference. Prints a table and writes JSON.

    python experiments/bench_env.py --impls jax warp --num-envs 1024 4096 16384 --out bench.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from mjx_grasp.config import IMPLS  # noqa: E402


def measure(impl: str, num_envs: int, steps: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from mjx_grasp.envs.env import EnvConfig, GraspEnv, random_rollout

    env = GraspEnv(EnvConfig(num_envs=num_envs, impl=impl))
    reset = jax.jit(env.reset)

    def observe(s):
        return s.done.sum(), overflow_bits(s.data, num_envs)

    def rollout(state, key):  # overflow bits OR-ed over the rollout's steps
        state, (dones, flags) = random_rollout(env, steps, observe)(state, key)
        return state, dones, jax.lax.reduce(flags, jnp.int32(0), jax.lax.bitwise_or, (0,))

    run = jax.jit(rollout)
    t0 = time.perf_counter()
    state = reset(jax.random.PRNGKey(0))
    state, dones, seen = run(state, jax.random.PRNGKey(1))
    jax.block_until_ready(dones)
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state, dones, flags = run(state, jax.random.PRNGKey(2 + r))
        jax.block_until_ready(dones)
        times.append(time.perf_counter() - t0)
        seen = seen | flags
    best = sorted(times)[len(times) // 2]
    overflow = overflow_counts(seen) if has_overflow_flags(state.data) else None
    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use", 0)
    return {
        "impl": impl, "num_envs": num_envs, "steps_per_rollout": steps,
        "compile_s": compile_s, "median_rollout_s": best,
        "control_steps_per_s": num_envs * steps / best,
        "peak_gpu_bytes": peak, "gpu_bytes_per_scene": peak / num_envs,
        "episodes_finished": int(dones.sum()), "device": str(jax.devices()[0].device_kind),
        "warp_overflow_flags": overflow,
    }


def has_overflow_flags(data) -> bool:
    return getattr(getattr(data, "_impl", None), "overflow", None) is not None


def overflow_bits(data, num_envs: int):
    """MuJoCo Warp's per-scene overflow bitmask (broadphase, narrowphase, njmax, solver
    iterations, ...) after this step; zeros for impl="jax", which has none."""
    import jax
    import jax.numpy as jnp

    if not has_overflow_flags(data):
        return jnp.zeros((num_envs,), jnp.int32)
    bits = data._impl.overflow.astype(jnp.int32).reshape(num_envs, -1)
    return jax.lax.reduce(bits, jnp.int32(0), jax.lax.bitwise_or, (1,))


def overflow_counts(flags) -> dict:
    """{flag name: scenes that had it set at any timed or compile-run step}."""
    import numpy as np

    flags = np.asarray(flags).astype(np.int64).ravel()
    try:
        from mujoco_warp import OverflowType
        names = {t.name: int(t.value) for t in OverflowType if t.name not in ("NONE", "ALL")}
    except Exception:  # an older mujoco_warp: report the raw bits
        names = {f"bit{b}": 1 << b for b in range(16)}
    return {name: int(np.count_nonzero(flags & bit)) for name, bit in names.items()}


def overflow_str(flags: dict | None) -> str:
    if flags is None:
        return ""
    hit = {k: v for k, v in flags.items() if v}
    return "overflow flags: " + (", ".join(f"{k} in {v} scenes" for k, v in hit.items()) or "none")


def native_reference(seconds: float = 5.0) -> dict:
    import mujoco
    import numpy as np

    from mjx_grasp import scene
    from mjx_grasp.envs.env import EnvConfig

    m = scene.load_model()
    d = mujoco.MjData(m)
    ids = scene.scene_ids(m)
    d.qpos[ids.arm_qpos] = scene.HOME_QPOS
    d.ctrl[ids.arm_actuators] = scene.HOME_QPOS
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        d.ctrl[ids.arm_actuators] = scene.HOME_QPOS + rng.uniform(-0.2, 0.2, 6)
        for _ in range(100):
            mujoco.mj_step(m, d)
        n += 100
    dt = time.perf_counter() - t0
    sub = EnvConfig().n_substeps
    return {"physics_steps_per_s": n / dt, "control_steps_per_s": n / dt / sub}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--impls", nargs="+", default=list(IMPLS), choices=IMPLS)
    p.add_argument("--num-envs", nargs="+", type=int, default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=100, help="control steps per timed rollout")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="bench_env.json")
    p.add_argument("--_one", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._one:
        print("RESULT " + json.dumps(measure(args._one[0], int(args._one[1]), args.steps, args.repeats)))
        return
    results = []
    for impl in args.impls:
        for n in args.num_envs:
            cmd = [sys.executable, __file__, "--_one", impl, str(n), "--steps", str(args.steps),
                   "--repeats", str(args.repeats)]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            out = proc.stdout + proc.stderr
            log = "\n".join(l for l in out.splitlines() if not l.startswith("RESULT "))
            warnings = sorted({w for w in ("overflow", "iterations limit", "nan") if w in log.lower()})
            line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
            if proc.returncode or not line:
                res = {"impl": impl, "num_envs": n, "error": out[-2000:]}
            else:
                res = json.loads(line[-1][7:])
                res["warnings"] = warnings
                res["warning_lines"] = [l for l in log.splitlines()
                                        if any(w in l.lower() for w in ("overflow", "iterations limit"))][:20]
            results.append(res)
            print(json.dumps(res)[:400], flush=True)
    ref = native_reference()
    report = {"env": results, "native_single_core": ref}
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"\n{'impl':6} {'envs':>7} {'ctrl steps/s':>14} {'compile s':>10} {'MiB/scene':>10} warnings")
    for r in results:
        if "error" in r:
            print(f"{r['impl']:6} {r['num_envs']:>7} ERROR {r['error'][-300:]!r}")
        else:
            print(f"{r['impl']:6} {r['num_envs']:>7} {r['control_steps_per_s']:>14,.0f} "
                  f"{r['compile_s']:>10.1f} {r['gpu_bytes_per_scene'] / 2**20:>10.3f} {','.join(r['warnings'])}"
                  f" {overflow_str(r.get('warp_overflow_flags'))}")
    print(f"native MuJoCo, one core: {ref['control_steps_per_s']:,.0f} control steps/s "
          f"({ref['physics_steps_per_s']:,.0f} physics steps/s)")


if __name__ == "__main__":
    main()
