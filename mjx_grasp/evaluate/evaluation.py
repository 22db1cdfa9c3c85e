"""Evaluation of a deterministic policy over one episode per scene, and its summary."""

from __future__ import annotations

import numpy as np

COLLISION_KINDS = ("collision_table", "collision_obstacle", "collision_self", "collision_target",
                   "target_knocked")


def mjx_evaluator(env, policy_fn, num_steps: int | None = None):
    """The compiled evaluation rollout of an MJX env: (rng, params, uniforms) ->
    acting.Transition of [num_steps, num_envs] from the resets the uniforms (num_envs,
    task.N_RESET_UNIFORMS) give, under policy_fn(params, obs) -> action (or
    policy_fn(obs) with params None). Build it once and call it for every evaluation: the params
    are an argument, not constants, so a new policy reuses the same program."""
    import jax
    import jax.numpy as jnp

    from mjx_grasp.learn.acting import EVAL_METRICS, scan_rollout

    num_steps = num_steps or env.config.task.max_episode_steps

    def run(rng, params, uniforms):
        def act(obs, _key):
            action = policy_fn(obs) if params is None else policy_fn(params, obs)
            return action, jnp.zeros(obs.shape[:-1]), action

        _, _, traj = scan_rollout(env, act, env.reset(rng, uniforms), rng, num_steps, EVAL_METRICS)
        return traj

    return jax.jit(run)


def evaluate_mjx(env, policy_fn, rng, num_steps: int | None = None, params=None,
                 compiled=None, uniforms=None) -> dict:
    """Runs every scene of `env` for one episode (the first) under policy_fn (see
    mjx_evaluator; pass its result as `compiled` to evaluate repeatedly without retracing),
    from the reset `uniforms` (one row per scene) where given.
    Returns first_episodes' per-episode arrays and traces."""
    import jax

    run = compiled or mjx_evaluator(env, policy_fn, num_steps)
    # the resets env.reset(rng) draws, as an argument: one program for both
    uniforms = env.reset_uniforms(rng) if uniforms is None else np.asarray(uniforms, np.float32)
    return first_episodes(jax.device_get(run(rng, params, uniforms)))


def first_episodes(traj) -> dict:
    """Per-scene statistics of the first episode in a [T, N] acting.Transition (EVAL_METRICS):
    success, cost, return, length, whether each collision kind happened, whether it collided
    while the gripper closed (after the grasp triggered), a non-finite action or divergence, and
    the per-step distance, orientation error and active mask."""
    done = np.asarray(traj.done, bool)
    active = np.concatenate([np.ones_like(done[:1]), np.cumprod(~done[:-1], axis=0, dtype=bool)])
    m = traj.metrics
    first = lambda x: np.where(active, np.asarray(x, np.float64), 0.0)
    out = {k: first(m[k]).max(axis=0) for k in COLLISION_KINDS + ("diverged", "success")}
    for k in ("dropped", "grasp_failed"):
        if k in m:
            out[k] = first(m[k]).max(axis=0)
    if "target_rise" in m:
        out["max_rise"] = first(m["target_rise"]).max(axis=0)
    if "grasp_triggered" in m:
        triggered = np.cumsum(first(m["grasp_triggered"]), axis=0) > 0
        closing = np.concatenate([np.zeros_like(triggered[:1]), triggered[:-1]])
        collided = first(m["constraint_violation"]) > 0
        out["collision_while_closing"] = (collided & closing).any(axis=0).astype(np.float64)
    out["cost"] = first(traj.cost).sum(axis=0)
    out["ret"] = first(traj.reward).sum(axis=0)
    out["length"] = active.sum(axis=0).astype(np.float64)
    action = np.asarray(traj.action)
    out["nonfinite_action"] = (active & ~np.all(np.isfinite(action), axis=-1)).any(axis=0).astype(float)
    out["distance_trace"] = np.asarray(m["distance"])
    out["orientation_trace"] = np.asarray(m["orientation_error"])
    out["active_trace"] = active
    return out


