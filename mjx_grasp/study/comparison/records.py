"""Compact, committed records of the comparison's runs.

runs/ is not committed, so each finished run leaves one small JSON file in the repository,
docs/results/records/<arm>/<method>/s<seed>.json, and every table and figure of the comparison
is drawn from these files alone. A record holds:

    provenance   the git commit, package versions and host that trained the run
    config       the run's full configuration as the current code reads it (train and env
                 config, backend, action projection), and config_hash, a hash of it without
                 the seed: records are pooled only where their hashes agree
    final        success and collisions on the held-out resets and on the boundary set
    time_to_95   evaluation.time_to_target: the first periodic evaluation with >= 95 % success
                 and <= 1 % collisions (censored at the budget when never reached)
    evaluations  the periodic evaluations: env steps, success, collisions
    training     per iteration, cumulative over training: env steps, finished episodes,
                 colliding episodes (the stochastic policy's constraint violations), successes

A configuration that an older run recorded without a field added since is read with that
field's default, which is the behaviour the run had (fields are added switched off), so the
hash of an old run equals that of a new run of the same configuration.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

RECORD_VERSION = 1


def resolved_config(meta: dict) -> dict:
    """A run's ckpt/meta.json configuration, read through the current config classes (the PPO
    family's TrainConfig, or OffPolicyConfig for TD3, DDPG and SAC; missing fields take their
    defaults) and written back as plain JSON values."""
    from mjx_grasp.config import env_config_from_dict
    from mjx_grasp.learn.offpolicy import ALGORITHMS as OFF_POLICY, OffPolicyConfig
    from mjx_grasp.learn.train_config import TrainConfig

    recorded = meta["train_config"]
    config_class = OffPolicyConfig if recorded.get("algorithm") in OFF_POLICY else TrainConfig
    train = dataclasses.asdict(as_train_config(recorded, config_class))
    env = dataclasses.asdict(env_config_from_dict(meta["env_config"]))
    return json.loads(json.dumps({"train_config": train, "env_config": env,
                                  "backend": meta.get("backend"),
                                  "action_projection": meta.get("action_projection", "none")}))


def as_train_config(recorded: dict, config_class):
    """A run's recorded train_config as `config_class`; keys older configs lack take the class's
    defaults, keys it no longer has are dropped."""
    known = {f.name for f in dataclasses.fields(config_class)}
    return config_class(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in recorded.items() if k in known})


def config_hash(config: dict) -> str:
    """12 hex digits of the SHA-256 of the canonical JSON of `config` without the seed."""
    body = json.loads(json.dumps(config))
    body["train_config"].pop("seed", None)
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _cumulative(rows: list[dict]) -> dict:
    steps, episodes, colliding, successes = [], [], [], []
    e = c = s = 0.0
    for r in rows:
        n = float(r.get("episodes") or 0.0)
        e += n
        c += n * float(r.get("constraint_violation_rate") or 0.0)
        s += n * float(r.get("success_rate") or 0.0)
        steps.append(int(r["env_steps"]))
        episodes.append(int(round(e)))
        colliding.append(round(c, 1))
        successes.append(round(s, 1))
    return {"env_steps": steps, "episodes": episodes, "colliding_episodes": colliding,
            "successes": successes}


def _evaluations(rows: list[dict]) -> dict:
    evals = [r for r in rows if r.get("eval_success_rate") is not None]
    return {"env_steps": [int(r["env_steps"]) for r in evals],
            "success": [round(float(r["eval_success_rate"]), 5) for r in evals],
            "collisions": [round(float(r["eval_collision_rate"]), 5) for r in evals],
            "episodes": int(evals[0].get("eval_episodes", 0)) if evals else 0}


def build_record(run_dir: Path, method: str, arm: str, seed: int) -> dict:
    """The record of one finished run directory (summary.json, metrics.jsonl, ckpt/meta.json)."""
    from mjx_grasp.evaluate.plots import read_jsonl

    run_dir = Path(run_dir)
    missing = [p for p in ("summary.json", "metrics.jsonl", "ckpt/meta.json")
               if not (run_dir / p).is_file()]
    if missing:
        raise FileNotFoundError(f"{run_dir} is not a finished run: {', '.join(missing)} missing")
    summary = json.loads((run_dir / "summary.json").read_text())
    meta = json.loads((run_dir / "ckpt" / "meta.json").read_text())
    rows = sorted(read_jsonl(run_dir / "metrics.jsonl"), key=lambda r: r["iteration"])
    config = resolved_config(meta)
    if config["train_config"]["seed"] != seed:
        raise ValueError(f"{run_dir} trained seed {config['train_config']['seed']}, not {seed}")
    boundary = summary.get("boundary") or {}
    ttt = summary.get("time_to_target") or {}
    provenance = summary.get("provenance") or {}
    return {
        "version": RECORD_VERSION, "arm": arm, "method": method, "seed": seed,
        "git_commit": provenance.get("git_commit"), "git_dirty": provenance.get("git_dirty"),
        "packages": provenance.get("packages"), "host": summary.get("host"),
        "device": summary.get("card"), "config_hash": config_hash(config), "config": config,
        "command": _command(summary.get("command", "")),
        "final": {"episodes": summary.get("episodes"), "success": summary.get("success_rate"),
                  "collisions": summary.get("collision_rate"),
                  "boundary_episodes": boundary.get("episodes"),
                  "boundary_success": boundary.get("success_rate"),
                  "boundary_collisions": boundary.get("collision_rate")},
        "time_to_95": {k: ttt.get(k) for k in ("reached", "env_steps", "train_s", "wall_s",
                                                "success", "collisions")},
        "policy_selection": summary.get("policy_selection"),
        "wall_s": summary.get("command_wall_s", summary.get("wall_clock_s")),
        "train_wall_s": summary.get("wall_clock_s"),
        "env_steps": int(rows[-1]["env_steps"]) if rows else 0,
        "evaluations": _evaluations(rows),
        "training": _cumulative(rows),
    }


def _command(command: str) -> str:
    """The training command without this machine's paths: the script and flags after it."""
    words = command.split()
    for i, w in enumerate(words):
        if w.endswith(".py"):
            words = ["python", "experiments/" + Path(w).name, *words[i + 1:]]
            break
    out, skip = [], False
    for w in words:
        if skip:
            skip = False
            continue
        if w == "--out":
            skip = True
            continue
        out.append(w)
    return " ".join(out)


