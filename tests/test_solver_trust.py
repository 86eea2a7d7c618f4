"""Solver trust: bad inputs and options are refused at the boundary, naming the
argument, before any work (``solve_lp``, ``solve_socp``)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ihm_jax.opt import LPStatus, solve_lp, solve_socp
from ihm_jax.opt._socp import SOCPInputError


def test_integer_data_are_solved_in_the_default_float():
    """All-integer data with x64 on: float64, not float32 (7, not 7.0000143)."""
    c = np.array([1, 1])
    G = np.array([[-1, 0], [0, -1]])
    h = np.array([-7, -3])
    sol = solve_lp(c, G=G, h=h)
    assert sol.x.dtype == np.float64
    assert int(sol.status) == LPStatus.SOLVED
    np.testing.assert_allclose(np.asarray(sol.x), [7.0, 3.0], rtol=1e-8)
    # Integers beside a float32 array keep float32 (the float's precision decides).
    sol32 = solve_lp(c.astype(np.float32), G=G, h=h)
    assert sol32.x.dtype == np.float32
    soc = solve_socp(np.array([0, 0, 1]), G=-np.eye(3, dtype=int)[[2, 0, 1]],
                     h=np.array([0, 3, 4]), q=(3,))  # fmt: skip
    assert soc.x.dtype == np.float64


@pytest.mark.parametrize("solve", ["lp", "socp"])
@pytest.mark.parametrize(
    "option, value",
    [
        ("tol_feas", -1.0),
        ("tol_gap", 0.0),
        ("tol_infeas", float("nan")),
        ("tol_feas", float("inf")),
        ("tol_gap", "1e-9"),
        ("refine", -1),
        ("refine", 1.5),
        ("ruiz_iters", True),
    ],
)
def test_bad_options_raise_naming_the_option(solve, option, value):
    c, G, h = np.array([1.0, 1.0]), -np.eye(2), np.zeros(2)
    with pytest.raises(ValueError, match=option):
        if solve == "lp":
            solve_lp(c, G=G, h=h, **{option: value})
        else:
            solve_socp(c, G=G, h=h, **{option: value})


def test_a_feasible_lp_at_a_tiny_tolerance_is_not_called_infeasible():
    """A valid tolerance never turns a feasible LP infeasible (tol_feas = -1 did)."""
    sol = solve_lp(np.array([1.0]), G=np.array([[-1.0]]), h=np.array([-2.0]), tol_feas=1e-14)
    assert int(sol.status) in (LPStatus.SOLVED, LPStatus.NUMERICAL_ERROR, LPStatus.MAX_ITERATIONS)


@pytest.mark.parametrize("q, l", [((2.5,), None), ((3.0,), None), ((True, 2), None), ((3,), 0.5)])
def test_non_integer_cone_sizes_raise(q, l):
    G, h = -np.eye(3), np.zeros(3)
    with pytest.raises(SOCPInputError, match="q" if l is None else "l"):
        solve_socp(np.ones(3), G=G, h=h, q=q, l=l)


@pytest.mark.parametrize("solve", ["lp", "socp"])
def test_no_variables_raises_naming_c(solve):
    with pytest.raises(ValueError, match=r"c has no variables.*n must be ≥ 1"):
        if solve == "lp":
            solve_lp(np.zeros(0), G=np.zeros((1, 0)), h=np.ones(1))
        else:
            solve_socp(np.zeros(0), G=np.zeros((1, 0)), h=np.ones(1))


@pytest.mark.parametrize("scale", [1e4, 1e6, 1e8])
def test_large_costs_are_not_stopped_as_diverged(scale):
    """Feasible LPs and SOCPs with costs × 10⁴…10⁸ are SOLVED, at the optimum × scale
    (the first iterations' measures used to be compared with the starting point's and
    called divergence: NUMERICAL_ERROR after 1–2 iterations)."""
    from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

    lp = random_feasible_lp(256, n=8, p=3, m=10, seed=0)
    s = solve_lp(lp.c * scale, lp.A_eq, lp.b_eq, lp.G, lp.h, lp.lb, lp.ub)
    st = np.asarray(s.status)
    assert (st == LPStatus.SOLVED).all(), np.unique(st, return_counts=True)
    want = scale * np.asarray(lp.objective)
    np.testing.assert_allclose(np.asarray(s.objective), want, rtol=1e-7)
    g = random_grasp_socp(64, seed=0)
    base = solve_socp(g.c, g.A_eq, g.b_eq, g.G, g.h, q=g.q)
    big = solve_socp(g.c * scale, g.A_eq, g.b_eq, g.G, g.h, q=g.q)
    ok = np.asarray(base.status) == LPStatus.SOLVED
    assert ok.mean() > 0.9
    assert (np.asarray(big.status)[ok] == LPStatus.SOLVED).all()
    np.testing.assert_allclose(np.asarray(big.objective)[ok],
                               scale * np.asarray(base.objective)[ok], rtol=1e-7)  # fmt: skip


def _lp_data(B=4, n=5, p=2, m=6, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(B, p, n))
    x0 = rng.uniform(0.1, 1.0, size=(B, n))
    G = rng.normal(size=(B, m, n))
    return {
        "c": rng.normal(size=(B, n)),
        "A_eq": A,
        "b_eq": np.einsum("bpn,bn->bp", A, x0),
        "G": G,
        "h": np.einsum("bmn,bn->bm", G, x0) + 1.0,
    }


@pytest.mark.parametrize("kkt", ["auto", "lu"])
def test_no_lp_program_calls_lapack(kkt):
    """jaxlib's batched LAPACK kernels can deadlock XLA:CPU's thread pool on a
    multi-core host, so no solver program (forward or gradient, on either KKT path) may
    contain a LAPACK call: a solve can then not hang."""
    d = _lp_data()

    def f(c, G, h):
        return solve_lp(c, d["A_eq"], d["b_eq"], G, h, kkt=kkt).objective.sum()

    for fn in (f, jax.grad(f, argnums=(0, 1, 2))):
        text = jax.jit(fn).lower(d["c"], d["G"], d["h"]).as_text().lower()
        assert "lapack" not in text and "getrf" not in text


def test_no_socp_program_calls_lapack():
    from ihm_jax.opt.problems import random_grasp_socp

    g = random_grasp_socp(4, seed=0, kind="feasible")

    def f(c, h):
        return solve_socp(c, g.A_eq, g.b_eq, g.G, h, q=g.q).objective.sum()

    for fn in (f, jax.grad(f, argnums=(0, 1))):
        text = jax.jit(fn).lower(np.asarray(g.c), np.asarray(g.h)).as_text().lower()
        assert "lapack" not in text and "getrf" not in text
