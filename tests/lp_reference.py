"""Independent references for LP tests: HiGHS through scipy, KKT checks in numpy."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog


def highs(c, A_eq=None, b_eq=None, G=None, h=None, lb=None, ub=None):
    """One LP through scipy's HiGHS. Returns (status, objective)."""
    n = len(c)
    lb = np.full(n, -np.inf) if lb is None else np.asarray(lb, float)
    ub = np.full(n, np.inf) if ub is None else np.asarray(ub, float)
    bounds = [
        (None if not np.isfinite(lo) else lo, None if not np.isfinite(hi) else hi)
        for lo, hi in zip(lb, ub)
    ]
    kw = {}
    if A_eq is not None and len(A_eq):
        kw.update(A_eq=A_eq, b_eq=b_eq)
    if G is not None and len(G):
        keep = np.asarray(h) < 1e20
        if keep.any():
            kw.update(A_ub=np.asarray(G)[keep], b_ub=np.asarray(h)[keep])
    r = linprog(c, bounds=bounds, method="highs", **kw)
    return r.status, (r.fun if r.status == 0 else np.nan)


def kkt_residuals(sol, i, c, A_eq, b_eq, G, h, lb, ub):
    """Max primal, dual and complementarity residuals of element i, relative to data."""
    x = np.asarray(sol.x[i])
    y = np.asarray(sol.y[i])
    z, zl, zu = (np.asarray(a[i]) for a in (sol.z, sol.z_lower, sol.z_upper))
    scale_b = 1 + max(np.abs(b_eq).max(initial=0), np.abs(h[np.isfinite(h)]).max(initial=0))
    scale_c = 1 + np.abs(c).max()
    lbf = np.where(np.isfinite(lb), lb, 0.0)
    ubf = np.where(np.isfinite(ub), ub, 0.0)
    prim = (
        max(
            np.abs(A_eq @ x - b_eq).max(initial=0),
            np.maximum(G @ x - h, 0).max(initial=0),
            np.maximum(lb - x, 0).max(initial=0),
            np.maximum(x - ub, 0).max(initial=0),
        )
        / scale_b
    )
    dual = np.abs(c + A_eq.T @ y + G.T @ z - zl + zu).max() / scale_c
    sign = min(z.min(initial=0), zl.min(initial=0), zu.min(initial=0))
    comp = max(
        np.abs(z * (h - G @ x)).max(initial=0),
        np.abs(zl * (x - lbf) * np.isfinite(lb)).max(initial=0),
        np.abs(zu * (ubf - x) * np.isfinite(ub)).max(initial=0),
    ) / (scale_b * scale_c)
    return prim, dual, comp, sign
