"""A wheel built from the checkout installs and steps the native env from another directory."""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

STEP = """
import numpy as np
import mjx_grasp
from mjx_grasp.config import EnvConfig
from mjx_grasp.envs.native_env import NativeGraspEnv
assert "site-packages" in mjx_grasp.__file__, mjx_grasp.__file__
env = NativeGraspEnv(EnvConfig(num_envs=2), seed=0, nthread=1)
env.reset(seed=0)
obs, reward, cost, terminated, truncated, info = env.step(np.zeros((2, 6)))
print("stepped", obs.shape)
"""


@pytest.mark.slow
def test_a_wheel_install_steps_the_native_env_from_another_directory(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                    "-q", "-w", str(wheels), str(ROOT)], check=True)
    (wheel,) = wheels.glob("mjx_grasp-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = subprocess.run([str(python), "-c", STEP], cwd=elsewhere, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "stepped (2, 12)" in out.stdout
