"""Boundary validation of LP/SOCP data (Python level, concrete arrays only)."""

from __future__ import annotations

import numpy as np


class LPInputError(ValueError):
    """Invalid LP data, naming the offending array and index."""


def concrete(arrays: dict, error: type[ValueError], result: str) -> dict[str, np.ndarray]:
    """The given (non-None) arrays as float NumPy arrays; a traced one raises ``error``."""
    out = {}
    for name, a in arrays.items():
        if a is None:
            continue
        try:
            out[name] = np.asarray(a, dtype=float)
        except Exception as e:  # traced values have no concrete data
            raise error(
                f"{name} cannot be validated (is it a traced value? pass validate=False "
                f"inside jit/vmap and read {result}.status instead)"
            ) from e
    return out


def first_bad(
    name: str, v: np.ndarray, bad: np.ndarray, error: type[ValueError] = LPInputError, why=""
) -> None:
    """Raise ``error`` naming the first entry of ``v`` where ``bad`` holds."""
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise error(f"{name}{list(idx)} = {v[idx]!r} is not allowed{why}")


def validate_lp(*, c, A_eq=None, b_eq=None, G=None, h=None, lb=None, ub=None) -> None:
    """Raise :class:`LPInputError` for the first NaN/inf that makes the LP meaningless.

    Allowed: ``h = +inf`` (row dropped), ``lb = -inf``, ``ub = +inf``.
    Not allowed: any NaN; inf in c, A_eq, b_eq, G; ``h = -inf``; ``lb = +inf``;
    ``ub = -inf``; ``lb > ub``.
    """
    arrays = {"c": c, "A_eq": A_eq, "b_eq": b_eq, "G": G, "h": h, "lb": lb, "ub": ub}
    for name, v in concrete(arrays, LPInputError, "LPSolution").items():
        if name in ("c", "A_eq", "b_eq", "G"):
            first_bad(name, v, ~np.isfinite(v))
        elif name == "h":
            first_bad(name, v, np.isnan(v) | (v == -np.inf))
        elif name == "lb":
            first_bad(name, v, np.isnan(v) | (v == np.inf))
        else:
            first_bad(name, v, np.isnan(v) | (v == -np.inf))
    if lb is not None and ub is not None:
        lo, hi = np.broadcast_arrays(np.asarray(lb, float), np.asarray(ub, float))
        bad = lo > hi
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise LPInputError(f"lb{list(idx)} = {lo[idx]} > ub{list(idx)} = {hi[idx]}")
