"""MJX, imported without its notices about the optional Warp backend."""

from __future__ import annotations

import contextlib
import io
import sys
from types import ModuleType

# MJX prints these on stdout when Warp is not installed; ihm-jax does not use Warp.
_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def load_mjx() -> ModuleType:
    """``mujoco.mjx``, with MJX's Warp notices dropped from stdout (other output kept)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    kept = [ln for ln in buf.getvalue().splitlines() if not ln.startswith(_NOTICES)]
    if kept:
        print("\n".join(kept))
    return mjx
