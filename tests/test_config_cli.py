"""The configs make their own command line: every TrainConfig field has a flag that sets it, the
flag refuses what the config refuses with the config's own words, and every EnvConfig field can
be set from train.py."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import train as train_cli  # noqa: E402

from mjx_grasp import fields  # noqa: E402
from mjx_grasp.config import EnvConfig  # noqa: E402
from mjx_grasp.learn.train_config import TrainConfig  # noqa: E402

#: Set by the run itself, not by a flag: `--resume --total-steps N` keeps the schedules on the
#: original budget through it.
NOT_FLAGS = {"schedule_env_steps"}


def configs(*argv):
    args, gpu = train_cli.parse_args(["--backend", "native", *argv])
    cfgs, env_config = train_cli.run_configs(args, gpu, (args.seed,))
    return cfgs[0], env_config


def a_valid_other_value(f, cls=TrainConfig):
    """A value for field f that its bounds allow and its default is not (the flag's text, the value)."""
    meta = f.metadata["cli"]
    base, element, length = fields._kind(cls, f)
    if base is bool:
        return [fields.flag_of(f) if not f.default else "--no-" + fields.flag_of(f)[2:]], not f.default
    if meta["choices"]:
        value = next(c for c in meta["choices"] if c != f.default)
        return [fields.flag_of(f), value], value
    if base is tuple:
        value = tuple(element(3) for _ in range(length or 2))
        return [fields.flag_of(f), ",".join(str(v) for v in value)], value
    low, high = meta["low"], meta["high"]
    if high is not None:
        value = (low + high) / 2 if low is not None else high - 1
    else:
        value = (low or 0) + 2
    value = base(value)
    if value == f.default:
        value = base(value / 2 if high is not None else value + 1)
    return [fields.flag_of(f), str(value)], value


def test_every_train_config_field_has_a_flag_that_sets_it():
    declared = {f.name for f in fields.declared(TrainConfig)}
    assert declared | NOT_FLAGS == {f.name for f in dataclasses.fields(TrainConfig)}
    for f in fields.declared(TrainConfig):
        argv, value = a_valid_other_value(f)
        if f.name == "minibatch_size":  # 0 means "use num_minibatches": any positive size sets it
            argv, value = ["--minibatch-size", "256"], 256
        if f.name == "log_std_final":
            argv, value = ["--log-std-final", "-1.0"], -1.0
        if f.name == "state_std":
            argv = argv + ["--no-log-std-cap"]
        if f.name == "mean_policy_fraction":
            argv, value = ["--mean-policy-fraction", "0.25"], 0.25
        cfg, _ = configs(*argv)
        assert getattr(cfg, f.name) == value, f.name


def test_a_flag_refuses_what_the_config_refuses_in_the_configs_words(capsys):
    checked = 0
    for f in fields.declared(TrainConfig):
        meta = f.metadata["cli"]
        if meta["low"] is None or isinstance(f.default, (bool, tuple)):
            continue
        bad = meta["low"] if meta["low_open"] else meta["low"] - 1
        with pytest.raises(ValueError) as refused:
            dataclasses.replace(TrainConfig(), **{f.name: type(meta["low"])(bad)}).validate()
        assert fields.flag_of(f) in str(refused.value)
        with pytest.raises(SystemExit) as e:
            train_cli.main(["--backend", "native", "--no-progress", fields.flag_of(f), str(bad)])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(refused.value) in err[0], (f.name, err)
        checked += 1
    assert checked >= 20


def test_the_library_refuses_a_negative_cost_limit_as_the_command_line_does():
    with pytest.raises(ValueError, match="--cost-limit"):
        TrainConfig(cost_limit=-1.0).validate()


def test_every_env_config_field_can_be_set_from_train_py():
    own = {"num_envs": "--num-envs", "impl": "--impl", "task": "--task", "reset": "--reset",
           "randomize": "--randomize-set"}
    for f in dataclasses.fields(EnvConfig):
        assert f.name in own or f.name in train_cli.ENV_SCALARS, f.name
    _, env = configs("--env", "n_substeps=10", "--env", "target_band=0.3",
                     "--reset", "obstacle_y=-0.1,0.1", "--reset-margin", "0.1")
    assert (env.n_substeps, env.target_band) == (10, 0.3)
    assert env.reset.obstacle_y == (-0.1, 0.1) and env.reset.range_margin == 0.1


def test_the_update_schedule_is_a_function_of_backend_and_device():
    from mjx_grasp.learn.train_config import update_schedule

    assert update_schedule("mjx", "gpu") == "gpu"
    assert update_schedule("mjx", "cpu") == "cpu"
    assert update_schedule("native", "gpu") == "cpu" and update_schedule("native", "cpu") == "cpu"


def test_the_gpu_schedule_shapes_the_default_and_yields_to_explicit_flags():
    cpu, _ = configs()
    gpu, _ = configs("--schedule", "gpu")
    assert (cpu.minibatch_size, cpu.learning_rate) == (128, 3e-4)
    assert (gpu.minibatch_size, gpu.learning_rate) == (512, 6e-4)
    assert gpu.num_steps == cpu.num_steps and gpu.update_epochs == cpu.update_epochs
    mine, _ = configs("--schedule", "gpu", "--minibatch-size", "256")
    assert (mine.minibatch_size, mine.learning_rate) == (256, 6e-4)