def record_path(records_dir: Path, arm: str, method: str, seed: int) -> Path:
    return Path(records_dir) / arm / method / f"s{seed}.json"


def write_record(record: dict, records_dir: Path) -> Path:
    """Writes `record` atomically to its place under records_dir."""
    from mjx_grasp.runs.run_files import write_atomic

    path = record_path(records_dir, record["arm"], record["method"], record["seed"])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, (json.dumps(record, indent=1, sort_keys=True) + "\n").encode())
    return path


def load_records(records_dir: Path, arm: str) -> dict[str, list[dict]]:
    """Per method of `arm`, its records sorted by seed. Each config_hash is recomputed from the
    record's config read through the current config classes, so that a field added after a
    record was written (at its default) does not set the record apart from new ones."""
    out: dict[str, list[dict]] = {}
    base = Path(records_dir) / arm
    if not base.is_dir():
        return out
    for method_dir in sorted(p for p in base.iterdir() if p.is_dir()):
        recs = [json.loads(p.read_text()) for p in method_dir.glob("s*.json")]
        for r in recs:
            r["config_hash"] = config_hash(resolved_config(r["config"]))
        if recs:
            out[method_dir.name] = sorted(recs, key=lambda r: r["seed"])
    return out


def poolable(records: list[dict]) -> tuple[list[dict], list[dict]]:
    """The records of the most common config hash, and the rest (never pooled with them)."""
    from collections import Counter

    if not records:
        return [], []
    common, _ = Counter(r["config_hash"] for r in records).most_common(1)[0]
    return ([r for r in records if r["config_hash"] == common],
            [r for r in records if r["config_hash"] != common])
