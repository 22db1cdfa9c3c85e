"""Training env-steps/s: our DWL-PPO vs brax's PPO on the same env, impl, num_envs and card.

One process, up to four parts, each wrapped so that a failure in one is recorded as an error string
and the others still report; the JSON is rewritten after every part, so a run killed part way
keeps what it measured.

  raw      random actions, GraspEnv.step (with auto-reset) in a jitted lax.scan of 32 steps;
           median of --raw-repeats timed rollouts after a warm-up one.
  dwl_ppo  make_train(GraspEnv(EnvConfig(num_envs=N, impl=impl)), the default with the GPU
           update schedule): the jitted iteration, 1 warm-up iteration (its time is
           dwl_ppo_compile_s), then K timed iterations ending in block_until_ready;
           steps/s = K * batch / time.
  seeds    (only with --parts ... seeds) --seeds S seeds of N / S envs each, their iterations
           vmapped in one jitted function (train.py --seeds): steps/s of all seeds together over
           K timed iterations; ratio_seeds_over_dwl compares it with the dwl part's one seed of N.
  brax_ppo brax.training.agents.ppo.train.train on mjx_grasp.envs.brax_env.BraxGraspEnv (same GraspEnv
           object), sized so one brax training step consumes the same env steps as one of our
           iterations: brax runs batch_size * num_minibatches / num_envs unrolls of unroll_length
           per training step, i.e. batch_size * num_minibatches * unroll_length env steps; with
           batch_size * num_minibatches = N and unroll_length our rollout's length that is our
           batch, cut into as many minibatches as ours where N allows. 4 epochs
           (num_updates_per_batch), episode_length 100, normalize_observations, (64, 64) tanh
           policy and value nets, lr 3e-4, gamma 0.99, GAE 0.95, clip 0.2, grad norm 0.5,
           our default's entropy bonus and step size. brax trains in num_evals - 1 epochs,
           each followed by a progress_fn call; steady-state steps/s is taken between the first
           and the last of those calls (the first epoch, which includes compilation, is
           excluded). brax_compile_s is the first epoch's time in excess of its steps at the
           steady rate; brax_time_to_first_progress_s and brax_total_s are wall clock from the
           train() call. By default brax's evaluator does not run (run_evals=False: no eval
           rollouts between epochs, one compile fewer), so the segments are pure training;
           --brax-run-evals puts the eval rollouts (num_eval_envs x 100 steps) back in.
           The reset wrapper is mjx_grasp.envs.brax_env.wrap_for_training (fresh initial state per
           finished scene, the same work GraspEnv.step does); --brax-wrap brax uses brax's own.
           install_brax_compat()'s device_put_replicated is used with brax's pmap axis name
           ('i'); as the shim has it (no axis name) brax's second epoch recompiles the whole
           training epoch (--brax-shim-as-is to see it). brax_segment_steps_per_s lists each
           steady segment's rate, and brax_warning flags segments that disagree by over 2x.

    python experiments/bench_train.py --impl jax --num-envs 2048 --iterations 10 \\
        --brax-steps 3000000 --out bench_train.json
    python experiments/bench_train.py --num-envs 4 --iterations 1 --brax-steps 256 \\
        --raw-repeats 1 --out bench_train_cpu.json          # CPU smoke test
    python experiments/bench_train.py --num-envs 2048 --parts dwl seeds --seeds 4 \\
        --out bench_seeds.json                              # 4 x 512 vmapped vs 1 x 2048
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import shlex
import sys
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mjx_grasp.config import IMPLS  # noqa: E402
from mjx_grasp.envs.env import EnvConfig, GraspEnv, random_rollout  # noqa: E402
from mjx_grasp.learn.train_config import preset  # noqa: E402
from mjx_grasp.learn.train import make_train  # noqa: E402

UNROLL = 32


def _log(msg: str) -> None:
    print(f"[bench_train {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _error(exc: BaseException) -> str:
    return (f"{type(exc).__name__}: {exc}\n" + traceback.format_exc())[-3000:]


def measure_raw(env: GraspEnv, repeats: int) -> dict:
    n = env.config.num_envs
    run = jax.jit(random_rollout(env, UNROLL))
    t0 = time.perf_counter()
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state, dones = run(state, jax.random.PRNGKey(1))
    jax.block_until_ready((state, dones))
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state, dones = run(state, jax.random.PRNGKey(2 + r))
        jax.block_until_ready((state, dones))
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    return {"raw_env_steps_per_s": n * UNROLL / med, "raw_compile_s": compile_s,
            "raw_rollout_times_s": times, "raw_episodes_finished_last": int(dones.sum())}


def time_iterations(step, make_state, iterations: int):
    """Times make_state(), one warm-up (compiling) step and `iterations` steady steps.
    Returns (state, metrics, init_s, compile_s, timed_s)."""
    t0 = time.perf_counter()
    state = make_state()
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, metrics = step(state)
    jax.block_until_ready((state, metrics))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(iterations):
        state, metrics = step(state)
    jax.block_until_ready((state, metrics))
    return state, metrics, init_s, compile_s, time.perf_counter() - t0


def measure_dwl(env: GraspEnv, iterations: int) -> dict:
    n = env.config.num_envs
    cfg = preset("default", schedule="gpu", num_envs=n)
    trainer = make_train(env, cfg)
    init = jax.jit(trainer.init)
    step = jax.jit(trainer.iteration, donate_argnums=0)
    state, metrics, init_s, compile_s, dt = time_iterations(
        step, lambda: init(jax.random.PRNGKey(0)), iterations)
    _log(f"dwl_ppo: init {init_s:.1f} s, warm-up iteration {compile_s:.1f} s")
    last = {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}
    finite = all(math.isfinite(float(x)) for x in jax.tree.leaves(
        jax.tree.map(lambda a: jnp.sum(a), state.params)))
    return {"dwl_ppo_steps_per_s": iterations * cfg.batch_size / dt,
            "dwl_ppo_compile_s": compile_s, "dwl_ppo_init_s": init_s,
            "dwl_ppo_timed_s": dt, "dwl_ppo_iterations": iterations,
            "dwl_ppo_batch": cfg.batch_size, "dwl_ppo_num_minibatches": cfg.num_minibatches,
            "dwl_ppo_update_epochs": cfg.update_epochs, "dwl_ppo_params_finite": finite,
            "dwl_ppo_last_metrics": {k: last[k] for k in
                                     ("episode_return", "episode_cost", "episodes",
                                      "success_rate", "diverged", "approx_kl") if k in last}}


def measure_seeds(impl: str, num_envs: int, num_seeds: int, iterations: int) -> dict:
    """DWL-PPO on num_seeds seeds of num_envs / num_seeds envs each, vmapped in one jitted
    iteration as experiments/train.py --seeds runs it: the same env steps per iteration as the
    dwl part's single seed."""
    if num_envs % num_seeds:
        raise ValueError(f"--num-envs {num_envs} is not divisible by --seeds {num_seeds}")
    per_seed = num_envs // num_seeds
    env = GraspEnv(EnvConfig(num_envs=per_seed, impl=impl))
    cfg = preset("default", schedule="gpu", num_envs=per_seed)
    trainer = make_train(env, cfg)
    init = jax.jit(trainer.init)
    step = jax.jit(jax.vmap(trainer.iteration), donate_argnums=0)
    stacked = lambda: jax.tree.map(lambda *xs: jnp.stack(xs),  # noqa: E731
                                   *[init(jax.random.PRNGKey(s)) for s in range(num_seeds)])
    _, metrics, init_s, compile_s, dt = time_iterations(step, stacked, iterations)
    _log(f"seeds: {num_seeds} x {per_seed} envs, init {init_s:.1f} s, warm-up iteration {compile_s:.1f} s")
    return {"seeds_steps_per_s": iterations * num_seeds * cfg.batch_size / dt,
            "seeds_num_seeds": num_seeds, "seeds_envs_per_seed": per_seed,
            "seeds_compile_s": compile_s, "seeds_init_s": init_s, "seeds_timed_s": dt,
            "seeds_iterations": iterations, "seeds_batch_per_seed": cfg.batch_size,
            "seeds_episode_return_per_seed": [float(x) for x in metrics["episode_return"]]}


