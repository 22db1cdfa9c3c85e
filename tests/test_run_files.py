"""mjx_grasp.runs.run_files for a state stacked over seeds (experiments/train.py --seeds), on a toy
state: one metrics.jsonl and one ordinary checkpoint per seed, and a resume from the newest step
every seed holds."""

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_grasp.runs import checkpoint, loop, run_files, run_folder


@struct.dataclass
class Toy:
    x: jax.Array
    iteration: jax.Array
    env_steps: jax.Array


def toy_iteration(s: Toy):
    s = s.replace(x=s.x * 2.0, iteration=s.iteration + 1, env_steps=s.env_steps + 4)
    zero = jnp.zeros_like(s.x)
    return s, {"env_steps": s.env_steps, "episode_return": s.x, "episode_cost": zero,
               "success_rate": zero, "constraint_violation_rate": zero}


class Writer:
    def __init__(self):
        self.scalars = []

    def add_scalar(self, name, value, step):
        self.scalars.append((name, value, step))


def stacked(values):
    n = len(values)
    return Toy(x=jnp.asarray(values, jnp.float32), iteration=jnp.zeros(n, jnp.int32),
               env_steps=jnp.zeros(n, jnp.int32))


def train(tmp_path, state, iterations, metas, resume=False, t_start=0.0):
    dirs = [tmp_path / f"s{k}" for k in range(len(metas))]
    ckpts, paths = [d / "ckpt" for d in dirs], [d / "metrics.jsonl" for d in dirs]
    for d in dirs:
        d.mkdir(exist_ok=True)
    state = run_folder.resume_or_start_seeds(ckpts, paths, state, metas, resume, {"seed": None})
    writers = [Writer() for _ in dirs]
    state, _, rate, wall_s = loop.training_loop(
        jax.jit(jax.vmap(toy_iteration)), state, num_iterations=iterations, batch_steps=4,
        t_start=t_start, metrics_path=paths, writer=writers, log_keys=("episode_return",),
        line_tail=lambda m: "", save=lambda i, s: run_folder.save_seeds(ckpts, i, s, metas),
        checkpoint_every=1, progress=False, print_every=100)
    rows = [[json.loads(l) for l in p.read_text().splitlines()] for p in paths]
    return state, rows, writers, ckpts, wall_s


METAS = [{"seed": 0}, {"seed": 1}]


def test_each_seed_gets_its_own_rows_and_checkpoints(tmp_path):
    state, rows, writers, ckpts, _ = train(tmp_path, stacked([1.0, 3.0]), 3, METAS)
    assert [r["episode_return"] for r in rows[0]] == [2.0, 4.0, 8.0]
    assert [r["episode_return"] for r in rows[1]] == [6.0, 12.0, 24.0]
    assert [r["iteration"] for r in rows[1]] == [0, 1, 2]
    assert writers[1].scalars[0] == ("episode_return", 6.0, 4)
    step, one = checkpoint.restore(ckpts[1], jax.tree.map(lambda x: x[1], state))
    assert step == 3 and float(one.x) == 24.0 and int(one.iteration) == 3
    assert checkpoint.read_meta(ckpts[1]) == {"seed": 1}


def test_resume_goes_back_to_the_newest_step_all_seeds_hold(tmp_path):
    train(tmp_path, stacked([1.0, 3.0]), 3, METAS)
    checkpoint.delete_after(tmp_path / "s1" / "ckpt", 2)  # as if killed between the seeds' saves
    state, rows, _, ckpts, _ = train(tmp_path, stacked([0.0, 0.0]), 4, METAS, resume=True)
    assert [r["iteration"] for r in rows[0]] == [r["iteration"] for r in rows[1]] == [0, 1, 2, 3]
    assert [r["episode_return"] for r in rows[0]] == [2.0, 4.0, 8.0, 16.0]
    assert [float(x) for x in state.x] == [16.0, 48.0]
    assert checkpoint.all_steps(ckpts[0])[-1] == 4


def test_resume_refuses_when_only_some_seeds_have_checkpoints(tmp_path):
    train(tmp_path, stacked([1.0, 3.0]), 1, METAS)
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint in"):
        train(tmp_path, stacked([1.0, 3.0, 5.0]), 2, METAS + [{"seed": 2}], resume=True)


def test_a_resumed_run_counts_the_wall_clock_of_the_rows_it_kept(tmp_path):
    train(tmp_path, stacked([1.0, 3.0]), 3, METAS)
    checkpoint.delete_after(tmp_path / "s0" / "ckpt", 2)
    checkpoint.delete_after(tmp_path / "s1" / "ckpt", 2)
    for k in range(2):  # as if the first two iterations had taken 100 s
        path = tmp_path / f"s{k}" / "metrics.jsonl"
        rows = [json.loads(l) for l in path.read_text().splitlines()]
        path.write_text("".join(json.dumps({**r, "wall_s": 50.0 * (r["iteration"] + 1)}) + "\n"
                                for r in rows))
    _, rows, _, _, wall_s = train(tmp_path, stacked([0.0, 0.0]), 4, METAS, resume=True,
                                  t_start=time.perf_counter())
    walls = [r["wall_s"] for r in rows[0]]
    assert walls[:2] == [50.0, 100.0]
    assert 100.0 < walls[2] < walls[3] < 100.0 + 60.0
    assert walls[3] <= wall_s < 100.0 + 60.0


def test_a_recorded_command_names_repository_paths_relative_to_its_root(tmp_path):
    root = Path(__file__).resolve().parent.parent
    argv = [str(root / "experiments" / "train.py"), "--seed", "3", "--out",
            str(root / "runs" / "seeds" / "x" / "s3"), "--model", str(tmp_path / "scene.xml")]
    assert run_files.command_line(argv) == (
        f"python experiments/train.py --seed 3 --out runs/seeds/x/s3 --model {tmp_path}/scene.xml")


def test_shipped_policies_record_no_machine_paths():
    root = Path(__file__).resolve().parent.parent
    policies = sorted((root / "policies").glob("*.npz"))
    assert policies
    for path in policies:
        meta = json.loads(str(np.load(path)["config_json"]))
        words = meta.get("command", "").split()
        assert not [w for w in words if w.startswith("/")], (path.name, meta.get("command"))


def test_summary_says_how_far_into_the_run_the_first_iteration_ended(tmp_path):
    kwargs = dict(train_s=300.0, first_iteration_s=16.0, steady_steps_per_s=1e5, env_steps=4096,
                  num_envs=8, backend="mjx", impl="warp", algorithm="dwl_ppo", command="python x")
    report = loop.write_summary(tmp_path, {"success_rate": 1.0}, **kwargs)
    assert report["first_iteration_end_s"] is None  # no metrics written
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"wall_s": 240.0}) + "\n"
                                            + json.dumps({"wall_s": 240.2}) + "\n")
    report = loop.write_summary(tmp_path, {"success_rate": 1.0}, **kwargs)
    assert report["first_iteration_end_s"] == 240.0 and report["first_iteration_s"] == 16.0
    assert json.loads((tmp_path / "summary.json").read_text())["first_iteration_end_s"] == 240.0
