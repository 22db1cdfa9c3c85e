"""The shipped policy, evaluated in plain MuJoCo with NumPy alone."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = """
import sys
sys.path.insert(0, {exp!r})
import evaluate
report = evaluate.main([{policy!r}, "--episodes", "32", "--backend", "native", "--out", {out!r}])
assert "jax" not in sys.modules, "the plain-MuJoCo evaluation imported JAX"
"""


def test_shipped_policy_grasps_in_plain_mujoco_without_jax(tmp_path):
    code = SCRIPT.format(exp=str(ROOT / "experiments"), policy=str(ROOT / "policies" / "dwl_ppo.npz"),
                         out=str(tmp_path))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True)
    report = json.loads((tmp_path / "evaluation.json").read_text())
    native = report["native"]
    assert native["episodes"] == 32
    assert native["success_rate"] >= 0.8
    assert native["mean_cost"] <= 25.0
    assert (tmp_path / "errors_native.png").is_file()


def test_missing_policy_is_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "evaluate.py"),
                           str(tmp_path / "nope.npz"), "--episodes", "4"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0
    assert "nope.npz" in proc.stderr
