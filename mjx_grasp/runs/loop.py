"""The training loop every learner shares: iterations with progress lines, metrics.jsonl and
TensorBoard, periodic evaluations and checkpoints, and the summary it ends with."""

from __future__ import annotations

import json
from pathlib import Path

from mjx_grasp.evaluate import plots
from mjx_grasp.runs.run_files import host_cpu, write_json


class TrainingDiverged(RuntimeError):
    """The losses went non-finite: nothing after this iteration is saved."""


def _num(v, fmt: str) -> str:
    """A statistic for the progress line; "-" where it is undefined (no episode finished)."""
    if v is None or v != v:
        width = int("".join(c for c in fmt.split(".")[0] if c.isdigit()) or 0)
        return "-".rjust(width)
    return format(v, fmt)


def progress_line(m: dict, tail: str) -> str:
    line = (f"steps {int(m['env_steps']):>10,d} | {m['steps_per_s']:>9,.0f}/s"
            f" | R {_num(m['episode_return'], '8.1f')} | C {_num(m['episode_cost'], '6.1f')}"
            f" | succ {_num(m['success_rate'], '.2f')} | coll {_num(m['constraint_violation_rate'], '.2f')}")
    if "mean_policy_success_rate" in m:
        line += (f" | mean {_num(m['mean_policy_success_rate'], '.2f')}"
                 f"/{_num(m['mean_policy_constraint_violation_rate'], '.2f')}")
    if m.get("eval_success_rate") is not None:
        line += f" | eval {m['eval_success_rate']:.2f}/{m['eval_collision_rate']:.3f}"
    return f"{line} | {tail}"


