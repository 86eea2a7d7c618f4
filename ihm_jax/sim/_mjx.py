"""MJX, imported without its notices about the optional Warp backend."""

from __future__ import annotations

import contextlib
import io
import sys
from types import ModuleType

# MJX prints these on stdout when Warp is not installed; ihm-jax does not use Warp.
_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def load_mjx() -> ModuleType:
    """``mujoco.mjx``, with MJX's Warp notices dropped (other import output on stderr)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx
    finally:  # what else the import printed goes to stderr, also if it failed
        kept = [ln for ln in buf.getvalue().splitlines() if not ln.startswith(_NOTICES)]
        if kept:
            print("\n".join(kept), file=sys.stderr)
    return mjx
