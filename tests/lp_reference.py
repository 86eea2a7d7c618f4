"""Independent references for LP tests: HiGHS through scipy, KKT checks in numpy."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from ihm_jax.opt.problems import random_feasible_lp

N, P, M = 10, 9, 10  # mechanism-sized
KEYS = ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")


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


def primal_infeasible_lps(B, seed):
    """Three families of primal-infeasible mechanism LPs (cycled)."""
    rng = np.random.default_rng(seed)
    lp = random_feasible_lp(B, N, P, M, seed=seed)
    d = lp.kwargs()
    G, h, A, b = d["G"].copy(), d["h"].copy(), d["A_eq"].copy(), d["b_eq"].copy()
    kind = np.arange(B) % 3
    for i in range(B):
        if kind[i] == 0:  # duplicated row with disjoint bounds: g x ≤ h0 and g x ≥ h0 + δ
            G[i, -1] = -G[i, 0]
            h[i, -1] = -h[i, 0] - rng.uniform(0.1, 1.0)
        elif kind[i] == 1:  # redundant but inconsistent equality
            A[i, -1] = A[i, 0]
            b[i, -1] = b[i, 0] + rng.uniform(0.1, 1.0)
        else:  # Farkas-planted: Aᵀy + Gᵀz = 0, bᵀy + hᵀz < 0, z ≥ 0
            y = rng.standard_normal(P)
            z = rng.uniform(0.1, 1.0, M)
            G[i, -1] = -(A[i].T @ y + G[i, :-1].T @ z[:-1]) / z[-1]
            val = b[i] @ y + h[i] @ z
            h[i, -1] -= (val + rng.uniform(0.1, 1.0)) / z[-1]
    d.update(G=G, h=h, A_eq=A, b_eq=b, lb=np.full((B, N), -np.inf), ub=np.full((B, N), np.inf))
    return d


def dual_infeasible_lps(B, seed):
    """Feasible LPs with a planted recession direction d: A d = 0, G d ≤ 0, cᵀd < 0."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((B, P, N))
    G = rng.standard_normal((B, M, N))
    d = rng.standard_normal((B, N))
    dn = d / np.sum(d * d, axis=1, keepdims=True)
    A -= np.einsum("bp,bn->bpn", np.einsum("bpn,bn->bp", A, d), dn)
    u = rng.uniform(0.1, 1.0, (B, M))
    G -= np.einsum("bm,bn->bmn", np.einsum("bmn,bn->bm", G, d) + u, dn)
    x0 = rng.standard_normal((B, N))
    c = rng.standard_normal((B, N))
    cd = np.sum(c * d, axis=1)
    c -= np.outer(cd + rng.uniform(0.1, 1.0, B), np.ones(N)) * dn
    return dict(
        c=c,
        A_eq=A,
        b_eq=np.einsum("bpn,bn->bp", A, x0),
        G=G,
        h=np.einsum("bmn,bn->bm", G, x0) + rng.uniform(0, 1, (B, M)),
        lb=np.full((B, N), -np.inf),
        ub=np.full((B, N), np.inf),
    )
