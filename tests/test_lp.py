"""solve_lp against HiGHS and against the outcome classes trusted solvers test."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.opt import LPInputError, LPStatus, _lp, solve_lp, validate_lp
from ihm_jax.opt.problems import random_feasible_lp

from .lp_reference import (
    KEYS,
    M,
    N,
    P,
    dual_infeasible_lps,
    highs,
    kkt_residuals,
    primal_infeasible_lps,
)

pytestmark = pytest.mark.usefixtures("drop_compiled_programs")


def _batch(lp, keys=("c", "A_eq", "b_eq", "G", "h", "lb", "ub")):
    return {k: getattr(lp, k) for k in keys}


@pytest.fixture(scope="module")
def planted_lps():
    """10,000 mechanism LPs (n − p = 1) and HiGHS's objectives, computed once for both
    paths."""
    lp = random_feasible_lp(10_000, N, P, M, seed=11)
    ref = [highs(*(getattr(lp, k)[i] for k in KEYS)) for i in range(lp.c.shape[0])]
    assert all(status == 0 for status, _ in ref)
    return lp, np.array([obj for _, obj in ref])


@pytest.fixture(scope="module", params=[True, False], ids=["line", "ipm"])
def planted(request, planted_lps):
    """The planted LPs solved by the exact line path (the default), and by the
    interior-point method alone."""
    lp, _ = planted_lps
    return lp, solve_lp(**lp.kwargs(), exact_line=request.param), request.param


def test_planted_all_solved_and_match_highs(planted, planted_lps):
    lp, sol, _ = planted
    ref = planted_lps[1]
    status = np.asarray(sol.status)
    assert (status == LPStatus.SOLVED).all(), np.bincount(status)
    # The line path decides every one of them (0 iterations); the IPM iterates.
    iters = np.asarray(sol.iterations)
    assert (iters == 0).all() or (iters > 0).all()
    obj = np.asarray(sol.objective)
    rel = np.abs(obj - ref) / (1 + np.abs(ref))
    assert rel.max() <= 1e-7, rel.max()
    # The planted value is a second, solver-free reference.
    assert (np.abs(obj - lp.objective) / (1 + np.abs(lp.objective))).max() <= 1e-7


def test_planted_kkt_residuals(planted):
    lp, sol, _ = planted
    worst = np.zeros(3)
    for i in range(0, 10_000, 7):
        prim, dual, comp, sign = kkt_residuals(
            sol, i, *(getattr(lp, k)[i] for k in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub"))
        )
        worst = np.maximum(worst, [prim, dual, comp])
        assert sign >= 0
    assert worst.max() <= 1e-8, worst
    # The solver's own reported residuals agree with the independent ones.
    assert float(jnp.max(sol.primal_residual)) <= 1e-8
    assert float(jnp.max(sol.dual_residual)) <= 1e-8


# ---------------------------------------------------------------------------
# Infeasible and unbounded families (same shapes, so one compilation each).


def test_primal_infeasible_family_flagged_with_valid_certificates():
    data = primal_infeasible_lps(999, seed=3)
    sol = solve_lp(**data)
    status = np.asarray(sol.status)
    assert (status == LPStatus.PRIMAL_INFEASIBLE).all(), np.bincount(status, minlength=6)
    for i in range(0, 999, 37):
        assert highs(*(data[k][i] for k in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")))[0] == 2
    # Farkas certificate: Aᵀy + Gᵀz = 0, z ≥ 0, bᵀy + hᵀz = −1.
    y, z = np.asarray(sol.y), np.asarray(sol.z)
    At_y = np.einsum("bpn,bp->bn", data["A_eq"], y) + np.einsum("bmn,bm->bn", data["G"], z)
    scale = 1 + np.abs(y).max(axis=1) + np.abs(z).max(axis=1)
    assert (np.abs(At_y).max(axis=1) / scale).max() <= 1e-6
    assert z.min() >= 0
    val = np.einsum("bp,bp->b", data["b_eq"], y) + np.einsum("bm,bm->b", data["h"], z)
    np.testing.assert_allclose(val, -1.0, atol=1e-9)
    assert np.isfinite(np.asarray(sol.x)).all() and np.isinf(np.asarray(sol.objective)).all()


def test_dual_infeasible_family_flagged_with_recession_direction():
    data = dual_infeasible_lps(1000, seed=4)
    sol = solve_lp(**data)
    status = np.asarray(sol.status)
    assert (status == LPStatus.DUAL_INFEASIBLE).all(), np.bincount(status, minlength=6)
    for i in range(0, 1000, 50):
        assert highs(*(data[k][i] for k in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")))[0] == 3
    x = np.asarray(sol.x)
    assert np.isfinite(x).all()
    np.testing.assert_allclose(np.sum(data["c"] * x, axis=1), -1.0, atol=1e-9)
    assert np.abs(np.einsum("bpn,bn->bp", data["A_eq"], x)).max() <= 1e-6
    assert np.einsum("bmn,bn->bm", data["G"], x).max() <= 1e-6


# ---------------------------------------------------------------------------
# Small structured cases against HiGHS.


CASES = {
    # name: (c, A_eq, b_eq, G, h, lb, ub)
    "degenerate_vertex": (
        [-1, -1, 0],
        [[1, 1, 1]],
        [1],
        [[1, 0, 0], [0, 1, 0], [1, 1, 0]],
        [1, 1, 1],
        [0, 0, 0],
        [np.inf] * 3,
    ),
    "multiple_optima": (
        [-1, -1, 0],
        [[1, 1, 1]],
        [2],
        [[1, 0, 0], [0, 1, 0]],
        [1.5, 1.5],
        [0, 0, 0],
        [np.inf] * 3,
    ),
    "redundant_rows": (
        [1, 2, 3],
        [[1, 1, 1], [2, 2, 2], [1, -1, 0]],
        [3, 6, 0],
        None,
        None,
        [0, 0, 0],
        [np.inf] * 3,
    ),
    "free_and_fixed": (
        [1, -1, 0.5, 0],
        [[1, 1, 1, 1]],
        [4],
        [[1, -1, 0, 0]],
        [1],
        [-np.inf, 0, 1, 2],
        [np.inf, 3, 1, 2],
    ),
    "zero_row_and_column": (
        [1, 0, 1],
        [[1, 0, 1], [0, 0, 0]],
        [2, 0],
        [[0, 0, 0], [-1, 0, 0]],
        [1, 0],
        [0, -1, 0],
        [5, 1, 5],
    ),
    "infinite_row_dropped": (
        [1, 1],
        None,
        None,
        [[-1, 0], [0, -1], [1, 1]],
        [-1, -1, 1e20],
        None,
        None,
    ),
    "big_bounds_are_infinite": ([1, 1], [[1, -1]], [0], None, None, [-1e30, 0.5], [1e21, 1e20]),
    "klee_minty_3": (
        [-100, -10, -1],
        None,
        None,
        [[1, 0, 0], [20, 1, 0], [200, 20, 1]],
        [1, 100, 10_000],
        [0, 0, 0],
        None,
    ),
    "bound_infeasible": ([1, 1], [[1, 1]], [5], None, None, [0, 0], [1, 1]),
    "unbounded_by_bounds": ([-1, 0], [[0, 1]], [1], None, None, [0, None], [None, None]),
}


def _np(v, shape=None):
    if v is None:
        return None
    return np.array([np.nan if a is None else a for a in np.ravel(v)], float).reshape(np.shape(v))


@pytest.mark.parametrize("name", sorted(CASES))
def test_structured_case_matches_highs(name):
    c, A, b, G, h, lb, ub = (_np(v) for v in CASES[name])
    if lb is not None:
        lb = np.where(np.isnan(lb), -np.inf, lb)
    if ub is not None:
        ub = np.where(np.isnan(ub), np.inf, ub)
    sol = solve_lp(c=c, A_eq=A, b_eq=b, G=G, h=h, lb=lb, ub=ub)
    ref_status, ref_obj = highs(c, A, b, G, h, lb, ub)
    expect = {0: LPStatus.SOLVED, 2: LPStatus.PRIMAL_INFEASIBLE, 3: LPStatus.DUAL_INFEASIBLE}
    assert LPStatus(int(sol.status)) == expect[ref_status], (name, LPStatus(int(sol.status)))
    if ref_status == 0:
        assert abs(float(sol.objective) - ref_obj) <= 1e-7 * (1 + abs(ref_obj))


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_badly_scaled_never_false_solved(scale):
    B = 1000  # the batch bucket of the poisoned and infeasible batches: one program
    lp = random_feasible_lp(B, N, P, M, seed=21)
    rng = np.random.default_rng(0)
    col = 10.0 ** rng.uniform(-6, 6, (B, 1, N))
    row = 10.0 ** rng.uniform(-3, 3, (B, M, 1))
    G = lp.G * col * row
    A = lp.A_eq * col
    c = lp.c * col[:, 0] * scale
    # A column scaling x = D x' keeps the planted solution at x' = x / D.
    xs = lp.x_star / col[:, 0]
    data = dict(
        c=c,
        A_eq=A,
        b_eq=np.einsum("bpn,bn->bp", A, xs),
        G=G,
        h=np.einsum("bmn,bn->bm", G, xs)
        + (lp.h - np.einsum("bmn,bn->bm", lp.G, lp.x_star)) * row[..., 0],
        lb=lp.lb / col[:, 0],
        ub=lp.ub / col[:, 0],
    )
    sol = solve_lp(**data)
    status = np.asarray(sol.status)
    ok = status == LPStatus.SOLVED
    assert ok.mean() >= 0.95
    assert np.isin(
        status, [LPStatus.SOLVED, LPStatus.NUMERICAL_ERROR, LPStatus.MAX_ITERATIONS]
    ).all()
    ref = np.sum(c * xs, axis=1)
    rel = np.abs(np.asarray(sol.objective) - ref) / (1 + np.abs(ref))
    assert rel[ok].max() <= 1e-6


def test_iteration_cap_gives_max_iterations_and_does_not_recompile():
    lp = random_feasible_lp(8, N, P, M, seed=5)
    for k, cap in enumerate((1, 2, 5)):
        sol = solve_lp(**lp.kwargs(), max_iter=cap, exact_line=False)
        assert (np.asarray(sol.status) == LPStatus.MAX_ITERATIONS).all()
        assert (np.asarray(sol.iterations) == cap).all()
        assert np.isfinite(np.asarray(sol.x)).all()
        if k == 0:
            programs = _lp._solve_batched._cache_size()
        assert _lp._solve_batched._cache_size() == programs  # the cap is traced
    uncapped = solve_lp(**lp.kwargs(), exact_line=False)
    assert (np.asarray(uncapped.status) == LPStatus.SOLVED).all()
    assert _lp._solve_batched._cache_size() == programs
    # The cap is on IPM iterations: the line path needs none.
    line = solve_lp(**lp.kwargs(), max_iter=1)
    assert (np.asarray(line.status) == LPStatus.SOLVED).all()
    assert (np.asarray(line.iterations) == 0).all()
    for bad in (-1, 2**31, 2.5, True):
        with pytest.raises(ValueError, match="max_iter"):
            solve_lp(**lp.kwargs(), max_iter=bad)


@pytest.mark.parametrize("exact_line", [True, False], ids=["line", "ipm"])
def test_poisoned_batch_isolated_and_bit_identical(exact_line):
    lp = random_feasible_lp(1000, N, P, M, seed=6)
    solve = functools.partial(solve_lp, exact_line=exact_line)
    clean = solve(**lp.kwargs())
    data = {k: v.copy() for k, v in lp.kwargs().items()}
    bad = np.arange(5, 1000, 100)
    for j, i in enumerate(bad):
        key = ["c", "A_eq", "b_eq", "G", "h"][j % 5]
        data[key][i].flat[j] = [np.nan, np.inf, -np.inf][j % 3] if key != "h" else np.nan
    sol = solve(**data)
    status = np.asarray(sol.status)
    assert set(np.flatnonzero(status == LPStatus.INVALID_INPUT)) == set(bad)
    good = np.setdiff1d(np.arange(1000), bad)
    for f in ("x", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(
            np.asarray(getattr(sol, f))[good], np.asarray(getattr(clean, f))[good]
        )
    assert np.isnan(np.asarray(sol.objective)[bad]).all()


def test_vmap_equals_loop_and_leading_axes():
    lp = random_feasible_lp(6, N, P, M, seed=7)
    batch = solve_lp(**lp.kwargs())
    for i in range(6):
        one = solve_lp(**{k: v[i] for k, v in lp.kwargs().items()})
        assert int(one.status) == int(batch.status[i])
        np.testing.assert_allclose(one.x, batch.x[i], rtol=1e-10, atol=1e-10)
    # Two leading axes, and a shared (unbatched) constraint matrix.
    kw = {k: v.reshape((2, 3) + v.shape[1:]) for k, v in lp.kwargs().items()}
    two = solve_lp(**kw)
    assert two.x.shape == (2, 3, N) and two.status.shape == (2, 3)
    np.testing.assert_allclose(two.x.reshape(6, N), batch.x, rtol=1e-10, atol=1e-10)
    # Host arrays, JAX arrays and nested lists are the same data: the same bits. A
    # float32 cost with float64 matrices is solved in float64.
    for convert in (jnp.asarray, lambda v: v.tolist()):
        other = solve_lp(**{k: convert(v) for k, v in lp.kwargs().items()})
        np.testing.assert_array_equal(np.asarray(other.x), np.asarray(batch.x))
    mixed = solve_lp(**{**lp.kwargs(), "c": lp.c.astype(np.float32)})
    assert mixed.x.dtype == jnp.float64
    np.testing.assert_allclose(mixed.x, batch.x, rtol=1e-6, atol=1e-6)
    shared = solve_lp(
        c=lp.c, A_eq=lp.A_eq[0], b_eq=lp.b_eq[0], G=lp.G[0], h=lp.h[0], lb=lp.lb[0], ub=lp.ub[0]
    )
    for i in (0, 3):
        ref = highs(lp.c[i], lp.A_eq[0], lp.b_eq[0], lp.G[0], lp.h[0], lp.lb[0], lp.ub[0])
        if ref[0] == 0:
            assert abs(float(shared.objective[i]) - ref[1]) <= 1e-7 * (1 + abs(ref[1]))


def test_chunked_batch_agrees_with_one_vmap(planted):
    """The CPU default runs the batch in padded lax.map chunks; one vmap gives the same."""
    lp, sol, exact_line = planted  # chunked by the default
    # (One vmap of more than _lp.COMPACT_MIN = 256 LPs gathers the IPM's LPs instead:
    # tests/test_lp_paths.py.)
    one = {k: v[:256] for k, v in lp.kwargs().items()}
    whole = solve_lp(**one, chunk=None, exact_line=exact_line)
    np.testing.assert_array_equal(np.asarray(whole.status), np.asarray(sol.status)[:256])
    np.testing.assert_allclose(whole.x, np.asarray(sol.x)[:256], rtol=1e-9, atol=1e-9)
    sub = {k: v[:300] for k, v in lp.kwargs().items()}
    with pytest.raises(ValueError, match="chunk"):
        solve_lp(**sub, chunk=0)
    if exact_line:
        return  # (chunks on the line path gather the IPM's LPs: their gradients are
        # tests/test_lp_paths.py::test_the_ipm_runs_on_what_the_line_path_leaves_gathered)
    # Gradients flow through the chunks: d(Σ objective)/dc = x, per element (300 = 2
    # chunks of 128 and a padded third).
    g = jax.grad(
        lambda c: jnp.sum(solve_lp(**{**sub, "c": c}, chunk=128, exact_line=exact_line).objective)
    )(jnp.asarray(sub["c"]))
    np.testing.assert_allclose(g, np.asarray(sol.x)[:300], atol=1e-8)


def test_user_jit_and_vmap_compose():
    lp = random_feasible_lp(4, N, P, M, seed=8)
    f = jax.jit(jax.vmap(lambda c, A, b, G, h, lb, ub: solve_lp(c, A, b, G, h, lb, ub).objective))
    np.testing.assert_allclose(f(*lp.kwargs().values()), lp.objective, rtol=1e-8, atol=1e-8)


def test_second_call_same_shapes_does_not_recompile():
    # (8 LPs: the program other tests here compile, loaded from the suite's cache.)
    a = random_feasible_lp(8, N, P, M, seed=9)
    b = random_feasible_lp(8, N, P, M, seed=10)
    solve_lp(**a.kwargs())
    before = _lp._solve_batched._cache_size()
    solve_lp(**b.kwargs())
    assert _lp._solve_batched._cache_size() == before


# ---------------------------------------------------------------------------
# float32, validation.


def test_float32_accuracy():
    lp = random_feasible_lp(2000, N, P, M, seed=15)
    data = {k: v.astype(np.float32) for k, v in lp.kwargs().items()}
    sol = solve_lp(**data)
    assert sol.x.dtype == jnp.float32
    status = np.asarray(sol.status)
    ok = status == LPStatus.SOLVED
    assert ok.mean() >= 0.999, np.bincount(status, minlength=6)
    # Reference: the planted optimum of the float64 data. (Not a float64 solve of the
    # rounded data: rounding to float32 leaves most of these LPs infeasible by ~1e-7,
    # HiGHS says, and a float64 solve then ends in NUMERICAL_ERROR.)
    r = lp.objective
    rel = np.abs(np.asarray(sol.objective, np.float64) - r) / (1 + np.abs(r))
    # The README's statement: 99.9 % within 5e-5, all within 1e-3 (a rare ill-conditioned
    # LP is SOLVED at float32's limit: the worst of 20,000 measured 7.0e-5).
    assert np.quantile(rel[ok], 0.999) <= 5e-5, np.quantile(rel[ok], 0.999)
    assert rel[ok].max() <= 1e-3, rel[ok].max()


def test_validation_names_array_and_index():
    lp = random_feasible_lp(1, N, P, M, seed=16)
    kw = {k: v[0].copy() for k, v in lp.kwargs().items()}
    kw["G"][2, 3] = np.nan
    with pytest.raises(LPInputError, match=r"G\[2, 3\]"):
        validate_lp(**kw)
    with pytest.raises(LPInputError, match=r"G\[2, 3\]"):
        solve_lp(**kw, validate=True)
    kw["G"][2, 3] = 0.0
    kw["lb"][1], kw["ub"][1] = 2.0, 1.0
    with pytest.raises(LPInputError, match=r"lb\[1\]"):
        validate_lp(**kw)
    with pytest.raises(ValueError, match="A_eq has core shape"):
        solve_lp(c=np.ones(3), A_eq=np.ones((2, 4)), b_eq=np.ones(2))
    with pytest.raises(ValueError, match="given together"):
        solve_lp(c=np.ones(3), G=np.ones((2, 3)))
    with pytest.raises(ValueError, match="kkt"):
        solve_lp(c=np.ones(3), kkt="qr")


def test_status_messages():
    for s in LPStatus:
        assert s.message
