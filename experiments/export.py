"""Export a run's latest checkpoint to policy.npz for the NumPy-only policy.

    python experiments/export.py runs/dwl_ppo_s0 [--out policy.npz]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def export_from_run(run_dir: Path, out: Path) -> Path:
    import jax

    from mjx_grasp import checkpoint, export
    from mjx_grasp import task as cmdp
    from mjx_grasp.env import EnvConfig, GraspEnv
    from mjx_grasp.train import TrainConfig, make_train

    ckpt = Path(run_dir) / "ckpt"
    meta = checkpoint.read_meta(ckpt)
    tc = dict(meta["train_config"])
    tc["hidden"] = tuple(tc["hidden"])
    cfg = TrainConfig(**tc)
    ec = dict(meta["env_config"])
    ec["task"] = cmdp.TaskConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in ec["task"].items()})
    ec["reset"] = cmdp.ResetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in ec["reset"].items()})
    ec["impl"] = "jax" if jax.default_backend() != "gpu" else ec["impl"]
    env = GraspEnv(EnvConfig(**ec))
    trainer = make_train(env, cfg)
    like = jax.jit(trainer.init)(jax.random.PRNGKey(cfg.seed))
    step, state = checkpoint.restore(ckpt, like)
    export.export_policy(out, state.params["actor"], state.normalizer, cfg.normalize_obs,
                         {**meta, "checkpoint_step": step, "train_config": dataclasses.asdict(cfg)})
    print(f"[export] {ckpt}/{step} -> {out}")
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    export_from_run(args.run_dir, args.out or args.run_dir / "policy.npz")


if __name__ == "__main__":
    main()
