"""Chunked batches solved in phases (``_ipm.map_phased``): same answers as one vmap."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ihm_jax.opt import SOCPStatus, _ipm, _socp, solve_socp
from ihm_jax.opt.problems import random_grasp_socp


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


def test_solve_batch_runs_blocks_of_phases():
    """300 elements in chunks of 2: blocks of at most 64 chunks, 3 blocks of 100."""
    need = jnp.asarray(np.random.default_rng(1).integers(0, 30, 300), jnp.int32)
    stages = _counting_stages()._replace(running=lambda c: c[0] < 20)
    axes = (0, None)

    def single(n, scale):  # the unphased path (batches of one chunk)
        problem, carry, aux = stages.begin(n, scale)
        return stages.end(problem, stages.advance(problem, carry, 20), aux)

    out = jax.jit(
        lambda n: _ipm.solve_batch(
            single,
            lambda a: _ipm.map_phased(stages, a, axes, 2, (5, 20)),
            lambda raw, n, scale: raw,
            (n, jnp.asarray(1.0)),
            axes,
            2,
            1,
        )
    )(need)
    np.testing.assert_array_equal(out[0], np.minimum(need, 20))
    np.testing.assert_array_equal(out[2], need)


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
