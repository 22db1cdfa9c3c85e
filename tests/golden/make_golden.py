"""Writes the golden trajectories of tests/test_golden.py (fixed seeds, the paper's literal task).

    python tests/golden/make_golden.py "why the behaviour changes"

Run it only in a commit that names the intended change of behaviour; the reason is stored.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
sys.path.insert(0, str(HERE.parent))

import golden_cases  # noqa: E402


def main() -> None:
    if len(sys.argv) != 2 or not sys.argv[1].strip():
        raise SystemExit("usage: make_golden.py REASON (the intended change of behaviour)")
    for name, make in golden_cases.CASES.items():
        arrays = make()
        np.savez_compressed(HERE / f"{name}.npz", **arrays)
        print(f"wrote {name}.npz: {len(arrays)} arrays")
    (HERE / "REASON.json").write_text(json.dumps({"reason": sys.argv[1]}, indent=2) + "\n")


if __name__ == "__main__":
    main()
