"""Compile time of a training run, with JAX's persistent compilation cache cold and then warm.

Runs experiments/train.py twice with the same flags and a fresh cache directory: the first run
fills the cache, the second reads it. Reports each run's process wall clock, its first training
iteration (compile included) and its init, from the run's summary.json.

    python experiments/bench_compile.py --num-envs 2048 --out compile_cache.json      # GPU
    python experiments/bench_compile.py --backend mjx --num-envs 4 --num-steps 4 \\
        --num-minibatches 2 --total-steps 32 --eval-episodes 4                      # CPU smoke
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.config import BACKENDS, IMPLS  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--impl", choices=IMPLS, default="jax")
    p.add_argument("--backend", choices=BACKENDS, default="mjx")
    p.add_argument("--num-steps", type=int, default=None)
    p.add_argument("--num-minibatches", type=int, default=None)
    p.add_argument("--total-steps", type=int, default=None,
                   help="default: 3 x num_envs x 32 env steps (--num-steps instead of 32 where given)")
    p.add_argument("--eval-episodes", type=int, default=128)
    p.add_argument("--out", default="compile_cache.json")
    args = p.parse_args(argv)
    if args.num_envs <= 0:
        p.error("--num-envs must be positive")
    total = args.total_steps or 3 * args.num_envs * (args.num_steps or 32)
    work = Path(tempfile.mkdtemp(prefix="bench_compile_"))
    cache = work / "cache"
    flags = ["--num-envs", str(args.num_envs), "--impl", args.impl, "--backend", args.backend,
             "--total-steps", str(total), "--eval-episodes", str(args.eval_episodes),
             "--no-progress", "--compile-cache", str(cache)]
    for name in ("num_steps", "num_minibatches"):
        if getattr(args, name) is not None:
            flags += [f"--{name.replace('_', '-')}", str(getattr(args, name))]
    res: dict = {"command": " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv),
                 "train_flags": flags, "runs": {}}
    try:
        for label in ("cold", "warm"):
            run_dir = work / label
            cmd = [sys.executable, str(ROOT / "experiments" / "train.py"), *flags, "--out", str(run_dir)]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode:
                raise RuntimeError(f"{label} run failed (rc {proc.returncode}):\n"
                                   f"{(proc.stdout + proc.stderr)[-3000:]}")
            summary = json.loads((run_dir / "summary.json").read_text())
            res["card"] = summary.get("card")
            res["runs"][label] = {"process_wall_s": wall, "first_iteration_s": summary["first_iteration_s"],
                                  "train_wall_s": summary["wall_clock_s"],
                                  "cache_files": sum(1 for _ in cache.rglob("*") if _.is_file())}
            print(f"[bench_compile] {label}: process {wall:.1f} s, first iteration "
                  f"{summary['first_iteration_s']:.1f} s, training {summary['wall_clock_s']:.1f} s",
                  flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    cold, warm = res["runs"]["cold"], res["runs"]["warm"]
    res["speedup_first_iteration"] = cold["first_iteration_s"] / warm["first_iteration_s"]
    res["speedup_process"] = cold["process_wall_s"] / warm["process_wall_s"]
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"[bench_compile] {res['card']}: first iteration {cold['first_iteration_s']:.1f} s cold, "
          f"{warm['first_iteration_s']:.1f} s warm; process {cold['process_wall_s']:.1f} s -> "
          f"{warm['process_wall_s']:.1f} s; wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
