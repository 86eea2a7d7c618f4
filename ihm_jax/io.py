"""Atomic file output: a failed or interrupted run never leaves a half-written file."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _atomic(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike, obj: Any) -> None:
    _atomic(Path(path), lambda f: f.write(json.dumps(obj, indent=2).encode() + b"\n"))


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    _atomic(Path(path), lambda f: np.savez(f, **arrays))


def save_figure(fig, path: str | os.PathLike, **kw) -> None:
    _atomic(Path(path), lambda f: fig.savefig(f, format=Path(path).suffix[1:], **kw))
