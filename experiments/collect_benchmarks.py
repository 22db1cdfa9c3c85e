"""Gather the GPU benchmark JSONs in docs/results/ into docs/benchmarks.json.

Keys: env (control steps/s and memory per impl and scene count), brax_ratio and
train_env_ratio (experiments/bench_train.py), profile (experiments/profile_train.py), compile
(first iteration cold and with the persistent cache warm), memory (training, per scene) and
scaling (multi-GPU). Every entry keeps its card and command. A figure with no JSON behind it
stays null, with the reason.

    python experiments/collect_benchmarks.py            # docs/results/*.json -> docs/benchmarks.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def collect(results: Path) -> dict:
    out: dict = {"env": [], "brax_ratio": [], "train_env_ratio": [], "profile": [],
                 "compile": [], "memory": [], "scaling": None}
    for path in sorted(results.glob("bench_env_*.json")):
        data = load(path) or {}
        for r in data.get("env", []):
            if "control_steps_per_s" in r:
                out["env"].append({k: r.get(k) for k in (
                    "impl", "num_envs", "control_steps_per_s", "compile_s", "gpu_bytes_per_scene",
                    "warnings", "warp_overflow_flags", "device")} | {"source": path.name})
    for path in sorted(results.glob("bench_train_*.json")):
        r = load(path)
        if not r:
            continue
        common = {"card": r.get("card"), "impl": r.get("impl"), "num_envs": r.get("num_envs"),
                  "command": r.get("command"), "source": path.name}
        if r.get("ratio_dwl_over_brax") is not None:
            out["brax_ratio"].append(common | {
                "ratio": r["ratio_dwl_over_brax"], "dwl_ppo_steps_per_s": r["dwl_ppo_steps_per_s"],
                "brax_ppo_steps_per_s": r["brax_ppo_steps_per_s"],
                "dwl_ppo_compile_s": r.get("dwl_ppo_compile_s"),
                "brax_compile_s": r.get("brax_compile_s")})
        if r.get("ratio_dwl_over_raw") is not None:
            out["train_env_ratio"].append(common | {
                "ratio": r["ratio_dwl_over_raw"], "dwl_ppo_steps_per_s": r["dwl_ppo_steps_per_s"],
                "raw_env_steps_per_s": r["raw_env_steps_per_s"]})
    for path in sorted(results.glob("profile_*.json")):
        r = load(path)
        if not r:
            continue
        common = {"card": r.get("card"), "impl": r.get("impl"), "command": r.get("command"),
                  "source": path.name}
        if r.get("parts"):
            out["profile"].append(common | {
                "num_envs": r.get("num_envs"),
                # records before the 16-step default timed 32 steps per part
                "ms_per_rollout": {k: v.get("ms_per_rollout", v.get("ms_per_32_steps"))
                                   for k, v in r["parts"].items()},
                "steps_per_rollout": r.get("steps_per_rollout", 32),
                "compile_s": {k: v["compile_s"] for k, v in r["parts"].items()},
                **{k: r.get(k) for k in ("share_of_iteration", "collision_and_contact_share_of_physics",
                                         "task_and_reset_share_of_env_step",
                                         "ratio_training_over_env_step")}})
        for m in r.get("memory", []):
            if m.get("peak_bytes"):
                out["memory"].append(common | {k: m.get(k) for k in (
                    "num_envs", "peak_bytes", "bytes_per_scene", "bytes_limit",
                    "first_iteration_s", "steps_per_s_second_iteration", "finite", "warnings")})
    for path in sorted(results.glob("compile_cache_*.json")):
        r = load(path)
        if r:
            out["compile"].append(r | {"source": path.name})
    scaling = load(results / "scaling.json")
    out["scaling"] = scaling or {
        "measured": False,
        "reason": "multi-GPU device kinds (2 and 4 GPUs of one host) were not lent in any session "
                  "so far; the sharded path is tested on 4 fake CPU devices "
                  "(tests/test_distributed.py)"}
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=str(ROOT / "docs" / "results"))
    p.add_argument("--out", default=str(ROOT / "runs" / "benchmarks.json"),
                   help="the summary JSON (the repository's own: docs/benchmarks.json)")
    args = p.parse_args(argv)
    report = collect(Path(args.results))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}: " + ", ".join(
        f"{k} {len(v) if isinstance(v, list) else ('measured' if v.get('measured', True) else 'not measured')}"
        for k, v in report.items()))
    return report


if __name__ == "__main__":
    main()
