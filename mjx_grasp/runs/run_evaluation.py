"""Evaluating a run's policy: the final held-out and boundary-set evaluation on the backend it
trained on, the periodic evaluations during training, their policy snapshots and the choice
of the kept policy."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mjx_grasp.evaluate import evaluation
from mjx_grasp.envs.backends import make_env
from mjx_grasp.config import EnvConfig, evaluation_config
from mjx_grasp.runs.run_files import write_atomic, write_json


EVAL_SEED_OFFSET = 10_000  # a run's held-out evaluation resets from seed EVAL_SEED_OFFSET + its seed


BOUNDARY_SEED_OFFSET = 30_000  # the final boundary set's joint signs


# The boundary set's joint signs during training (periodic_evaluator), apart from the final
# boundary set's.
BOUNDARY_VALIDATION_SEED_OFFSET = 40_000


BOUNDARY_VALIDATION_EPISODES = 128  # train.py's --eval-boundary-during


def boundary_set(env_config: EnvConfig, episodes: int, seed: int, action_projection: str = "none"):
    """(env, uniforms): the boundary set (evaluation.boundary_uniforms, `episodes` rounded to a
    multiple of 8, joint signs from generator `seed`) and the plain-MuJoCo env that runs it,
    for evaluation.evaluate_native(env, policy, seed=seed, uniforms=uniforms)."""
    uniforms = evaluation.boundary_uniforms(max(1, round(episodes / 8)), seed)
    env = make_env("native", evaluation_config(env_config, len(uniforms)), seed, action_projection)
    return env, uniforms


def boundary_validation(env, uniforms, seed: int, policy) -> dict:
    """The eval_boundary_* statistics of `policy(obs) -> action` on a boundary_set."""
    s = evaluation.summarize(evaluation.evaluate_native(env, policy, seed=seed, uniforms=uniforms))
    return {"eval_boundary_success_rate": s["success_rate"],
            "eval_boundary_collision_rate": s["collision_rate"]}


def evaluate_run(out: Path, backend: str, num_episodes: int, seed: int, impl: str, mjx_policy,
                 *, env_config: EnvConfig, action_projection: str = "none", policy_params=None,
                 boundary_episodes: int = 1000, native_policy=None):
    """Evaluates a finished run on env_config's task, the one it trained on: the exported
    policy.npz with NumPy on plain MuJoCo (backend "native"; `native_policy(obs) -> action`
    instead where given), or `mjx_policy(obs) -> action` in MJX (`mjx_policy(policy_params,
    obs)` if policy_params is given, see evaluation.evaluate_mjx), on the env backends.make_env
    builds (with `action_projection`). The boundary set (evaluation.boundary_uniforms,
    boundary_episodes rounded to a multiple of 8; 0 for none), on the same backend, is added
    as summary["boundary"].
    Returns (summary, eval env)."""
    import jax

    cfg = evaluation_config(env_config, num_episodes)
    if backend == "native":
        from mjx_grasp.evaluate.numpy_policy import NumpyPolicy

        policy = native_policy or NumpyPolicy.load(out / "policy.npz")
        env = make_env(backend, cfg, EVAL_SEED_OFFSET + seed, action_projection)
        result = evaluation.evaluate_native(env, policy, seed=EVAL_SEED_OFFSET + seed)
        env.close()
        summary = evaluation.summarize(result)
        if boundary_episodes:
            benv, uniforms = boundary_set(env_config, boundary_episodes,
                                          BOUNDARY_SEED_OFFSET + seed, action_projection)
            bres = evaluation.evaluate_native(benv, policy, seed=BOUNDARY_SEED_OFFSET + seed,
                                              uniforms=uniforms)
            summary["boundary"] = {**evaluation.summarize(bres),
                                   "corners": evaluation.corner_rates(bres, env_config.reset)}
            benv.close()
    else:
        env = make_env(backend, dataclasses.replace(cfg, impl=impl),
                       action_projection=action_projection)
        run = evaluation.mjx_evaluator(env, mjx_policy)
        result = evaluation.evaluate_mjx(env, mjx_policy, jax.random.PRNGKey(EVAL_SEED_OFFSET + seed),
                                         params=policy_params, compiled=run)
        summary = evaluation.summarize(result)
        if boundary_episodes:
            uniforms = evaluation.boundary_uniforms(max(1, round(boundary_episodes / 8)),
                                                    BOUNDARY_SEED_OFFSET + seed)
            benv = env if len(uniforms) == cfg.num_envs else make_env(
                backend, dataclasses.replace(cfg, impl=impl, num_envs=len(uniforms)),
                action_projection=action_projection)
            bres = evaluation.evaluate_mjx(benv, mjx_policy,
                                           jax.random.PRNGKey(BOUNDARY_SEED_OFFSET + seed),
                                           params=policy_params, uniforms=uniforms,
                                           compiled=run if benv is env else None)
            summary["boundary"] = {**evaluation.summarize(bres),
                                   "corners": evaluation.corner_rates(bres, env_config.reset)}
    write_json(out / "evaluation.json", summary)
    print(evaluation.format_summary(
        {k: v for k, v in summary.items() if k != "boundary"},
        f"evaluation over {num_episodes} episodes ({backend}, deterministic policy):"))
    if "boundary" in summary:
        b = summary["boundary"]
        print(f"  boundary set ({b['episodes']} episodes at the edges of the reset ranges): "
              f"success {b['success_rate']:.3f}, collisions {b['collision_rate']:.3f}; per corner:")
        print(evaluation.format_corners(b["corners"]))
    return summary, env


SNAPSHOTS = "evals"  # the policy of every periodic evaluation, by env steps


def snapshot_path(run_dir: Path, env_steps: int) -> Path:
    return Path(run_dir) / SNAPSHOTS / f"{int(env_steps)}.msgpack"


def save_snapshot(run_dir: Path, env_steps: int, actor_params, normalizer) -> None:
    """The evaluated policy (actor and observation normaliser), written atomically. A resumed
    run writes the snapshots after its checkpoint again, so they always match metrics.jsonl."""
    from flax import serialization

    path = snapshot_path(run_dir, env_steps)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, serialization.to_bytes({"actor": actor_params, "normalizer": normalizer}))


def load_snapshot(run_dir: Path, env_steps: int, actor_params, normalizer):
    """(actor_params, normalizer) of the snapshot, shaped like the given ones."""
    from flax import serialization

    data = snapshot_path(run_dir, env_steps).read_bytes()
    snap = serialization.from_bytes({"actor": actor_params, "normalizer": normalizer}, data)
    return snap["actor"], snap["normalizer"]


def select_policy(out: Path, rows: list[dict], params, normalizer, rule: str, last_env_steps: int):
    """The params of the policy a run keeps (evaluation.select_policy under rule 'best', from
    the snapshot of that evaluation; params["actor"] is replaced) and what was chosen."""
    chosen = evaluation.select_policy(rows) if rule == "best" else None
    if chosen is not None and not snapshot_path(out, chosen["env_steps"]).is_file():
        print(f"[mjx_grasp] the snapshot of the evaluation at {int(chosen['env_steps']):,} env "
              "steps is missing: keeping the last iterate")
        chosen = None
    if chosen is None:
        return params, normalizer, {"rule": rule, "env_steps": last_env_steps, "last_iterate": True}
    actor, normalizer = load_snapshot(out, chosen["env_steps"], params["actor"], normalizer)
    selection = {"rule": rule, "env_steps": int(chosen["env_steps"]),
                 "last_iterate": int(chosen["env_steps"]) == last_env_steps,
                 "eval_success_rate": chosen["eval_success_rate"],
                 "eval_collision_rate": chosen["eval_collision_rate"]}
    at_edges = ""
    if chosen.get("eval_boundary_success_rate") is not None:
        selection.update({k: chosen[k] for k in ("eval_boundary_success_rate",
                                                 "eval_boundary_collision_rate")})
        at_edges = (f"; boundary success {chosen['eval_boundary_success_rate']:.3f}, collisions "
                    f"{chosen['eval_boundary_collision_rate']:.3f}")
    print(f"[mjx_grasp] policy.npz: the policy evaluated at {selection['env_steps']:,} env steps "
          f"(held-out success {chosen['eval_success_rate']:.3f}, collisions "
          f"{chosen['eval_collision_rate']:.3f}{at_edges}); the last iterate is policy_last.npz")
    return {**params, "actor": actor}, normalizer, selection


def periodic_evaluator(backend: str, policy, num_episodes: int, seed: int, env_config: EnvConfig,
                       action_projection: str = "none", seeds: int = 1, run_dirs=None,
                       boundary_episodes: int = 0):
    """evaluate(state) -> eval_* statistics of the deterministic policy on `num_episodes`
    held-out resets (generator seed 20,000 + seed, the same resets every time), for
    training_loop. policy(params, normalizer, obs) -> action is the trainer's. With seeds > 1
    the state is stacked over seeds and a list (one dict per seed) comes back. With run_dirs
    (one per seed) each evaluated policy is saved there (save_snapshot) for select_policy.
    With boundary_episodes (rounded to a multiple of 8), each evaluation also runs a boundary
    set of its own (joint signs from BOUNDARY_VALIDATION_SEED_OFFSET + seed) in plain MuJoCo,
    whatever the backend: eval_boundary_success_rate and eval_boundary_collision_rate."""
    import jax
    import numpy as np

    cfg = evaluation_config(env_config, num_episodes)
    env = make_env(backend, cfg, 20_000 + seed, action_projection)
    act = jax.jit(policy)
    boundary_run = None
    if boundary_episodes:
        boundary_seed = BOUNDARY_VALIDATION_SEED_OFFSET + seed
        benv, uniforms = boundary_set(env_config, boundary_episodes, boundary_seed,
                                      action_projection)

        def boundary_run(params, normalizer):
            return boundary_validation(benv, uniforms, boundary_seed,
                                       lambda obs: np.asarray(act(params, normalizer, obs)))
    if backend == "native":
        def run(params, normalizer):
            return evaluation.evaluate_native(
                env, lambda obs: np.asarray(act(params, normalizer, obs)), seed=20_000 + seed)
    else:
        key = jax.random.PRNGKey(20_000 + seed)
        compiled = evaluation.mjx_evaluator(env, lambda p, obs: policy(*p, obs))

        def run(params, normalizer):
            return evaluation.evaluate_mjx(env, None, key, params=(params, normalizer),
                                           compiled=compiled)

    def one(params, normalizer) -> dict:
        s = evaluation.summarize(run(params, normalizer))
        return {"eval_success_rate": s["success_rate"], "eval_collision_rate": s["collision_rate"],
                "eval_mean_cost": s["mean_cost"], "eval_mean_return": s["mean_return"],
                "eval_min_distance": s["min_distance_mean"],
                "eval_orientation_at_min_distance": s["orientation_at_min_distance_mean"],
                "eval_episodes": s["episodes"],
                **(boundary_run(params, normalizer) if boundary_run else {})}

    def evaluate(state):
        params, normalizer, env_steps = jax.device_get((state.params, state.normalizer,
                                                        state.env_steps))
        per_seed = ([(params, normalizer, env_steps)] if seeds == 1 else
                    [jax.tree.map(lambda x: x[k], (params, normalizer, env_steps))
                     for k in range(seeds)])
        results = []
        for k, (p, n, steps) in enumerate(per_seed):
            if run_dirs is not None:
                save_snapshot(run_dirs[k], int(steps), p["actor"], n)
            results.append(one(p, n))
        return results[0] if seeds == 1 else results

    return evaluate
