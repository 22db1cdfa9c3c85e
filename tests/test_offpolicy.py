"""TD3 / DDPG / SAC core: replay buffer, targets, Polyak, learning on a bandit, export, CLI."""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_grasp.evaluate import plots
from mjx_grasp.runs import checkpoint, export
from mjx_grasp.learn import acting
from mjx_grasp.learn import networks as nets_lib
from mjx_grasp.learn import offpolicy as op
from mjx_grasp.learn import offpolicy_parts
from mjx_grasp.evaluate.numpy_policy import NumpyPolicy


@struct.dataclass
class BanditState:
    obs: jax.Array
    reward: jax.Array
    cost: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_obs: jax.Array
    metrics: dict
    rng: jax.Array

    @property
    def done(self):
        return self.terminated | self.truncated


class BanditEnv:
    """A JAX env of one-step episodes: reward -(a_0 - 0.5)^2 whatever the (random) observation."""

    jax_native = True

    def __init__(self, num_envs, observation_size=2, action_size=1):
        self.config = types.SimpleNamespace(num_envs=num_envs)
        self.observation_size, self.action_size = observation_size, action_size

    def _state(self, rng, reward, final_obs=None):
        rng, key = jax.random.split(rng)
        n = self.config.num_envs
        obs = jax.random.uniform(key, (n, self.observation_size))
        ones, zeros = jnp.ones(n), jnp.zeros(n)
        metrics = {k: zeros for k in op.EPISODE_METRICS}
        metrics.update(episode_done=ones, episode_return=reward, episode_length=ones)
        return BanditState(obs=obs, reward=reward, cost=zeros, terminated=jnp.ones(n, bool),
                           truncated=jnp.zeros(n, bool),
                           final_obs=obs if final_obs is None else final_obs, metrics=metrics,
                           rng=rng)

    def reset(self, rng):
        return self._state(rng, jnp.zeros(self.config.num_envs))

    def step(self, state, action):
        return self._state(state.rng, -(action[:, 0] - 0.5) ** 2, final_obs=state.obs)


LEARNING_STARTS = 64


def small_config(algorithm, **kw):
    fields = dict(algorithm=algorithm, num_envs=32, num_steps=1, total_env_steps=32 * 60,
                  buffer_size=4096, batch_size=32, grad_steps_per_env_step=1.0,
                  learning_starts=LEARNING_STARTS, hidden=(32, 32), reward_scale=1.0,
                  actor_lr=3e-3, critic_lr=3e-3, alpha_lr=3e-3, tau=0.05, gamma=0.5)
    fields.update(kw)
    return op.OffPolicyConfig(**fields)


@pytest.fixture(scope="module", params=op.ALGORITHMS)
def bandit(request):
    """One algorithm on BanditEnv(32) with its jitted functions, shared so each compiles once."""
    env = BanditEnv(32)
    algo = op.make_offpolicy(env, small_config(request.param))
    return types.SimpleNamespace(algo=algo, cfg=algo.config, env=env, init=jax.jit(algo.init),
                                 update=jax.jit(algo.update), iteration=jax.jit(algo.iteration),
                                 explore=jax.jit(algo.explore_action),
                                 policy=jax.jit(algo.policy))


# ---- replay buffer ------------------------------------------------------------------------

def test_buffer_wraps_around_and_samples_only_filled_slots():
    buf = offpolicy_parts.buffer_init(5, {"x": jnp.zeros(()), "v": jnp.zeros(2)})
    buf = offpolicy_parts.buffer_insert(buf, {"x": jnp.arange(3.0), "v": jnp.ones((3, 2))})
    assert int(buf.size) == 3 and int(buf.insert_pos) == 3
    drawn = offpolicy_parts.buffer_sample(buf, jax.random.PRNGKey(0), 2000)["x"]
    assert set(np.unique(np.asarray(drawn))) == {0.0, 1.0, 2.0}
    buf = offpolicy_parts.buffer_insert(buf, {"x": jnp.arange(3.0, 7.0), "v": jnp.ones((4, 2))})
    assert int(buf.size) == 5 and int(buf.insert_pos) == 2
    np.testing.assert_array_equal(buf.data["x"], [5.0, 6.0, 2.0, 3.0, 4.0])
    drawn = offpolicy_parts.buffer_sample(buf, jax.random.PRNGKey(1), 2000)["x"]
    assert set(np.unique(np.asarray(drawn))) == {2.0, 3.0, 4.0, 5.0, 6.0}


