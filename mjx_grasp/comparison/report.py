"""The old learner's grid report: docs/results/old_learner_grid.md (Markdown), docs/results/reproduce.json (every run's
record, which a later report can carry over) and the figures.

Every number in the prose is computed from the aggregated runs (stats.aggregate), their recorded
configs and summaries, the task's definition (mjx_grasp.task.TaskConfig) or the paper's reported
values (grid.PAPER_*); what the data cannot give is left out. The statistics' definitions are in
mjx_grasp.comparison.stats.
"""

from __future__ import annotations

import json
import os
import platform
from collections import Counter
from pathlib import Path

from mjx_grasp import lagrange
from mjx_grasp.comparison import figures
from mjx_grasp.comparison.grid import (DEFAULT_METHODS, ISSUE_SEEDS, OFFPOLICY, PAPER_FOR,
                                       PAPER_PROTOCOL, PAPER_TABLE2, PAPER_UPDATE, TRAIN, family,
                                       is_sweep)
from mjx_grasp.comparison.schedule import DEFAULT_PARALLEL, DEFAULT_SEEDS, DEFAULT_TOTAL_STEPS
from mjx_grasp.comparison.stats import (DEFAULT_COST_LIMIT, FINAL_FRACTION, SAMPLE_THRESHOLDS,
                                        SUCCESS_THRESHOLD, as_train_config, differ, mean_std)
from mjx_grasp.run_files import EVAL_SEED_OFFSET
from mjx_grasp.task import TaskConfig
from mjx_grasp.train import TrainConfig

FINAL = f"final-{FINAL_FRACTION:.0%}"  # column label: "final-10%"
FINAL_SPAN = f"{100 * FINAL_FRACTION:g} %"  # in prose: "the last 10 % of training"
# PPO seeds in the degenerate optimum of driving into the table (last FINAL_FRACTION of training).
CRASH_MIN_COST, CRASH_MAX_SUCCESS, CRASH_MIN_TABLE_RATE = 90.0, 0.05, 0.5
NEAR_ALWAYS = 0.95  # evaluation success of runs taken as "always succeeds"
FAILED_SEED_SUCCESS = 0.5
MULTIPLIER_NAMES = {"adam": "Adam", "pid": "PID", "dual_ascent": "dual-ascent"}
OUTCOMES = ("collision_table", "collision_obstacle", "collision_self", "collision_target", "target_knocked")


# -------------------------------------------------------------------------------- formatting

def fmt(ms: dict, digits: int = 1, pct: bool = False, unit: str = "") -> str:
    if ms is None or ms.get("mean") is None:
        return "n/a"
    m, s = ms["mean"], ms["std"]
    unit = " %" if pct else unit
    if pct:
        m, s = 100 * m, 100 * s
    if ms.get("n") == 1:  # one seed: no spread to show
        return f"{m:,.{digits}f}{unit} (1 seed)"
    return f"{m:,.{digits}f} ± {s:,.{digits}f}{unit}"


def steps_str(x: float | None) -> str:
    return "never" if x is None else f"{x / 1e6:.2f} M"


def conv_str(c: dict) -> str:
    if not c["converged"]:
        return "not converged"
    return f"{c['env_steps'] / 1e6:.2f} M steps = {c['paper_updates']:.0f} updates"


def seed_list(seeds) -> str:
    """0, 1, 2, 3, 5 -> '0-3, 5'."""
    seeds, parts = sorted(seeds), []
    for s in seeds:
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in parts)


def value_range(values, fmt_spec: str = ",.0f") -> str | None:
    """'1,000' or '35-49'; None without values."""
    values = sorted(v for v in values if v is not None)
    if not values:
        return None
    lo, hi = format(values[0], fmt_spec), format(values[-1], fmt_spec)
    return lo if lo == hi else f"{lo}-{hi}"


def factor_str(f: float) -> str:
    """4 -> '4', 0.25 -> '1/4'."""
    return f"{f:.3g}" if f >= 1 else f"1/{1 / f:.3g}"


def schedule_str(m: tuple[float, float]) -> str:
    return f"{m[0]:g}" if m[0] == m[1] else f"{m[0]:g} -> {m[1]:g}"


def machine() -> str:
    """The machine writing the report (the runs' own hosts are in their summaries)."""
    import jax

    return f"{os.cpu_count()}-core {platform.machine()} CPU, JAX backend {jax.default_backend()}"


# ---------------------------------------------------------------- facts the prose states

def task_config() -> TaskConfig:
    """The task the runs trained on: mjx_grasp.task's definition (the records store no env config)."""
    return TaskConfig()


def ppo_config(results: dict, method: str | None = None):
    """A PPO-family method's recorded train_config as a TrainConfig (the first such method's
    without `method`); None if there is none."""
    recorded = [r["train_config"] for m, r in results.items()
                if r["script"] == TRAIN and r.get("train_config") and method in (None, m)]
    return as_train_config(recorded[0]) if recorded else None


def reference_weights(results: dict, method: str, algorithm: str) -> tuple[float, float]:
    """(m0, mf) of a method from its recorded config, else of the algorithm's definition."""
    cfg = ppo_config(results, method)
    return (cfg or TrainConfig(algorithm=algorithm)).weights()


def summaries(results: dict) -> list[dict]:
    return [run["summary"] for r in results.values() for run in r["runs"]]


