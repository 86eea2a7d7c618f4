"""Independent references for SOCP tests: Clarabel (direct and through cvxpy), numpy KKT."""

from __future__ import annotations

import numpy as np


def clarabel_socp(c, A_eq, b_eq, G, h, l, q):
    """One SOCP in the solve_socp form through Clarabel's own API: (status name, objective)."""
    import clarabel
    import scipy.sparse as sp

    n = len(c)
    p = 0 if A_eq is None else len(b_eq)
    rows = [np.asarray(A_eq)] if p else []
    rows.append(np.asarray(G))
    Aall = sp.csc_matrix(np.vstack(rows))
    ball = np.concatenate(([np.asarray(b_eq)] if p else []) + [np.asarray(h)])
    cones = ([clarabel.ZeroConeT(p)] if p else []) + ([clarabel.NonnegativeConeT(l)] if l else [])
    cones += [clarabel.SecondOrderConeT(d) for d in q]
    s = clarabel.DefaultSettings()
    s.verbose = False
    r = clarabel.DefaultSolver(sp.csc_matrix((n, n)), np.asarray(c, float), Aall, ball, cones, s)
    out = r.solve()
    return str(out.status), out.obj_val


def cvxpy_grasp(A6, w, mu):
    """min max ‖f_i‖ s.t. Σ A_i f_i + w = 0, ‖(f_x, f_y)_i‖ ≤ μ_i f_z,i, modelled in cvxpy
    from the contact data alone (Clarabel). Returns (status, objective)."""
    import cvxpy as cp

    k = len(mu)
    f = cp.Variable((k, 3))
    t = cp.Variable()
    cons = [sum(A6[:, 3 * i : 3 * i + 3] @ f[i] for i in range(k)) + w == 0]
    for i in range(k):
        cons += [cp.norm(f[i, :2]) <= mu[i] * f[i, 2], cp.norm(f[i]) <= t]
    pr = cp.Problem(cp.Minimize(t), cons)
    pr.solve(solver=cp.CLARABEL)
    return pr.status, pr.value


def cone_violation(u, l, q):
    """max over blocks of max(0, ‖u₁‖ − u₀) (and max(0, −u) on the first l entries)."""
    v = [np.maximum(-u[:l], 0).max(initial=0)]
    i = l
    for d in q:
        v.append(max(np.linalg.norm(u[i + 1 : i + d]) - u[i], 0.0))
        i += d
    return max(v)


def kkt_residuals(x, y, z, c, A_eq, b_eq, G, h, l, q):
    """Relative primal, dual and gap residuals of a claimed optimum, from the data alone."""
    s = h - G @ x
    scale_b = 1 + max(np.abs(b_eq).max(initial=0), np.abs(h).max(initial=0))
    scale_c = 1 + np.abs(c).max()
    prim = max(np.abs(A_eq @ x - b_eq).max(initial=0), cone_violation(s, l, q)) / scale_b
    dual = max(np.abs(c + A_eq.T @ y + G.T @ z).max(), cone_violation(z, l, q)) / scale_c
    pobj, dobj = c @ x, -(b_eq @ y) - h @ z
    gap = abs(pobj - dobj) / (1 + abs(pobj) + abs(dobj))
    return prim, dual, gap