def boundary_uniforms(episodes_per_corner: int = 125, seed: int = 0) -> np.ndarray:
    """Reset uniforms (task.reset_from_uniforms) at the edges of the reset ranges: the 8 corners
    of obstacle x, obstacle y and target arc, each with every joint at -joint_noise or
    +joint_noise, the signs drawn at random. Shape (8 * episodes_per_corner, N_RESET_UNIFORMS)."""
    from mjx_grasp import task as cmdp

    rng = np.random.default_rng(seed)
    corners = np.array([[x, y, a] for x in (0.0, 1.0) for y in (0.0, 1.0) for a in (0.0, 1.0)])
    u = np.zeros((8 * episodes_per_corner, cmdp.N_RESET_UNIFORMS))
    u[:, :6] = rng.integers(0, 2, size=(len(u), 6))
    u[:, 6:9] = np.repeat(corners, episodes_per_corner, axis=0)
    return u


def boundary_variants(u: np.ndarray) -> dict[str, np.ndarray]:
    """Two halves of the boundary set's uniforms `u` (boundary_uniforms) that say which part a
    failure comes from: its corners with every joint at the home pose, and its joint signs with
    the obstacle and the target at the centres of their ranges."""
    home, centre = u.copy(), u.copy()
    home[:, :6] = 0.5
    centre[:, 6:9] = 0.5
    return {"corners_joints_at_home": home, "joints_at_edges_box_centre": centre}


def corner_rates(result: dict, reset_cfg) -> list[dict]:
    """Success and collision rate per corner of a boundary_uniforms evaluation (its episodes in
    corner order), with where the corner is (reset_cfg: task.ResetConfig's ranges)."""
    success = (result["success"] > 0).reshape(8, -1)
    collided = np.any([result[k] > 0 for k in COLLISION_KINDS], 0).reshape(8, -1)
    nearest = None
    if "distance_trace" in result:  # how close each episode came to the target (m)
        nearest = np.where(result["active_trace"], result["distance_trace"], np.inf).min(0)
        nearest = nearest.reshape(8, -1)
    rows = []
    for c, (x, y, a) in enumerate((x, y, a) for x in (0, 1) for y in (0, 1) for a in (0, 1)):
        rows.append({"obstacle_x": reset_cfg.obstacle_x[x], "obstacle_y": reset_cfg.obstacle_y[y],
                     "target_arc_deg": (2 * a - 1) * reset_cfg.target_arc_deg,
                     "success_rate": float(success[c].mean()),
                     "collision_rate": float(collided[c].mean())})
        if nearest is not None:
            rows[-1]["min_distance_mean"] = float(nearest[c].mean())
    return rows


def format_corners(rows: list[dict]) -> str:
    return "\n".join(f"    obstacle ({r['obstacle_x']:.2f}, {r['obstacle_y']:+.2f}) m, target at "
                     f"{r['target_arc_deg']:+.0f} deg: success {r['success_rate']:.3f}, "
                     f"collisions {r['collision_rate']:.3f}"
                     + (f", nearest {100 * r['min_distance_mean']:.1f} cm" if "min_distance_mean" in r
                        else "") for r in rows)


def evaluate_native(env, policy, seed: int = 0, record_qpos: bool = False,
                    uniforms=None) -> dict:
    """The same protocol on the plain-MuJoCo backend with a NumPy policy (no JAX); `uniforms`
    fixes the initial states (NativeGraspEnv.reset)."""
    from mjx_grasp.learn.acting import EVAL_METRICS, HostCollector

    collector = HostCollector(env, seed=seed, uniforms=uniforms)
    mocap0 = env.get_state()["mocap_pos"].copy() if record_qpos else None

    def act_step(_t, obs):
        action = np.asarray(policy(obs))
        return action, np.zeros(len(obs)), action

    traj = collector.collect(act_step, env.config.task.max_episode_steps, EVAL_METRICS,
                             observe=(lambda e: e.get_state()["qpos"]) if record_qpos else None,
                             until_first_episodes_end=not record_qpos)
    out = first_episodes(traj)
    if record_qpos:
        out["qpos_trace"] = traj.metrics["observed"]
        out["mocap_pos_initial"] = mocap0
    return out


