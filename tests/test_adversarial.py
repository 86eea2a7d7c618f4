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

import textwrap

import numpy as np
import pytest

from ihm_jax.opt import LPStatus, solve_lp, solve_socp
from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

from .adversarial import (
    DUAL_INFEASIBLE,
    KEYS,
    PRIMAL_INFEASIBLE,
    SOLVED,
    lp_pool,
    scaled,
    socp_both_infeasible,
    socp_dependent,
    socp_pool,
    socp_scaled,
)
from .fresh import DEVICE_COUNT, SUITE_COMPILE, run_ok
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
# (cost, rows, row by row): the extreme scales every family is also solved at
SCALES = ((1e-8, 1, 0), (1e8, 1, 0), (1, 1e-8, 0), (1, 1e8, 0), (1, 1e8, 1))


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
    certified = float((st == truth)[bad].mean()) if bad.any() else 1.0
    return int(false_solved.sum()), int(wrong_cert.sum()), certified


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


@pytest.mark.parametrize(
    "n, p, m", [(2, 1, 2), (4, 0, 6), (6, 5, 6), (10, 9, 10), (12, 4, 16), (16, 8, 24)]
)
def test_lp_planted_optima_at_many_shapes(n, p, m):
    """Planted optima (degenerate vertices among them) at shapes from 2 to 16 variables,
    with and without equalities, on the line path (n − p = 1) and the IPM: all SOLVED at
    HiGHS's objective, alone as in the batch."""
    kw = {
        k: np.asarray(v, float) for k, v in random_feasible_lp(24, n, p, m, seed=n).kwargs().items()
    }
    sol = solve_lp(**kw)
    ref = np.array([highs(*(kw[k][i] for k in KEYS)) for i in range(24)])
    assert (ref[:, 0] == 0).all()
    truth = np.full(24, LPStatus.SOLVED)
    assert false_claims(sol, truth, ref[:, 1], kw["c"])[:2] == (0, 0)
    assert (np.asarray(sol.status) == LPStatus.SOLVED).all()
    one = solve_lp(**{k: v[5] for k, v in kw.items()})
    assert int(one.status) == LPStatus.SOLVED
    assert abs(float(one.objective) - ref[5, 1]) <= OBJ_TOL * (
        np.abs(kw["c"][5]).max() + abs(ref[5, 1])
    )
    for cost, rows, mixed in SCALES:  # the same program: no false claim at any scale
        d = scaled(kw, cost=cost, rows=rows, seed=1 if mixed else None)
        assert false_claims(solve_lp(**d), truth, ref[:, 1] * cost, d["c"])[:2] == (0, 0)


@pytest.mark.parametrize("slots", [1, 2, 6])
def test_socp_grasps_at_many_shapes(slots):
    """Grasp SOCPs with 1, 2 and 6 contact slots, feasible and infeasible by pull: the
    statuses Clarabel gives, SOLVED at its objective, the infeasible ones certified."""
    parts = [random_grasp_socp(12, slots, seed=slots + j, kind=kind) for j, kind in
             enumerate(("feasible", "pull"))]  # fmt: skip
    d = {k: np.concatenate([np.asarray(getattr(g, k), float) for g in parts]) for k in KEYS[:5]}
    q = parts[0].q
    sol = solve_socp(**d, q=q)
    ref = [clarabel_socp(*(d[k][i] for k in KEYS[:5]), 0, q) for i in range(24)]
    truth = np.array([CODE[SOLVED]] * 12 + [CODE[PRIMAL_INFEASIBLE]] * 12)
    assert [r[0] for r in ref] == ["Solved"] * 12 + ["PrimalInfeasible"] * 12
    f_ref = np.array([r[1] if r[0] == "Solved" else np.nan for r in ref])
    fs, wc, certified = false_claims(sol, truth, f_ref, d["c"])
    assert (fs, wc, certified) == (0, 0, 1.0)
    assert (np.asarray(sol.status)[:12] == LPStatus.SOLVED).all()


@pytest.mark.parametrize(
    "cost, rows, mixed", [(1e-8, 1, 0), (1e8, 1, 0), (1, 1e-8, 0), (1, 1e8, 1)]
)
def test_float32_claims_hold_at_every_scale(lp, cost, rows, mixed):
    """float32 at cost and row scales 10⁻⁸…10⁸ (uniform, or row by row): fewer problems
    are decided, but no infeasible or unbounded LP or SOCP is SOLVED and no certificate
    is wrong."""
    pool, _, truth, _ = lp
    d = scaled(pool, cost=cost, rows=rows, seed=1 if mixed else None)
    st = np.asarray(solve_lp(**{k: v.astype(np.float32) for k, v in d.items()}).status)
    cert = (st == LPStatus.PRIMAL_INFEASIBLE) | (st == LPStatus.DUAL_INFEASIBLE)
    assert not ((st == LPStatus.SOLVED) & (truth != LPStatus.SOLVED)).any()
    assert not (cert & (st != truth)).any()
    sp, q, sn = socp_pool(12, seed=3)
    s_truth = np.array([CODE[TRUTH[f]] for f in sn])
    ds = socp_scaled(sp, q, cost=cost, rows=1e8 if mixed else rows)
    st = np.asarray(solve_socp(**{k: v.astype(np.float32) for k, v in ds.items()}, q=q).status)
    cert = (st == LPStatus.PRIMAL_INFEASIBLE) | (st == LPStatus.DUAL_INFEASIBLE)
    assert not ((st == LPStatus.SOLVED) & (s_truth != LPStatus.SOLVED)).any()
    assert not (cert & (st != s_truth)).any()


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


