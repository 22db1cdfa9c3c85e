"""The report's figures (paper Fig. 3-4 analogues): per method, each seed's training curve
smoothed with a trailing moving average, interpolated onto a common grid of env steps, then
mean +- std over seeds. Curves need per-iteration rows, so runs carried over from an earlier
report's records are not in them; while any such run is in the report, the earlier figures stay.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from mjx_grasp.comparison.grid import COLORS, PAPER_UPDATE, is_sweep
from mjx_grasp.comparison.stats import seed_curves

# Methods drawn with the sweep points, as the references they vary.
SWEEP_REFERENCES = ("dwl_ppo", "ppo_lag", "pid_lag")


def common_cost_limit(results: dict) -> float | None:
    """The d_max most of these methods' runs record (the cost figures' reference line)."""
    limits = Counter(r["aggregate"]["cost_limit"] for r in results.values())
    return limits.most_common(1)[0][0] if limits else None


def figure_specs(results: dict) -> dict:
    """name -> (metric key, y label, reference line, title, the methods drawn)."""
    main = {m: r for m, r in results.items() if not is_sweep(m)}
    specs = {
        "reward": ("episode_return", "training episode reward", None, "Fig. 3 analogue: episode reward", main),
        "cost": ("episode_cost", "training episode cost", common_cost_limit(main),
                 "Fig. 4 analogue: episode cost", main),
        "success": ("success_rate", "training success rate", None, "success rate", main),
        "lambda": ("lambda", "Lagrange multiplier lambda (symlog)", None, "Lagrange multiplier", main),
    }
    sweep = {m: r for m, r in results.items() if is_sweep(m) or m in SWEEP_REFERENCES}
    if len(sweep) > 2:
        specs["sweep_success"] = ("success_rate", "training success rate", None,
                                  "m0/mf and d_max sweep: success rate", sweep)
        specs["sweep_cost"] = ("episode_cost", "training episode cost", common_cost_limit(sweep),
                               "m0/mf and d_max sweep: episode cost", sweep)
    return specs


def figure_path(fig_dir: Path, name: str) -> Path:
    return fig_dir / f"reproduce_{name}.png"


def keeps_earlier_figures(results: dict, fig_dir: Path, names) -> bool:
    """Whether the earlier figures stay: some run lacks its log and they all exist."""
    carried = any(run["carried_over"] for res in results.values() for run in res["runs"])
    return carried and all(figure_path(fig_dir, name).exists() for name in names)


def plot(results: dict, key: str, ylabel: str, path: Path, total_steps: int, window: int,
         hline: float | None = None, title: str = "", skip_empty: bool = True, logy: bool = False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0, total_steps, 400)
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for method, (mu, sd, n) in seed_curves(results, key, grid, window, skip_empty).items():
        c = COLORS.get(method)
        ax.plot(grid / 1e6, mu, color=c, lw=1.6, label=f"{results[method]['label']} ({n} seeds)")
        lo, hi = mu - sd, mu + sd
        if key != "episode_return":  # costs, rates and lambda are >= 0
            lo = np.maximum(lo, 0.0)
        if key == "success_rate":
            hi = np.minimum(hi, 1.0)
        ax.fill_between(grid / 1e6, lo, hi, color=c, alpha=0.18, lw=0)
    if hline is not None:
        ax.axhline(hline, color="k", ls="--", lw=1, label=f"cost limit d_max = {hline:g}")
    ax.set_xlabel("env steps (millions)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(0, total_steps / 1e6)
    ax.grid(alpha=0.3)
    if logy:
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
    ax.set_title(title, fontsize=10)
    sec = ax.secondary_xaxis("top", functions=(lambda m: m * 1e6 / PAPER_UPDATE,
                                               lambda u: u * PAPER_UPDATE / 1e6))
    sec.set_xlabel(f"paper updates ({PAPER_UPDATE:,} env steps)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw(specs: dict, fig_dir: Path, total_steps: int, window: int,
         steps_per_iteration: int | None) -> None:
    """Every figure of `specs`; the titles name the PPO family's env steps per iteration."""
    per_iteration = (f" (PPO family: {steps_per_iteration:,} env steps each)"
                     if steps_per_iteration else "")
    for name, (key, ylabel, hline, title, methods) in specs.items():
        plot(methods, key, ylabel, figure_path(fig_dir, name), total_steps, window, hline,
             title=f"{title} during training" + (" (stochastic policy)" if key != "lambda" else "")
                   + f"\nmean ± std over seeds, moving average of {window} iterations" + per_iteration,
             skip_empty=(key != "lambda"), logy=(key == "lambda"))