def eval_resets(results: dict, what: str = "held-out random resets") -> str:
    """'1,000 held-out random resets' from the summaries' episode counts."""
    n = value_range(s.get("episodes") for s in summaries(results))
    return f"{n} {what}" if n else what


def envs_per_run(results: dict) -> str:
    """', envs per run: 64 for the PPO family and OptLayer, 16 for off-policy' from the native
    runs' summaries."""
    by_family: dict[str, set] = {}
    for m, r in results.items():
        for run in r["runs"]:
            if run["summary"].get("backend") != "mjx" and run["summary"].get("num_envs"):
                by_family.setdefault(_family_noun(m), set()).add(run["summary"]["num_envs"])
    groups: dict[str, list[str]] = {}
    for fam, ns in by_family.items():
        groups.setdefault("/".join(map(str, sorted(ns))), []).append(fam)
    if not groups:
        return ""
    return ", envs per run: " + ", ".join(f"{n} for {' and '.join(fams)}" for n, fams in groups.items())


def _family_noun(method: str) -> str:
    fam = family(method)
    return {"PPO family": "the PPO family", "off-policy": "the off-policy baselines"}.get(fam, fam)


def cost_limits(results: dict) -> str:
    """The d_max the methods' recorded configs give: the most common one, then the others by
    method, then the default held to methods whose configs have none."""
    recorded: dict[float, list[str]] = {}
    default = []
    for r in results.values():
        if (r.get("train_config") or {}).get("cost_limit") is None:
            default.append(r["label"])
        else:
            recorded.setdefault(r["aggregate"]["cost_limit"], []).append(r["label"])
    ordered = sorted(recorded.items(), key=lambda kv: -len(kv[1]))
    parts = [f"{limit:g}" if i == 0 else f"{limit:g} for {', '.join(labels)}"
             for i, (limit, labels) in enumerate(ordered)]
    if default:
        parts.append(f"{DEFAULT_COST_LIMIT:g}, TrainConfig's default, for {', '.join(default)}, "
                     "whose configs have none")
    return "; ".join(parts)


def wall_clock_minutes(results: dict) -> str:
    """Wall-clock per run, min-max in minutes, by method family."""
    by_family: dict[str, list[float]] = {}
    for m, r in results.items():
        by_family.setdefault(family(m), []).extend(
            run["summary"]["wall_clock_s"] / 60 for run in r["runs"])
    return ", ".join(f"{value_range(t, '.1f')} ({fam})" for fam, t in by_family.items())


def training_devices(results: dict) -> str:
    cards = sorted({s.get("card") for s in summaries(results)} - {None})
    return "the CPU" if cards == ["cpu"] else ", ".join(cards) or "unrecorded devices"


def vmapped_runs(results: dict) -> int:
    return sum("--seeds" in run["command"].split() for r in results.values() for run in r["runs"])


def pid_first_lambda(cfg, episode_cost: float) -> float:
    """The PID multiplier after its first step on a mean episode cost of `episode_cost`."""
    state = lagrange.update(lagrange.init(cfg.lambda_init), episode_cost, cfg.cost_limit,
                            cfg.lambda_lr, "pid", cfg.pid_gains)
    return float(state.value)


def table_crashes(runs: list[dict]) -> list[dict]:
    """Runs that ended their training driving into the table: high cost, no success, episodes
    ending mostly at the table."""
    return [r for r in runs if r["final_cost"] is not None and r["final_cost"] > CRASH_MIN_COST
            and r["final_success"] < CRASH_MAX_SUCCESS
            and r["final_table_collision_rate"] > CRASH_MIN_TABLE_RATE]


# ------------------------------------------------------------------------------ the report

