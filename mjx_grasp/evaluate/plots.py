"""Training curves (paper Fig. 3-4), several seeds' curves and error traces (Fig. 5) as PNG."""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_jsonl(path) -> list[dict]:
    """The rows of a JSONL log; a last line cut off mid-write (a killed run) is left out, a
    broken line anywhere else is an error naming the file and line."""
    with open(path) as f:
        lines = f.read().split("\n")
    rows = []
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as e:
            if all(not rest.strip() for rest in lines[k + 1:]):
                break
            raise ValueError(f"{path}, line {k + 1}: not JSON ({e})") from e
    return rows


def cost_limit_series(rows: list[dict], constant: float | None = None):
    """(env steps, d_max) as each iteration used it (metrics' `cost_limit`); a log without the
    column (an older run, a learner without a limit) gets `constant` throughout, or None."""
    steps = np.array([r["env_steps"] for r in rows], dtype=float)
    if rows and all("cost_limit" in r for r in rows):
        return steps, np.array([r["cost_limit"] for r in rows], dtype=float)
    if constant is None:
        return None
    return steps, np.full(len(rows), float(constant))


def training_curves(rows: list[dict], out_png, cost_limit: float | None = None, title: str = "",
                    kept_env_steps: int | None = None) -> dict:
    """Reward, cost (with the cost limit of each iteration), success (with the periodic
    evaluations' held-out and boundary-set success, and where the kept policy was evaluated) and
    the multiplier, over env steps. Returns the cost-limit series it drew (None for none)."""
    steps = np.array([r["env_steps"] for r in rows], dtype=float)
    limit = cost_limit_series(rows, cost_limit)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    panels = [("episode_return", "episode reward"), ("episode_cost", "episode cost"),
              ("success_rate", "success rate"), ("lambda", "lambda and m(t)")]
    def series(key):
        # Iterations in which no episode finished carry no episode statistics.
        return [r.get(key, np.nan) if r.get("episodes", 1) > 0 or key in ("lambda", "weight")
                else np.nan for r in rows]

    for ax, (key, label) in zip(axes.ravel(), panels):
        ax.plot(steps, series(key), label="training episodes" if key == "success_rate" else key)
        if key == "episode_cost" and limit is not None:
            ax.plot(*limit, color="r", ls="--", lw=1, label="cost limit d_max")
        if key == "lambda":
            ax.plot(steps, [r.get("weight", np.nan) for r in rows], label="m(t)")
        if key == "success_rate":
            for eval_key, name, marker in (("eval_success_rate", "evaluation, held-out", "o"),
                                           ("eval_boundary_success_rate",
                                            "evaluation, boundary set", "s")):
                at = [(r["env_steps"], r[eval_key]) for r in rows if r.get(eval_key) is not None]
                if at:
                    ax.plot(*zip(*at), marker=marker, ms=3, lw=0.8, label=name)
            if kept_env_steps is not None:
                ax.axvline(kept_env_steps, color="k", ls=":", lw=1, label="kept policy")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return {"cost_limit": limit}


def violation_trace(rows: list[dict], window_env_steps: float = 160_000
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, the training episodes' collision rate over the last `window_env_steps`):
    episodes weigh as they count, iterations that finished none are skipped."""
    rows = [r for r in rows if r.get("episodes")]
    steps = np.array([r["env_steps"] for r in rows], dtype=float)
    episodes = np.cumsum([r["episodes"] for r in rows], dtype=float)
    collided = np.cumsum([r["episodes"] * r["constraint_violation_rate"] for r in rows], dtype=float)
    before = np.searchsorted(steps, steps - window_env_steps, side="right") - 1
    def windowed(total):
        return total - np.where(before >= 0, total[np.maximum(before, 0)], 0.0)
    return steps, windowed(collided) / windowed(episodes)


def seed_curves(runs: list[list[dict]], out_png, title: str = "",
                success_target: float = 0.95, violation_target: float = 0.05,
                last_fraction: float = 0.2):
    """Several seeds of one configuration, each given as its run's metrics rows: each seed's
    periodic held-out and boundary-set evaluation success and its training episodes' collision
    rate (thin lines), the median over the seeds that have a value at each step (bold), and the
    targets."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), sharex=True)
    panels = [("eval_success_rate", "evaluation success, held-out resets"),
              ("eval_boundary_success_rate", "evaluation success, boundary validation set"),
              (None, "training episodes colliding (last 160 k env steps)")]
    for ax, (key, label) in zip(axes, panels):
        traces = []
        for rows in runs:
            if key is None:
                x, y = violation_trace(rows)
            else:
                at = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None]
                if not at:
                    continue
                x, y = (np.array(v, dtype=float) for v in zip(*at))
            traces.append((x, y))
            ax.plot(x, y, color="tab:blue", alpha=0.25, lw=0.8)
        if traces:
            grid = np.unique(np.concatenate([x for x, _ in traces]))
            # a seed counts at the steps it covers, without extrapolation past its last row
            stacked = np.array([np.where(grid <= x[-1], np.interp(grid, x, y), np.nan)
                                for x, y in traces])
            with np.errstate(all="ignore"):
                ax.plot(grid, np.nanmedian(stacked, axis=0), color="tab:blue", lw=2.2,
                        label=f"median of {len(traces)} seeds")
            end = max(x[-1] for x, _ in traces)
        target = violation_target if key is None else success_target
        ax.axhline(target, color="r", ls="--", lw=1, label=f"target {target:.0%}")
        if key is None and traces:
            ax.axvspan((1 - last_fraction) * end, end, color="0.85", zorder=0,
                       label=f"last {last_fraction:.0%} of training")
            ax.set_ylim(0, min(1.0, 4 * violation_target))
        elif key is not None:
            ax.set_ylim(0, 1.02)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right" if key else "upper right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def error_traces(distance, orientation, out_png, dt: float, title: str = ""):
    """Position and orientation error over one episode (Fig. 5)."""
    t = np.arange(len(distance)) * dt
    fig, ax1 = plt.subplots(figsize=(7, 4))
    ax1.plot(t, np.asarray(distance) * 100, color="tab:blue", label="position error")
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("position error (cm)", color="tab:blue")
    ax2 = ax1.twinx()
    ax2.plot(t, orientation, color="tab:orange", label="orientation error")
    ax2.set_ylabel("orientation error (deg)", color="tab:orange")
    ax1.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
