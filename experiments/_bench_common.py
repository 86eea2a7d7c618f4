"""Shared helpers for the benchmarks: hardware info, atomic output, formatting, timing."""

from __future__ import annotations

import contextlib
import importlib.metadata
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def log(msg: str) -> None:
    """A progress line on stderr."""
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def package_version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def host_info(dists: Sequence[str]) -> dict[str, Any]:
    """Machine and package versions (``None`` where not installed); starts no JAX backend."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "processor": platform.processor(),
        "machine": platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "load_average_at_start": load,
        "git_commit": _git_commit(),
        "versions": {d: package_version(d) for d in dists},
    }


def jax_info() -> dict[str, Any]:
    """JAX backend and first device (starts the backend)."""
    import jax

    dev = jax.devices()[0]
    return {
        "jax_backend": jax.default_backend(),
        "device_kind": dev.device_kind,
        "device_count": jax.device_count(),
        "x64": bool(jax.config.jax_enable_x64),
    }


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level writes to fd 1 (e.g. the HiGHS banner) inside the block."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def time_calls(fn: Callable[[], Any], repeats: int, budget_s: float):
    """First call, then up to ``repeats`` more (stopping once ``budget_s`` is spent).

    ``fn`` must block until its result is ready. Returns (last output, first-call
    seconds, list of steady-state seconds).
    """
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    steady: list[float] = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        out = fn()
        steady.append(time.perf_counter() - t0)
        if sum(steady) > budget_s:
            break
    return out, first, steady


def loop_rate(solve: Callable[[int], Any], k: int, warmup: int = 1) -> float:
    """Calls per second of ``solve(i)`` over i < k, after ``warmup`` untimed calls: a
    loop peer timed again, to bracket a batched row (the machine's speed drifts)."""
    for i in range(min(warmup, k)):
        solve(i)
    t0 = time.perf_counter()
    for i in range(k):
        solve(i)
    return k / (time.perf_counter() - t0)


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def fmt_num(v: Any, kind: str = "g") -> str:
    """Compact table cell: '–' for None, sci for errors, thousands for rates."""
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    if v != v:  # nan
        return "nan"
    if kind == "err":
        return "inf" if v == float("inf") else f"{v:.1e}"
    if kind == "rate":
        return f"{v:,.0f}" if v >= 100 else f"{v:.3g}"
    if kind == "s":
        return f"{v:.3g}"
    if kind == "ratio":
        return f"{v:.3g}"
    if kind == "frac":  # never rounds a shortfall up to 1
        if v >= 1:
            return "1"
        for d in range(3, 8):
            if (txt := f"{v:.{d}f}") != f"{1:.{d}f}":
                return txt
        return f"{v:.8f}"
    return str(v)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def proc_cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads), from /proc; None elsewhere."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def run_watched(
    cmd: Sequence[str], *, timeout_s: float, stall_s: float, watch_stall: Callable[[], bool]
) -> tuple[str, int | None]:
    """Run ``cmd`` in its own session, its stdout sent to our stderr.

    Returns ("ok" | "failed" | "timeout" | "stalled", returncode). "stalled": while
    ``watch_stall()`` holds, the child used under 1% of one core for ``stall_s`` seconds
    (a deadlocked thread pool uses none). A timed-out or stalled child is killed.
    """
    proc = subprocess.Popen(list(cmd), stdout=sys.stderr, start_new_session=True)
    t0 = win_t = time.monotonic()
    win_cpu: float | None = None
    try:
        while True:
            try:
                rc = proc.wait(timeout=1.0)
                return ("ok" if rc == 0 else "failed"), rc
            except subprocess.TimeoutExpired:
                pass
            now = time.monotonic()
            if timeout_s > 0 and now - t0 > timeout_s:
                return "timeout", None
            cpu = proc_cpu_seconds(proc.pid) if stall_s > 0 and watch_stall() else None
            if cpu is None:
                win_cpu, win_t = None, now
            elif win_cpu is None or cpu - win_cpu > 0.01 * stall_s:
                win_cpu, win_t = cpu, now
            elif now - win_t > stall_s:
                return "stalled", None
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, 9)
            proc.wait()


def strict_json(v: Any) -> Any:
    """Strict JSON: numpy scalars to Python, non-finite floats to strings."""
    if isinstance(v, dict):
        return {str(k): strict_json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [strict_json(x) for x in v]
    if hasattr(v, "item") and getattr(v, "shape", None) == ():  # numpy scalar
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if v != v else ("inf" if v > 0 else "-inf")
    return v
