"""The solver-trust suite: adversarial LP and SOCP families (``adversarial.py``), each
solved alone, in batches of several widths and orders, on every ``kkt`` and ``chunk``
option and at cost and row scales from 10⁻⁸ to 10⁸.

What a status must mean (README, docs/solvers.md): SOLVED only with the objective
within tolerance of the optimum in the problem's own scale (HiGHS's or Clarabel's
objective; the construction's truth where the reference disagrees with it), a
certificate only where the construction says the problem is infeasible or unbounded,
and the same status whatever the batch around an element.
"""

from __future__ import annotations

import numpy as np
import pytest

from ihm_jax.opt import LPStatus, solve_lp, solve_socp

from .adversarial import (
    DUAL_INFEASIBLE,
    KEYS,
    PRIMAL_INFEASIBLE,
    SOLVED,
    lp_pool,
    scaled,
    socp_pool,
    socp_scaled,
)
from .lp_reference import highs
from .socp_reference import clarabel_socp

TRUTH = {
    "feasible": SOLVED,
    "degenerate": SOLVED,
    "dependent": SOLVED,
    "free_fixed_empty": SOLVED,
    "primal_infeasible": PRIMAL_INFEASIBLE,
    "both_infeasible": PRIMAL_INFEASIBLE,
    "unbounded": DUAL_INFEASIBLE,
    "tangential": PRIMAL_INFEASIBLE,
    "frictionless": PRIMAL_INFEASIBLE,
    "pull": PRIMAL_INFEASIBLE,
}
CODE = {
    SOLVED: LPStatus.SOLVED,
    PRIMAL_INFEASIBLE: LPStatus.PRIMAL_INFEASIBLE,
    DUAL_INFEASIBLE: LPStatus.DUAL_INFEASIBLE,
}
OBJ_TOL = 1e-6  # |objective − reference| / (‖c‖∞ + |reference|)


@pytest.fixture(scope="module")
def lp():
    pool, names = lp_pool(24, seed=0)
    ref = [highs(*(pool[k][i] for k in KEYS)) for i in range(len(names))]
    truth = np.array([CODE[TRUTH[f]] for f in names])
    # The reference's objective where it found the optimum the construction says exists.
    f_ref = np.array([r[1] if r[0] == 0 else np.nan for r in ref])
    return pool, names, truth, f_ref


def false_claims(sol, truth, f_ref, c):
    """(false SOLVED, wrong certificates, certified share of the infeasible/unbounded)."""
    st, obj = np.asarray(sol.status), np.asarray(sol.objective)
    solved = st == LPStatus.SOLVED
    scale = np.abs(c).max(axis=-1) + np.abs(f_ref)
    off = solved & np.isfinite(f_ref) & ~(np.abs(obj - f_ref) <= OBJ_TOL * scale)
    false_solved = (solved & (truth != LPStatus.SOLVED)) | off
    cert = (st == LPStatus.PRIMAL_INFEASIBLE) | (st == LPStatus.DUAL_INFEASIBLE)
    wrong_cert = cert & (st != truth)
    bad = truth != LPStatus.SOLVED
    return int(false_solved.sum()), int(wrong_cert.sum()), float((st == truth)[bad].mean())


def test_lp_families_statuses_mean_what_they_say(lp):
    """Default path (nullspace, chunks of 128), float64: no false SOLVED, no wrong
    certificate, every infeasible and unbounded LP certified (≥ 99.5 %), and the planted
    feasible ones SOLVED at HiGHS's objective."""
    pool, names, truth, f_ref = lp
    sol = solve_lp(**pool)
    fs, wc, certified = false_claims(sol, truth, f_ref, pool["c"])
    assert (fs, wc) == (0, 0)
    assert certified >= 0.995, certified
    st = np.asarray(sol.status)
    for fam in ("feasible", "degenerate", "free_fixed_empty"):
        assert (st[names == fam] == LPStatus.SOLVED).all(), fam
    # Both infeasible: the Farkas certificate is the answer, never "unbounded below".
    assert (st[names == "both_infeasible"] == LPStatus.PRIMAL_INFEASIBLE).all()


