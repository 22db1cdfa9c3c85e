"""Export a run's newest intact checkpoint to policy.npz for the NumPy-only policy.

    python experiments/export.py runs/dwl_ppo_s0 [--out FILE.npz] [--step N] [--replace]

By default the policy goes beside the run's own, as RUN_DIR/policy_ckpt<step>.npz; the run's
policy.npz (the periodic evaluation it kept) is overwritten only with --replace.

Works for runs of either backend (native or MJX): only the actor and the observation
normaliser are read from the checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from mjx_grasp.runs import checkpoint  # noqa: E402
from mjx_grasp.runs.export import export_from_run  # noqa: E402


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path, default=None, help="default RUN_DIR/policy_ckpt<step>.npz")
    p.add_argument("--step", type=int, default=None, help="a checkpoint step (default the newest intact)")
    p.add_argument("--replace", action="store_true",
                   help="allow --out to overwrite the run's kept policy.npz")
    args = p.parse_args(argv)
    try:
        out, step = export_from_run(args.run_dir, args.out, args.step, args.replace)
    except (checkpoint.CheckpointError, ValueError) as e:
        p.exit(2, f"export.py: error: {e}\n")
    print(f"[export] {args.run_dir / 'ckpt'}/{step} -> {out}")
    return out


if __name__ == "__main__":
    main()
