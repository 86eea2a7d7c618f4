"""MJX, imported without its notices about the optional Warp backend.

With ``warp-lang`` installed (the ``warp`` extra), Warp's information lines (its
banner, a line per loaded kernel module) are turned off (``warp.config.log_level`` at
least ``LOG_WARNING``): a CLI's stdout may be piped, and a rollout loads about a
hundred modules.
"""

from __future__ import annotations

import contextlib
import io
import sys
from types import ModuleType

# MJX prints these on stdout when Warp is not installed; Warp is optional here.
_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def load_mjx() -> ModuleType:
    """``mujoco.mjx``, with MJX's Warp notices dropped (other import output on stderr)."""
    if "mujoco.mjx" not in sys.modules:
        _import_quietly()
    mjx = sys.modules["mujoco.mjx"]
    if mjx.warp.WARP_INSTALLED:  # Warp's info lines (banner, a line per module) off
        wp = mjx.warp.warp
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    return mjx


def _import_quietly() -> None:
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx  # noqa: F401
    finally:  # what else the import printed goes to stderr, also if it failed
        kept = [ln for ln in buf.getvalue().splitlines() if not ln.startswith(_NOTICES)]
        if kept:
            print("\n".join(kept), file=sys.stderr)


def put_model(model, impl: str = "jax"):
    """``mjx.put_model(model, impl=impl)``; "warp" without warp-lang is a clear error."""
    if impl not in ("jax", "warp"):
        raise ValueError(f"MJX implementation must be 'jax' or 'warp', got {impl!r}")
    mjx = load_mjx()
    if impl == "warp" and not mjx.warp.WARP_INSTALLED:
        raise RuntimeError("MJX's Warp implementation needs warp-lang: pip install 'ihm-jax[warp]'")
    return mjx.put_model(model, impl=impl)