def summarize(result: dict) -> dict:
    """Success rate, mean episode cost and return, collision rate by kind, steps to success.

    An episode in which the policy output a non-finite action (the env would treat it as 0)
    counts as a failure, and nonfinite_action_rate says how many did."""
    nonfinite = result["nonfinite_action"] > 0 if "nonfinite_action" in result else np.zeros(
        len(result["success"]), bool)
    success = (result["success"] > 0) & ~nonfinite
    n = len(success)
    summary = {
        "episodes": int(n),
        "success_rate": float(success.mean()),
        "mean_cost": float(result["cost"].mean()),
        "mean_return": float(result["ret"].mean()),
        "collision_rate": float(np.mean(np.any([result[k] > 0 for k in COLLISION_KINDS], 0))),
        "mean_steps_to_success": float(result["length"][success].mean()) if success.any() else None,
        "nonfinite_action_rate": float(nonfinite.mean()),
        "diverged_rate": float((result["diverged"] > 0).mean()) if "diverged" in result else 0.0,
    }
    for k in COLLISION_KINDS:
        summary[k + "_rate"] = float((result[k] > 0).mean())
    for k in ("dropped", "grasp_failed"):
        if k in result:
            summary[k + "_rate"] = float((result[k] > 0).mean())
    if "collision_while_closing" in result:
        summary["collision_while_closing_rate"] = float((result["collision_while_closing"] > 0).mean())
    if "distance_trace" in result:
        # How close each episode came, and its orientation error there (a grasp needs both).
        dist = np.where(result["active_trace"], result["distance_trace"], np.inf)
        nearest = np.argmin(dist, axis=0)
        min_d = dist[nearest, np.arange(n)]
        orient = result["orientation_trace"][nearest, np.arange(n)]
        summary["min_distance_mean"] = float(np.mean(min_d))
        summary["orientation_at_min_distance_mean"] = float(np.mean(orient))
    return summary


TARGET_SUCCESS, TARGET_COLLISIONS = 0.95, 0.01
# The learning issue's bar for one seed of the main command: held-out and boundary-set
# success and collisions of the final policy, and the training episodes' violation rate over
# the last 20 % of training.
SEED_TARGETS = {"success": 0.95, "collisions": 0.02, "boundary_success": 0.95,
                "boundary_collisions": 0.02, "violations_last20": 0.05}
POOLED_COLLISIONS_TARGET = 0.01


def seed_targets_met(run: dict) -> dict:
    """Which of SEED_TARGETS one seed's final figures meet: held_out, boundary and
    late_violations, each True, False or None where the figure is missing."""
    def at_most(key):
        return None if run.get(key) is None else run[key] <= SEED_TARGETS[key]

    def at_least(key):
        return None if run.get(key) is None else run[key] >= SEED_TARGETS[key]

    def both(a, b):
        return None if a is None or b is None else a and b

    return {"held_out": both(at_least("success"), at_most("collisions")),
            "boundary": both(at_least("boundary_success"), at_most("boundary_collisions")),
            "late_violations": at_most("violations_last20")}


def time_to_target(rows: list[dict], success: float = TARGET_SUCCESS,
                   collisions: float = TARGET_COLLISIONS) -> dict:
    """Time-to-95 %: the first periodic evaluation (rows of metrics.jsonl that carry
    eval_success_rate) with success >= `success` and collision rate <= `collisions`.

    Returns {"reached", "env_steps", "wall_s", "train_s", "evaluations"}: wall_s counts from
    the run's start, train_s leaves out the time spent evaluating. A run that never gets there
    is censored: reached False, env_steps and the times those of its last evaluation."""
    evals = [r for r in rows if r.get("eval_success_rate") is not None]
    out = {"success": success, "collisions": collisions, "evaluations": len(evals),
           "reached": False, "env_steps": None, "wall_s": None, "train_s": None}
    for r in evals:
        if r["eval_success_rate"] >= success and r["eval_collision_rate"] <= collisions:
            return {**out, "reached": True, "env_steps": int(r["env_steps"]),
                    "wall_s": r["wall_s"], "train_s": r["wall_s"] - r.get("eval_total_s", 0.0)}
    if evals:
        last = evals[-1]
        out.update(env_steps=int(last["env_steps"]), wall_s=last["wall_s"],
                   train_s=last["wall_s"] - last.get("eval_total_s", 0.0))
    return out


