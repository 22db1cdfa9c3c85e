"""The policy a finished run keeps with and without the boundary set in --select best.

    python experiments/reselect.py runs/seeds/NAME/s* --name NAME

`--select best` keeps the policy of one periodic evaluation (evaluation.select_policy). It
ranks them on the held-out periodic resets alone where they carry no boundary set, as before
train.py's --eval-boundary-during, and on held-out plus boundary success where they do. For each
run this script fills in the boundary set of every snapshot the run kept (RUN/evals/) where its
metrics.jsonl lacks it (16 episodes per corner, joint signs from generator 40,000 + seed, plain
MuJoCo and the exported NumPy policy, as in training), applies both rules, and gives the final
evaluation of each choice as train.py makes it (1,000 held-out resets from 10,000 + seed, the
1,000-episode boundary set from 30,000 + seed), evaluating the choice the run did not keep.
The choice leaves training untouched, so a run's two rows are the same seed trained once.
Writes runs/results/reselect_NAME.json and .md (or --results DIR, docs/results for the repository's own); the runs are not changed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mjx_grasp.evaluate import evaluation, plots  # noqa: E402
from mjx_grasp.runs import run_files  # noqa: E402
from mjx_grasp.config import env_config_from_dict  # noqa: E402
from mjx_grasp.runs.export import export_policy  # noqa: E402
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy  # noqa: E402

def snapshot_policy(run: Path, env_steps: int, config: dict, normalize: bool, scratch: Path):
    from flax import serialization

    snap = serialization.msgpack_restore(run_files.snapshot_path(run, env_steps).read_bytes())
    path = scratch / f"{run.name}_{env_steps}.npz"
    export_policy(path, snap["actor"], types.SimpleNamespace(**snap["normalizer"]), normalize,
                  config)
    return NumpyPolicy.load(path)


RULES = ("held_out", "held_out_and_boundary")  # select_policy without and with eval_boundary_*
BOUNDARY_KEYS = ("eval_boundary_success_rate", "eval_boundary_collision_rate")


def reselect(run: Path, scratch: Path, episodes: int) -> dict:
    """The env steps and final figures of the policy each of RULES keeps for one run."""
    import numpy as np

    summary = json.loads((run / "summary.json").read_text())
    kept = np.load(run / "policy.npz")
    config = json.loads(str(kept["config_json"]))
    normalize = bool(kept["normalize_obs"])
    env_config = env_config_from_dict(config["env_config"])
    seed = int(config["train_config"]["seed"])
    rows = [r for r in plots.read_jsonl(run / "metrics.jsonl")
            if r.get("eval_success_rate") is not None]
    missing = [r for r in rows if r.get("eval_boundary_success_rate") is None]
    if missing:  # periodic_evaluator's boundary set, one env for every snapshot
        boundary_seed = run_files.BOUNDARY_VALIDATION_SEED_OFFSET + seed
        env, uniforms = run_files.boundary_set(env_config, episodes, boundary_seed,
                                               config.get("action_projection", "none"))
        for r in missing:
            r.update(run_files.boundary_validation(
                env, uniforms, boundary_seed,
                snapshot_policy(run, int(r["env_steps"]), config, normalize, scratch)))
        env.close()
    recorded = int(summary["policy_selection"]["env_steps"])
    final = {recorded: {"success": summary["success_rate"],
                        "collisions": summary["collision_rate"],
                        "boundary_success": summary["boundary"]["success_rate"],
                        "boundary_collisions": summary["boundary"]["collision_rate"]}}
    last = int(summary["env_steps"])
    out = {"run": run.name, "seed": seed, "recorded": recorded, "rules": {},
           "validation": [{k: r[k] for k in ("env_steps", "eval_success_rate",
                                             "eval_collision_rate", *BOUNDARY_KEYS)}
                          for r in rows]}
    for rule in RULES:
        view = rows if rule == "held_out_and_boundary" else [
            {k: v for k, v in r.items() if k not in BOUNDARY_KEYS} for r in rows]
        chosen = evaluation.select_policy(view)
        steps = int(chosen["env_steps"]) if chosen else last
        if steps not in final:
            if not run_files.snapshot_path(run, steps).is_file():
                raise SystemExit(f"reselect.py: error: {run} has no snapshot at {steps:,} env "
                                 "steps (the last iterate is not one): not comparable")
            policy = snapshot_policy(run, steps, config, normalize, scratch)
            s, _ = run_files.evaluate_run(scratch, "native", summary["episodes"], seed, "jax",
                                          None, env_config=env_config, native_policy=policy,
                                          boundary_episodes=summary["boundary"]["episodes"])
            final[steps] = {"success": s["success_rate"], "collisions": s["collision_rate"],
                            "boundary_success": s["boundary"]["success_rate"],
                            "boundary_collisions": s["boundary"]["collision_rate"]}
        out["rules"][rule] = {"env_steps": steps, **final[steps]}
    return out


def table(name: str, command: str, results: list[dict]) -> str:
    pct = lambda v: f"{100 * v:.1f} %"
    both = lambda r, a, b: f"{pct(r[a])} / {pct(r[b])}"
    lines = [f"# reselect_{name}", "", f"`{command}`", "",
             "The policy `--select best` keeps on the held-out periodic evaluations alone (the "
             "rule before the boundary set joined them) and on both: where it was taken and its "
             "final evaluation (1,000 held-out resets; the 1,000-episode boundary set).", "",
             "| seed | held-out rule: kept at | held-out success / collisions | boundary "
             "success / collisions | both sets: kept at | held-out | boundary |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        h, b = r["rules"]["held_out"], r["rules"]["held_out_and_boundary"]
        lines.append(f"| {r['seed']} | {h['env_steps']:,} | {both(h, 'success', 'collisions')} | "
                     f"{both(h, 'boundary_success', 'boundary_collisions')} | {b['env_steps']:,} "
                     f"| {both(b, 'success', 'collisions')} | "
                     f"{both(b, 'boundary_success', 'boundary_collisions')} |")
    target = evaluation.SEED_TARGETS
    meets = lambda s: (s["boundary_success"] >= target["boundary_success"]
                       and s["boundary_collisions"] <= target["boundary_collisions"])
    mean = lambda rule, k: pct(statistics.mean(r["rules"][rule][k] for r in results))
    count = lambda rule: sum(meets(r["rules"][rule]) for r in results)
    moved = sum(r["rules"]["held_out"]["env_steps"] != r["rules"]["held_out_and_boundary"]["env_steps"]
                for r in results)
    lines += ["", f"{len(results)} runs; the two rules keep different policies in {moved}. Mean "
              f"over the runs, held-out rule -> both sets: held-out success "
              f"{mean('held_out', 'success')} -> {mean('held_out_and_boundary', 'success')}, "
              f"collisions {mean('held_out', 'collisions')} -> "
              f"{mean('held_out_and_boundary', 'collisions')}; boundary success "
              f"{mean('held_out', 'boundary_success')} -> "
              f"{mean('held_out_and_boundary', 'boundary_success')}, collisions "
              f"{mean('held_out', 'boundary_collisions')} -> "
              f"{mean('held_out_and_boundary', 'boundary_collisions')}; runs at the boundary "
              f"set's per-seed target {count('held_out')} -> {count('held_out_and_boundary')}.", ""]
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run directories of experiments/train.py")
    p.add_argument("--name", required=True, help="names the results: reselect_NAME.json and .md")
    p.add_argument("--results", type=Path, default=ROOT / "runs" / "results",
                   help="where the tables go (the repository's own: --results docs/results)")
    p.add_argument("--episodes", type=int, default=run_files.BOUNDARY_VALIDATION_EPISODES,
                   help="boundary-set episodes per snapshot (default %(default)s, as in training)")
    args = p.parse_args(argv)
    for run in args.runs:
        missing = [f for f in ("summary.json", "policy.npz", "metrics.jsonl", "evals")
                   if not (run / f).exists()]
        if missing:
            p.error(f"{run} is not a finished run of experiments/train.py with snapshots "
                    f"(no {', '.join(missing)})")
    command = run_files.command_line(["experiments/reselect.py",
                                      *(sys.argv[1:] if argv is None else argv)])
    results = []
    with tempfile.TemporaryDirectory() as scratch:
        for run in sorted(args.runs):
            r = reselect(run, Path(scratch), args.episodes)
            results.append(r)
            h, b = r["rules"]["held_out"], r["rules"]["held_out_and_boundary"]
            print(f"[reselect] {run}: held-out rule {h['env_steps']:,} (boundary "
                  f"{h['boundary_success']:.3f}), both sets {b['env_steps']:,} (boundary "
                  f"{b['boundary_success']:.3f})", flush=True)
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / f"reselect_{args.name}.json").write_text(json.dumps(
        {"command": command, "provenance": run_files.provenance(), "runs": results}, indent=1))
    (args.results / f"reselect_{args.name}.md").write_text(table(args.name, command, results))
    return results


if __name__ == "__main__":
    main()
