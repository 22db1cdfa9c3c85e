"""The policy a finished run keeps with and without the boundary set in --select best
(experiments/reselect.py): each rule's choice among the run's snapshots and its final
evaluation, as train.py makes it."""

from __future__ import annotations

import json
import types
from pathlib import Path

from mjx_grasp.config import env_config_from_dict
from mjx_grasp.evaluate import evaluation, plots
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy
from mjx_grasp.runs import run_evaluation
from mjx_grasp.runs.export import export_policy
from mjx_grasp.study import seed_tables


def snapshot_policy(run: Path, env_steps: int, config: dict, normalize: bool, scratch: Path):
    from flax import serialization

    snap = serialization.msgpack_restore(run_evaluation.snapshot_path(run, env_steps).read_bytes())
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
        boundary_seed = run_evaluation.BOUNDARY_VALIDATION_SEED_OFFSET + seed
        env, uniforms = run_evaluation.boundary_set(env_config, episodes, boundary_seed,
                                               config.get("action_projection", "none"))
        for r in missing:
            r.update(run_evaluation.boundary_validation(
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
            if not run_evaluation.snapshot_path(run, steps).is_file():
                raise ValueError(f"{run} has no snapshot at {steps:,} env steps (the last "
                                 "iterate is not one): not comparable")
            policy = snapshot_policy(run, steps, config, normalize, scratch)
            s, _ = run_evaluation.evaluate_run(scratch, "native", summary["episodes"], seed, "jax",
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
    mean = lambda rule, k: pct(seed_tables.mean_ci([r["rules"][rule][k] for r in results])[0])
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