def test_lp_certificates_check_on_the_data(lp):
    """Each certificate, checked in numpy on the original data: Farkas
    (Aᵀy + Gᵀz − z_l + z_u = 0, z ≥ 0, the normalisation −1) and rays (A r = 0,
    G r ≤ 0, bounds kept, cᵀr = −1)."""
    pool = lp[0]
    sol = solve_lp(**pool)
    st = np.asarray(sol.status)
    for i in np.flatnonzero(st == LPStatus.PRIMAL_INFEASIBLE):
        c, A, b, G, h, lb, ub = (pool[k][i] for k in KEYS)
        y, z = np.asarray(sol.y[i]), np.asarray(sol.z[i])
        zl, zu = np.asarray(sol.z_lower[i]), np.asarray(sol.z_upper[i])
        on = np.isfinite(h)
        assert (z >= 0).all() and (zl >= 0).all() and (zu >= 0).all()
        r = A.T @ y + G[on].T @ z[on] - zl + zu
        norm = b @ y + h[on] @ z[on] - np.where(np.isfinite(lb), lb, 0) @ zl
        norm += np.where(np.isfinite(ub), ub, 0) @ zu
        scale = np.abs(np.r_[y, z, zl, zu]).max()
        assert (
            np.abs(r).max() <= 1e-7 * (1 + scale) * np.abs(np.r_[A.ravel(), G[on].ravel(), 1]).max()
        )
        assert norm == pytest.approx(-1.0, rel=1e-6)
    for i in np.flatnonzero(st == LPStatus.DUAL_INFEASIBLE):
        c, A, b, G, h, lb, ub = (pool[k][i] for k in KEYS)
        x = np.asarray(sol.x[i])
        on = np.isfinite(h)
        assert c @ x == pytest.approx(-1.0, rel=1e-6)
        tol = 1e-7 * (1 + np.abs(x).max())
        assert np.abs(A @ x).max(initial=0) <= tol * np.abs(A).max(initial=1)
        assert (G[on] @ x <= tol * np.abs(G).max()).all()
        assert (x[np.isfinite(lb)] >= -tol).all() and (x[np.isfinite(ub)] <= tol).all()


def test_lp_statuses_do_not_depend_on_the_batch(lp):
    """The same status for every LP alone, in chunks of 128 (default), in one vmap, in
    chunks of 37 in reversed order, and under ``kkt="lu"``."""
    pool, names, truth, f_ref = lp
    base = np.asarray(solve_lp(**pool).status)
    one_vmap = np.asarray(solve_lp(**pool, chunk=None).status)
    rev = {k: v[::-1] for k, v in pool.items()}
    odd = np.asarray(solve_lp(**rev, chunk=37).status)[::-1]
    lu = solve_lp(**pool, kkt="lu")
    np.testing.assert_array_equal(one_vmap, base)
    np.testing.assert_array_equal(odd, base)
    np.testing.assert_array_equal(np.asarray(lu.status), base)
    assert false_claims(lu, truth, f_ref, pool["c"])[:2] == (0, 0)
    for i in range(0, len(names), 5):  # a fifth of the pool, one LP at a time
        alone = solve_lp(**{k: v[i] for k, v in pool.items()})
        assert int(alone.status) == base[i], (i, names[i])


@pytest.mark.parametrize("cost, rows, mixed", [(1e-8, 1, False), (1e8, 1, False),
                                               (1, 1e-8, False), (1, 1e8, False),
                                               (1, 1e8, True), (1e-4, 1e4, True)])  # fmt: skip
def test_lp_statuses_hold_at_every_scale(lp, cost, rows, mixed):
    """Costs and rows × 10⁻⁸…10⁸ (all rows alike, or each by its own factor): the same
    problems, so no false SOLVED, no wrong certificate, objectives × cost."""
    pool, names, truth, f_ref = lp
    d = scaled(pool, cost=cost, rows=rows, seed=7 if mixed else None)
    sol = solve_lp(**d)
    fs, wc, certified = false_claims(sol, truth, f_ref * cost, d["c"])
    assert (fs, wc) == (0, 0)
    assert certified >= 0.95, certified
    st = np.asarray(sol.status)
    assert (st[names == "feasible"] == LPStatus.SOLVED).mean() >= 0.95


