"""Axis helpers shared by every figure writer."""

from __future__ import annotations

import numpy as np


def tidy_ylim(ax, ys, floor: float = 1e-9) -> None:
    """Give an (all but) constant panel a ±1 range, so rounding noise reads as a constant
    (matplotlib would stretch a spread of 1e-16 over the whole axis)."""
    y = np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in ys])
    y = y[np.isfinite(y)]
    if y.size and np.ptp(y) < floor * max(1.0, float(np.max(np.abs(y)))):
        mid = float(np.mean(y))
        mid = 0.0 if abs(mid) < floor else mid
        ax.set_ylim(mid - 1.0, mid + 1.0)
