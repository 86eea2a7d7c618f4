"""Chunked batches solved in phases (``_ipm.map_phased``): same answers as one vmap."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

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


def _loss(sol):
    ok = sol.status == 0
    return jnp.sum(jnp.where(ok, sol.objective, 0.0)) + jnp.sum(
        jnp.where(ok[:, None], sol.x, 0.0) ** 2
    )


def test_lp_phases_match_unphased_chunks_values_and_gradients():
    """Mixed outcomes, a cap (8) between the phases' own (7, 10); the batch-level VJP of
    the phased solve equals the per-LP one in the same chunks."""
    data = _lp_mix()
    keys = ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")
    arrays, axes, _ = _lp._prepare(*(data[k] for k in keys))
    single = functools.partial(_lp._solve_single, opts=_lp.LPOptions(max_iter=8))

    def phased(c):
        return solve_lp(**{**data, "c": c}, chunk=16, max_iter=8)  # 10 chunks: phases

    def plain(c):  # the same chunks, each run to its end, no regrouping
        return _ipm.map_chunks(single, [c, *arrays[1:]], tuple(axes), 16)

    c = jnp.asarray(data["c"])
    (_, a), ga = jax.value_and_grad(lambda c: (_loss(phased(c)), phased(c)), has_aux=True)(c)
    (_, b), gb = jax.jit(jax.value_and_grad(lambda c: (_loss(plain(c)), plain(c)), has_aux=True))(c)
    _same(a, b)
    np.testing.assert_allclose(ga, gb, rtol=1e-9, atol=1e-12)
    st = np.asarray(a.status)
    assert st[7] == LPStatus.INVALID_INPUT and np.asarray(a.iterations).max() <= 8
    assert {LPStatus.SOLVED, LPStatus.PRIMAL_INFEASIBLE, LPStatus.DUAL_INFEASIBLE} <= set(st)
    assert np.abs(np.asarray(ga)).max() > 0


def test_socp_phases_match_unphased_chunks_values_and_gradients():
    """Grasps and infeasible ones; h (zero for grasps) shared by the batch."""
    q = (3, 3, 4, 4)  # two contact slots: a small program to compile
    ok = random_grasp_socp(100, 2, seed=25)
    bad = random_grasp_socp(28, 2, seed=26, kind="tangential")
    kw = {k: np.concatenate([getattr(ok, k), getattr(bad, k)]) for k in ("c", "A_eq", "b_eq", "G")}
    kw["h"] = ok.h[0]
    arrays, axes, _ = _socp._prepare(*kw.values())
    assert tuple(axes) == (0, 0, 0, 0, None)
    single = functools.partial(
        _socp._solve_single,
        _socp._cone_sizes(None, q, 14),
        max_iter=jnp.asarray(50, jnp.int32),
        opts=_socp.SOCPOptions(),
    )

    def phased(b, h):
        return solve_socp(**{**kw, "b_eq": b, "h": h}, q=q, chunk=16)

    def plain(b, h):
        return _ipm.map_chunks(single, [*arrays[:2], b, arrays[3], h], tuple(axes), 16)

    def vg(solve):
        return jax.value_and_grad(
            lambda b, h: (_loss(solve(b, h)), solve(b, h)), argnums=(0, 1), has_aux=True
        )

    b, h = jnp.asarray(kw["b_eq"]), jnp.asarray(kw["h"])
    (_, sa), ga = vg(phased)(b, h)
    (_, sb), gb = jax.jit(vg(plain))(b, h)
    _same(sa, sb)
    st = np.asarray(sa.status)
    assert (st[:100] == SOCPStatus.SOLVED).all() and (
        st[100:] == SOCPStatus.PRIMAL_INFEASIBLE
    ).all()
    for x, y in zip(ga, gb):
        assert np.isfinite(y).all()
        np.testing.assert_allclose(x, y, rtol=1e-7, atol=1e-9)