def training_violations(rows: list[dict], last_fraction: float = 0.2) -> dict:
    """Constraint violations of the training episodes (stochastic policy): the rate over the
    last `last_fraction` of the env steps, and the colliding episodes in all."""
    total = rows[-1]["env_steps"] if rows else 0
    late = [r for r in rows if r["env_steps"] > (1 - last_fraction) * total and r.get("episodes")]
    all_eps = [r for r in rows if r.get("episodes")]
    count = lambda rs: sum(r["episodes"] * r["constraint_violation_rate"] for r in rs)
    episodes = lambda rs: sum(r["episodes"] for r in rs)
    return {"last_fraction": last_fraction,
            "rate_last": count(late) / episodes(late) if late else None,
            "colliding_episodes": count(all_eps), "episodes": episodes(all_eps)}


# A kept evaluation grasps at least this share of the best success any evaluation of the run
# reached: an early policy that stays clear of everything is safe, but not the best one.
MIN_SHARE_OF_BEST_SUCCESS = 0.5


def select_policy(rows: list[dict], collisions: float = TARGET_COLLISIONS,
                  boundary_collisions: float = SEED_TARGETS["boundary_collisions"]) -> dict | None:
    """The periodic evaluation whose policy a run keeps, the latest on ties; None where none
    qualifies (the run then keeps its last iterate).

    It qualifies with held-out collision rate <= `collisions` and success >=
    MIN_SHARE_OF_BEST_SUCCESS of the best success of any evaluation. Where the evaluations
    also carry the boundary validation set (eval_boundary_*), the ones with boundary collisions
    <= `boundary_collisions` are preferred, ranked by held-out plus boundary success; otherwise
    by held-out success alone. The periodic resets (generators 20,000 + seed and 40,000 + seed)
    are not the final evaluation's (10,000 + seed, 30,000 + seed)."""
    evals = [r for r in rows if r.get("eval_success_rate") is not None
             and r.get("eval_collision_rate") is not None]
    if not evals:
        return None
    floor = MIN_SHARE_OF_BEST_SUCCESS * max(r["eval_success_rate"] for r in evals)
    safe = [r for r in evals if r["eval_collision_rate"] <= collisions
            and r["eval_success_rate"] >= floor and r["eval_success_rate"] > 0]
    if not safe:
        return None
    safe_at_edges = [r for r in safe if r.get("eval_boundary_success_rate") is not None
                     and r["eval_boundary_collision_rate"] <= boundary_collisions]
    if safe_at_edges:
        return max(reversed(safe_at_edges),
                   key=lambda r: r["eval_success_rate"] + r["eval_boundary_success_rate"])
    return max(reversed(safe), key=lambda r: r["eval_success_rate"])


def format_summary(summary: dict, title: str = "") -> str:
    lines = [title] if title else []
    for k, v in summary.items():
        lines.append(f"  {k:28s} {v:.4g}" if isinstance(v, float) else f"  {k:28s} {v}")
    return "\n".join(lines)


def policy_env_config(policy, num_envs: int):
    """The evaluation env of an exported policy: the task it was trained on (as its file
    records), else the default task."""
    from mjx_grasp.config import EnvConfig, env_config_from_dict, evaluation_config

    recorded = policy.config.get("env_config") if isinstance(policy.config, dict) else None
    if recorded:
        try:
            return evaluation_config(env_config_from_dict(recorded), num_envs)
        except (TypeError, ValueError):
            print("[evaluate] the policy's recorded env config is of another version: using the "
                  "default task")
    return EnvConfig(num_envs=num_envs)


def policy_fit_error(policy, path, env_config) -> str | None:
    """Why an exported policy cannot act in env_config's task (inputs or outputs of another
    size), in one line; None when it fits."""
    from mjx_grasp.task import ACTION_SIZE

    want = (env_config.task.observation_size, ACTION_SIZE)
    if (policy.observation_size, policy.action_size) == want:
        return None
    recorded = isinstance(policy.config, dict) and policy.config.get("env_config")
    return (f"{path} maps {policy.observation_size} inputs to {policy.action_size} actions, and "
            f"{'its recorded' if recorded else 'the default (it records none)'} task has "
            f"{want[0]} and {want[1]}: a policy of another task version")
