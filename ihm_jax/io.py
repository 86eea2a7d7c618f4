"""Atomic file output: a failed or interrupted run never leaves a half-written file.

Each file is written under a temporary name in the same folder and renamed over the
target only once complete (``os.replace`` is atomic on one file system); the result
gets the usual file mode (``0666 & ~umask``).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np


@contextlib.contextmanager
def atomic_target(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on success rename it over ``path``.

    For writers that want a file name (animation writers open the file themselves).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _atomic(path: Path, write) -> None:
    with atomic_target(path) as tmp, open(tmp, "wb") as f:
        write(f)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    _atomic(Path(path), lambda f: f.write(data))


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Strict JSON (:func:`jsonable`): a NaN or ±inf (a quantity that does not exist,
    such as the time of a divergence that did not happen) is written as null."""
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False)
    _atomic(Path(path), lambda f: f.write(text.encode() + b"\n"))


def jsonable(obj: Any) -> Any:
    """``obj`` as strict-JSON data: dicts, lists and tuples recursively; NumPy arrays as
    lists, NumPy scalars as Python numbers; NaN and ±inf as None."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    # cast: every keyword is an array (none is savez's allow_pickle flag)
    _atomic(Path(path), lambda f: np.savez(f, **cast(dict[str, Any], arrays)))


def save_figure(fig, path: str | os.PathLike, **kw) -> None:
    _atomic(Path(path), lambda f: fig.savefig(f, format=Path(path).suffix[1:], **kw))
