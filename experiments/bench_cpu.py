"""CPU control steps/s: the native MuJoCo backend against MJX impl="jax", same batch sizes.

Random actions in [-1, 1], auto-reset included. Native runs on 1 thread and on every core;
MJX is timed after its compile (reset + step, reported apart) with a jitted step per control
step. Prints a table and writes JSON.

    python experiments/bench_cpu.py --num-envs 16 64 --out bench_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_grasp.config import EnvConfig  # noqa: E402
from mjx_grasp.envs.native_env import NativeGraspEnv  # noqa: E402


def bench_native(num_envs: int, nthread: int, steps: int, warmup: int = 20) -> dict:
    cfg = EnvConfig(num_envs=num_envs)
    env = NativeGraspEnv(cfg, seed=0, nthread=nthread)
    actions = np.random.default_rng(0).uniform(-1, 1, (warmup + steps, num_envs, 6))
    env.reset()
    for a in actions[:warmup]:
        env.step(a)
    t0 = time.perf_counter()
    dones = 0
    for a in actions[warmup:]:
        out = env.step(a)
        dones += int(np.sum(out[3] | out[4]))
    seconds = time.perf_counter() - t0
    rate = steps * num_envs / seconds
    return dict(backend="native", num_envs=num_envs, threads=env.batch.nthread, compile_s=0.0,
                steps=steps, seconds=seconds, control_steps_per_s=rate,
                physics_steps_per_s=rate * cfg.n_substeps, episodes_done=dones)


def bench_mjx(num_envs: int, steps: int) -> dict:
    import jax

    from mjx_grasp.envs.env import GraspEnv

    cfg = EnvConfig(num_envs=num_envs, impl="jax")
    env = GraspEnv(cfg)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps + 1, num_envs, 6),
                                 minval=-1.0, maxval=1.0)
    t0 = time.perf_counter()
    state = reset(jax.random.PRNGKey(0))
    state = step(state, actions[0])
    jax.block_until_ready(state.obs)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    dones = 0
    for k in range(1, steps + 1):
        state = step(state, actions[k])
        dones += int(jax.device_get(state.done).sum())
    seconds = time.perf_counter() - t0
    rate = steps * num_envs / seconds
    return dict(backend="mjx-jax", num_envs=num_envs, threads=os.cpu_count(),
                compile_s=compile_s, steps=steps, seconds=seconds, control_steps_per_s=rate,
                physics_steps_per_s=rate * cfg.n_substeps, episodes_done=dones)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 64])
    p.add_argument("--native-steps", type=int, default=1000, help="control steps timed")
    p.add_argument("--mjx-steps", type=int, default=10, help="control steps timed")
    p.add_argument("--skip-mjx", action="store_true")
    p.add_argument("--out", default=None, help="JSON file for the results")
    args = p.parse_args()

    load_before = os.getloadavg()
    rows = []
    for n in args.num_envs:
        for threads in sorted({1, os.cpu_count() or 1}):
            rows.append(bench_native(n, threads, args.native_steps))
            print(rows[-1], flush=True)
        if not args.skip_mjx:
            rows.append(bench_mjx(n, args.mjx_steps))
            print(rows[-1], flush=True)

    print(f"\n{'backend':<9} {'envs':>5} {'threads':>7} {'compile s':>9} "
          f"{'control steps/s':>15} {'physics steps/s':>15}")
    for r in rows:
        print(f"{r['backend']:<9} {r['num_envs']:>5} {r['threads']:>7} {r['compile_s']:>9.1f} "
              f"{r['control_steps_per_s']:>15,.0f} {r['physics_steps_per_s']:>15,.0f}")
    if args.out:
        meta = dict(python=platform.python_version(), mujoco=mujoco.__version__,
                    cpu_count=os.cpu_count(), machine=platform.machine(),
                    processor=platform.processor(), n_substeps=EnvConfig().n_substeps,
                    loadavg_before=load_before, loadavg_after=os.getloadavg())
        try:
            import jax
            meta["jax"] = jax.__version__
        except ImportError:
            pass
        with open(args.out, "w") as f:
            json.dump(dict(meta=meta, results=rows), f, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
