"""Evaluate a finished brax PPO run (experiments/train_brax_ppo.py) again, in plain MuJoCo on
the CPU: its saved brax_ppo_params.npz on the held-out resets and the boundary set of the task
it trained on, as every method's final figures are measured.

    python experiments/evaluate_brax.py runs/brax_ppo_s0                     # writes there
    python experiments/evaluate_brax.py downloaded/brax_ppo --out runs/brax_ppo_eval

Writes evaluation.json and summary.json (the run's summary with these figures in place of its
own final evaluation, and the evaluation's command) to --out (default: the run directory).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.envs import brax_env  # noqa: E402
from mjx_grasp.runs import brax_runs, run_files  # noqa: E402
from mjx_grasp.config import env_config_from_dict  # noqa: E402
from mjx_grasp.envs.env import GraspEnv  # noqa: E402
from mjx_grasp.learn.train_config import preset_env  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a train_brax_ppo.py output directory")
    p.add_argument("--out", type=Path, default=None, help="where to write (default: the run)")
    p.add_argument("--episodes", type=run_files.positive(int), default=1000, help="held-out resets")
    p.add_argument("--boundary-episodes", type=run_files.non_negative(int), default=1000,
                   help="the boundary set (0: none)")
    p.add_argument("--seed", type=int, default=None,
                   help="the run's seed (default: summary.json's, else its command's --seed)")
    args = p.parse_args(argv)
    for name in ("summary.json", "brax_ppo_params.npz"):
        if not (args.run / name).is_file():
            p.error(f"{args.run / name} not found: RUN must be a finished train_brax_ppo.py directory")
    return args


def run_seed(summary: dict) -> int:
    if "seed" in summary:
        return int(summary["seed"])
    words = summary.get("command", "").split()
    return int(words[words.index("--seed") + 1]) if "--seed" in words else 0


def main(argv=None) -> dict:
    args = parse_args(argv)
    summary = json.loads((args.run / "summary.json").read_text())
    seed = run_seed(summary) if args.seed is None else args.seed
    out = args.out or args.run
    out.mkdir(parents=True, exist_ok=True)
    brax_env.install_brax_compat()
    # A run recorded before its summary kept the env config trained on Eq. 1's observation.
    env_config = (env_config_from_dict(summary["env_config"]) if "env_config" in summary
                  else preset_env("default", task=dict(observe_obstacle=False)))
    make_policy, params = brax_runs.load_ppo_policy(
        args.run / "brax_ppo_params.npz", summary["brax_config"],
        env_config.task.observation_size, GraspEnv.action_size)
    figures = brax_runs.evaluate_native(out, brax_runs.deterministic_policy(make_policy, params),
                                        env_config, args.episodes, seed, args.boundary_episodes)
    replaced = {k: summary.pop(k) for k in list(summary) if k in figures}
    summary.update(figures, seed=seed, evaluation_backend="native",
                   evaluation_command=" ".join(["python", "experiments/evaluate_brax.py",
                                                *sys.argv[1:]]),
                   replaced_final_evaluation=replaced)
    run_files.write_json(out / "summary.json", summary)
    return summary


if __name__ == "__main__":
    main()