def _finite_or_none(row: dict) -> dict:
    """JSON has no NaN: undefined statistics are written as null."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}


def write_scalars(writer, row: dict, log_keys) -> None:
    """One iteration's TensorBoard scalars (log_keys, steps/s and the evaluation's), at its
    env steps; missing and non-finite values are left out."""
    for k in tuple(log_keys) + ("steps_per_s",) + tuple(k for k in row if k.startswith("eval_")):
        if row.get(k) is not None and row[k] == row[k]:
            writer.add_scalar(k, row[k], int(row["env_steps"]))


def tensorboard_writer(tb_dir: Path, metrics_path: Path, log_keys):
    """The run's TensorBoard writer, its events rebuilt from metrics.jsonl (the log of record,
    already trimmed to the checkpoint on a resume): every kept iteration once, none of those a
    killed run logged after its last checkpoint."""
    from tensorboardX import SummaryWriter

    tb_dir = Path(tb_dir)
    for old in tb_dir.glob("events.out.tfevents.*") if tb_dir.is_dir() else []:
        old.unlink()
    writer = SummaryWriter(str(tb_dir))
    for row in plots.read_jsonl(metrics_path) if Path(metrics_path).exists() else []:
        write_scalars(writer, row, log_keys)
    writer.flush()
    return writer


def training_loop(iterate, state, *, num_iterations: int, batch_steps: int, t_start: float,
                  metrics_path, writer, log_keys, line_tail, save, checkpoint_every: int,
                  progress: bool = True, print_every: int = 1, primary: bool = True,
                  evaluate=None, eval_every: int = 0):
    """Runs `state, metrics = iterate(state)` from state.iteration to num_iterations: one JSONL
    row and TensorBoard scalars per iteration, a progress bar (or a log line every
    `print_every`), `save(iteration, state)` every `checkpoint_every` iterations and at the end.
    With a list of metrics paths (and writers), state and metrics are stacked over seeds: row k
    goes to path k, and the progress line shows the mean over seeds. Only the primary process
    logs; every process saves.

    `evaluate(state)` (a dict, or a list of dicts per seed, of eval_* statistics) runs after
    every `eval_every` iterations and after the last; its time is kept apart (eval_s, and
    eval_total_s so far). A resumed run's wall_s continues from its last kept row, so
    wall-clock and time-to-target sum the segments that were kept. Returns (state, first
    iteration's time (compile included), steady-state env steps/s of all seeds together or
    None, wall-clock seconds of the whole run so far)."""
    import contextlib
    import time

    import jax
    import numpy as np

    stacked = isinstance(metrics_path, (list, tuple))
    paths = list(metrics_path) if stacked else [metrics_path]
    writers = (list(writer) if stacked else [writer]) if primary else []
    start = int(np.ravel(jax.device_get(state.iteration))[0])
    eval_total, wall_before = 0.0, 0.0
    if start and primary:  # a resumed run keeps counting its wall-clock and evaluation time
        for r in plots.read_jsonl(paths[0]) if paths[0].exists() else []:
            eval_total = r.get("eval_total_s", eval_total)
            wall_before = r.get("wall_s", wall_before)
    bar = None
    if progress and primary:
        from tqdm import tqdm
        bar = tqdm(total=num_iterations, initial=start, unit="it", dynamic_ncols=True)
    compile_s, steady_steps, steady_time = None, 0, 0.0
    with contextlib.ExitStack() as files:
        logs = [files.enter_context(open(p, "a")) for p in paths] if primary else []
        for i in range(start, num_iterations):
            t0 = time.perf_counter()
            state, m = iterate(state)
            m = jax.device_get(m)
            rows = ([{k: float(v[s]) for k, v in m.items()} for s in range(len(paths))] if stacked
                    else [{k: float(v) for k, v in m.items()}])
            for row in rows:
                bad = [k for k in ("policy_loss", "value_loss", "cost_value_loss")
                       if k in row and not np.isfinite(row[k])]
                if bad:
                    raise TrainingDiverged(
                        f"training diverged at iteration {i + 1}: {bad[0]} is {row[bad[0]]}; the "
                        f"checkpoints up to iteration {i - i % checkpoint_every} are kept (lower "
                        "--learning-rate, or --resume from them)")
            dt = time.perf_counter() - t0
            if compile_s is None:
                compile_s = dt
            else:
                steady_steps += batch_steps * len(rows)
                steady_time += dt
            if evaluate is not None and eval_every and ((i + 1) % eval_every == 0
                                                        or i + 1 == num_iterations):
                t_eval = time.perf_counter()
                results = evaluate(state)
                results = results if isinstance(results, list) else [results]
                eval_s = time.perf_counter() - t_eval
                eval_total += eval_s
                for row, res in zip(rows, results):
                    row.update(res, eval_s=eval_s, eval_total_s=eval_total)
                if primary:
                    succ = np.mean([r["eval_success_rate"] for r in results])
                    coll = np.mean([r["eval_collision_rate"] for r in results])
                    msg = (f"[eval] {int(rows[0]['env_steps']):,} env steps: success {succ:.3f}, "
                           f"collisions {coll:.3f} ({results[0]['eval_episodes']} held-out "
                           f"episodes{' per seed' if len(results) > 1 else ''}")
                    if results[0].get("eval_boundary_success_rate") is not None:
                        bsucc = np.mean([r["eval_boundary_success_rate"] for r in results])
                        bcoll = np.mean([r["eval_boundary_collision_rate"] for r in results])
                        msg += f"; boundary set {bsucc:.3f}, {bcoll:.3f}"
                    msg += f", {eval_s:.1f} s)"
                    (bar.write if bar is not None else print)(msg)
            for row in rows:
                row.update(iteration=i, wall_s=wall_before + time.perf_counter() - t_start,
                           steps_per_s=batch_steps / dt)
            if primary:
                for row, log, w in zip(rows, logs, writers):
                    log.write(json.dumps(_finite_or_none(row)) + "\n")
                    log.flush()
                    write_scalars(w, row, log_keys)
                shown = {k: float(np.nanmean([r.get(k, np.nan) for r in rows]))
                         if any(r.get(k) is not None and r.get(k) == r.get(k) for r in rows)
                         else float("nan") for k in rows[0]}
                shown["steps_per_s"] *= len(rows)
                if "eval_success_rate" not in rows[0]:
                    shown.pop("eval_success_rate", None)
                line = progress_line(shown, line_tail(shown))
                if bar is not None:
                    bar.set_description_str(line, refresh=False)
                    bar.update(1)
                elif (i + 1) % print_every == 0 or i + 1 == num_iterations:
                    print(f"it {i + 1}/{num_iterations} | {line}", flush=True)
            if (i + 1) % checkpoint_every == 0 or i + 1 == num_iterations:
                save(i + 1, state)
    if bar is not None:
        bar.close()
    return (state, compile_s, (steady_steps / steady_time if steady_time else None),
            wall_before + time.perf_counter() - t_start)


def write_summary(out: Path, summary: dict, *, train_s: float, first_iteration_s, steady_steps_per_s,
                  env_steps: int, num_envs: int, backend: str, impl: str, algorithm: str,
                  command: str, **extra) -> dict:
    """summary.json: the evaluation summary plus how the run went (the keys the study runners read).
    first_iteration_s times the first iteration's call; first_iteration_end_s, read from the
    first row of out/metrics.jsonl, is how far into the run that iteration ended, so it also
    holds what compiled before it (the env's reset, warp's kernels)."""
    import jax

    metrics = out / "metrics.jsonl"
    start = extra.get("resumed_from_iteration") or 0  # a resumed run: this process's first one
    first_row = next((r for r in (plots.read_jsonl(metrics) if metrics.is_file() else [])
                      if r.get("iteration", 0) >= start), {})
    report = {
        **summary, "wall_clock_s": train_s, "first_iteration_s": first_iteration_s,
        "first_iteration_end_s": first_row.get("wall_s"),
        "steady_steps_per_s": steady_steps_per_s, "env_steps": int(env_steps),
        "num_envs": num_envs, "backend": backend, "impl": impl if backend == "mjx" else None,
        "algorithm": algorithm, **extra, "card": jax.devices()[0].device_kind, "host": host_cpu(),
        "command": command,
    }
    write_json(out / "summary.json", report)
    first = f"first iteration after the resume at iteration {start}" if start else "first iteration"
    timing = (f"{first}, compile included: {first_iteration_s:.1f} s, ending "
              f"{report['first_iteration_end_s'] or 0:.1f} s into the run"
              if first_iteration_s is not None else
              f"resumed at iteration {start}: nothing was left to train")
    print(f"[mjx_grasp] trained {report['env_steps']:,} env steps in {train_s:.1f} s ({timing}); "
          f"outputs in {out}", flush=True)
    return report
