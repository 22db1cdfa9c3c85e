"""What brax's own trainers (experiments/train_brax_sac.py, train_brax_ppo.py) share: they
train on mjx_grasp.envs.brax_env unchanged, log brax's evaluations in train.py's metrics keys, and
end with this repository's held-out evaluation (plain MuJoCo, the boundary set included) and
summary.json. experiments/evaluate_brax.py evaluates a finished brax PPO run again.

brax reports progress through its evaluator only (num_eval_envs fresh episodes, deterministic
policy, every 1/num_evals of training), so metrics.jsonl holds one row per evaluation, and the
curves are evaluation curves rather than training-episode curves. steady_steps_per_s is
measured between brax's progress calls, so it includes brax's evaluations.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from mjx_grasp.evaluate import plots
from mjx_grasp.runs import loop, run_evaluation, run_files

#: metrics.jsonl key -> brax evaluator metric (per-step metrics summed over an episode by brax's
#: EpisodeWrapper: a 0/1 event that happens at most once per episode sums to its rate).
EVAL_KEYS = {
    "episode_return": "eval/episode_reward",
    "episode_cost": "eval/episode_cost",
    "success_rate": "eval/episode_success",
    "constraint_violation_rate": "eval/episode_constraint_violation",
    "collision_table_rate": "eval/episode_collision_table",
    "collision_obstacle_rate": "eval/episode_collision_obstacle",
    "collision_self_rate": "eval/episode_collision_self",
    "collision_target_rate": "eval/episode_collision_target",
    "target_knocked_rate": "eval/episode_target_knocked",
    "grasp_failed_rate": "eval/episode_grasp_failed",
    "episode_length": "eval/avg_episode_length",
}


def progress_row(iteration: int, env_steps: int, metrics: dict, num_eval_envs: int,
                 elapsed_s: float, steps_per_s: float) -> dict:
    """One metrics.jsonl row from a brax evaluation, in train.py's keys."""
    row = {k: float(metrics.get(v, np.nan)) for k, v in EVAL_KEYS.items()}
    row.update(iteration=iteration, env_steps=int(env_steps), episodes=num_eval_envs,
               steps_per_s=steps_per_s, wall_s=elapsed_s, **{"lambda": 0.0, "weight": 1.0})
    return row


def start(args, algorithm: str):
    """The env and the run folder of a brax script's parsed `args` (seed, num_envs, impl, out,
    num_eval_envs, compile_cache), with brax's compatibility shims installed."""
    from mjx_grasp.envs import brax_env
    from mjx_grasp.envs.env import GraspEnv
    from mjx_grasp.learn.train_config import preset_env

    run_files.enable_compile_cache(args.compile_cache)
    brax_env.install_brax_compat()
    env = GraspEnv(preset_env("default", num_envs=args.num_envs, impl=args.impl))
    return env, BraxRun(args.out or f"runs/{algorithm}_s{args.seed}", algorithm, args.num_eval_envs,
                        env.config)


class BraxRun:
    """The run folder of one brax training: progress_fn for brax, then finish()."""

    def __init__(self, out: Path, algorithm: str, num_eval_envs: int, env_config):
        self.out, self.algorithm, self.num_eval_envs = Path(out), algorithm, num_eval_envs
        self.env_config = env_config  # the task it trains on, which the final evaluation keeps
        self.out.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.out / "metrics.jsonl"
        self.metrics_path.unlink(missing_ok=True)
        self.command = " ".join(sys.argv)
        self.t_start = time.perf_counter()
        self.times: list[tuple[float, int]] = []

    def progress(self, step: int, metrics: dict) -> None:
        now = time.perf_counter()
        times = self.times
        rate = ((step - times[-1][1]) / (now - times[-1][0])) if times and step > times[-1][1] else 0.0
        times.append((now, step))
        row = progress_row(len(times) - 1, step, metrics, self.num_eval_envs, now - self.t_start, rate)
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"[{self.algorithm}] {loop.progress_line(row, f'wall {now - self.t_start:.0f} s')}",
              flush=True)

    def finish(self, make_policy, params, args, *, title: str, brax_config: dict) -> dict:
        """Saves brax's params, draws the curves, evaluates brax's deterministic policy on
        args.eval_episodes held-out resets and the boundary set in plain MuJoCo, as every other
        method's final figures are, and writes summary.json."""
        train_s = time.perf_counter() - self.t_start
        flat = {jax.tree_util.keystr(path): np.asarray(leaf)
                for path, leaf in jax.tree_util.tree_leaves_with_path(params)}
        np.savez(self.out / f"{self.algorithm}_params.npz", **flat)
        rows = plots.read_jsonl(self.metrics_path)
        plots.training_curves(rows, self.out / "curves.png", None, title=title)
        summary = evaluate_native(self.out, deterministic_policy(make_policy, params),
                                  self.env_config, args.eval_episodes, args.seed,
                                  args.boundary_episodes)
        times = self.times
        steady = [(s1 - s0) / (t1 - t0) for (t0, s0), (t1, s1) in zip(times[1:], times[2:]) if t1 > t0]
        return loop.write_summary(
            self.out, summary, train_s=train_s,
            first_iteration_s=(times[1][0] - self.t_start) if len(times) > 1 else None,
            steady_steps_per_s=float(np.median(steady)) if steady else None,
            env_steps=times[-1][1] if times else args.total_steps, num_envs=args.num_envs,
            backend="mjx", impl=args.impl, algorithm=self.algorithm, command=self.command,
            brax_config=brax_config, seed=args.seed, evaluation_backend="native",
            env_config=dataclasses.asdict(self.env_config))


def deterministic_policy(make_policy, params):
    """obs -> action of brax's deterministic policy, on NumPy batches."""
    policy = make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(0)
    act = jax.jit(lambda obs: policy(obs, key)[0])
    return lambda obs: np.asarray(act(obs))


def evaluate_native(out: Path, policy, env_config, num_episodes: int, seed: int,
                    boundary_episodes: int = 1000) -> dict:
    """run_evaluation.evaluate_run on plain MuJoCo with a brax policy: the held-out resets and the
    boundary set of env_config's task (evaluation.json is written)."""
    summary, _ = run_evaluation.evaluate_run(out, "native", num_episodes, seed, "jax", None,
                                        env_config=env_config, native_policy=policy,
                                        boundary_episodes=boundary_episodes)
    return summary


def load_ppo_policy(params_npz: Path, brax_config: dict, observation_size: int, action_size: int):
    """brax's PPO make_policy and params from a run's brax_ppo_params.npz (written by finish) and
    its summary.json's brax_config: the networks are rebuilt as train_brax_ppo.py builds them and
    the saved leaves put back in their places."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    networks = ppo_networks.make_ppo_networks(
        observation_size, action_size, preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=tuple(brax_config["policy_hidden"]),
        value_hidden_layer_sizes=tuple(brax_config["value_hidden"]))
    key = jax.random.PRNGKey(0)
    template = (running_statistics.init_state(specs.Array((observation_size,), np.float32)),
                networks.policy_network.init(key), networks.value_network.init(key))
    saved = np.load(params_npz)
    params = jax.tree_util.tree_map_with_path(
        lambda path, leaf: np.asarray(saved[jax.tree_util.keystr(path)], dtype=np.asarray(leaf).dtype),
        template)
    return ppo_networks.make_inference_fn(networks), params
