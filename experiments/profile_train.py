"""Where a DWL-PPO training iteration spends its time, and GPU memory per scene, on one device.

Each part is a jitted function timed in steady state (median of --repeats calls after a warm-up
call, whose time is reported apart as compile_s); all parts use the same batch of scenes.

  iteration           Trainer.iteration: rollout of num_steps (16) + update (the training step)
  rollout             Trainer.rollout: 16 x (policy sample + GraspEnv.step with auto-reset)
  update              Trainer.update on a fixed rollout: GAE x 2, 4 epochs of minibatches (--schedule),
                      multiplier, normaliser
  env_step            16 x GraspEnv.step with random actions (task math + auto-reset)
  physics             16 x n_substeps x mjx.step on the batch: no task math, no reset
  physics_no_contact  the same with contacts disabled (mjDSBL_CONTACT): the difference is
                      collision detection plus the contact constraints in the solver
  physics_iters_<k>   the same physics with opt.iterations = k (default model: 20)
  policy              16 x actor forward + Gaussian sample on the batch
Memory (--memory-envs): one fresh process per scene count runs init + 2 training iterations and
reports the device's peak bytes in use; per-scene figures divide by the scene count.

    python experiments/profile_train.py --impl jax --num-envs 2048 --memory-envs 2048 16384 \\
        --out profile.json
    python experiments/profile_train.py --num-envs 4 --repeats 1 --parts policy update \\
        --out profile_cpu.json                                    # CPU smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from mjx_grasp.config import IMPLS  # noqa: E402

PARTS = ("iteration", "rollout", "update", "env_step", "physics", "physics_no_contact",
         "physics_iters", "policy")


def _log(msg: str) -> None:
    print(f"[profile {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def timed(fn, args, repeats: int) -> dict:
    import jax
    import numpy as np

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return {"compile_s": compile_s, "median_s": float(np.median(times)), "times_s": times}


def physics_rollout(mjx_model, n_substeps: int, unroll: int):
    import jax
    from mjx_grasp.envs.mjx_import import mjx

    def run(data):
        def one(d, _):
            return jax.vmap(mjx.step, in_axes=(None, 0))(mjx_model, d), None

        return jax.lax.scan(one, data, None, length=unroll * n_substeps)[0]

    return jax.jit(run)


def profile(args) -> dict:
    import jax
    import mujoco
    from mjx_grasp.envs.mjx_import import mjx

    from mjx_grasp.learn import networks as nets_lib
    from mjx_grasp import scene
    from mjx_grasp.envs.env import GraspEnv, random_rollout
    from mjx_grasp.learn.train_config import preset, preset_env
    from mjx_grasp.learn.train import make_train

    n = args.num_envs
    env = GraspEnv(preset_env(num_envs=n, impl=args.impl))
    trainer = make_train(env, preset("default", schedule=args.schedule, num_envs=n))
    res: dict = {"parts": {}, "errors": {}}
    unroll = trainer.config.num_steps  # every part covers one rollout's control steps
    res["steps_per_rollout"] = unroll
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)

    def wanted(name):
        return ("physics_iters" if name.startswith("physics_iters") else name) in args.parts

    def record(name, fn, fn_args):
        if not wanted(name):
            return
        _log(f"{name}: start")
        try:
            r = timed(fn, fn_args, args.repeats)
            r["ms_per_rollout"] = 1e3 * r["median_s"]
            r["env_steps_per_s"] = n * unroll / r["median_s"]
            res["parts"][name] = r
            _log(f"{name}: {r['ms_per_rollout']:.1f} ms per rollout, compile {r['compile_s']:.1f} s")
        except Exception as e:  # keep the other parts
            res["errors"][name] = (f"{type(e).__name__}: {e}\n" + traceback.format_exc())[-2000:]
            _log(f"{name}: FAILED {type(e).__name__}: {str(e)[:200]}")

    # The training step and its two halves (no donation: every call starts from `state`).
    record("iteration", jax.jit(trainer.iteration), (state,))
    rollout = jax.jit(trainer.rollout)
    record("rollout", rollout, (state,))
    if "update" in args.parts:
        env_state, rng, traj = rollout(state)
        record("update", jax.jit(trainer.update), (state.replace(rng=rng), traj, env_state))
    record("env_step", jax.jit(random_rollout(env, unroll)), (state.env_state, jax.random.PRNGKey(1)))

    data = state.env_state.data
    sub = env.config.n_substeps
    record("physics", physics_rollout(env.mjx_model, sub, unroll), (data,))
    variants = {"physics_no_contact": dict(disable=mujoco.mjtDisableBit.mjDSBL_CONTACT)}
    for k in args.solver_iterations:
        variants[f"physics_iters_{k}"] = dict(iterations=k)
    for name, change in variants.items():
        if not wanted(name):
            continue
        m = scene.load_model(env.config.model_path)
        if "disable" in change:
            m.opt.disableflags |= int(change["disable"])
        if "iterations" in change:
            m.opt.iterations = change["iterations"]
        record(name, physics_rollout(mjx.put_model(m, impl=args.impl), sub, unroll), (data,))

    def policy_rollout(params, normalizer, obs, key):
        def one(k, _):
            k, sub_key = jax.random.split(k)
            x = nets_lib.normalize(normalizer, obs, True)
            mean, log_std = trainer.nets.actor.apply({"params": params["actor"]}, x)
            u = mean + jax.numpy.exp(log_std) * jax.random.normal(sub_key, mean.shape)
            return k, jax.numpy.tanh(u).sum()

        return jax.lax.scan(one, key, None, length=unroll)

    record("policy", jax.jit(policy_rollout),
           (state.params, state.normalizer, state.env_state.obs, jax.random.PRNGKey(2)))

    p = res["parts"]
    if "iteration" in p:
        it = p["iteration"]["median_s"]
        res["share_of_iteration"] = {k: v["median_s"] / it for k, v in p.items()}
    if "physics" in p and "physics_no_contact" in p:
        res["collision_and_contact_share_of_physics"] = (
            1 - p["physics_no_contact"]["median_s"] / p["physics"]["median_s"])
    if "env_step" in p and "physics" in p:
        res["task_and_reset_share_of_env_step"] = 1 - p["physics"]["median_s"] / p["env_step"]["median_s"]
    if "iteration" in p and "env_step" in p:
        res["ratio_training_over_env_step"] = p["env_step"]["median_s"] / p["iteration"]["median_s"]
    return res


def memory_child(impl: str, num_envs: int, schedule: str) -> dict:
    import jax

    from mjx_grasp.envs.env import GraspEnv
    from mjx_grasp.learn.train_config import preset, preset_env
    from mjx_grasp.learn.train import make_train

    env = GraspEnv(preset_env(num_envs=num_envs, impl=impl))
    trainer = make_train(env, preset("default", schedule=schedule, num_envs=num_envs))
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    step = jax.jit(trainer.iteration, donate_argnums=0)
    t0 = time.perf_counter()
    state, metrics = step(state)
    jax.block_until_ready(metrics)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, metrics = step(state)
    jax.block_until_ready(metrics)
    second_s = time.perf_counter() - t0
    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    finite = bool(jax.numpy.isfinite(metrics["value_loss"]))
    return {"num_envs": num_envs, "impl": impl, "init_s": init_s,
            "first_iteration_s": first_s, "second_iteration_s": second_s,
            "steps_per_s_second_iteration": num_envs * trainer.config.num_steps / second_s,
            "peak_bytes": peak, "bytes_per_scene": peak / num_envs if peak else None,
            "bytes_limit": stats.get("bytes_limit"), "finite": finite,
            "device": str(jax.devices()[0].device_kind)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--impl", choices=IMPLS, default="jax")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--schedule", choices=("cpu", "gpu"), default="gpu",
                   help="the default preset's update schedule (train.py --schedule)")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    p.add_argument("--solver-iterations", nargs="*", type=int, default=[5],
                   help="opt.iterations values for the physics_iters parts")
    p.add_argument("--memory-envs", nargs="*", type=int, default=[],
                   help="scene counts for the training-memory processes")
    p.add_argument("--out", default="profile.json")
    p.add_argument("--_memory", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.num_envs <= 0:
        p.error("--num-envs must be positive")
    if args._memory:
        print("RESULT " + json.dumps(memory_child(args.impl, args._memory, args.schedule)), flush=True)
        return {}

    import jax

    res = {"card": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
           "impl": args.impl, "num_envs": args.num_envs, "schedule": args.schedule,
           "command": " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv)}
    save = lambda: open(args.out, "w").write(json.dumps(res, indent=2))
    if args.parts:
        res.update(profile(args))
        save()
    res["memory"] = []
    for n in args.memory_envs:
        _log(f"memory: {n} scenes in a fresh process")
        cmd = [sys.executable, os.path.abspath(__file__), "--impl", args.impl, "--schedule",
               args.schedule, "--_memory", str(n)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
        out = proc.stdout + proc.stderr
        entry = json.loads(line[-1][7:]) if line and not proc.returncode else {
            "num_envs": n, "error": out[-2000:]}
        entry["warnings"] = sorted({w for w in ("overflow", "iterations limit") if w in out.lower()})
        res["memory"].append(entry)
        _log(f"memory: {json.dumps(entry)[:300]}")
        save()
    save()

    print(f"\n{res['card']}  impl={args.impl}  num_envs={args.num_envs}")
    for name, r in res.get("parts", {}).items():
        share = res.get("share_of_iteration", {}).get(name)
        print(f"{name:22} {r['ms_per_rollout']:9.1f} ms / rollout  {r['env_steps_per_s']:>12,.0f} steps/s"
              f"  compile {r['compile_s']:6.1f} s" + (f"  {100 * share:5.1f} % of iteration" if share else ""))
    for k in ("collision_and_contact_share_of_physics", "task_and_reset_share_of_env_step",
              "ratio_training_over_env_step"):
        if k in res:
            print(f"{k}: {res[k]:.3f}")
    for m in res["memory"]:
        if "error" in m:
            print(f"memory {m['num_envs']}: ERROR {m['error'][-300:]!r}")
        elif not m.get("peak_bytes"):
            print(f"memory {m['num_envs']}: this device reports no memory statistics")
        else:
            print(f"memory {m['num_envs']:>6} scenes: peak {m['peak_bytes'] / 2**30:.2f} GiB, "
                  f"{m['bytes_per_scene'] / 2**20:.3f} MiB/scene, 2nd iteration "
                  f"{m['steps_per_s_second_iteration']:,.0f} steps/s")
    for k, v in res.get("errors", {}).items():
        print(f"ERROR in {k}: {v.splitlines()[0][:300]}")
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
