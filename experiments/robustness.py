"""Robustness of a trained policy: one perturbation at a time, over a few magnitudes, in plain
MuJoCo with NumPy alone (no JAX import).

    python experiments/robustness.py policies/dwl_ppo.npz --episodes 500
    python experiments/robustness.py policies/dwl_ppo.npz --compare runs/robust/policy.npz
    python experiments/robustness.py policies/dwl_ppo.npz --families latency servo_gain
    python experiments/robustness.py policies/dwl_ppo.npz --update --families obs_noise_target

Every family and magnitude runs the same --episodes resets (reset uniforms from --seed), so two
policies evaluated with the same seed see the same scenes, and observation noise is drawn from
(seed, family, magnitude), the same for every policy. The families and their magnitudes are
defined in mjx_grasp/evaluate/perturb.py. Noise magnitudes are the std in the
observation's own normalised units (Eq. 1's [0, 1] scaling), independent of any policy.

Writes runs/robustness/robustness_<policy>.json (per family and magnitude: success_rate,
dropped_rate, collision_rate, episodes, and the rest of the
evaluation summary; the nominal row; seed, command, provenance) and
runs/robustness/figures/robustness_<policy>_<family>.png (--out-json and --figures put them
elsewhere: docs/results/... and docs/figures for the repository's own). With --update, the families run replace theirs
in the existing JSON (same seed, episodes and policies; the nominal row must come out the
same), the other families' rows are kept, and the run is recorded under "updates".
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

import numpy as np  # noqa: E402

from mjx_grasp.evaluate import evaluation, perturb  # noqa: E402
from mjx_grasp import task as cmdp  # noqa: E402
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy, PolicyFileError  # noqa: E402

DEFAULT_SEED = 30000  # apart from the training and evaluation seeds (10000, 12345, 20000)
METRICS = (("success_rate", "success (grasp, lift and hold)"), ("dropped_rate", "dropped"),
           ("collision_rate", "collisions"))
MM_FAMILIES = {"target_radius", "standoff", "beyond_box"}  # shown in mm

PROVENANCE = ("import json; from mjx_grasp.runs.run_files import provenance; "
              "print(json.dumps(provenance()))")


def start_provenance() -> subprocess.Popen:
    """run_files.provenance() in a child process (it imports JAX), run alongside the work."""
    return subprocess.Popen([sys.executable, "-c", PROVENANCE], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)


def finish_provenance(child: subprocess.Popen) -> dict:
    try:
        out, _ = child.communicate(timeout=300)
        return json.loads(out)
    except (subprocess.TimeoutExpired, json.JSONDecodeError) as e:
        child.kill()
        return {"error": f"provenance not collected: {e}"}


def shown(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def magnitude_text(family: str, m) -> str:
    if family in MM_FAMILIES:
        return f"{m * 1000:+g} mm" if family == "target_radius" else f"{m * 1000:g} mm"
    if perturb.FAMILIES[family].kind == "scale":
        return f"x{m:g}"
    if family == "latency":
        return f"{int(m)} step" + ("s" if m != 1 else "")
    return f"{m:g}"


def definitions() -> dict:
    return {
        "observation_noise": "Gaussian, i.i.d. per control step, std = magnitude for every entry, "
                             "in the observation's own normalised units (Eq. 1 maps joint angles "
                             "by their limits and positions by the workspace box to [0, 1]; "
                             "noise_units gives one unit in rad / m per entry), the same for "
                             "every policy; joints: observation entries 0-5, target: 9-11; not "
                             "clipped; the env itself is unperturbed",
        "latency": "the action applied at step t is the policy's action of step t - k; the first "
                   "k steps apply the zero action (the arm holds its servo targets)",
        "servo_gain": "kp of the six arm position servos scaled (gainprm[0], biasprm[1]); kv kept",
        "joint_damping": "damping of the six arm joints scaled",
        "friction": "friction of the pad-target contact pairs scaled (all five coefficients); "
                    "the target's pairs with table and obstacle unchanged",
        "target_mass": "mass and inertia of the target scaled",
        "target_radius": "target radius changed; the reset places it touching the obstacle",
        "standoff": "the target reset this far off the obstacle, radially",
        "beyond_box": "obstacle centres on the outline of the training box grown by the magnitude "
                      "(exactly that far outside it), the target against the obstacle as in "
                      "training",
        "magnitude_identity": "nominal = no perturbation (noise 0, latency 0, scale 1, offset 0)",
    }


def evaluate_all(policies: dict, families: list[str], episodes: int, seed: int,
                 say=print) -> tuple[dict, dict]:
    """(nominal, results): nominal[policy] the summary without perturbation, results[family]
    [policy] a row per magnitude."""
    uniforms = np.random.default_rng(seed).random((episodes, cmdp.N_RESET_UNIFORMS))
    nominal, results = {}, {f: {} for f in families}
    cases = [(None, perturb.IDENTITY["noise"])] + [
        (f, m) for f in families for m in perturb.FAMILIES[f].magnitudes]
    for name, policy in policies.items():
        config = evaluation.policy_env_config(policy, episodes)
        for family, m in cases:
            t = time.perf_counter()
            p = perturb.Perturbation(family, m)
            s = perturb.summarize(perturb.evaluate(policy, config, p, uniforms, seed))
            s["wall_s"] = round(time.perf_counter() - t, 2)
            label = "nominal" if family is None else f"{family} {magnitude_text(family, m)}"
            say(f"[robustness] {name} {label}: success {s['success_rate']:.1%}, dropped "
                f"{s.get('dropped_rate', 0.0):.1%}, collisions {s['collision_rate']:.1%} "
                f"({s['episodes']} episodes, {s['wall_s']:.1f} s)", flush=True)
            if family is None:
                nominal[name] = s
            else:
                results[family].setdefault(name, []).append({"magnitude": m, **s})
    return nominal, results


def below(report: dict, threshold: float = 0.8) -> dict:
    """Per policy, the families whose success at the moderate magnitude is below threshold."""
    out = {}
    for name in report["policies"]:
        out[name] = []
        for family, entry in report["families"].items():
            row = next(r for r in entry["results"][name] if r["magnitude"] == entry["moderate"])
            if row["success_rate"] < threshold:
                out[name].append({"family": family, "magnitude": entry["moderate"],
                                  "success_rate": row["success_rate"]})
    return out


def first_below(report: dict, threshold: float = 0.9) -> dict:
    """Per family and policy, on each side of the identity (below: "down", above: "up"), the
    magnitude nearest the identity at which success falls below threshold; None where no
    magnitude run on that side does."""
    out = {}
    for family, entry in report["families"].items():
        identity = entry["identity"]
        sides = {"down": sorted((m for m in entry["magnitudes"] if m < identity), reverse=True),
                 "up": sorted(m for m in entry["magnitudes"] if m > identity)}
        out[family] = {}
        for name in report["policies"]:
            rate = {r["magnitude"]: r["success_rate"] for r in entry["results"][name]}
            out[family][name] = {side: next((m for m in ms if rate[m] < threshold), None)
                                 for side, ms in sides.items() if ms}
    return out


def first_below_table(report: dict, threshold: float = 0.9) -> str:
    """first_below as Markdown: a row per family side, a column per policy."""
    names = list(report["policies"])
    lines = ["| family | side | " + " | ".join(f"{n}: first below {threshold:.0%}" for n in names)
             + " |", "|---|---|" + "---:|" * len(names)]
    for family, per_policy in first_below(report, threshold).items():
        tried = report["families"][family]["magnitudes"]
        for side in per_policy[names[0]]:
            ms = [m for m in tried if (m < report["families"][family]["identity"]) == (side == "down")]
            edge = magnitude_text(family, max(ms, key=lambda m: abs(m - report["families"][family]["identity"])))
            cells = [magnitude_text(family, per_policy[n][side]) if per_policy[n][side] is not None
                     else f"none (to {edge})" for n in names]
            lines.append(f"| {family} | {side} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_family(report: dict, family: str, out_png: Path) -> None:
    from mjx_grasp.evaluate import plots  # noqa: F401  (Agg backend, the project's style)
    import matplotlib.pyplot as plt

    entry = report["families"][family]
    identity = entry["identity"]
    scale = 1000.0 if family in MM_FAMILIES else 1.0
    fig, axes = plt.subplots(1, len(METRICS), figsize=(14, 3.6), sharex=True)
    for k, name in enumerate(report["policies"]):
        rows = [{"magnitude": identity, **report["nominal"][name]}] + entry["results"][name]
        rows.sort(key=lambda r: r["magnitude"])
        x = np.array([r["magnitude"] for r in rows]) * scale
        for ax, (key, _) in zip(axes, METRICS):
            y = np.array([r.get(key, 0.0) for r in rows]) * 100
            ax.plot(x, y, marker="o", color=f"C{k}", label=name)
            ax.plot([identity * scale], [report["nominal"][name].get(key, 0.0) * 100], marker="*",
                    ms=14, color=f"C{k}", ls="none")
    unit = "mm" if family in MM_FAMILIES else entry["unit"]
    for ax, (key, title) in zip(axes, METRICS):
        ax.axvline(identity * scale, color="0.6", ls=":", lw=1)
        ax.axvline(entry["moderate"] * scale, color="0.85", lw=6, zorder=0)
        if key != "collision_rate":
            ax.axhline(80, color="r", ls="--", lw=0.8)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(unit)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("% of episodes")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{entry['label']} (star: nominal, grey band: moderate magnitude)", fontsize=11)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def markdown_table(report: dict) -> str:
    names = list(report["policies"])
    cols = [f"{n} {c}" for n in names for c in ("success", "dropped", "collisions")]
    lines = ["| family | magnitude | " + " | ".join(cols) + " |",
             "|---|---|" + "---:|" * len(cols)]

    def cells(rows):
        return " | ".join(f"{rows[n].get(k, 0.0) * 100:.1f} %" for n in names
                          for k, _ in METRICS)

    lines.append("| nominal | - | " + cells(report["nominal"]) + " |")
    for family, entry in report["families"].items():
        for i, m in enumerate(entry["magnitudes"]):
            rows = {n: entry["results"][n][i] for n in names}
            text = magnitude_text(family, m) + (" (moderate)" if m == entry["moderate"] else "")
            lines.append(f"| {family} | {text} | {cells(rows)} |")
    return "\n".join(lines)


PAGE_BEGIN = "<!-- robustness tables: {command} -->"
PAGE_END = "<!-- end of robustness tables -->"


def page_tables(report: dict) -> str:
    """The tables docs/robustness.md shows of a report: where success first falls below 90 %,
    then every family and magnitude."""
    return "\n".join(["Where success first falls below 90 %:", "", first_below_table(report), "",
                      "Every family and magnitude (+- none: each figure is one count over the "
                      f"report's {report['episodes']} episodes):", "", markdown_table(report)])


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=Path, help="a policy .npz (experiments/export.py)")
    p.add_argument("--compare", type=Path, default=None,
                   help="a second policy .npz evaluated on the same scenes and noise")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--families", nargs="+", default=["all"],
                   help=f"a subset of: {', '.join(perturb.FAMILIES)} (space or comma separated)")
    p.add_argument("--out-json", type=Path, default=None,
                   help="default docs/results/robustness_<policy>.json")
    p.add_argument("--figures", type=Path, default=None,
                   help="figure directory (default docs/figures)")
    p.add_argument("--update", action="store_true",
                   help="merge into the existing --out-json: replace only the families run, keep "
                        "the others (same --seed, --episodes and policies required)")
    args = p.parse_args(argv)
    if args.episodes <= 0:
        p.error(f"--episodes must be positive, got {args.episodes}")
    if args.seed < 0:
        p.error(f"--seed must be non-negative, got {args.seed}")
    families = [f for item in args.families for f in item.split(",") if f]
    if families == ["all"]:
        families = list(perturb.FAMILIES)
    unknown = [f for f in families if f not in perturb.FAMILIES]
    if unknown or not families:
        p.error(f"unknown families {', '.join(unknown) or '(none given)'}; choose from "
                f"{', '.join(perturb.FAMILIES)} or all")
    args.families = list(dict.fromkeys(families))
    args.loaded = {}
    for path in [args.policy] + ([args.compare] if args.compare else []):
        try:
            policy = NumpyPolicy.load(path)
        except PolicyFileError as e:
            p.exit(2, f"robustness.py: error: {e}\n")
        misfit = evaluation.policy_fit_error(policy, path, evaluation.policy_env_config(policy, 1))
        if misfit:
            p.exit(2, f"robustness.py: error: {misfit}\n")
        name = path.stem if path.name != "policy.npz" else path.parent.name
        if name in args.loaded:
            p.exit(2, f"robustness.py: error: both policies are named {name!r}\n")
        args.loaded[name] = policy
    stem = next(iter(args.loaded))
    args.out_json = args.out_json or ROOT / "runs" / "robustness" / f"robustness_{stem}.json"
    args.figures = args.figures or ROOT / "runs" / "robustness" / "figures"
    args.existing = None
    if args.update:
        try:
            args.existing = json.loads(args.out_json.read_text())
        except (OSError, ValueError) as e:
            p.error(f"--update needs a readable report at {shown(args.out_json)}: {e}")
        paths = [args.policy] + ([args.compare] if args.compare else [])
        want = {"seed": args.seed, "episodes": args.episodes,
                "policies": {n: shown(q) for n, q in zip(args.loaded, paths)}}
        for key, value in want.items():
            if args.existing.get(key) != value:
                p.error(f"--update: {shown(args.out_json)} has {key} "
                        f"{args.existing.get(key)!r}, this run {value!r}")
    return args


def without_wall(rows: dict) -> dict:
    """The summaries of rows (per policy), as JSON would store them, less wall_s."""
    rows = json.loads(json.dumps(rows))
    return {n: {k: v for k, v in r.items() if k != "wall_s"} for n, r in rows.items()}


def merge(report: dict, existing: dict, families: list[str]) -> dict:
    """report (of `families`) merged into the existing one: the families run replace theirs,
    the others, the nominal row, the first run's command, wall time and provenance are kept,
    and this run is appended to "updates"."""
    order = [f for f in perturb.FAMILIES if f in existing["families"] or f in families]
    merged = dict(report)
    merged["families"] = {f: report["families"][f] if f in families else existing["families"][f]
                          for f in order}
    merged["nominal"] = existing["nominal"]
    merged["below_80_percent_at_moderate"] = below(merged)
    merged["first_below_90_percent"] = first_below(merged)
    merged["figures"] = list(dict.fromkeys(existing.get("figures", []) + report["figures"]))
    for key in ("command", "wall_s", "provenance", "provenance_note"):
        merged[key] = existing.get(key)
    merged["updates"] = existing.get("updates", []) + [
        {"command": report["command"], "families": families, "wall_s": report["wall_s"],
         "provenance": report["provenance"]}]
    return merged


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    start = time.perf_counter()
    child = start_provenance()
    paths = [args.policy] + ([args.compare] if args.compare else [])
    nominal, results = evaluate_all(args.loaded, args.families, args.episodes, args.seed)
    if args.existing is not None and \
            without_wall(nominal) != without_wall(args.existing["nominal"]):
        child.kill()
        sys.exit(f"robustness.py: error: --update: the nominal rows differ from those in "
                 f"{shown(args.out_json)} (another model or code?); nothing written")
    names = list(args.loaded)
    units = perturb.noise_units()
    report = {
        "command": "python experiments/robustness.py " + shlex.join(argv),
        "seed": args.seed,
        "episodes": args.episodes,
        "policies": {n: shown(p) for n, p in zip(names, paths)},
        "definitions": definitions(),
        "noise_units": {
            "std": "magnitude, in the observation's normalised units (Eq. 1), every entry",
            "joint_rad_per_unit_magnitude": units[perturb.NOISE_COLUMNS["obs_noise_joints"]]
            .tolist(),
            "target_m_per_unit_magnitude": units[perturb.NOISE_COLUMNS["obs_noise_target"]]
            .tolist()},
        "nominal": nominal,
        "families": {f: {"label": perturb.FAMILIES[f].label, "kind": perturb.FAMILIES[f].kind,
                         "unit": perturb.FAMILIES[f].unit,
                         "magnitudes": list(perturb.FAMILIES[f].magnitudes),
                         "moderate": perturb.FAMILIES[f].moderate,
                         "identity": perturb.IDENTITY[perturb.FAMILIES[f].kind],
                         "results": results[f]} for f in args.families},
    }
    report["below_80_percent_at_moderate"] = below(report)
    report["first_below_90_percent"] = first_below(report)
    args.figures.mkdir(parents=True, exist_ok=True)
    figures = []
    for family in args.families:
        png = args.figures / f"robustness_{names[0]}_{family}.png"
        plot_family(report, family, png)
        figures.append(shown(png))
    report["figures"] = figures
    report["wall_s"] = wall = round(time.perf_counter() - start, 1)
    report["provenance"] = finish_provenance(child)
    report["provenance_note"] = ("collected in a child process, so that the evaluation process "
                                 "never imports JAX")
    if args.existing is not None:
        report = merge(report, args.existing, args.families)
    args.out_json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out_json.with_name(args.out_json.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(args.out_json)
    print(markdown_table(report))
    print(first_below_table(report))
    print(f"[robustness] {'updated' if args.update else 'wrote'} {shown(args.out_json)} and "
          f"{len(figures)} figures ({wall:.0f} s)")
    return report


if __name__ == "__main__":
    main()
