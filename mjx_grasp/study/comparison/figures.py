"""The comparison's figures: training collisions over env steps, time to 95 % and the
success-collision frontier."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_grasp.study.comparison import inference
from mjx_grasp.study.comparison.grid import COLORS, METHODS
from mjx_grasp.study.comparison.rerun import _at


def plot_training_collisions(summary: dict, by_method: dict, path: Path, title: str) -> None:
    """Cumulative colliding training episodes against env steps: mean and 95 % band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method, s in summary.items():
        recs = [r for r in by_method[method] if r["config_hash"] == s["config_hash"]]
        end = min(r["env_steps"] for r in recs)
        grid = np.linspace(0, end, 200)
        ys = np.array([[_at(r["training"]["env_steps"], r["training"]["colliding_episodes"], x)
                        for x in grid] for r in recs])
        mean = ys.mean(0)
        color = COLORS.get(method)
        ax.plot(grid / 1e6, mean, color=color, label=f"{s['label']} ({len(recs)} seeds)")
        if len(recs) > 1:
            half = inference_band(ys)
            ax.fill_between(grid / 1e6, mean - half, mean + half, color=color, alpha=0.2)
    ax.set_xlabel("env steps (M)")
    ax.set_ylabel("colliding training episodes (cumulative)")
    ax.set_title(title)
    _save(fig, ax, path)


def _save(fig, ax, path: Path) -> None:
    import matplotlib.pyplot as plt

    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def inference_band(ys: np.ndarray) -> np.ndarray:
    from scipy import stats

    n = ys.shape[0]
    return stats.t.ppf(0.975, n - 1) * ys.std(0, ddof=1) / np.sqrt(n)


def plot_reached(summary: dict, path: Path, title: str) -> None:
    """Share of seeds that have reached 95 % (Kaplan-Meier, 1 - survival) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method, s in summary.items():
        times = np.array([r["time_to_95"] for r in s["runs"]])
        reached = np.array([r["reached"] for r in s["runs"]])
        event_times, survival = inference.km_curve(times, reached)
        xs = [0.0, *event_times, times.max()]
        ys = [0.0, *(1 - survival), 1 - (survival[-1] if len(survival) else 1.0)]
        ax.step(np.array(xs) / 1e6, ys, where="post", color=COLORS.get(method),
                label=f"{s['label']} ({len(times)} seeds)")
    ax.set_xlabel("env steps (M)")
    ax.set_ylabel("share of seeds that reached 95 %")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    _save(fig, ax, path)


def plot_frontier(points: dict, path: Path) -> None:
    """Final success against collision rate, one curve per method over the cost limits, on the
    held-out resets and on the boundary set, with the seeds' standard deviations as error bars;
    and the late training violations against the final cost limit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def stat(s, key, field="mean"):
        v = s["stats"][key][field]
        return float("nan") if v is None else 100 * v

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    for base, pts in points.items():
        color, name = COLORS.get(base), METHODS[base]["label"]
        for ax, (success, collisions) in zip(axes[:2], (("success", "collisions"),
                                                        ("boundary_success", "boundary_collisions"))):
            xs = [stat(s, collisions) for _, s in pts]
            ys = [stat(s, success) for _, s in pts]
            ax.errorbar(xs, ys, xerr=[stat(s, collisions, "std") for _, s in pts],
                        yerr=[stat(s, success, "std") for _, s in pts], marker="o", capsize=3,
                        color=color, label=name)
            for (limit, s), x, y in zip(pts, xs, ys):
                ax.annotate(f"d={limit:g}", (x, y), fontsize=7, color=color,
                            textcoords="offset points", xytext=(4, 4))
        axes[2].errorbar([limit for limit, _ in pts], [stat(s, "violations_last20") for _, s in pts],
                         yerr=[stat(s, "violations_last20", "std") for _, s in pts], marker="o",
                         capsize=3, color=color, label=name)
    for ax, where in zip(axes[:2], ("held-out resets", "boundary set")):
        ax.set_xlabel(f"collision rate, {where} (%)")
        ax.set_ylabel(f"success, {where} (%)")
        ax.set_title(f"final policy, {where}")
    axes[2].set_xscale("symlog", linthresh=1.0)
    axes[2].set_xlabel("final cost limit d_max")
    axes[2].set_ylabel("colliding training episodes, last 20 % (%)")
    axes[2].set_title("collisions paid while learning")
    for ax in axes[:2]:
        # Rates live in [0, 100] %; the standard deviations' bars are cut there.
        ax.set_xlim(left=-0.03 * ax.get_xlim()[1])
        ax.set_ylim(top=102)
        ax.legend(fontsize=8, title="error bars: std over seeds", title_fontsize=7)
        ax.grid(alpha=0.3)
    _save(fig, axes[2], path)
