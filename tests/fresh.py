"""Test snippets run in a fresh interpreter (another device count, XLA's defaults)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEVICE_COUNT = r"--xla_force_host_platform_device_count=\S*"
SUITE_COMPILE = r"--xla_backend_optimization_level=\S*|--xla_cpu_use_fusion_emitters=\S*"


def env(drop: str) -> dict:
    """This process's environment for a fresh interpreter, with the XLA flags matching
    ``drop`` removed and the repository on the path."""
    out = dict(os.environ)
    out["XLA_FLAGS"] = re.sub(drop, "", out.get("XLA_FLAGS", "")).strip()
    out["PYTHONPATH"] = str(ROOT) + os.pathsep + out.get("PYTHONPATH", "")
    return out


def run_ok(code: str, drop: str, *args: str, timeout: float = 900) -> None:
    """Run ``code`` (``python -c``) with ``args``; it must exit 0 and print OK last."""
    r = subprocess.run(
        [sys.executable, "-c", code, *args],
        env=env(drop),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert r.returncode == 0 and r.stdout.strip().endswith("OK"), r.stderr[-3000:]