def test_socp_dependent_rows_and_degenerate_costs():
    """Grasp SOCPs with repeated (and ×10³-scaled) equality rows, a quarter with c = 0:
    the feasible ones SOLVED at Clarabel's objective on the same data, the infeasible
    ones certified, alone as in the batch."""
    d, q, names = socp_dependent(12, seed=7)
    sol = solve_socp(**d, q=q)
    ref = [clarabel_socp(*(d[k][i] for k in KEYS[:5]), 0, q) for i in range(len(names))]
    truth = np.array([CODE[TRUTH[f]] for f in names])
    assert [r[0] for r in ref] == [
        "Solved" if f == "feasible" else "PrimalInfeasible" for f in names
    ]
    f_ref = np.array([r[1] if r[0] == "Solved" else np.nan for r in ref])
    assert false_claims(sol, truth, f_ref, d["c"]) == (0, 0, 1.0)
    st = np.asarray(sol.status)
    assert (st[names == "feasible"] == LPStatus.SOLVED).all()
    for i in (0, 5, 20):
        assert int(solve_socp(**{k: v[i] for k, v in d.items()}, q=q).status) == st[i]
    for cost, rows, _ in SCALES[:4]:  # cost, and every row and cone block
        ds = socp_scaled(d, q, cost=cost, rows=rows)
        assert false_claims(solve_socp(**ds, q=q), truth, f_ref * cost, ds["c"])[:2] == (0, 0)


def test_socp_both_infeasible_is_primal_infeasible_with_a_farkas_certificate():
    """An SOCP both primal and dual infeasible (an infeasible grasp and a free variable
    with cost −1 in no constraint) is PRIMAL_INFEASIBLE, never "unbounded below", and its
    certificate checks on the data: Aᵀy + Gᵀz = 0, z in the cone, bᵀy + hᵀz = −1. Before
    the SOCP's phase 1, 3 of these 24 were DUAL_INFEASIBLE."""
    d, q = socp_both_infeasible(8, seed=5)
    sol = solve_socp(**d, q=q)
    assert (np.asarray(sol.status) == LPStatus.PRIMAL_INFEASIBLE).all()
    for cost, rows, _ in SCALES[:4]:  # never SOLVED nor "unbounded" at any scale
        st = np.asarray(solve_socp(**socp_scaled(d, q, cost=cost, rows=rows), q=q).status)
        assert not np.isin(st, (LPStatus.SOLVED, LPStatus.DUAL_INFEASIBLE)).any(), (cost, rows)
    y, z = np.asarray(sol.y), np.asarray(sol.z)
    l = d["G"].shape[1] - sum(q)
    for i in range(len(y)):
        size = 1 + np.abs(y[i]).max() + np.abs(z[i]).max()
        res = d["A_eq"][i].T @ y[i] + d["G"][i].T @ z[i]
        assert np.abs(res).max() <= 1e-6 * size
        assert abs(d["b_eq"][i] @ y[i] + d["h"][i] @ z[i] + 1.0) <= 1e-9
        assert (z[i, :l] >= -1e-9 * size).all()
        k = l
        for qi in q:
            zb = z[i, k : k + qi]
            assert zb[0] >= np.linalg.norm(zb[1:]) - 1e-9 * size
            k += qi


DEVICES = textwrap.dedent(
    """
    import jax
    from ihm_jax import use_cpu_cores
    assert use_cpu_cores(2) == 2
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from ihm_jax.opt import solve_lp, solve_socp
    from tests.adversarial import lp_pool, socp_pool

    pool, _ = lp_pool(24, seed=0)
    one, two = solve_lp(**pool, devices=1), solve_lp(**pool, chunk=32)
    assert len(two.x.sharding.device_set) == 2
    np.testing.assert_array_equal(np.asarray(one.status), np.asarray(two.status))
    pool, q, _ = socp_pool(12, seed=3)
    one, two = solve_socp(**pool, q=q, devices=1), solve_socp(**pool, q=q, chunk=16)
    assert len(two.x.sharding.device_set) == 2
    np.testing.assert_array_equal(np.asarray(one.status), np.asarray(two.status))
    print("OK")
    """
)


def test_statuses_do_not_depend_on_the_device_count():
    """The LP and SOCP pools spread over two CPU devices (a fresh process) give the
    statuses they give on one."""
    run_ok(DEVICES, DEVICE_COUNT)


MATES = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from ihm_jax.opt import solve_socp
    from tests.adversarial import socp_pool

    big, q, _ = socp_pool(66, seed=3)  # 330: several chunks, slow ones among them
    idx = np.array([0, 1, 17, 33, 50])
    keep = np.setdiff1d(np.arange(len(big["c"])), idx)
    for chunk in (37, -1):
        base = solve_socp(**big, q=q, chunk=chunk)
        for poison in ("nan", "tiny"):
            d = {k: v.copy() for k, v in big.items()}
            if poison == "nan":
                d["h"][idx, 0] = np.nan
            else:
                d["G"][idx] *= 1e-12
            sol = solve_socp(**d, q=q, chunk=chunk)
            for f in ("x", "objective", "status", "iterations"):
                a, b = (np.asarray(getattr(s, f))[keep] for s in (base, sol))
                bad = ~((a == b) | (np.isnan(a) & np.isnan(b)))
                assert not bad.any(), (chunk, poison, f, int(bad.sum()))
    print("OK")
    """
)


def test_socp_batch_mates_leave_an_element_bit_for_bit():
    """Poisoning five SOCPs of a batch (NaN data: decided at once; rows × 10⁻¹²: slow)
    leaves every other element's x, objective, status and iterations bit for bit,
    though the phases move the still-running elements to other lanes (issue 37, point
    6). In a fresh process with XLA's default optimisation: the suite's level 0 does not
    vectorise, so it cannot show lane effects."""
    run_ok(MATES, SUITE_COMPILE)
