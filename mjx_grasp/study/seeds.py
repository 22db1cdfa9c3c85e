"""Seeds as every command line writes them, and training one seed in a subprocess.

One grammar for --seeds (train.py, seeds.py, compare.py): comma-separated numbers and ranges,
e.g. "200-229", "1,2,5", "320-329,340-349,350"; distinct and non-negative. seed_text writes a
list back in it."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from mjx_grasp.runs import run_files


def parse_seeds(text: str) -> list[int]:
    """The seeds of `text` in the order written; ValueError naming what is wrong."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        first, sep, last = part.partition("-")
        try:
            lo, hi = int(first), int(last if sep else first)
        except ValueError:
            raise ValueError(f"expected seeds as numbers and ranges (200-229, 1,2,5), got {text!r}") from None
        if hi < lo:
            raise ValueError(f"the range {part!r} runs backwards; write it FIRST-LAST")
        seeds += range(lo, hi + 1)
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed appears twice in {text!r}")
    return seeds


def seed_text(seeds) -> str:
    """Sorted seeds in parse_seeds' grammar, runs of three or more as ranges."""
    parts, run = [], []
    for seed in sorted(seeds):
        if run and seed != run[-1] + 1:
            parts.append(run)
            run = []
        run.append(seed)
    if run:
        parts.append(run)
    return ",".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ",".join(map(str, r)) for r in parts)


def train_seed(script: Path, seed: int, out: Path, flags: list[str], *, jobs: int = 1,
               cwd: Path | None = None, say=print) -> dict:
    """Trains `seed` with `script` (train.py or another trainer of the same flags) into `out`,
    its output in out/train.log: a run killed before continues from its newest checkpoint. Returns
    the run's summary.json, with command_wall_s the whole command's wall-clock, or None where the
    run was resumed (a resumed command timed its last part only), and `resumed`. Raises
    RuntimeError naming the log when the command fails."""
    cmd = [sys.executable, str(script), "--seed", str(seed), "--out", str(out), "--no-progress", *flags]
    resumed = run_files.existing_run(out)
    if resumed:
        cmd.append("--resume")
    say(f"seed {seed}: {' '.join(cmd[1:])}")
    out.mkdir(parents=True, exist_ok=True)
    env = run_files.shared_host_env(jobs) if jobs > 1 else None
    t0 = time.perf_counter()
    with open(out / "train.log", "a" if resumed else "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=cwd, env=env).returncode
    if rc != 0 or not (out / "summary.json").is_file():
        raise RuntimeError(f"seed {seed} failed (exit {rc}); see {out / 'train.log'}")
    summary = json.loads((out / "summary.json").read_text())
    summary["command_wall_s"] = None if resumed else time.perf_counter() - t0
    summary["resumed"] = bool(resumed)
    run_files.write_json(out / "summary.json", summary)
    return summary