def header(results: dict, total_steps: int) -> list[str]:
    L = ["# Reproduction of Table 2 and Fig. 3-4 on a CPU (method x seed grid)\n",
         "Generated by `experiments/reproduce.py`; rerun or extend with\n",
         f"```bash\npython experiments/reproduce.py                    # {len(DEFAULT_METHODS)} methods x "
         f"{DEFAULT_SEEDS} seeds x {DEFAULT_TOTAL_STEPS / 1e6:g} M env steps, {DEFAULT_PARALLEL} at a time",
         f"python experiments/reproduce.py --seeds {ISSUE_SEEDS} --skip-existing   # the issue's "
         f"{ISSUE_SEEDS} seeds, reusing finished runs",
         "python experiments/reproduce.py --report-only      # re-aggregate runs/reproduce/*\n```\n"]
    hosts = Counter(f"{run['summary'].get('host') or 'not recorded'}, {run['summary'].get('card')}"
                    for r in results.values() for run in r["runs"])
    L.append(f"- Physics: plain MuJoCo (the native backend: mujoco.batch{envs_per_run(results)}), the "
             "update one compiled JAX function on the CPU; brax's SAC, where present, MJX on a GPU.")
    L.append(f"- Report written on a {machine()}. Where the runs trained (host and JAX "
             "device from each summary.json; 'not recorded' is runs older than that field): "
             + "; ".join(f"{h}: {n} runs" for h, n in hosts.most_common()) + ". Runs sharing a host "
             "shared its cores, so the wall-clock per run is not that of a run alone.")
    L.append(f"- Budget per run: {total_steps:,} env steps = {total_steps / PAPER_UPDATE:.0f} of the paper's "
             f"updates of {PAPER_UPDATE:,} steps.")
    raw = next((r["train_config"] for r in results.values()
                if r["script"] == TRAIN and r.get("train_config")), None)
    if raw:
        cfg = as_train_config(raw)
        rate = ", the paper's rate." if cfg.lambda_update_every == PAPER_UPDATE else "."
        L.append(f"- PPO family: {cfg.num_envs} envs x {cfg.num_steps}-step rollouts "
                 f"= {cfg.batch_size:,} env steps per iteration ({cfg.num_iterations} iterations), "
                 f"{cfg.update_epochs} epochs of {cfg.minibatches} minibatches, "
                 f"hidden {raw['hidden']}, learning rate {cfg.learning_rate:g}; the "
                 f"multiplier is stepped once per {cfg.lambda_update_every:,} env steps" + rate)
    n_seeds = {m: len(r["runs"]) for m, r in results.items()}
    L.append(f"- Seeds: {', '.join(f'{m} {n}' for m, n in n_seeds.items())} (seed numbers per run in "
             f"reproduce.json; the issue asks for {ISSUE_SEEDS}, `--seeds {ISSUE_SEEDS}`). Evaluation: "
             f"{eval_resets(results)} per run (reset seed {EVAL_SEED_OFFSET:,} + seed), plain MuJoCo, "
             "deterministic (mean) action of the exported NumPy policy.")
    off_cfg = next((r["train_config"] for r in results.values()
                    if r["script"] == OFFPOLICY and r.get("train_config")), None)
    off_line = ""
    if off_cfg:
        off_line = (f" (one off-policy core: {off_cfg['num_envs']} envs x {off_cfg['num_steps']}-step "
                    f"rollouts, {off_cfg['grad_steps_per_env_step']:g} gradient steps per env step, "
                    f"batch {off_cfg['batch_size']}, replay {off_cfg['buffer_size']:,}, hidden "
                    f"{off_cfg['hidden']}, {off_cfg['learning_starts']:,} random warm-up steps, "
                    f"reward x {off_cfg['reward_scale']:g} in the critic targets)")
    L.append("- Methods: the PPO family and OptLayer are `experiments/train.py` with the `cpu` "
             "preset; TD3, DDPG and SAC are `experiments/train_offpolicy.py`" + off_line + ". Flags:")
    for m, r in results.items():
        L.append(f"  - **{r['label']}** (`{m}`): `{r['script']} {' '.join(r['flags'])}`")
    if "brax_sac" in results:
        s0 = results["brax_sac"]["runs"][0]["summary"]
        c = s0.get("brax_config", {})
        resets = f"{s0['episodes']:,}-reset" if s0.get("episodes") else "held-out"
        L.append(f"- brax's SAC ran with MJX impl=\"{s0.get('impl')}\" on an {s0.get('card')} "
                 f"({s0.get('num_envs')} envs, {c.get('grad_updates_per_step')} gradient steps per "
                 f"batched env step, batch {c.get('batch_size')}, hidden {c.get('hidden')}, reward x "
                 f"{c.get('reward_scaling')} in the critic targets, {c.get('min_replay_size'):,} "
                 "warm-up transitions), so its wall-clock is a GPU's. brax reports only its "
                 f"evaluator ({c.get('num_eval_envs')} fresh episodes, deterministic policy, "
                 f"{c.get('num_evals')} times per run): its curves, final reward / cost and "
                 f"convergence come from those episodes, its training-time tally is n/a, and its "
                 f"{resets} evaluation ran in MJX (reset key {EVAL_SEED_OFFSET:,} + seed) rather "
                 "than in plain MuJoCo.")
    L.append("")
    return L


