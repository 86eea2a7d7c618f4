"""solve_lp's paths (the exact line path, the full-rank and masked KKT paths) against
each other and HiGHS, and its gradients against finite differences."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.opt import LPStatus, solve_lp
from ihm_jax.opt.problems import random_feasible_lp

from .lp_reference import KEYS, M, N, P, dual_infeasible_lps, highs, primal_infeasible_lps

pytestmark = pytest.mark.usefixtures("drop_compiled_programs")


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
    pinf, dinf = primal_infeasible_lps(3, seed=34), dual_infeasible_lps(1, seed=35)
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


def test_the_ipm_runs_on_what_the_line_path_leaves_gathered():
    """A batch of several chunks (the CPU default) or one large vmap (the GPU default)
    runs the line path on every LP and the IPM in rounds on the LPs it leaves, gathered
    a chunk (one vmap: 256) at a time (``_lp._gathered``): HiGHS's statuses and
    objectives, the same in both, gradients that are the solution and duals (shared
    data: their sums), and a poisoned LP changes no other LP's bits."""
    from ihm_jax.opt import _lp

    B = 640
    assert _lp._round_size(B, None) == 256  # 300 undecided LPs below: two IPM rounds
    assert _lp._round_size(B, _lp.CPU_CHUNK) == 128  # and three in chunks
    data = {
        k: v.copy()
        for k, v in random_feasible_lp(B, N, P, M, seed=36, nondegenerate=True).kwargs().items()
    }
    dup = slice(0, 300)  # redundant equality rows: the line path refuses, the IPM solves
    data["A_eq"][dup, 1], data["b_eq"][dup, 1] = data["A_eq"][dup, 0], data["b_eq"][dup, 0]
    pinf = primal_infeasible_lps(20, seed=37)
    for k in KEYS:
        data[k][300:320] = pinf[k]
    ref = [highs(*(data[k][i] for k in KEYS)) for i in range(B)]  # (status, objective)
    assert [r[0] for r in ref] == [0] * 300 + [2] * 20 + [0] * (B - 320)
    expect = np.r_[np.zeros(300), np.ones(20), np.zeros(B - 320)] * LPStatus.PRIMAL_INFEASIBLE
    ok = expect == LPStatus.SOLVED
    f_ref = np.array([r[1] for r in ref])[ok]
    sols = {chunk: solve_lp(**data, chunk=chunk) for chunk in (None, -1)}
    for one in sols.values():
        np.testing.assert_array_equal(one.status, expect)
        its = np.asarray(one.iterations)  # (infeasible LPs may be certified at iteration 0)
        assert (its[:300] > 0).all() and (its[320:] == 0).all()
        err = np.abs(np.asarray(one.objective)[ok] - f_ref).max()
        assert err <= 1e-7 * (1 + np.abs(f_ref)).min()
    np.testing.assert_allclose(sols[None].x, sols[-1].x, rtol=1e-9, atol=1e-9)

    # Gradients through the rounds: d(Σ objective)/dc = x and d/dh = −z.
    def total(c, h, chunk, **shared):
        sol = solve_lp(**{**data, **shared, "c": c, "h": h}, chunk=chunk)
        return jnp.sum(jnp.where(sol.status == LPStatus.SOLVED, sol.objective, 0.0)), sol

    grad = jax.grad(total, argnums=(0, 1), has_aux=True)
    c, h = jnp.asarray(data["c"]), jnp.asarray(data["h"])
    (gc, gh), sol = grad(c, h, -1)
    # (An IPM's x is within 3e-7 of the vertex at its tolerances, whose objective is
    # 1e-9 from HiGHS's; the implicit gradient is the vertex's.)
    np.testing.assert_allclose(np.asarray(gc)[ok], np.asarray(sol.x)[ok], atol=1e-6)
    # (The IPM's z is exact to its tolerance: 1e-6 apart from the implicit gradient.)
    np.testing.assert_allclose(np.asarray(gh)[ok], -np.asarray(sol.z)[ok], atol=1e-5)
    # Data shared by the batch (LP 0's, which only the IPM solves) sum their gradients.
    shared = {k: data[k][0] for k in ("A_eq", "b_eq", "G", "lb", "ub")}
    c = jnp.asarray(data["c"][0] + 1e-3 * np.random.default_rng(38).standard_normal((300, N)))
    (gc, gh), sol = grad(c, jnp.asarray(data["h"][0]), None, **shared)
    assert (np.asarray(sol.status) == LPStatus.SOLVED).all() and (
        np.asarray(sol.iterations) > 0
    ).all()
    np.testing.assert_allclose(gc, sol.x, atol=1e-7)
    np.testing.assert_allclose(gh, -np.sum(np.asarray(sol.z), axis=0), rtol=1e-6, atol=1e-4)

    # A poisoned LP is INVALID_INPUT and is not gathered; every other LP keeps its bits.
    bad = {k: v.copy() for k, v in data.items()}
    bad["c"][5, 0] = np.nan
    pois = solve_lp(**bad, chunk=None)
    assert int(pois.status[5]) == LPStatus.INVALID_INPUT
    rest = np.arange(B) != 5
    for f in ("x", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(
            np.asarray(getattr(pois, f))[rest], np.asarray(getattr(sols[None], f))[rest], err_msg=f
        )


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


# ---------------------------------------------------------------------------
# Gradients: implicit differentiation vs central finite differences.


def _fd(f, v, h=1e-5):
    """Central differences. The step is well above the solver's tolerance: an IPM stopped
    at a 1e-9 gap moves its x by ~1e-11 between neighbouring problems (more where the
    iteration count changes), which over 2h = 2e-6 reads as a derivative of 5e-6 for an
    inactive bound; the LP's x is locally linear in b_eq, h and the bounds, so a larger
    step costs no accuracy there (and O(h²) in the matrices)."""
    g = np.zeros_like(v)
    for k in range(v.size):
        e = np.zeros_like(v)
        e.flat[k] = h
        g.flat[k] = (f(v + e) - f(v - e)) / (2 * h)
    return g


GRAD_WRT = ("c", "b_eq", "h", "A_eq", "G", "lb", "ub")


@pytest.mark.parametrize("p", [3, 5], ids=["ipm", "line"])
def test_gradient_matches_finite_differences(p):
    """The gradient with respect to every input at once (one compiled program), each
    against central differences."""
    lp = random_feasible_lp(1, 6, p, 5, seed=12, free_fraction=0.0, nondegenerate=True)
    data = {k: jnp.asarray(v[0]) for k, v in lp.kwargs().items()}
    for k in ("lb", "ub"):
        data[k] = jnp.where(jnp.isfinite(data[k]), data[k], 1e20 * jnp.sign(data[k]))
    w = jnp.asarray(np.random.default_rng(1).standard_normal(6))

    def loss(d):
        sol = solve_lp(**d)
        return sol.objective + w @ sol.x

    grads = jax.grad(loss)(data)
    for wrt in GRAD_WRT:
        v0 = np.asarray(data[wrt])
        fd = _fd(lambda v, wrt=wrt: float(loss({**data, wrt: jnp.asarray(v)})), v0)
        finite = np.abs(v0) < 1e19
        np.testing.assert_allclose(
            np.asarray(grads[wrt])[finite], fd[finite], rtol=1e-5, atol=1e-6, err_msg=wrt
        )


def test_objective_gradients_are_the_duals_and_zero_where_infeasible():
    """d objective/d(c, b_eq, h) = (x, −y, −z) for a solved LP; an infeasible LP beside
    it in the batch has zero gradients (here of Σx)."""
    feas = random_feasible_lp(1, N, P, M, seed=13, nondegenerate=True).kwargs()
    infeas = primal_infeasible_lps(1, seed=14)
    data = {k: jnp.asarray(np.concatenate([feas[k], infeas[k]])) for k in KEYS}

    def loss(c, b, h):
        sol = solve_lp(**{**data, "c": c, "b_eq": b, "h": h})
        return sol.objective[0] + jnp.sum(sol.x[1]), sol

    (gc, gb, gh), sol = jax.grad(loss, argnums=(0, 1, 2), has_aux=True)(
        data["c"], data["b_eq"], data["h"]
    )
    assert [int(s) for s in sol.status] == [LPStatus.SOLVED, LPStatus.PRIMAL_INFEASIBLE]
    np.testing.assert_allclose(gc[0], sol.x[0], atol=1e-8)
    np.testing.assert_allclose(gb[0], -sol.y[0], atol=1e-8)
    np.testing.assert_allclose(gh[0], -sol.z[0], atol=1e-8)
    for g in (gc, gb, gh):
        assert np.all(np.asarray(g[1]) == 0)
