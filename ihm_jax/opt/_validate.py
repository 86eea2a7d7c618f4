"""Boundary validation of LP/SOCP data (Python level, concrete arrays only)."""

from __future__ import annotations

import numpy as np


class LPInputError(ValueError):
    """Invalid LP data, naming the offending array and index."""


def _first_bad(name: str, a, bad: np.ndarray) -> None:
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise LPInputError(f"{name}{list(idx)} = {np.asarray(a)[idx]!r} is not allowed")


def validate_lp(*, c, A_eq=None, b_eq=None, G=None, h=None, lb=None, ub=None) -> None:
    """Raise :class:`LPInputError` for the first NaN/inf that makes the LP meaningless.

    Allowed: ``h = +inf`` (row dropped), ``lb = -inf``, ``ub = +inf``.
    Not allowed: any NaN; inf in c, A_eq, b_eq, G; ``h = -inf``; ``lb = +inf``;
    ``ub = -inf``; ``lb > ub``.
    """
    arrays = {"c": c, "A_eq": A_eq, "b_eq": b_eq, "G": G, "h": h, "lb": lb, "ub": ub}
    for name, a in arrays.items():
        if a is None:
            continue
        try:
            v = np.asarray(a, dtype=float)
        except Exception as e:  # traced values have no concrete data
            raise LPInputError(
                f"{name} cannot be validated (is it a traced value? pass validate=False "
                "inside jit/vmap and read LPSolution.status instead)"
            ) from e
        if name in ("c", "A_eq", "b_eq", "G"):
            _first_bad(name, v, ~np.isfinite(v))
        elif name == "h":
            _first_bad(name, v, np.isnan(v) | (v == -np.inf))
        elif name == "lb":
            _first_bad(name, v, np.isnan(v) | (v == np.inf))
        else:
            _first_bad(name, v, np.isnan(v) | (v == -np.inf))
    if lb is not None and ub is not None:
        lo, hi = np.broadcast_arrays(np.asarray(lb, float), np.asarray(ub, float))
        bad = lo > hi
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise LPInputError(f"lb{list(idx)} = {lo[idx]} > ub{list(idx)} = {hi[idx]}")
