"""Evaluation of a deterministic policy over one episode per scene, and its summary."""

from __future__ import annotations

import numpy as np

COLLISION_KINDS = ("collision_table", "collision_obstacle", "collision_self", "collision_target",
                   "target_knocked")


def evaluate_mjx(env, policy_fn, rng, num_steps: int | None = None, params=None) -> dict:
    """Runs every scene of `env` for one episode (the first) under policy_fn(obs) -> action, or
    policy_fn(params, obs) when `params` is given: then the params are an argument of the
    compiled rollout rather than constants in it, so evaluating another seed's params compiles
    the same program (a hit in the persistent compilation cache).

    Returns per-episode arrays (success, cost, return, length, collision kinds) and the per-step
    distance and orientation error of every scene while its first episode lasts.
    """
    import jax
    import jax.numpy as jnp

    num_steps = num_steps or env.config.task.episode_length

    def run(rng, params):
        act = policy_fn if params is None else (lambda obs: policy_fn(params, obs))
        state = env.reset(rng)
        n = env.config.num_envs
        zeros = jnp.zeros(n)
        init = dict(active=jnp.ones(n, bool), success=zeros, cost=zeros, ret=zeros, length=zeros,
                    nonfinite_action=zeros, diverged=zeros, **{k: zeros for k in COLLISION_KINDS})

        def one(carry, _):
            state, acc = carry
            action = act(state.obs)
            nxt = env.step(state, action)
            a = acc["active"]
            m = nxt.metrics
            new = dict(acc)
            bad = ~jnp.all(jnp.isfinite(action), axis=-1)
            new["nonfinite_action"] = jnp.where(a & bad, 1.0, acc["nonfinite_action"])
            for k in COLLISION_KINDS + ("diverged",):
                new[k] = jnp.where(a, jnp.maximum(acc[k], m[k]), acc[k])
            new["success"] = jnp.where(a, m["success"], acc["success"])
            new["cost"] = jnp.where(a, acc["cost"] + nxt.cost, acc["cost"])
            new["ret"] = jnp.where(a, acc["ret"] + nxt.reward, acc["ret"])
            new["length"] = jnp.where(a, acc["length"] + 1, acc["length"])
            new["active"] = a & ~nxt.done
            trace = (m["distance"], m["orientation_error"], a)
            return (nxt, new), trace

        (_, acc), (dist, orient, active) = jax.lax.scan(one, (state, init), None, length=num_steps)
        return acc, dist, orient, active

    acc, dist, orient, active = jax.jit(run)(rng, params)
    out = {k: np.asarray(v) for k, v in acc.items()}
    out["distance_trace"] = np.asarray(dist)
    out["orientation_trace"] = np.asarray(orient)
    out["active_trace"] = np.asarray(active)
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


def evaluate_native(env, policy, seed: int = 0, record_qpos: bool = False,
                    uniforms=None) -> dict:
    """The same protocol on the plain-MuJoCo backend with a NumPy policy (no JAX); `uniforms`
    fixes the initial states (NativeGraspEnv.reset)."""
    n = env.config.num_envs
    obs = env.reset(seed=seed, uniforms=uniforms)
    acc = dict(active=np.ones(n, bool), success=np.zeros(n), cost=np.zeros(n), ret=np.zeros(n),
               length=np.zeros(n), nonfinite_action=np.zeros(n), diverged=np.zeros(n),
               **{k: np.zeros(n) for k in COLLISION_KINDS})
    dist, orient, active, qpos = [], [], [], []
    mocap0 = env.get_state()["mocap_pos"].copy() if record_qpos else None
    for _ in range(env.config.task.episode_length):
        if record_qpos:
            qpos.append(env.get_state()["qpos"].copy())
        action = np.asarray(policy(obs))
        obs, reward, cost, terminated, truncated, info = env.step(action)
        m, a = info["metrics"], acc["active"].copy()
        bad = ~np.all(np.isfinite(action), axis=-1)
        acc["nonfinite_action"] = np.where(a & bad, 1.0, acc["nonfinite_action"])
        for k in COLLISION_KINDS + ("diverged",):
            acc[k] = np.where(a, np.maximum(acc[k], m[k]), acc[k])
        acc["success"] = np.where(a, m["success"], acc["success"])
        acc["cost"] = np.where(a, acc["cost"] + cost, acc["cost"])
        acc["ret"] = np.where(a, acc["ret"] + reward, acc["ret"])
        acc["length"] = np.where(a, acc["length"] + 1, acc["length"])
        acc["active"] = a & ~(terminated | truncated)
        dist.append(m["distance"])
        orient.append(m["orientation_error"])
        active.append(a)
    out = dict(acc)
    out["distance_trace"] = np.array(dist)
    out["orientation_trace"] = np.array(orient)
    out["active_trace"] = np.array(active)
    if record_qpos:
        out["qpos_trace"] = np.array(qpos)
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


def format_summary(summary: dict, title: str = "") -> str:
    lines = [title] if title else []
    for k, v in summary.items():
        lines.append(f"  {k:28s} {v:.4g}" if isinstance(v, float) else f"  {k:28s} {v}")
    return "\n".join(lines)
