"""Training the grid: one subprocess per run,

    python experiments/train.py (or train_offpolicy.py, train_brax_sac.py) --out <runs-dir>/<method>_s<seed>
        --seed <seed> --no-progress --eval-episodes <n> --total-steps <n> <the method's flags>

`parallel` of them at a time, seed-major (a grid cut short has the same seeds of every method).
With `vmap_seeds` (MJX), all seeds of a PPO-family method train in one experiments/train.py
process (--seeds 0,1,...), vmapped in one compiled iteration, each into its own run directory.
With `skip_existing`, a run with a summary.json is reused and one with a checkpoint resumes.
Methods marked gpu_only are skipped on a machine without a GPU.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mjx_grasp.comparison.grid import METHODS, TRAIN, run_name, script

DEFAULT_SEEDS = 3
DEFAULT_TOTAL_STEPS = 2_000_000
DEFAULT_PARALLEL = 2
DEFAULT_EVAL_EPISODES = 1000

_PRINT = threading.Lock()


@dataclasses.dataclass(frozen=True)
class GridOptions:
    root: Path  # the repository: the scripts' working directory
    runs_dir: Path  # absolute, or relative to root
    total_steps: int = DEFAULT_TOTAL_STEPS
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    backend: str | None = None  # passed to the scripts; None: their default
    skip_existing: bool = False
    vmap_seeds: bool = False
    parallel: int = DEFAULT_PARALLEL

    @property
    def runs(self) -> Path:
        return self.root / self.runs_dir


def say(msg: str) -> None:
    with _PRINT:
        print(f"[reproduce] {msg}", flush=True)


def train_command(method: str, seed: int, out: Path, opts: GridOptions) -> list[str]:
    cmd = [sys.executable, script(method), "--out", str(out), "--seed", str(seed),
           "--no-progress", "--eval-episodes", str(opts.eval_episodes),
           "--total-steps", str(opts.total_steps), *METHODS[method]["flags"]]
    if script(method) == TRAIN:
        cmd += ["--preset", "cpu"]  # this grid is the earlier learner's (64 scenes)
    if opts.backend:
        cmd += ["--backend", opts.backend]
    return cmd


def vmapped_command(method: str, seeds: list[int], opts: GridOptions) -> list[str]:
    """One experiments/train.py process for several seeds of a PPO-family method: --seeds vmaps
    them in one compiled MJX iteration, each into its own run directory."""
    cmd = train_command(method, seeds[0], opts.runs / f"{method}_s{{seed}}", opts)
    at = cmd.index("--seed")
    cmd[at:at + 2] = ["--seeds", ",".join(map(str, seeds))]
    return cmd


def _train(cmd: list[str], log_path: Path, root: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    with open(log_path, "a") as log:
        rc = subprocess.run(cmd, cwd=root, stdout=log, stderr=subprocess.STDOUT).returncode
    return rc, time.perf_counter() - t0


def launch(method: str, seed: int, opts: GridOptions) -> dict:
    out = opts.runs / run_name(method, seed)
    if (out / "summary.json").exists() and opts.skip_existing:
        say(f"{out.name}: finished run reused")
        return dict(method=method, seed=seed, status="reused")
    cmd = train_command(method, seed, out, opts)
    if opts.skip_existing and (out / "ckpt").exists():
        cmd.append("--resume")  # an interrupted run continues from its last checkpoint
    elif out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    say(f"start {out.name}: {' '.join(cmd[1:])}")
    rc, dt = _train(cmd, out / "train.log", opts.root)
    status = "ok" if rc == 0 and (out / "summary.json").exists() else f"failed (rc {rc})"
    say(f"done  {out.name}: {status}, {dt:.0f} s")
    return dict(method=method, seed=seed, status=status, process_s=dt)


def launch_vmapped(method: str, seeds: list[int], opts: GridOptions) -> list[dict]:
    outs = {s: opts.runs / run_name(method, s) for s in seeds}
    done = [s for s in seeds if opts.skip_existing and (outs[s] / "summary.json").exists()]
    for s in done:
        say(f"{outs[s].name}: finished run reused")
    todo = [s for s in seeds if s not in done]
    status = [dict(method=method, seed=s, status="reused") for s in done]
    if not todo:
        return status
    cmd = vmapped_command(method, todo, opts)
    if opts.skip_existing and all((outs[s] / "ckpt").exists() for s in todo):
        cmd.append("--resume")  # the seeds continue together from their newest common checkpoint
    else:
        for s in todo:
            if outs[s].exists():
                shutil.rmtree(outs[s])
    for s in todo:
        outs[s].mkdir(parents=True, exist_ok=True)
    log_path = opts.runs / f"{method}_vmapped_seeds.log"
    say(f"start {method} seeds {todo} vmapped: {' '.join(cmd[1:])} (log: {log_path.name})")
    rc, dt = _train(cmd, log_path, opts.root)
    for s in todo:
        ok = rc == 0 and (outs[s] / "summary.json").exists()
        status.append(dict(method=method, seed=s, status="ok" if ok else f"failed (rc {rc})",
                           process_s=dt))
    say(f"done  {method} seeds {todo}: rc {rc}, {dt:.0f} s")
    return status


def run_grid(methods: list[str], seeds: list[int], opts: GridOptions) -> list[dict]:
    """Train every (method, seed); returns one status per run."""
    gpu_only = [m for m in methods if METHODS[m].get("gpu_only")]
    if gpu_only:
        import jax

        if jax.default_backend() != "gpu":
            say(f"no GPU: skipping {', '.join(gpu_only)} (MJX-only methods); their existing runs "
                "are still aggregated")
            methods = [m for m in methods if m not in gpu_only]
    vmapped = [m for m in methods if opts.vmap_seeds and script(m) == TRAIN]
    jobs = [lambda m=m: launch_vmapped(m, list(seeds), opts) for m in vmapped]
    jobs += [lambda m=m, s=s: [launch(m, s, opts)] for s in seeds for m in methods if m not in vmapped]
    with ThreadPoolExecutor(max_workers=max(1, opts.parallel)) as pool:
        return [status for statuses in pool.map(lambda job: job(), jobs) for status in statuses]
