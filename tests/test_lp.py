"""solve_lp against HiGHS and against the outcome classes trusted solvers test."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.opt import LPInputError, LPStatus, _lp, solve_lp, validate_lp
from ihm_jax.opt.problems import random_feasible_lp

from .lp_reference import highs, kkt_residuals

N, P, M = 10, 9, 10  # mechanism-sized
KEYS = ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")


def _batch(lp, keys=("c", "A_eq", "b_eq", "G", "h", "lb", "ub")):
    return {k: getattr(lp, k) for k in keys}


@pytest.fixture(scope="module", params=[True, False], ids=["line", "ipm"])
def planted(request):
    """10,000 mechanism LPs (n − p = 1): by the exact line path (the default), and by the
    interior-point method alone."""
    lp = random_feasible_lp(10_000, N, P, M, seed=11)
    return lp, solve_lp(**lp.kwargs(), exact_line=request.param)


def test_planted_all_solved_and_match_highs(planted):
    lp, sol = planted
    status = np.asarray(sol.status)
    assert (status == LPStatus.SOLVED).all(), np.bincount(status)
    # The line path decides every one of them (0 iterations); the IPM iterates.
    iters = np.asarray(sol.iterations)
    assert (iters == 0).all() or (iters > 0).all()
    obj = np.asarray(sol.objective)
    ref = np.array(
        [
            highs(*(getattr(lp, k)[i] for k in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")))[1]
            for i in range(len(obj))
        ]
    )
    rel = np.abs(obj - ref) / (1 + np.abs(ref))
    assert rel.max() <= 1e-7, rel.max()
    # The planted value is a second, solver-free reference.
    assert (np.abs(obj - lp.objective) / (1 + np.abs(lp.objective))).max() <= 1e-7


def test_planted_kkt_residuals(planted):
    lp, sol = planted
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


def _primal_infeasible(B, seed):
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


def _dual_infeasible(B, seed):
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


def test_primal_infeasible_family_flagged_with_valid_certificates():
    data = _primal_infeasible(999, seed=3)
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
    data = _dual_infeasible(1000, seed=4)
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
    lp = random_feasible_lp(300, N, P, M, seed=21)
    rng = np.random.default_rng(0)
    col = 10.0 ** rng.uniform(-6, 6, (300, 1, N)) * (scale**0)
    row = 10.0 ** rng.uniform(-3, 3, (300, M, 1))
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


@pytest.mark.parametrize("cap", [1, 2, 5])
def test_iteration_cap(cap):
    lp = random_feasible_lp(8, N, P, M, seed=5)
    sol = solve_lp(**lp.kwargs(), max_iter=cap, exact_line=False)
    assert (np.asarray(sol.status) == LPStatus.MAX_ITERATIONS).all()
    assert (np.asarray(sol.iterations) == cap).all()
    assert np.isfinite(np.asarray(sol.x)).all()
    # The cap is on IPM iterations: the line path needs none.
    line = solve_lp(**lp.kwargs(), max_iter=cap)
    assert (np.asarray(line.status) == LPStatus.SOLVED).all()
    assert (np.asarray(line.iterations) == 0).all()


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


def test_full_rank_kkt_path_agrees_with_masked_path():
    """In a batch, an LP with equality rows of full rank iterates on the full-rank KKT
    path, whatever else is in its chunk; under a caller's vmap the masked path runs."""
    lp = random_feasible_lp(64, N, P, M, seed=31)
    kw = lp.kwargs()
    solve = functools.partial(solve_lp, exact_line=False)
    fast = solve(**kw)
    masked = jax.vmap(lambda *a: solve(*a))(*(jnp.asarray(kw[k]) for k in KEYS))
    assert (np.asarray(fast.status) == LPStatus.SOLVED).all()
    np.testing.assert_array_equal(masked.status, fast.status)
    f, g = np.asarray(fast.objective), np.asarray(masked.objective)
    assert np.max(np.abs(f - g) / (1 + np.abs(f))) <= 1e-8
    np.testing.assert_allclose(masked.x, fast.x, rtol=1e-6, atol=1e-6)
    # LP 0 gets a redundant, consistent row: it takes the masked path, the others keep
    # their bits.
    data = {k: v.copy() for k, v in kw.items()}
    data["A_eq"][0, 1] = data["A_eq"][0, 0]
    data["b_eq"][0, 1] = data["b_eq"][0, 0]
    mixed = solve(**data)
    ref = highs(*(data[k][0] for k in KEYS))
    assert int(mixed.status[0]) == LPStatus.SOLVED and ref[0] == 0
    assert abs(float(mixed.objective[0]) - ref[1]) <= 1e-7 * (1 + abs(ref[1]))
    # Poisoning it changes no other LP's bits either.
    data["c"][0, 0] = np.nan
    poisoned = solve(**data)
    assert int(poisoned.status[0]) == LPStatus.INVALID_INPUT
    for f in ("x", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(getattr(mixed, f)[1:], getattr(fast, f)[1:])
        np.testing.assert_array_equal(getattr(poisoned, f)[1:], getattr(fast, f)[1:])


def test_line_path_falls_back_to_the_ipm_per_lp():
    """An LP the line path cannot decide (rank-deficient rows, infeasible, unbounded)
    goes to the IPM; the others keep the line path's bits whatever is beside them."""
    lp = random_feasible_lp(64, N, P, M, seed=32)
    kw = lp.kwargs()
    clean = solve_lp(**kw)
    assert (np.asarray(clean.iterations) == 0).all()
    data = {k: v.copy() for k, v in kw.items()}
    data["A_eq"][0, 1], data["b_eq"][0, 1] = data["A_eq"][0, 0], data["b_eq"][0, 0]  # redundant
    pinf, dinf = _primal_infeasible(3, seed=34), _dual_infeasible(1, seed=35)
    for k in KEYS:
        data[k][1:4] = pinf[k]
        data[k][4] = dinf[k][0]
    sol = solve_lp(**data)
    expect = [LPStatus.SOLVED] + 3 * [LPStatus.PRIMAL_INFEASIBLE] + [LPStatus.DUAL_INFEASIBLE]
    for i, e in enumerate(expect):
        assert int(sol.status[i]) == e, (i, int(sol.status[i]))
        # LP 2's inconsistent rows are certified before the IPM's first iteration.
        assert int(sol.iterations[i]) > 0 or i == 2, i
        ref = highs(*(data[k][i] for k in KEYS))
        assert ref[0] == {0: 0, 1: 2, 2: 3}[int(e)]
    assert abs(float(sol.objective[0]) - ref_obj(data, 0)) <= 1e-7 * (1 + abs(ref_obj(data, 0)))
    for f in ("x", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(getattr(sol, f)[5:], getattr(clean, f)[5:])


def ref_obj(data, i):
    return highs(*(data[k][i] for k in KEYS))[1]


@pytest.mark.parametrize("case", ["point", "flat_cost", "one_variable"])
def test_line_path_edge_cases_match_highs(case):
    """A point (p = n), a cost constant along the line, and n = 1 with no equalities."""
    B = 8
    if case == "point":
        lp = random_feasible_lp(B, N, N, M, seed=36)
        kw = lp.kwargs()
    elif case == "flat_cost":
        lp = random_feasible_lp(B, N, P, M, seed=37)
        kw = lp.kwargs()
        y = np.random.default_rng(37).standard_normal((B, P))
        kw["c"] = np.einsum("bpn,bp->bn", kw["A_eq"], y)  # cᵀu = 0 on null(A)
    else:
        lp = random_feasible_lp(B, 1, 0, 3, seed=38)
        kw = lp.kwargs()
    sol = solve_lp(**kw)
    assert (np.asarray(sol.iterations) == 0).all()
    for i in range(B):
        ref = highs(*(kw[k][i] for k in KEYS))
        assert ref[0] == 0 and int(sol.status[i]) == LPStatus.SOLVED, (i, int(sol.status[i]))
        assert abs(float(sol.objective[i]) - ref[1]) <= 1e-7 * (1 + abs(ref[1]))


@pytest.mark.parametrize("p", [0, 11])
def test_full_rank_path_without_null_space_or_equalities(p):
    """Batched edge shapes of the full-rank path: no equality rows (the whole of ℝⁿ is
    the null space), and more rows than variables (rank n: no null space at all)."""
    lp = random_feasible_lp(8, N, p, M, seed=33 + p)
    sol = solve_lp(**lp.kwargs())
    for i in range(8):
        ref = highs(*(lp.kwargs()[k][i] for k in KEYS))
        assert ref[0] == 0 and int(sol.status[i]) == LPStatus.SOLVED
        assert abs(float(sol.objective[i]) - ref[1]) <= 1e-7 * (1 + abs(ref[1]))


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
    shared = solve_lp(
        c=lp.c, A_eq=lp.A_eq[0], b_eq=lp.b_eq[0], G=lp.G[0], h=lp.h[0], lb=lp.lb[0], ub=lp.ub[0]
    )
    for i in (0, 3):
        ref = highs(lp.c[i], lp.A_eq[0], lp.b_eq[0], lp.G[0], lp.h[0], lp.lb[0], lp.ub[0])
        if ref[0] == 0:
            assert abs(float(shared.objective[i]) - ref[1]) <= 1e-7 * (1 + abs(ref[1]))


def test_chunked_batch_agrees_with_one_vmap(planted):
    """The CPU default runs the batch in padded lax.map chunks; one vmap gives the same."""
    lp, sol = planted  # chunked by the default
    sub = {k: v[:300] for k, v in lp.kwargs().items()}
    whole = solve_lp(**sub, chunk=None)
    np.testing.assert_array_equal(np.asarray(whole.status), np.asarray(sol.status)[:300])
    np.testing.assert_allclose(whole.x, np.asarray(sol.x)[:300], rtol=1e-9, atol=1e-9)
    # Gradients flow through the chunks: d(Σ objective)/dc = x, per element (300 = 2
    # chunks of 128 and a padded third).
    g = jax.grad(lambda c: jnp.sum(solve_lp(**{**sub, "c": c}, chunk=128).objective))(
        jnp.asarray(sub["c"])
    )
    np.testing.assert_allclose(g, whole.x, atol=1e-8)
    with pytest.raises(ValueError, match="chunk"):
        solve_lp(**sub, chunk=0)


def test_user_jit_and_vmap_compose():
    lp = random_feasible_lp(4, N, P, M, seed=8)
    f = jax.jit(jax.vmap(lambda c, A, b, G, h, lb, ub: solve_lp(c, A, b, G, h, lb, ub).objective))
    np.testing.assert_allclose(f(*lp.kwargs().values()), lp.objective, rtol=1e-8, atol=1e-8)


def test_second_call_same_shapes_does_not_recompile():
    a = random_feasible_lp(16, N, P, M, seed=9)
    b = random_feasible_lp(16, N, P, M, seed=10)
    solve_lp(**a.kwargs())
    before = _lp._solve_batched._cache_size()
    solve_lp(**b.kwargs())
    assert _lp._solve_batched._cache_size() == before


# ---------------------------------------------------------------------------
# Gradients: implicit differentiation vs central finite differences.


def _fd(f, v, h=1e-6):
    g = np.zeros_like(v)
    for k in range(v.size):
        e = np.zeros_like(v)
        e.flat[k] = h
        g.flat[k] = (f(v + e) - f(v - e)) / (2 * h)
    return g


@pytest.mark.parametrize("p", [3, 5], ids=["ipm", "line"])
@pytest.mark.parametrize("wrt", ["c", "b_eq", "h", "A_eq", "G", "lb", "ub"])
def test_gradient_matches_finite_differences(wrt, p):
    lp = random_feasible_lp(1, 6, p, 5, seed=12, free_fraction=0.0, nondegenerate=True)
    data = {k: jnp.asarray(v[0]) for k, v in lp.kwargs().items()}
    w = jnp.asarray(np.random.default_rng(1).standard_normal(6))

    def loss(v):
        sol = solve_lp(**{**data, wrt: v})
        return sol.objective + w @ sol.x

    v0 = data[wrt]
    if wrt in ("lb", "ub"):
        v0 = jnp.where(jnp.isfinite(v0), v0, 1e20 * jnp.sign(v0))
    g = jax.grad(loss)(v0)
    fd = _fd(lambda v: float(loss(jnp.asarray(v))), np.asarray(v0))
    finite = np.abs(np.asarray(v0)) < 1e19
    np.testing.assert_allclose(np.asarray(g)[finite], fd[finite], rtol=1e-5, atol=1e-6)


def test_objective_gradients_are_the_duals():
    lp = random_feasible_lp(1, N, P, M, seed=13, nondegenerate=True)
    data = {k: jnp.asarray(v[0]) for k, v in lp.kwargs().items()}
    sol = solve_lp(**data)
    gc, gb, gh = jax.grad(
        lambda c, b, h: solve_lp(**{**data, "c": c, "b_eq": b, "h": h}).objective, argnums=(0, 1, 2)
    )(data["c"], data["b_eq"], data["h"])
    np.testing.assert_allclose(gc, sol.x, atol=1e-8)
    np.testing.assert_allclose(gb, -sol.y, atol=1e-8)
    np.testing.assert_allclose(gh, -sol.z, atol=1e-8)


def test_infeasible_element_has_zero_gradient():
    data = {k: jnp.asarray(v[0]) for k, v in _primal_infeasible(1, seed=14).items()}
    g = jax.grad(lambda c: jnp.sum(solve_lp(**{**data, "c": c}).x))(data["c"])
    assert np.all(np.asarray(g) == 0)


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
    # Reference: the float64 objective of the float32-rounded data.
    ref = solve_lp(**{k: v.astype(np.float64) for k, v in data.items()})
    r = np.asarray(ref.objective)
    rel = np.abs(np.asarray(sol.objective, np.float64) - r) / (1 + np.abs(r))
    # The README's statement: 99.9 % within 3e-5, all within 1e-3 (a rare ill-conditioned
    # LP is SOLVED at float32's limit: the worst of 20,000 measured 1.0e-4).
    assert np.quantile(rel[ok], 0.999) <= 3e-5, np.quantile(rel[ok], 0.999)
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