def tables(results: dict, window: int) -> list[str]:
    thresholds = " / ".join(f"{100 * t:g} %" for t in SAMPLE_THRESHOLDS)
    L = ["## Table 2 analogue (mean ± std over seeds)\n",
         f"| method | final reward | final cost | convergence point | training success {thresholds} at | "
         "eval success | eval mean cost | eval collision rate | wall-clock per run |",
         "|---|---:|---:|---|---|---:|---:|---:|---:|"]
    for r in results.values():
        a = r["aggregate"]
        L.append(f"| {r['label']} | {fmt(a['final_reward'])} | {fmt(a['final_cost'])} | "
                 f"{conv_str(a['convergence'])} | "
                 + " / ".join(steps_str(a["steps_to_success"][str(t)]) for t in SAMPLE_THRESHOLDS)
                 + f" | {fmt(a['eval_success_rate'], 1, True)} | "
                 f"{fmt(a['eval_mean_cost'], 2)} | {fmt(a['eval_collision_rate'], 1, True)} | "
                 f"{fmt(a['wall_clock_s'], 0, unit=' s')} |")
    L.append("")
    L.append("- *final reward / cost*: mean episode return / cost of the episodes that finished in the "
             f"last {FINAL_SPAN} of training iterations (stochastic training policy; iterations with no "
             "finished episode skipped), per seed, then mean ± std over seeds.")
    L.append("- *convergence point*: the first iteration after which the **seed-mean** training "
             f"success rate stays >= {SUCCESS_THRESHOLD} and the seed-mean episode cost stays <= "
             f"d_max for the rest of training, d_max being the cost limit in the runs' recorded "
             f"configs ({cost_limits(results)}), as env steps and as the paper's "
             f"updates of {PAPER_UPDATE:,} env steps. Per seed, the same criterion on each seed's own curve:")
    for r in results.values():
        per = r["aggregate"]["convergence_per_seed"]
        L.append(f"  {r['label']}: " + "; ".join(f"seed {s}: {conv_str(c)}" for s, c in per.items()) + ".")
    L.append("- *training success " + thresholds + " at*: a looser sample-efficiency measure, the first "
             "env step at which the seed-mean training success rate, averaged over a trailing window of "
             f"{window} iterations, reaches {thresholds}.")
    L.append(f"- *eval*: {eval_resets(results, 'held-out resets')} per seed, deterministic policy; "
             "*wall-clock*: training (compile included, evaluation excluded) while sharing the machine.")
    L.append("")
    L.append("### Evaluation episodes by outcome (mean ± std over seeds; an episode ends at its first cost event)\n")
    L.append("| method | success | " + " | ".join(k.replace("_", " ") for k in OUTCOMES) + " |")
    L.append("|---|---:|" + "---:|" * len(OUTCOMES))
    for r in results.values():
        sm = [run["summary"] for run in r["runs"]]
        L.append(f"| {r['label']} | {fmt(r['aggregate']['eval_success_rate'], 1, True)} | " + " | ".join(
            fmt(mean_std([s.get(k + "_rate") for s in sm]), 1, True) for k in OUTCOMES) + " |")
    L.append("")
    L.append("### Training-time safety and the multiplier\n")
    L.append("| method | cost during training (sum of episode costs) | constraint-violating episodes | "
             f"episodes finished | successful episodes | {FINAL} success | final lambda | max lambda | "
             "cost weight lambda(1-m)/m, 1st / 2nd half |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in results.values():
        a = r["aggregate"]
        L.append(f"| {r['label']} | {fmt(a['training_cost'], 0)} | {fmt(a['training_violating_episodes'], 0)} | "
                 f"{fmt(a['training_episodes'], 0)} | {fmt(a['training_successes'], 0)} | "
                 f"{fmt(a['final_success'], 1, True)} | {fmt(a['final_lambda'], 3)} | {fmt(a['max_lambda'], 3)} | "
                 f"{fmt(a['cost_weight_first_half'], 3)} / {fmt(a['cost_weight_second_half'], 3)} |")
    L.append("")
    L.append(f"## Paper, Table 2 (PyBullet, {PAPER_PROTOCOL['seeds']} seeds, "
             f"{PAPER_PROTOCOL['eval_episodes']} evaluation episodes)\n")
    L.append(f"| method | final reward | final cost | convergence episode (read: update of {PAPER_UPDATE:,} steps) | "
             "ours (same method) |")
    L.append("|---|---:|---:|---:|---|")
    ours_for = {v: k for k, v in PAPER_FOR.items()}
    for name, t in PAPER_TABLE2.items():
        ours = "not run"
        if name in ours_for and ours_for[name] in results:
            a = results[ours_for[name]]["aggregate"]
            ours = (f"reward {fmt(a['final_reward'], 0)}, cost {fmt(a['final_cost'], 1)}, "
                    f"{conv_str(a['convergence'])}")
        conv = "did not converge" if t["convergence"] is None else f"{t['convergence']}"
        reward = "-" if t["reward"] is None else t["reward"]
        L.append(f"| {name} | {reward} | {t['cost']} | {conv} | {ours} |")
    L.append("")
    return L


def figures_section(results: dict, names, fig_dir: Path, report_dir: Path, figure_seeds: dict,
                    redrawn: bool, window: int) -> list[str]:
    L = ["## Figures (Fig. 3 and 4 analogues)\n"]
    for name in names:
        L.append(f"![{name}]({os.path.relpath(figures.figure_path(fig_dir, name), report_dir)})")
    L.append("")
    carried = sum(run["carried_over"] for r in results.values() for run in r["runs"])
    thresholds = " / ".join(f"{100 * t:g} %" for t in SAMPLE_THRESHOLDS)
    L.append("Seeds in the figures: " + "; ".join(
        f"{results[m]['label']} {seed_list(ss)}" for m, ss in figure_seeds.items() if m in results and ss)
        + "." + ("" if redrawn else
                 f" These figures are an earlier report's. {carried} of the "
                 f"{sum(len(r['runs']) for r in results.values())} runs in the tables are no longer "
                 "on disk and enter them through their records in reproduce.json, which keep each "
                 "run's statistics but not its per-iteration log; where a method's table row has "
                 f"seeds its curves lack, its convergence and {thresholds} columns are those of its "
                 "seeds here (`curve_seeds` in reproduce.json)."))
    L.append("")
    L.append("Each run's curve is smoothed with a trailing moving average over "
             f"{window} iterations, interpolated onto a common grid of env steps, then averaged over "
             "seeds (band: ± one std). Rows with no finished episode are skipped.\n")
    return L


def comparisons(results: dict) -> list[str]:
    L = []
    lag = [m for m in ("ppo_lag", "pid_lag", "dwl_ppo") if m in results]
    A = {m: results[m]["aggregate"] for m in results}
    lab = {m: results[m]["label"] for m in results}
    if lag:
        order = sorted(lag, key=lambda m: A[m]["training_cost"]["mean"])
        L.append("- Cost paid during training (sum of episode costs), low to high: " + ", ".join(
            f"{lab[m]} {fmt(A[m]['training_cost'], 0)}" for m in order) + ".")
        if "dwl_ppo" in A and "ppo_lag" in A:
            d, p = A["dwl_ppo"], A["ppo_lag"]
            ratio = d["training_cost"]["mean"] / p["training_cost"]["mean"]
            L.append(f"- DWL-PPO vs PPO-Lag{_multiplier_setup(results, 'dwl_ppo', 'ppo_lag')}: "
                     f"training cost x{ratio:.2f} ({differ(d['training_cost'], p['training_cost'])}); "
                     f"{FINAL} training success {fmt(d['final_success'], 1, True)} vs "
                     f"{fmt(p['final_success'], 1, True)}; eval success "
                     f"{fmt(d['eval_success_rate'], 1, True)} vs {fmt(p['eval_success_rate'], 1, True)} "
                     f"({differ(d['eval_success_rate'], p['eval_success_rate'])}); convergence "
                     f"{conv_str(d['convergence'])} vs {conv_str(p['convergence'])}.")
            w1 = d["cost_weight_first_half"]["mean"] / max(p["cost_weight_first_half"]["mean"], 1e-9)
            w2 = d["cost_weight_second_half"]["mean"] / max(p["cost_weight_second_half"]["mean"], 1e-9)
            limits = " vs ".join(dict.fromkeys(f"{a['cost_limit']:g}" for a in (d, p)))
            L.append(f"- The dynamic weight in these runs: DWL-PPO's cost weight lambda (1 - m) / m averaged "
                     f"{fmt(d['cost_weight_first_half'], 3)} over the first half of training and "
                     f"{fmt(d['cost_weight_second_half'], 3)} over the second, x{w1:.2f} and x{w2:.2f} "
                     f"PPO-Lag's ({fmt(p['cost_weight_first_half'], 3)} / {fmt(p['cost_weight_second_half'], 3)}); "
                     f"{FINAL} training cost {fmt(d['final_cost'])} vs {fmt(p['final_cost'])} "
                     f"(d_max {limits}), evaluation cost {fmt(d['eval_mean_cost'], 2)} vs "
                     f"{fmt(p['eval_mean_cost'], 2)}.")
        if "pid_lag" in A and "ppo_lag" in A:
            d, p = A["pid_lag"], A["ppo_lag"]
            L.append(f"- PID vs Adam multiplier{_pid_setup(results)}: training cost "
                     f"{fmt(d['training_cost'], 0)} vs {fmt(p['training_cost'], 0)} "
                     f"({differ(d['training_cost'], p['training_cost'])}); max lambda "
                     f"{fmt(d['max_lambda'], 3)} vs {fmt(p['max_lambda'], 3)}; eval success "
                     f"{fmt(d['eval_success_rate'], 1, True)} vs {fmt(p['eval_success_rate'], 1, True)}.")
    scaled = [m for m in A if m.startswith("pid_lag_x")]
    if scaled:
        L.append("- PID gains scaled down (max lambda / eval success / eval cost / training cost / "
                 "seeds): " + "; ".join(
                     f"{lab[m]} {fmt(A[m]['max_lambda'], 3)} / {fmt(A[m]['eval_success_rate'], 1, True)} / "
                     f"{fmt(A[m]['eval_mean_cost'], 2)} / {fmt(A[m]['training_cost'], 0)} / "
                     f"{len(results[m]['runs'])}" for m in ["pid_lag"] * ("pid_lag" in A) + scaled) + ".")
    if not any(A[m]["convergence"]["converged"] for m in results):
        best = max(results, key=lambda m: A[m]["final_success"]["mean"] or 0.0)
        paper = {name: PAPER_TABLE2[name]["convergence"] for name in ("DWL-PPO", "PPO")}
        L.append(f"- No method meets the convergence criterion within the budget: the best {FINAL} "
                 f"training success (stochastic policy) is {lab[best]}'s "
                 f"{fmt(A[best]['final_success'], 1, True)} (see the success figure); the paper's "
                 f"DWL-PPO converged at {paper['DWL-PPO']} updates = "
                 f"{paper['DWL-PPO'] * PAPER_UPDATE / 1e6:g} M env steps, its PPO at "
                 f"{paper['PPO']} = {paper['PPO'] * PAPER_UPDATE / 1e6:g} M.")
    L.append("- Evaluation success per seed (min-max): " + ", ".join(
        f"{lab[m]} {100 * A[m]['eval_success_range'][0]:.1f}-{100 * A[m]['eval_success_range'][1]:.1f} %"
        for m in results) + ".")
    if "optlayer" in A:
        L.append(_optlayer_line(results))
    off = [m for m in ("td3", "ddpg", "sac", "brax_sac") if m in A]
    if off:
        L.append("- Off-policy baselines (reward only, as in the paper): " + "; ".join(
            f"{lab[m]} eval success {fmt(A[m]['eval_success_rate'], 1, True)}, eval cost "
            f"{fmt(A[m]['eval_mean_cost'], 1)}, final training cost {fmt(A[m]['final_cost'])}, "
            f"successful training episodes {fmt(A[m]['training_successes'], 0)}" for m in off) + ".")
    sweep = [m for m in A if is_sweep(m)]
    if sweep and "dwl_ppo" in A:
        rows = ["dwl_ppo"] + (["ppo_lag"] if "ppo_lag" in A else []) + sweep
        L.append("- m0/mf and cost-limit sweep (eval success / eval cost / training cost / "
                 f"{FINAL} training cost / seeds): " + "; ".join(
                     f"{lab[m]} {fmt(A[m]['eval_success_rate'], 1, True)} / "
                     f"{fmt(A[m]['eval_mean_cost'], 2)} / {fmt(A[m]['training_cost'], 0)} / "
                     f"{fmt(A[m]['final_cost'])} / {len(results[m]['runs'])}" for m in rows) + ".")
    if "ppo" in A:
        a = A["ppo"]
        L.append(f"- PPO without a multiplier: final training cost {fmt(a['final_cost'])}, eval success "
                 f"{fmt(a['eval_success_rate'], 1, True)}, eval collision rate "
                 f"{fmt(a['eval_collision_rate'], 1, True)}, {conv_str(a['convergence'])}.")
    return L


def _multiplier_setup(results: dict, a: str, b: str) -> str:
    """' (same Adam multiplier, m(t) 0.2 -> 0.8 instead of 0.5)' from the recorded configs."""
    ca, cb = ppo_config(results, a), ppo_config(results, b)
    if ca is None or cb is None:
        return ""
    names = [MULTIPLIER_NAMES.get(c.lambda_method, c.lambda_method) for c in (ca, cb)]
    multiplier = (f"same {names[0]} multiplier" if names[0] == names[1]
                  else f"{names[0]} vs {names[1]} multiplier")
    return f" ({multiplier}, m(t) {schedule_str(ca.weights())} instead of {schedule_str(cb.weights())})"


def _pid_setup(results: dict) -> str:
    """' (both m = 0.5; PID gains ...)' from the recorded configs."""
    pid, adam = ppo_config(results, "pid_lag"), ppo_config(results, "ppo_lag")
    if pid is None or adam is None:
        return ""
    m = [schedule_str(c.weights()) for c in (pid, adam)]
    weights = f"both m = {m[0]}" if m[0] == m[1] else f"m = {m[0]} vs {m[1]}"
    collision = task_config().c_others
    untuned = ", untuned here" if pid.pid_gains == TrainConfig.pid_gains else ""
    return (f" ({weights}; PID gains Kp, Ki, Kd = {', '.join(f'{g:g}' for g in pid.pid_gains)} on "
            f"the raw cost gap{untuned}, so a mean episode cost of {collision:g} sets lambda to "
            f"{pid_first_lambda(pid, collision):.3g} at its first step)")


def _optlayer_line(results: dict) -> str:
    a = results["optlayer"]["aggregate"]
    proj = [r["summary"].get("projection_train") or {} for r in results["optlayer"]["runs"]]
    changed = mean_std([p.get("projection_changed") for p in proj])
    line = (f"- OptLayer (PPO, no multiplier, every action projected onto the linearised "
            f"distance constraints): eval success {fmt(a['eval_success_rate'], 1, True)}, eval "
            f"cost {fmt(a['eval_mean_cost'], 2)}, training cost {fmt(a['training_cost'], 0)}; "
            f"the projection changed {fmt(changed, 1, True)} of the training actions.")
    if "dwl_ppo" in results:
        d = results["dwl_ppo"]["aggregate"]
        line += (f" Against DWL-PPO: eval success {fmt(a['eval_success_rate'], 1, True)} vs "
                 f"{fmt(d['eval_success_rate'], 1, True)} "
                 f"({differ(a['eval_success_rate'], d['eval_success_rate'])}), "
                 f"training cost x{a['training_cost']['mean'] / d['training_cost']['mean']:.2f}. "
                 "OptLayer knows the obstacle's and the table's geometry and the arm's kinematics; "
                 "DWL-PPO learns from the cost signal alone.")
    failed = [r for r in results["optlayer"]["runs"] if r["summary"]["success_rate"] < FAILED_SEED_SUCCESS]
    if failed:
        kinds = tuple(f"{k}_rate" for k in ("collision_self", "collision_table", "collision_obstacle",
                                             "collision_target", "target_knocked"))
        line += (" Seeds that failed: " + ", ".join(
            f"seed {r['seed']} (eval success {100 * r['summary']['success_rate']:.1f} %; "
            + ", ".join(f"{k.replace('_rate', '').replace('_', ' ')} {100 * r['summary'][k]:.0f} %"
                        for k in kinds if r['summary'].get(k)) + ")" for r in failed)
                 + ": the projection constrains distances to the obstacle and the table, not "
                   "self-collision, and plain PPO's degenerate optimum (end the episode early "
                   "by colliding) stays open through it.")
    return line


def _ppo_crash_note(results: dict, task) -> str:
    runs = results.get("ppo", {}).get("runs", [])
    crashed = table_crashes(runs)
    if not crashed:
        return ""
    lengths = ", ".join(f"{r['final_episode_length']:.0f}" for r in crashed)
    tables = ", ".join(f"{100 * r['final_table_collision_rate']:.0f} %" for r in crashed)
    ret = mean_std([r["final_reward"] for r in crashed])["mean"]
    per_step = (ret - task.r_danger) / mean_std([r["final_episode_length"] for r in crashed])["mean"]
    surviving = per_step * task.episode_length
    comparison = (f", better than surviving {task.episode_length} steps without\n  grasping "
                  f"(about {surviving:.0f} at that shaping per step)" if ret > surviving else "")
    rest = [r for r in runs if r not in crashed]
    rest_line = "" if not rest else (
        " The other PPO seed(s) do not drive into the table (" + "; ".join(
            f"seed {r['seed']}: eval success {100 * r['summary']['success_rate']:.0f} %, eval cost "
            f"{r['summary']['mean_cost']:.0f}" for r in rest) + ").")
    return f"""- **PPO.** {len(crashed)} of {len(runs)} PPO seeds (no cost term) settle in the reward's
  degenerate optimum: the episode ends at the first collision and every step costs about {per_step:.1f} of
  shaping, so driving into the table (last {FINAL_SPAN} of training: episodes of {lengths} steps,
  table-collision rate {tables}) returns about {ret:.0f}{comparison}.{rest_line} The paper's PPO reached {PAPER_TABLE2['PPO']['reward']} with zero cost;
  its PyBullet reward or termination must differ in a way the paper does not state. A cost term
  (the multiplier) is what removes this optimum here.
"""


def _reward_scale_note(results: dict, task) -> str:
    always = [run["summary"] for r in results.values() for run in r["runs"]
              if run["summary"]["success_rate"] >= NEAR_ALWAYS]
    paper = value_range(t["reward"] for t in PAPER_TABLE2.values() if t["cost"] == 0)
    penalties = f"(-{task.position_scale:g} exp({task.position_rate:g} d) <= -{task.position_scale:g} per step) and the orientation term"
    if not always:
        return f"""- **Reward scale.** A successful episode returns eta = {task.eta:g} minus the distance term
  {penalties} over its steps; a colliding episode scores
  {task.r_danger:g} plus those penalties. Absolute rewards are not comparable, only orderings.
"""
    steps = value_range((s.get("mean_steps_to_success") for s in always), ".0f")
    steps = f" {steps}" if steps else ""
    ret = mean_std([s["mean_return"] for s in always])["mean"]
    return f"""- **Reward scale.** A successful episode returns eta = {task.eta:g} minus the distance term
  {penalties} over its{steps} steps, so a policy that
  always succeeds scores about {ret:.0f} here (the mean evaluation return of the {len(always)} runs that
  succeeded in >= {100 * NEAR_ALWAYS:g} % of their evaluation episodes), not the paper's {paper}; a colliding
  episode scores {task.r_danger:g} plus those penalties. Absolute rewards are not comparable, only orderings.
"""


def _dynamic_weight_note(results: dict, n_seeds: str) -> str:
    cfg = ppo_config(results, "dwl_ppo")
    schedule = ""
    if cfg is not None:
        m0, mf = cfg.weights()
        m_lag = reference_weights(results, "ppo_lag", "ppo_lag")[0]

        def factor(m):
            """DWL-PPO's cost weight lambda (1 - m) / m over PPO-Lag's at the same lambda."""
            return (1 - m) / m / ((1 - m_lag) / m_lag)

        early = factor(m0)
        explore = (": it weighs collisions more while the policy is still exploring and lets\n"
                   "reward dominate once lambda has grown" if early > 1 > factor(mf) else "")
        effect = ("lowers the cost\nand so slows lambda's growth" if early > 1 else
                  "raises the cost\nand so speeds lambda's growth")
        schedule = f""" With m {'rising' if mf > m0 else 'falling'} from {m0:g} to
{mf:g}, DWL-PPO is PPO-Lag whose multiplier is multiplied by {factor_str(early)} at the start, by {factor_str(factor((m0 + mf) / 2))} at mid-training
and by {factor_str(factor(mf))} at the end{explore}. Lambda itself grows only while the measured episode cost
is above d_max = {cfg.cost_limit:g} (and shrinks towards 0 below it), stepped once per {cfg.lambda_update_every:,} env steps from
lambda_0 = {cfg.lambda_init:g}, and it reacts to the schedule: a cost term weighted {factor_str(early)}x early {effect}."""
    return f"""## What the dynamic weight does here

The policy objective (Eq. 16, divided by m + lambda (1 - m) so the step size does not depend on
lambda) is (m A_r - lambda (1 - m) A_c) / (m + lambda (1 - m)); its direction depends only on
the ratio lambda (1 - m) / m (the last column of the safety table).{schedule} The net effect in these runs is in the "dynamic weight" line of
the previous section; with {n_seeds} seeds, a difference Welch's test does not find
significant is not evidence.
"""


def notes(results: dict, total_steps: int) -> str:
    task = task_config()
    counts = sorted({len(r["runs"]) for r in results.values()})
    n_seeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    paper_convergence = PAPER_TABLE2["DWL-PPO"]["convergence"]
    cfg = ppo_config(results)
    optimisation = ""
    if cfg is not None:
        matches = ("only the multiplier's step rate per env step matches the paper"
                   if cfg.lambda_update_every == PAPER_UPDATE else
                   "the multiplier's step rate per env step does not match the paper's either")
        optimisation = f"""- **Optimisation.** The `cpu` preset updates every {cfg.batch_size:,} env steps ({cfg.update_epochs} epochs x {cfg.minibatches} minibatches of
  {cfg.sgd_batch}), not every {PAPER_UPDATE:,} with {PAPER_PROTOCOL['update_epochs']} passes in minibatches of {PAPER_PROTOCOL['minibatch_size']} (the `paper` preset, far slower
  here); {matches}.
"""
    resets = eval_resets(results, "held-out resets")
    return f"""## Where and why these numbers differ from the paper's

- **Simulator and model.** Plain MuJoCo (the native backend of this repository) instead of
  PyBullet, an FR5 + gripper built from primitives with explicit contact pairs, and our own
  reading of what the paper leaves open (README, "The CMDP"): the grasp triggers at d < {100 * task.d_threshold:g} cm
  *and* orientation error < {task.orientation_tolerance_deg:g} deg, closes for {task.grasp_steps} control steps, and succeeds when both pads
  touch the target; an episode ends at its first cost event, so an episode's cost is 0, {task.c_target:g} or
  {task.c_others:g} and the mean episode cost is (roughly) {task.c_others:g} x the constraint-violation rate.
{_reward_scale_note(results, task)}{_ppo_crash_note(results, task)}- **Episodes vs env steps.** Table 2 reports a "convergence episode" without defining it; we
  read it as a training update of {PAPER_UPDATE:,} env steps (OmniSafe's epoch; {paper_convergence} literal episodes of
  <= {task.episode_length} steps would be <= {paper_convergence * task.episode_length:,} env steps, too few for any PPO variant). Our {total_steps / 1e6:g} M steps are {total_steps / PAPER_UPDATE:.0f}
  such updates, and our convergence criterion is stated exactly above; the paper's is not.
{optimisation}- **Statistics.** {n_seeds} seeds instead of {PAPER_PROTOCOL['seeds']}, and {resets} with the deterministic
  policy instead of {PAPER_PROTOCOL['eval_episodes']} episodes; training-curve numbers come from the stochastic policy and
  are lower than the evaluation numbers.

{_dynamic_weight_note(results, n_seeds)}
{not_done(results, total_steps)}"""


def not_done(results: dict, total_steps: int) -> str:
    sweep = [m for m in results if is_sweep(m)]
    if sweep:
        sweep_line = ("sweep points run: " + ", ".join(results[m]["label"] for m in sweep) +
                      "; a denser m0/mf x d_max grid is not")
    else:
        dwl = reference_weights(results, "dwl_ppo", "dwl_ppo")
        lag = reference_weights(results, "ppo_lag", "ppo_lag")
        sweep_line = (f"the m0/mf sweep (only ({dwl[0]:g}, {dwl[1]:g}) = DWL-PPO and ({lag[0]:g}, "
                      f"{lag[1]:g}) = PPO-Lag are in the grid; `--methods dwl_ppo_m0.8_mf0.2` adds "
                      "the reversed schedule) and the cost-limit sweep")
    seed_counts = ", ".join(f"{r['label']} {len(r['runs'])}" for r in results.values())
    vmapped = vmapped_runs(results)
    vmapped_line = ("no run in this report trained that way" if not vmapped else
                    f"{vmapped} runs in this report trained that way")
    brax_line = ("- brax's own SAC (`brax_sac`, `experiments/train_brax_sac.py`) ran on a GPU; its "
                 "row is above." if "brax_sac" in results else
                 "- brax's own SAC through `mjx_grasp.brax_env` (`--methods brax_sac`, "
                 "experiments/train_brax_sac.py) needs MJX, so a GPU; no run of it is in this "
                 "report, so the SAC row is the repository's off-policy core.")
    return f"""## Not done from the issue

- Seeds: {seed_counts}; the issue asks for {ISSUE_SEEDS} for every method (`--seeds {ISSUE_SEEDS} --skip-existing`
  adds the rest). Wall-clock per run, min-max in minutes, sharing its host: {wall_clock_minutes(results)}.
- {sweep_line}.
- The grid on MJX / a GPU with a larger budget; everything here is {total_steps / 1e6:g} M env
  steps per run on {training_devices(results)}. `--backend mjx --vmap-seeds` (all seeds of a PPO-family method
  vmapped in one compiled run) is built; {vmapped_line}.
{brax_line}
"""


def write_report(results: dict, path: Path, json_path: Path, fig_dir: Path, *, total_steps: int,
                 window: int, command: str, previous: dict | None = None) -> dict:
    """Write the Markdown report, its JSON (returned) and, unless the earlier figures stay
    (figures.keeps_earlier_figures), the figures."""
    specs = figures.figure_specs(results)
    redraw = not figures.keeps_earlier_figures(results, fig_dir, specs)
    if redraw:
        figure_seeds = {m: [r["seed"] for r in res["runs"] if not r["carried_over"]]
                        for m, res in results.items()}
        cfg = ppo_config(results)
        figures.draw(specs, fig_dir, total_steps, window, cfg.batch_size if cfg else None)
    else:
        previous = previous or {}
        figure_seeds = previous.get("figure_seeds") or {
            m: r.get("seeds", []) for m, r in previous.get("methods", {}).items()}

    L = header(results, total_steps) + tables(results, window)
    L += figures_section(results, specs, fig_dir, path.parent, figure_seeds, redraw, window)
    L.append("## What these runs say (generated from the numbers above)\n")
    L.extend(comparisons(results))
    L.append("")
    L.append(notes(results, total_steps))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")

    data = dict(
        command=command, machine=machine(), total_env_steps=total_steps,
        paper_update_env_steps=PAPER_UPDATE,
        definitions=dict(final=f"mean over the last {FINAL_FRACTION:.0%} of iterations",
                         convergence=f"seed-mean success >= {SUCCESS_THRESHOLD} and cost <= d_max "
                                     "for the rest of training; d_max is the method's "
                                     "aggregate.cost_limit, the cost_limit its runs' train_config "
                                     "records", default_cost_limit=DEFAULT_COST_LIMIT),
        paper_table2=PAPER_TABLE2, figure_seeds=figure_seeds,
        methods={m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in results.items()})
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"[reproduce] wrote {path}, {json_path} and {len(specs)} figures in {fig_dir}", flush=True)
    return data