# ---- targets and Polyak -----------------------------------------------------------------

def test_td3_target_takes_the_min_of_twin_critics_and_stops_at_termination():
    next_q = jnp.array([[1.0, 5.0, -2.0], [3.0, 2.0, -1.0]])
    reward = jnp.array([10.0, 20.0, 30.0])
    terminated = jnp.array([False, False, True])
    y = offpolicy_parts.critic_target(reward, terminated, next_q, gamma=0.5, reward_scale=0.1)
    np.testing.assert_allclose(y, [1.0 + 0.5 * 1.0, 2.0 + 0.5 * 2.0, 3.0], rtol=1e-6)


def test_target_policy_smoothing_noise_is_clipped():
    a = jnp.zeros((10_000, 6))
    smoothed = offpolicy_parts.smoothed_target_action(a, jax.random.PRNGKey(0), policy_noise=5.0, noise_clip=0.5)
    assert float(jnp.max(jnp.abs(smoothed))) == pytest.approx(0.5)
    near_edge = offpolicy_parts.smoothed_target_action(a + 0.9, jax.random.PRNGKey(1), 5.0, 0.5)
    assert float(jnp.max(near_edge)) <= 1.0 and float(jnp.min(near_edge)) == pytest.approx(0.4)


def test_polyak_moves_targets_by_tau():
    target = {"w": jnp.zeros(3), "b": jnp.full(2, 4.0)}
    online = {"w": jnp.ones(3), "b": jnp.zeros(2)}
    new = offpolicy_parts.polyak(target, online, 0.1)
    np.testing.assert_allclose(new["w"], 0.1)
    np.testing.assert_allclose(new["b"], 3.6)

# ---- gradient steps ---------------------------------------------------------------------

def _fixed_transitions(env, seed=0):
    n = env.config.num_envs
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(seed), 4)
    obs = jax.random.uniform(k1, (1, n, env.observation_size))
    action = jax.random.uniform(k2, (1, n, env.action_size), minval=-1, maxval=1)
    reward = jnp.sin(3 * obs[..., 0]) + action[..., 0]
    zeros = jnp.zeros((1, n))
    metrics = {k: zeros for k in op.EPISODE_METRICS}
    return {"obs": obs, "action": action, "reward": reward, "cost": zeros,
            "terminated": jax.random.bernoulli(k3, 0.3, (1, n)), "done": zeros.astype(bool),
            "final_obs": jax.random.uniform(k4, (1, n, env.observation_size)), "metrics": metrics}


def _td_loss(b, cfg, state, key):
    """Mean squared TD error of the online critics on the fixed batch, against the targets."""
    algo = b.algo
    t = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), _fixed_transitions(b.env))
    bonus = 0.0
    if cfg.algorithm == "sac":
        mean, log_std = algo.actor.apply({"params": state.params["actor"]}, t["final_obs"])
        a_next, log_prob = offpolicy_parts.tanh_gaussian_sample(key, mean, log_std)
        bonus = -jnp.exp(state.params["log_alpha"]) * log_prob
    else:
        a_next = jnp.tanh(algo.actor.apply({"params": state.target_params["actor"]}, t["final_obs"]))
    next_q = algo.q_values(state.target_params["critic"], t["final_obs"], a_next)
    y = offpolicy_parts.critic_target(t["reward"], t["terminated"], next_q, cfg.gamma, cfg.reward_scale, bonus)
    q = algo.q_values(state.params["critic"], t["obs"], t["action"])
    return float(jnp.mean((q - y[None]) ** 2))


