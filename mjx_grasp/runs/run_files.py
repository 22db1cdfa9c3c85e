"""What the scripts share around a run: its provenance (command, commit, packages, host), atomic
JSON writes, the compile cache and argument types."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mjx_grasp import task as cmdp




PROVENANCE_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax",
                       "orbax-checkpoint", "numpy", "brax", "warp-lang")


def command_line(argv: list[str]) -> str:
    """A script's command line as a run records it: `python` and the arguments, with paths
    inside the repository written relative to its root, so shipped files name no machine."""
    root = Path(__file__).resolve().parents[2]

    def portable(word: str) -> str:
        path = Path(word)
        if path.is_absolute() and path.resolve().is_relative_to(root):
            return str(path.resolve().relative_to(root))
        return word

    return " ".join(["python", *(portable(w) for w in argv)])


def provenance() -> dict:
    """What produced a result: the git commit (and whether the tree had changes), the package
    versions, Python, the host CPU and the JAX device."""
    import platform
    import subprocess
    from importlib import metadata

    root = Path(__file__).resolve().parents[2]

    def git(*args):
        try:
            done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                                  timeout=10)
            return done.stdout.strip() if done.returncode == 0 else None
        except (OSError, subprocess.SubprocessError):
            return None

    versions = {}
    for name in PROVENANCE_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    try:
        import jax

        device = jax.devices()[0].device_kind
    except Exception:  # provenance never fails a run
        device = None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": git("rev-parse", "HEAD") or None,
            "git_dirty": bool(status) if status is not None else None,
            "packages": versions, "python": platform.python_version(), "host": host_cpu(),
            "device": device}


def shared_host_env(jobs: int) -> dict:
    """The environment of one of `jobs` training processes sharing this host: native threads
    and XLA's CPU threads held to its share of the cores."""
    import os

    env = dict(os.environ)
    env["MJX_GRASP_NATIVE_THREADS"] = str(max(1, (os.cpu_count() or 1) // jobs))
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
                        " intra_op_parallelism_threads=1").strip()
    return env


def write_atomic(path: Path, data: bytes) -> None:
    """A kill or a full disk leaves the old file or the new one, never a part."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def write_json(path: Path, obj) -> None:
    write_atomic(path, (json.dumps(obj, indent=2) + "\n").encode())


def host_cpu() -> str:
    """The host's core count and CPU model, e.g. '16-core AMD EPYC 7R13 Processor'."""
    import os
    import platform

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()}-core {model}"


def enable_compile_cache(directory: str) -> None:
    """JAX's persistent compilation cache: a second run with the same shapes skips XLA compiles
    ('' leaves it off)."""
    if not directory:
        return
    import jax

    Path(directory).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _number(kind, ok, what: str):
    """argparse type: a number of `kind` (int, float) for which ok(value) holds."""
    def parse(text):
        v = kind(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v
    return parse


def positive(kind):
    """argparse type: a number of `kind` (int, float) that must be > 0."""
    return _number(kind, lambda v: v > 0, "positive")


def non_negative(kind):
    """argparse type: a number of `kind` (int, float) that must be >= 0."""
    return _number(kind, lambda v: v >= 0, "non-negative")


def hidden_sizes(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated positive layer widths, e.g. "256,256"."""
    try:
        sizes = tuple(int(h) for h in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"hidden sizes are comma-separated integers, got {text!r}")
    if not sizes or min(sizes) <= 0:
        raise argparse.ArgumentTypeError(f"hidden sizes must be positive, got {text!r}")
    return sizes


def task_overrides(items: list[str]) -> dict:
    """--task NAME=VALUE strings -> TaskConfig fields, typed like the defaults."""
    return field_overrides(cmdp.TaskConfig(), items, "--task")


def field_overrides(defaults, items: list[str], flag: str) -> dict:
    """NAME=VALUE strings -> fields of the dataclass instance `defaults`, typed like them
    (a tuple as comma-separated numbers)."""
    fields = [f.name for f in dataclasses.fields(defaults)]
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"{flag} takes NAME=VALUE with NAME one of {', '.join(fields)}; got {item!r}")
        default = getattr(defaults, name)
        try:
            if default is None:  # an optional path or name
                value = text
            elif isinstance(default, tuple):
                value = tuple(float(t) for t in text.split(","))
                if len(value) != len(default):
                    raise ValueError
            elif isinstance(default, bool):
                value = {"true": True, "false": False}[text.lower()]
            else:
                value = type(default)(text)
        except (ValueError, KeyError):
            kind = f"{len(default)} comma-separated numbers" if isinstance(default, tuple) \
                else type(default).__name__
            raise ValueError(f"{flag} {name}: cannot read {text!r} as {kind}")
        out[name] = value
    return out
