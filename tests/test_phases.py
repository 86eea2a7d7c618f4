"""Chunked batches solved in phases (``_ipm.map_phased``): same answers as one vmap."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.opt import LPStatus, SOCPStatus, _ipm, _lp, _socp, solve_lp, solve_socp
from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

from .test_lp import _dual_infeasible, _primal_infeasible


def _counting_stages():
    """Toy solve: element i needs ``need[i]`` steps; ``scale`` is shared."""

    def begin(need, scale):
        return (need, scale), (jnp.zeros((), jnp.int32), jnp.zeros(())), need

    def advance(problem, carry, cap):
        need, scale = problem

        def body(c):
            return c[0] + 1, c[1] + scale

        return jax.lax.while_loop(lambda c: (c[0] < need) & (c[0] < cap), body, carry)

    def end(problem, carry, need):
        return carry[0], carry[1], need

    return _ipm.Stages(begin, advance, lambda c: c[0] < 10**6, end)


def test_map_phased_restores_order_and_stops_at_each_cap():
    need = jnp.asarray(np.random.default_rng(0).integers(0, 30, 37), jnp.int32)
    stages = _counting_stages()._replace(running=lambda c: jnp.ones((), bool))
    it, acc, back = jax.jit(
        lambda n: _ipm.map_phased(stages, (n, jnp.asarray(0.5)), (0, None), 8, (4, 9, 20))
    )(need)
    np.testing.assert_array_equal(back, need)  # aux returns in the input order
    np.testing.assert_array_equal(it, np.minimum(need, 20))  # the last cap is the limit
    np.testing.assert_allclose(acc, 0.5 * np.minimum(need, 20))


def _lp_mix():
    ok = random_feasible_lp(120, seed=21).kwargs()
    pinf, dinf = _primal_infeasible(20, seed=22), _dual_infeasible(20, seed=23)
    data = {k: np.concatenate([ok[k], pinf[k], dinf[k]]) for k in ok}
    perm = np.random.default_rng(1).permutation(160)
    data = {k: v[perm] for k, v in data.items()}
    data["c"][7, 3] = np.nan  # one poisoned element
    return data


def _same(phased, plain):
    """Each element took the same iterations to the same point as without phases."""
    np.testing.assert_array_equal(phased.status, plain.status)
    np.testing.assert_array_equal(phased.iterations, plain.iterations)
    np.testing.assert_allclose(phased.x, plain.x, rtol=1e-12, atol=1e-12)


def _lp_unphased(data, chunk, max_iter):
    """The same chunks, each to the end, no regrouping (the solve before phases)."""
    arrays, axes, _ = _lp._prepare(*(data[k] for k in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")))
    single = functools.partial(_lp._solve_single, opts=_lp.LPOptions(max_iter=max_iter))
    return jax.jit(lambda a: _ipm.map_chunks(single, a, tuple(axes), chunk))(arrays)


@pytest.mark.parametrize("max_iter", [50, 8, 6])
def test_lp_phases_match_unphased_chunks(max_iter):
    data = _lp_mix()
    phased = solve_lp(**data, chunk=16, max_iter=max_iter)  # 10 chunks: phases
    _same(phased, _lp_unphased(data, 16, max_iter))
    whole = solve_lp(**data, chunk=None, max_iter=max_iter)  # one vmap: rounding only
    np.testing.assert_array_equal(phased.status, whole.status)
    np.testing.assert_allclose(phased.x, whole.x, rtol=1e-9, atol=1e-9)
    st = np.asarray(phased.status)
    assert st[7] == LPStatus.INVALID_INPUT
    assert np.asarray(phased.iterations).max() <= max_iter  # 8: between the phases' (7, 10)
    if max_iter == 6:
        assert (st == LPStatus.MAX_ITERATIONS).any()
    else:
        assert {LPStatus.SOLVED, LPStatus.PRIMAL_INFEASIBLE, LPStatus.DUAL_INFEASIBLE} <= set(st)


def test_lp_phase_gradients_match_one_vmap():
    """The batch-level VJP of the phased solve equals the per-LP one."""
    lp = random_feasible_lp(80, seed=24, nondegenerate=True)
    kw = lp.kwargs()

    def loss(c, A, chunk):
        s = solve_lp(**{**kw, "c": c, "A_eq": A}, chunk=chunk)
        return jnp.sum(s.objective) + jnp.sum(s.x**2)

    args = (jnp.asarray(lp.c), jnp.asarray(lp.A_eq[0]))  # A_eq shared by the batch
    g16 = jax.grad(loss, argnums=(0, 1))(*args, 16)
    g1 = jax.grad(loss, argnums=(0, 1))(*args, None)
    for a, b in zip(g16, g1):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)


def test_socp_phases_match_unphased_chunks_and_gradients():
    q = (3,) * 4 + (4,) * 4
    ok = random_grasp_socp(100, seed=25)
    bad = random_grasp_socp(28, seed=26, kind="tangential")
    kw = {
        k: np.concatenate([getattr(ok, k), getattr(bad, k)])
        for k in ("c", "A_eq", "b_eq", "G", "h")
    }
    phased = solve_socp(**kw, q=q, chunk=16)
    arrays, axes, _ = _socp._prepare(*kw.values())
    single = functools.partial(
        _socp._solve_single,
        _socp._cone_sizes(None, q, 28),
        max_iter=jnp.asarray(50, jnp.int32),
        opts=_socp.SOCPOptions(),
    )
    _same(phased, jax.jit(lambda a: _ipm.map_chunks(single, a, tuple(axes), 16))(arrays))
    st = np.asarray(phased.status)
    assert (st[:100] == SOCPStatus.SOLVED).all() and (
        st[100:] == SOCPStatus.PRIMAL_INFEASIBLE
    ).all()

    def loss(b, solve):
        return jnp.sum(solve(b).objective[:100])

    def plain(b):  # the per-SOCP VJP in the same chunks
        a = list(arrays)
        a[2] = b
        return _ipm.map_chunks(single, a, tuple(axes), 16)

    b = jnp.asarray(kw["b_eq"])
    g_phased = jax.grad(loss)(b, lambda b: solve_socp(**{**kw, "b_eq": b}, q=q, chunk=16))
    g_plain = jax.grad(loss)(b, plain)
    assert np.isfinite(g_plain).all()
    np.testing.assert_allclose(g_phased, g_plain, rtol=1e-7, atol=1e-9)
