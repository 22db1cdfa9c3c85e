"""The package's layering, as the README's Layout states it: the core, then envs and learn side
by side, then evaluate, runs and study; no module imports a subpackage above its own or
beside it."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mjx_grasp"
LEVEL = {"core": 0, "envs": 1, "learn": 1, "evaluate": 2, "runs": 3, "study": 4}


def role(module: str) -> str:
    """'mjx_grasp.learn.train' -> 'learn'; a core module (mjx_grasp.task) -> 'core'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[1] in LEVEL else "core"


def imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mjx_grasp"):
            if node.module == "mjx_grasp":
                yield from (f"mjx_grasp.{a.name}" for a in node.names)
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("mjx_grasp."))


def test_no_module_imports_upward_or_sideways():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        here = role("mjx_grasp." + ".".join(path.relative_to(PACKAGE).with_suffix("").parts))
        for target in imports(path):
            there = role(target)
            if there != here and LEVEL[there] >= LEVEL[here]:
                wrong.append(f"{path.relative_to(PACKAGE)} imports {target}")
    assert not wrong, wrong


def test_every_module_sits_in_a_role():
    loose = [p.name for p in PACKAGE.glob("*.py")
             if p.stem not in {"__init__", "task", "scene", "domain", "config", "fields", "errors"}]
    assert not loose, f"modules outside the core and the subpackages: {loose}"
