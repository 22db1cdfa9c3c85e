"""How a training run is put together from a learner and its env: the way it iterates (its
mode), its initial or resumed state, and how it saves. The training scripts parse flags and
print; this module decides.

    native   a host env (backends.HostEnv): the rollout is collected on the host with a jitted
             policy, the update is one jitted function, and the env's own state is
             checkpointed with the learner's, so a resumed run continues bit for bit
    sharded  an MJX env over several devices (mjx_grasp.runs.distributed): scenes split over the
             devices, everything else replicated; the same compiled iteration under GSPMD
    seeds    several seeds of one configuration on one device: the states stacked over seeds,
             one compiled vmapped iteration, one ordinary run directory per seed
    single   one jitted fused iteration (rollout and update) on one device

`choose_mode` picks the mode, or refuses with a one-line reason, before anything is built or
written; `assemble` builds it. The learner is the PPO family's Trainer (mjx_grasp.learn.train) or
the off-policy OffPolicy (mjx_grasp.learn.offpolicy), which is never sharded or vmapped over seeds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Sequence

import jax

from mjx_grasp.learn import host_rollout, offpolicy
from mjx_grasp.runs import distributed, run_folder
from mjx_grasp.envs.backends import HostEnv
from mjx_grasp.config import BACKENDS, IMPLS

MODES = ("native", "sharded", "seeds", "single")


def choose_mode(backend: str, num_seeds: int = 1, impl: str | None = None, num_devices: int = 1,
                num_processes: int = 1, shardable: bool = True) -> str:
    """The mode for a run of `num_seeds` seeds on `backend` (with MJX implementation `impl`;
    None: not chosen, jax) that sees `num_devices` devices in `num_processes` processes. With
    shardable False (the off-policy learners) an MJX run stays on one device whatever it
    sees. Raises ValueError, naming the flag to change, for a combination that cannot run."""
    # What the flags alone rule out comes first, so a script can check it before it knows
    # the devices (train.py's argument errors), then what the devices allow.
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if impl is not None and impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}; choose one of {IMPLS}")
    if num_seeds > 1:
        if backend != "mjx":
            raise ValueError("--seeds vmaps the seeds inside one compiled iteration, which needs "
                             "--backend mjx (with plain MuJoCo run one process per seed, as "
                             "experiments/seeds.py does)")
        if impl not in (None, "jax"):
            raise ValueError("--seeds needs --impl jax (MuJoCo Warp's kernels are not vmapped "
                             "over seeds here); run one process per seed with --impl warp")
    if backend == "native" and impl is not None:
        raise ValueError(f"--impl {impl} selects an MJX implementation; the native backend steps "
                         "plain MuJoCo (add --backend mjx, or drop --impl)")
    if num_processes > 1 and backend == "native":
        raise ValueError("multi-process training needs --backend mjx")
    if num_seeds > 1:
        if num_processes > 1 or num_devices > 1:
            raise ValueError(f"--seeds vmaps the seeds on one device, and this run sees "
                             f"{num_devices} in {num_processes} process(es): make one visible "
                             "(CUDA_VISIBLE_DEVICES=0), or run one seed per process")
        return "seeds"
    if backend == "native":
        return "native"
    return "sharded" if shardable and num_devices > 1 else "single"


def default_impl(backend: str, platform: str, mode: str, physics_randomized: bool,
                 warp_available: bool) -> str | None:
    """The MJX implementation a run gets without --impl: MuJoCo Warp for one seed on one GPU
    where it is installed (on one H100 the main command finished in 161-280 s from cold caches
    and 57-80 s warm on two machines, against impl jax's 295 s and 187 s: docs/benchmarks.md),
    else jax; None for the native backend."""
    if backend != "mjx":
        return None
    if platform == "gpu" and mode == "single" and warp_available and not physics_randomized:
        return "warp"
    return "jax"


@dataclasses.dataclass(frozen=True)
class Assembly:
    """What loop.training_loop needs."""

    mode: str
    state: Any  # initial or resumed; stacked over seeds in mode "seeds"
    iterate: Callable  # state -> (state, metrics)
    save: Callable  # (iteration, state) -> None; called in every process (orbax coordinates)


def assemble(mode: str, learner, env, *, seeds: Sequence[int], run_dirs: Sequence[Path],
             metas: Sequence[dict], resume: bool, match: dict, primary: bool = True) -> Assembly:
    """Builds `mode` (from choose_mode) for `learner` (make_train's or make_offpolicy's, on
    `env`): one seed, run directory (its ckpt/ and metrics.jsonl) and checkpoint meta per seed.
    With `resume` the state comes from the newest intact checkpoint (see
    run_folder.resume_or_start; `match` as there), and metrics.jsonl is trimmed to it."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose one of {MODES}")
    if not len(seeds) == len(run_dirs) == len(metas) or (mode == "seeds") != (len(seeds) > 1):
        raise ValueError(f"mode {mode!r} with {len(seeds)} seed(s), {len(run_dirs)} run "
                         f"directories and {len(metas)} metas")
    if (mode == "native") != isinstance(env, HostEnv):
        raise ValueError(f"mode {mode!r} cannot step a {type(env).__name__}: mode 'native' is "
                         "for host envs (backends.HostEnv), the others for JAX envs")
    say = print if primary else (lambda *a, **k: None)
    ckpt_dirs = [Path(d) / "ckpt" for d in run_dirs]
    metrics_paths = [Path(d) / "metrics.jsonl" for d in run_dirs]

    if mode == "seeds":
        # Seed by seed, then stacked: jit(vmap(init)) hangs in XLA:CPU (jax 0.10.2).
        init = jax.jit(learner.init)
        stacked = jax.tree.map(lambda *xs: jax.numpy.stack(xs),
                               *[init(jax.random.PRNGKey(seed)) for seed in seeds])
        state = run_folder.resume_or_start_seeds(ckpt_dirs, metrics_paths, stacked, list(metas),
                                                resume, match)
        say(f"[mjx_grasp] seeds {', '.join(map(str, seeds))} vmapped in one compiled iteration",
            flush=True)
        return Assembly(mode, state, jax.jit(jax.vmap(learner.iteration), donate_argnums=0),
                        lambda i, s: run_folder.save_seeds(ckpt_dirs, i, s, list(metas)))

    key = jax.random.PRNGKey(seeds[0])
    if mode == "sharded":
        mesh = distributed.data_mesh()
        state = distributed.init_state(learner, key, mesh)
    else:
        state = jax.jit(learner.init)(key)
    host_env = env if mode == "native" else None
    if host_env is not None:
        # The collector resets (and for PPO staggers) the env; a resumed run then loads the
        # checkpointed env state back over it.
        collector, host_iteration = _host_collection(learner, env, seeds[0])
    state = run_folder.resume_or_start(ckpt_dirs[0], metrics_paths[0], state, metas[0], resume,
                                      match=match, primary=primary, host_env=host_env)
    if mode == "native":
        collector.obs = env.observations()
        iterate = host_iteration
    elif mode == "sharded":
        iterate, state = distributed.sharded_iteration(learner, state, mesh)
        say(f"[mjx_grasp] data-parallel over {len(jax.devices())} devices in "
            f"{jax.process_count()} process(es)", flush=True)
    else:
        iterate = jax.jit(learner.iteration, donate_argnums=0)
    return Assembly(mode, state, iterate,
                    lambda i, s: run_folder.save_run(ckpt_dirs[0], i, s, metas[0],
                                                    host_env=host_env))


def _host_collection(learner, env, seed: int):
    """(collector, iterate) for a host env: the learner's host collector and a step that
    collects one rollout with it and feeds the jitted update."""
    update = jax.jit(learner.update, donate_argnums=0)
    if isinstance(learner, offpolicy.OffPolicy):
        collector = offpolicy.collector(learner, env, seed=seed)

        def iterate(state):
            traj, rng = collector.collect_for(state)
            return update(state.replace(rng=rng), offpolicy.host_batch(traj))
    else:
        collector = host_rollout.collector(learner, env, seed=seed)

        def iterate(state):
            traj, rng = collector.collect_for(state)
            return update(state.replace(rng=rng), traj, state.env_state)
    return collector, iterate