def test_lp_float32_claims(lp):
    """float32: what a status may claim there (docs/solvers.md). No SOLVED on an
    infeasible or unbounded LP, no wrong certificate, SOLVED objectives within 1e-3 of
    HiGHS's in the problem's scale where the rows are well conditioned."""
    pool, names, truth, _ = lp
    d32 = {k: v.astype(np.float32) for k, v in pool.items()}
    sol = solve_lp(**d32)
    assert sol.x.dtype == np.float32
    st, obj = np.asarray(sol.status), np.asarray(sol.objective, float)
    solved = st == LPStatus.SOLVED
    assert not (solved & (truth != LPStatus.SOLVED)).any()
    cert = (st == LPStatus.PRIMAL_INFEASIBLE) | (st == LPStatus.DUAL_INFEASIBLE)
    assert not (cert & (st != truth)).any()
    # Against HiGHS on the float32-rounded data. Rows dependent to 10⁻⁶ (cond(A) ~ 10⁶)
    # are past float32: SOLVED there means residuals within tolerance (a nearby problem
    # solved), not the objective (one was 3.6× off); docs/solvers.md says so.
    r32 = [highs(*(d32[k][i].astype(float) for k in KEYS)) for i in range(len(names))]
    f32 = np.array([r[1] if r[0] == 0 else np.nan for r in r32])
    ok = solved & np.isfinite(f32) & (names != "dependent")
    scale = np.abs(pool["c"]).max(axis=1) + np.abs(f32)
    assert (np.abs(obj - f32)[ok] <= 1e-3 * scale[ok]).all()
    assert (np.asarray(sol.primal_residual)[solved] <= 10 * 3e-5).all()
    assert (st[names == "feasible"] == LPStatus.SOLVED).mean() >= 0.9


@pytest.fixture(scope="module")
def socp():
    pool, q, names = socp_pool(12, seed=3)
    ref = [clarabel_socp(*(pool[k][i] for k in KEYS[:5]), 0, q) for i in range(len(names))]
    truth = np.array([CODE[TRUTH.get(f, SOLVED)] for f in names])
    f_ref = np.array([r[1] if r[0] == "Solved" else np.nan for r in ref])
    # Clarabel agrees with every construction.
    assert [r[0] for r in ref] == [
        {SOLVED: "Solved", PRIMAL_INFEASIBLE: "PrimalInfeasible",
         DUAL_INFEASIBLE: "DualInfeasible"}[TRUTH.get(f, SOLVED)] for f in names
    ]  # fmt: skip
    return pool, q, names, truth, f_ref


@pytest.mark.parametrize("cost, rows", [(1, 1), (1e-8, 1), (1e8, 1), (1, 1e-8), (1, 1e8)])
def test_socp_families_statuses_mean_what_they_say(socp, cost, rows):
    """Grasp SOCPs, feasible, infeasible three ways and unbounded, at cost and cone-block
    scales 10⁻⁸…10⁸: no false SOLVED, no wrong certificate, Clarabel's objectives."""
    pool, q, names, truth, f_ref = socp
    d = socp_scaled(pool, q, cost=cost, rows=rows)
    sol = solve_socp(**d, q=q)
    fs, wc, certified = false_claims(sol, truth, f_ref * cost, d["c"])
    assert (fs, wc) == (0, 0)
    assert certified >= (0.99 if cost == rows == 1 else 0.95), certified
    st = np.asarray(sol.status)
    assert (st[names == "feasible"] == LPStatus.SOLVED).mean() >= 0.95


def test_socp_statuses_do_not_depend_on_the_batch(socp):
    """The same SOCP statuses in one vmap, in chunks of 7 in reversed order, and alone."""
    pool, q, names, *_ = socp
    base = np.asarray(solve_socp(**pool, q=q).status)
    rev = {k: v[::-1] for k, v in pool.items()}
    np.testing.assert_array_equal(np.asarray(solve_socp(**rev, q=q, chunk=7).status)[::-1], base)
    for i in range(0, len(names), 6):
        assert int(solve_socp(**{k: v[i] for k, v in pool.items()}, q=q).status) == base[i]