def test_update_reduces_critic_td_loss_on_a_fixed_batch(bandit):
    b, cfg = bandit, bandit.cfg
    traj = _fixed_transitions(b.env)
    state = b.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(9)
    before = _td_loss(b, cfg, state, key)
    for _ in range(LEARNING_STARTS // cfg.num_envs):  # the same batch again: nothing else to sample
        state, metrics = b.update(state, traj)  # learning starts at the last one
    after = _td_loss(b, cfg, state, key)
    assert int(state.grad_steps) == cfg.grad_steps == 32
    assert int(state.buffer.size) == LEARNING_STARTS
    assert after < 0.5 * before, (before, after)
    assert np.isfinite(float(metrics["critic_loss"]))


def test_td3_delays_actor_updates_and_ddpg_does_not(bandit):
    b, cfg = bandit, bandit.cfg
    traj = _fixed_transitions(b.env)
    state = b.init(jax.random.PRNGKey(0))
    for _ in range(LEARNING_STARTS // cfg.num_envs - 1):
        state, _ = b.update(state, traj)
    new, _ = b.update(state, traj)  # the first one that learns
    # with Adam, every actor step moves every actor weight
    moved = jax.tree.map(lambda x, y: bool(jnp.any(x != y)), state.params["actor"],
                         new.params["actor"])
    assert all(jax.tree.leaves(moved))
    actor_steps = int(jax.tree.leaves(new.opt_state["actor"])[0])  # Adam's step count
    assert actor_steps == (cfg.grad_steps // cfg.policy_delay if cfg.algorithm == "td3"
                           else cfg.grad_steps)
    assert cfg.num_critics == (1 if cfg.algorithm == "ddpg" else 2)
    assert jax.tree.leaves(new.params["critic"])[0].shape[0] == cfg.num_critics


def test_warm_up_actions_are_uniform_and_learning_waits(bandit):
    b, cfg = bandit, bandit.cfg
    state = b.init(jax.random.PRNGKey(0))
    obs = jnp.zeros((1000, 2))
    warm = b.explore(state.params, obs, jax.random.PRNGKey(1), jnp.int32(0))
    assert float(jnp.std(warm)) > 0.5  # uniform on [-1, 1]: std 0.58
    late = b.explore(state.params, obs, jax.random.PRNGKey(1), jnp.int32(LEARNING_STARTS))
    assert float(jnp.std(late)) < 0.45  # the initial policy's exploration noise
    state, _ = b.iteration(state)
    assert int(state.grad_steps) == 0 and int(state.buffer.size) == 32
    state, _ = b.iteration(state)
    assert int(state.grad_steps) == cfg.grad_steps
    assert b.iteration._cache_size() == 1  # no retrace from weak types in the returned state


# ---- learning -------------------------------------------------------------------------------

def test_actor_finds_the_bandit_optimum_through_the_fused_iteration(bandit):
    b, cfg = bandit, bandit.cfg
    state = b.init(jax.random.PRNGKey(3))
    for _ in range(cfg.num_iterations):
        state, metrics = b.iteration(state)
    assert int(state.env_steps) == cfg.total_env_steps
    a = b.policy(state.params, jax.random.uniform(jax.random.PRNGKey(4), (100, 2)))
    np.testing.assert_allclose(np.asarray(a), 0.5, atol=0.1)
    assert float(metrics["episode_return"]) > -0.05


def test_train_scans_iterations_and_needs_a_jax_env():
    env = BanditEnv(4)
    algo = op.make_offpolicy(env, small_config("ddpg", num_envs=4, total_env_steps=12,
                                               learning_starts=0))
    state, metrics = jax.jit(algo.train)(jax.random.PRNGKey(0))
    assert int(state.iteration) == 3 and metrics["env_steps"].tolist() == [4, 8, 12]
    env.jax_native = False
    with pytest.raises(ValueError, match="JAX env"):
        op.make_offpolicy(env, algo.config).iteration(state)


# ---- export ---------------------------------------------------------------------------------

@pytest.mark.parametrize("algorithm", ("td3", "sac"))
def test_exported_policy_matches_the_jax_policy(tmp_path, algorithm):
    env = BanditEnv(4, observation_size=12, action_size=6)
    algo = op.make_offpolicy(env, small_config(algorithm, num_envs=4, hidden=(64, 64)))
    state = jax.jit(algo.init)(jax.random.PRNGKey(5))
    # larger output weights than at init, so the check is not trivially near zero
    params = jax.tree.map(lambda x: x * 30.0 if x.ndim == 2 and x.shape[0] == 64 else x,
                          state.params)
    path = tmp_path / "policy.npz"
    export.export_policy(path, op.export_params(algo, params), nets_lib.normalizer_init(12),
                         False, {"algorithm": algorithm})
    obs = np.random.default_rng(0).uniform(0, 1, (50, 12)).astype(np.float32)
    expected = np.asarray(jax.jit(algo.policy)(params, jnp.asarray(obs)))
    assert np.std(expected) > 0.1
    np.testing.assert_allclose(NumpyPolicy.load(path)(obs), expected, atol=1e-5)


# ---- CLI ------------------------------------------------------------------------------------

def _train_main():
    import sys
    from pathlib import Path
    root = str(Path(__file__).resolve().parent.parent / "experiments")
    if root not in sys.path:
        sys.path.insert(0, root)
    import train_offpolicy
    return train_offpolicy.main


def test_cli_rejects_bad_flags(tmp_path):
    main = _train_main()
    for flags in (["--num-envs", "0"], ["--total-steps", "-5"], ["--hidden", "64,x"],
                  ["--learning-starts", "-1"], ["--reset-margin", "0.8"],
                  ["--task", "episode_length=0"]):
        with pytest.raises(SystemExit):
            main(flags + ["--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # refused before any work


METRIC_KEYS = ("iteration", "env_steps", "episodes", "episode_return", "episode_cost",
               "episode_length", "success_rate", "constraint_violation_rate",
               "collision_table_rate", "collision_obstacle_rate", "collision_self_rate",
               "collision_target_rate", "target_knocked_rate", "grasp_failed_rate", "lambda",
               "weight", "wall_s", "steps_per_s")
SUMMARY_KEYS = ("success_rate", "mean_cost", "collision_rate", "mean_return",
                "mean_steps_to_success", "wall_clock_s", "first_iteration_s",
                "steady_steps_per_s", "env_steps", "num_envs", "backend", "impl", "algorithm",
                "card", "host", "command")


def test_cli_native_run_writes_the_train_py_outputs_and_resumes(tmp_path):
    main = _train_main()
    flags = ["--algorithm", "td3", "--backend", "native", "--num-envs", "4", "--num-steps", "8",
             "--total-steps", "480", "--learning-starts", "64", "--buffer-size", "1000",
             "--batch-size", "32", "--eval-episodes", "4", "--checkpoint-every", "5",
             "--eval-every", "256", "--eval-during", "4", "--boundary-episodes", "8",
             "--no-progress", "--compile-cache", "", "--out", str(tmp_path)]
    report = main(flags)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 15 and rows[-1]["env_steps"] == 480
    # periodic evaluations every 8 iterations (256 env steps) and after the last
    assert [r["env_steps"] for r in rows if "eval_success_rate" in r] == [256, 480]
    for row in rows:
        assert set(METRIC_KEYS) <= set(row)
        assert row["lambda"] == 0.0 and row["weight"] == 1.0
    assert sum(r["episodes"] for r in rows) >= 4  # 120 steps per scene, episodes of 100 at most
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["algorithm"] == "td3" and summary["env_steps"] == 480
    assert summary["time_to_target"]["evaluations"] == 2
    assert summary["training_violations"]["episodes"] == sum(r["episodes"] for r in rows)
    assert summary["boundary"]["episodes"] == 8
    assert summary["policy_selection"]["rule"] == "best"
    assert (tmp_path / "policy_last.npz").is_file()
    # every evaluated actor is kept, so --select best can return to it, as in train.py
    from mjx_grasp.runs import run_evaluation
    assert run_evaluation.snapshot_path(tmp_path, 256).is_file()
    fake = [{"env_steps": 256, "eval_success_rate": 1.0, "eval_collision_rate": 0.0},
            {"env_steps": 480, "eval_success_rate": 0.5, "eval_collision_rate": 0.0}]
    params = {"actor": jax.tree.map(np.zeros_like, _snapshot_actor(tmp_path, 480)), "critic": 1}
    chosen, normalizer, selection = run_evaluation.select_policy(tmp_path, fake, params, None, "best", 480)
    assert selection["env_steps"] == 256 and not selection["last_iterate"] and normalizer is None
    assert chosen["critic"] == 1
    jax.tree.map(np.testing.assert_array_equal, chosen["actor"], _snapshot_actor(tmp_path, 256))
    # the comparison records it as it records the PPO family's runs
    from mjx_grasp.study.comparison import records
    record = records.build_record(tmp_path, "td3", "default", 0)
    assert record["config"]["train_config"]["algorithm"] == "td3"
    assert "grad_steps_per_env_step" in record["config"]["train_config"]
    assert record["evaluations"]["env_steps"] == [256, 480]
    assert record["final"]["boundary_episodes"] == 8
    assert record["config_hash"] == records.config_hash(records.resolved_config(record["config"]))
    evaluation = json.loads((tmp_path / "evaluation.json").read_text())
    assert evaluation["episodes"] == 4
    policy = NumpyPolicy.load(tmp_path / "policy.npz")
    from mjx_grasp.learn.train_config import preset_task
    assert (policy.observation_size, policy.action_size) == (preset_task("default").observation_size, 6)
    assert policy.config["env_config"]["task"]["early_end_penalty"]  # the default preset's task
    # resuming a finished run restores the last checkpoint and trains no further
    again = main(flags + ["--resume"])
    assert again["env_steps"] == report["env_steps"]
    assert len((tmp_path / "metrics.jsonl").read_text().splitlines()) == 15


def _snapshot_actor(run_dir, env_steps):
    from flax import serialization

    from mjx_grasp.runs import run_evaluation
    return serialization.msgpack_restore(run_evaluation.snapshot_path(run_dir, env_steps).read_bytes())["actor"]


class Killed(Exception):
    """Stands in for a kill: raised from inside the run."""


TINY_NATIVE = ["--algorithm", "td3", "--backend", "native", "--num-envs", "4", "--num-steps", "8",
               "--total-steps", "256", "--learning-starts", "64", "--buffer-size", "1000",
               "--batch-size", "32", "--hidden", "16,16", "--eval-episodes", "4",
               "--eval-every", "0", "--boundary-episodes", "0",
               "--checkpoint-every", "1", "--no-progress", "--compile-cache", ""]
TIMING = {"wall_s", "steps_per_s"}


def test_cli_native_kill_and_resume_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    """Killed in its fourth rollout (learning started in the third), a run resumed from its
    checkpoint (params, replay buffer, rng and the native env's own state) ends as one that
    was never interrupted, bit for bit."""
    main = _train_main()
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    main(TINY_NATIVE + ["--out", str(straight)])

    real = acting.HostCollector.collect_for
    calls = {"n": 0}

    def collect(self, state):
        calls["n"] += 1
        if calls["n"] > 3:
            raise Killed()
        return real(self, state)

    monkeypatch.setattr(acting.HostCollector, "collect_for", collect)
    with pytest.raises(Killed):
        main(TINY_NATIVE + ["--out", str(resumed)])
    monkeypatch.undo()
    assert checkpoint.latest_step(resumed / "ckpt") == 3
    main(TINY_NATIVE + ["--out", str(resumed), "--resume"])

    rows = [[{k: v for k, v in r.items() if k not in TIMING}
             for r in plots.read_jsonl(out / "metrics.jsonl")] for out in (straight, resumed)]
    assert len(rows[0]) == 8 and rows[0] == rows[1]
    assert rows[0][2]["critic_loss"] != 0.0  # the resumed part learns
    a, b = np.load(straight / "policy.npz"), np.load(resumed / "policy.npz")
    for k in a.files:
        if k != "config_json":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert (json.loads((straight / "evaluation.json").read_text())
            == json.loads((resumed / "evaluation.json").read_text()))
