"""mujoco.mjx, imported without the two "Failed to import warp" lines it prints on machines
without MuJoCo Warp (an optional extra here): impl="warp" says what to install when asked for."""

from __future__ import annotations

import contextlib
import io

_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_quietly():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx as module
    for line in buf.getvalue().splitlines():
        if not line.startswith(_WARP_LINES):
            print(line)
    return module


mjx = _import_quietly()


def warp_installed() -> bool:
    from mujoco.mjx import warp as mjx_warp

    return bool(getattr(mjx_warp, "WARP_INSTALLED", False))


WARP_INSTALL_HINT = ("impl='warp' needs MuJoCo Warp, which is not installed: "
                     "pip install -e '.[warp]' (a CUDA GPU is needed too)")