def measure_brax(env: GraspEnv, total_steps: int, num_evals: int, run_evals: bool,
                 wrap: str) -> dict:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo
    from flax import linen

    from mjx_grasp.envs import brax_env
    from mjx_grasp.envs.brax_env import BraxGraspEnv, install_brax_compat

    install_brax_compat()
    n = env.config.num_envs
    ours = preset("default", schedule="gpu", num_envs=n)
    # batch_size * num_minibatches = n: one training step = n * num_steps env steps, as ours.
    num_minibatches = math.gcd(ours.num_minibatches, n)
    batch_size = n // num_minibatches
    per_train_step = batch_size * num_minibatches * ours.num_steps
    num_evals = max(num_evals, 3)  # >= 2 training epochs, so one steady segment exists
    calls: list[tuple[float, int, dict]] = []

    def progress(step, metrics):
        calls.append((time.perf_counter(), int(step),
                      {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}))
        _log(f"brax progress: step {int(step):,} at {calls[-1][0] - t_start:.1f} s")

    kwargs = dict(
        environment=BraxGraspEnv(env=env), num_timesteps=total_steps, num_envs=n,
        episode_length=100, unroll_length=ours.num_steps, batch_size=batch_size,
        num_minibatches=num_minibatches, num_updates_per_batch=ours.update_epochs,
        normalize_observations=ours.normalize_obs, learning_rate=ours.learning_rate,
        entropy_cost=ours.entropy_coef, discounting=ours.gamma, gae_lambda=ours.gae_lambda,
        clipping_epsilon=ours.clip, max_grad_norm=ours.max_grad_norm,
        vf_loss_coefficient=ours.value_coef,
        network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                          policy_hidden_layer_sizes=ours.hidden,
                                          value_hidden_layer_sizes=ours.hidden,
                                          activation=linen.tanh),
        num_evals=num_evals, num_eval_envs=min(128, n), run_evals=run_evals,
        progress_fn=progress, seed=0)
    if wrap == "fresh":
        kwargs["wrap_env_fn"] = brax_env.wrap_for_training
    t_start = time.perf_counter()
    _, params, _ = ppo.train(**kwargs)
    jax.block_until_ready(params)
    total_s = time.perf_counter() - t_start

    # progress calls that follow a training epoch (with evals on, the first is at step 0)
    train_calls = [c for c in calls if c[1] > 0]
    out = {"brax_total_s": total_s, "brax_batch_size": batch_size,
           "brax_num_minibatches": num_minibatches, "brax_unroll_length": ours.num_steps,
           "brax_env_steps_per_training_step": per_train_step, "brax_num_evals": num_evals,
           "brax_run_evals": run_evals, "brax_wrap": wrap,
           "brax_progress": [(round(t - t_start, 3), s) for t, s, _ in calls]}
    if len(train_calls) < 2:
        raise RuntimeError(f"brax made {len(train_calls)} progress calls after training epochs; "
                           "need 2 for a steady-state segment")
    (t1, s1, _), (t2, s2, m2) = train_calls[0], train_calls[-1]
    sps = (s2 - s1) / (t2 - t1)
    segments = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(train_calls, train_calls[1:])]
    out["brax_segment_steps_per_s"] = segments  # epochs 2, 3, ...: all should be alike
    if len(segments) > 1 and min(segments) < 0.5 * max(segments):
        out["brax_warning"] = ("steady-state segments differ by more than 2x (a recompile in "
                               "a later epoch?); brax_ppo_steps_per_s_last_segment is the last one")
    out["brax_ppo_steps_per_s_last_segment"] = segments[-1]
    out.update(brax_ppo_steps_per_s=sps, brax_time_to_first_progress_s=t1 - t_start,
               brax_compile_s=(t1 - t_start) - s1 / sps, brax_steps_total=s2,
               brax_reported_training_sps_last=m2.get("training/sps"))
    if run_evals:
        out["brax_eval_episode_reward_last"] = m2.get("eval/episode_reward")
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--impl", choices=IMPLS, default="jax")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--iterations", type=int, default=10, help="timed DWL-PPO iterations (K)")
    p.add_argument("--brax-steps", type=int, default=3_000_000, help="brax num_timesteps")
    p.add_argument("--brax-evals", type=int, default=4,
                   help="brax num_evals (>= 3): num_evals - 1 training epochs")
    p.add_argument("--brax-run-evals", action="store_true",
                   help="run brax's evaluator between epochs (included in the timed segments)")
    p.add_argument("--brax-wrap", choices=("fresh", "brax"), default="fresh",
                   help="fresh: mjx_grasp.envs.brax_env.wrap_for_training; brax: brax's AutoReset")
    p.add_argument("--raw-repeats", type=int, default=5, help="timed 32-step raw rollouts")
    p.add_argument("--seeds", type=int, default=4,
                   help="seeds part: this many seeds of --num-envs / --seeds envs, vmapped")
    p.add_argument("--parts", nargs="+", choices=("raw", "dwl", "seeds", "brax"),
                   default=["raw", "dwl", "brax"])
    p.add_argument("--out", default="bench_train.json")
    args = p.parse_args(argv)

    res: dict = {
        "card": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
        "impl": args.impl, "num_envs": args.num_envs,
        "raw_env_steps_per_s": None, "dwl_ppo_steps_per_s": None, "dwl_ppo_compile_s": None,
        "brax_ppo_steps_per_s": None, "brax_compile_s": None,
        "ratio_dwl_over_brax": None, "ratio_dwl_over_raw": None, "ratio_seeds_over_dwl": None,
        "command": " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv),
        "errors": {},
    }

    def save():
        r, d, b = (res.get(k) for k in ("raw_env_steps_per_s", "dwl_ppo_steps_per_s",
                                        "brax_ppo_steps_per_s"))
        res["ratio_dwl_over_brax"] = d / b if d and b else None
        res["ratio_dwl_over_raw"] = d / r if d and r else None
        v = res.get("seeds_steps_per_s")
        res["ratio_seeds_over_dwl"] = v / d if v and d else None
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)

    t_all = time.perf_counter()
    try:
        env = GraspEnv(EnvConfig(num_envs=args.num_envs, impl=args.impl))
    except Exception as e:  # nothing else can run
        res["errors"]["env"] = _error(e)
        save()
        print(res["errors"]["env"])
        return res
    parts = [("raw", lambda: measure_raw(env, args.raw_repeats)),
             ("dwl", lambda: measure_dwl(env, args.iterations)),
             ("seeds", lambda: measure_seeds(args.impl, args.num_envs, args.seeds, args.iterations)),
             ("brax", lambda: measure_brax(env, args.brax_steps, args.brax_evals,
                                           args.brax_run_evals, args.brax_wrap))]
    for name, fn in parts:
        if name not in args.parts:
            continue
        _log(f"{name}: start ({args.impl}, {args.num_envs} envs, {res['card']})")
        t0 = time.perf_counter()
        try:
            res.update(fn())
        except Exception as e:
            res["errors"][name] = _error(e)
            _log(f"{name}: FAILED {type(e).__name__}: {str(e)[:300]}")
        res[f"{name}_part_s"] = time.perf_counter() - t0
        _log(f"{name}: done in {res[f'{name}_part_s']:.1f} s")
        save()
    res["total_s"] = time.perf_counter() - t_all
    save()

    fmt = lambda v, spec: "-" if v is None else format(v, spec)
    print(f"\n{res['card']}  impl={args.impl}  num_envs={args.num_envs}")
    print(f"{'':24} {'env steps/s':>14} {'compile s':>10}")
    print(f"{'raw env (random, 32)':24} {fmt(res.get('raw_env_steps_per_s'), ',.0f'):>14} "
          f"{fmt(res.get('raw_compile_s'), '.1f'):>10}")
    print(f"{'DWL-PPO (ours)':24} {fmt(res.get('dwl_ppo_steps_per_s'), ',.0f'):>14} "
          f"{fmt(res.get('dwl_ppo_compile_s'), '.1f'):>10}")
    if res.get("seeds_steps_per_s"):
        print(f"{f'DWL-PPO {args.seeds} seeds vmapped':24} {fmt(res.get('seeds_steps_per_s'), ',.0f'):>14} "
              f"{fmt(res.get('seeds_compile_s'), '.1f'):>10}   "
              f"({args.num_envs // args.seeds} envs each; / one seed: {fmt(res['ratio_seeds_over_dwl'], '.2f')})")
    print(f"{'brax PPO':24} {fmt(res.get('brax_ppo_steps_per_s'), ',.0f'):>14} "
          f"{fmt(res.get('brax_compile_s'), '.1f'):>10}   first progress "
          f"{fmt(res.get('brax_time_to_first_progress_s'), '.1f')} s, total "
          f"{fmt(res.get('brax_total_s'), '.1f')} s")
    print(f"DWL-PPO / brax PPO: {fmt(res['ratio_dwl_over_brax'], '.2f')}   "
          f"DWL-PPO / raw env: {fmt(res['ratio_dwl_over_raw'], '.2f')}")
    for k, v in res["errors"].items():
        print(f"ERROR in {k}: {v.splitlines()[0][:300]}")
    print(f"wrote {args.out} ({res['total_s']:.1f} s)")
    return res


if __name__ == "__main__":
    main()
