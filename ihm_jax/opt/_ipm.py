"""The outer loop shared by the interior-point solvers (LP and SOCP).

Each solver supplies one Newton step and its stopping measures; this loop runs the
steps under ``lax.while_loop`` until a status is reached or ``max_iter`` runs out,
and keeps the most nearly optimal iterate as a fallback for the precision floor.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array, lax

from .. import _devices
from ._status import RUNNING


def map_batch(fn: Callable, arrays, axes, chunk: int | None, shards: int = 1):
    """:func:`map_chunks` on each of ``shards`` devices (``_devices.over_shards``)."""
    return _devices.over_shards(lambda *a: map_chunks(fn, a, axes, chunk), arrays, axes, shards)


def map_chunks(fn: Callable, arrays, axes, chunk: int | None):
    """``vmap(fn)`` over the arrays whose axis is 0 (None: shared), in ``lax.map`` chunks.

    ``chunk`` elements per vmapped chunk keep a chunk's intermediates in cache on the
    CPU, and each chunk's while loop stops with its own slowest element. The batch is
    padded to a whole number of chunks with copies of its first element, so one chunk
    shape is compiled. ``None`` (or a batch no larger than ``chunk``) is one vmap. The
    chunks are independent solves: results agree with one vmap to the solver's
    tolerance (the chunk shape changes only the rounding path).
    """
    if all(ax is None for ax in axes):
        return fn(*arrays)
    B = next(a.shape[0] for a, ax in zip(arrays, axes) if ax == 0)
    if chunk is None or B <= chunk:
        return jax.vmap(fn, in_axes=axes)(*arrays)
    nc = -(-B // chunk)
    pad = nc * chunk - B

    def split(a):
        if pad:
            a = jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad, *a.shape[1:]))])
        return a.reshape(nc, chunk, *a.shape[1:])

    batched = [i for i, ax in enumerate(axes) if ax == 0]

    def one_chunk(xs):
        full = list(arrays)
        for i, x in zip(batched, xs):
            full[i] = x
        return jax.vmap(fn, in_axes=axes)(*full)

    out = lax.map(one_chunk, tuple(split(arrays[i]) for i in batched))
    return jax.tree.map(lambda o: o.reshape(nc * chunk, *o.shape[2:])[:B], out)


def certificate_distance(t, aty_max, byhz, axs_max, ctx) -> Array:
    """How far the better infeasibility certificate is from holding (≤ 1: it holds).

    Primal: ‖Aᵀy + Gᵀz‖∞ ≤ −ε (bᵀy + hᵀz); dual: ‖(Ax, Gx + s)‖∞ ≤ −ε cᵀx.
    """

    def ratio(num, den):
        return jnp.where(den > 0, num / (t.infeas * jnp.where(den > 0, den, 1.0)), jnp.inf)

    return jnp.minimum(ratio(aty_max, -byhz), ratio(axs_max, -ctx))


def iterate(
    step: Callable,
    metrics: Callable,
    classify: Callable,
    st0,
    max_iter,
    t,
    solved: int,
    numerical_error: int,
):
    """Run ``step`` from ``st0`` until ``classify`` leaves RUNNING or ``max_iter``.

    Args:
      step: state → (new state, stalled flag).
      metrics: state → measures with ``pres``, ``dres``, ``gap`` (relative) and
        ``cert`` (:func:`certificate_distance`).
      classify: (measures, state) → status (RUNNING while undecided).
      st0: initial state, a NamedTuple with ``status`` and ``iteration``.
      t: tolerances with ``feas`` and ``gap``.
      solved, numerical_error: the solver's status codes for the fallback.

    At the precision floor (float32 especially) the iterates can stall or blow up
    after reaching the best they can do: the loop stops and falls back to the most
    nearly optimal iterate seen, SOLVED only within the 10× band the solvers' final
    re-check on the original data also allows. Growth of the optimality residuals
    alone is not divergence: on the way to an infeasibility certificate τ → 0 and
    they grow; progress counts the certificates too.
    """

    def merits(st):
        mt = metrics(st)
        optimality = jnp.maximum(jnp.maximum(mt.pres, mt.dres) / t.feas, mt.gap / t.gap)
        optimality = jnp.where(jnp.isfinite(optimality), optimality, jnp.inf)
        progress = jnp.minimum(optimality, jnp.where(jnp.isfinite(mt.cert), mt.cert, jnp.inf))
        return optimality, progress

    def cond(carry):
        st = carry[0]
        return (st.status == RUNNING) & (st.iteration < max_iter)

    def body(carry):
        st, best, best_opt, best_prog = carry
        new, stalled = step(st)
        status = classify(metrics(new), new)
        opt_new, prog_new = merits(new)
        diverged = (status == RUNNING) & (stalled | (prog_new > 1e3 * best_prog))
        fallback = jnp.where(best_opt <= 10.0, solved, numerical_error)
        improved = opt_new < best_opt
        best = jax.tree.map(lambda a, b: jnp.where(improved, a, b), new, best)
        best_opt = jnp.minimum(best_opt, opt_new)
        best_prog = jnp.minimum(best_prog, prog_new)
        new = jax.tree.map(lambda a, b: jnp.where(diverged, a, b), best, new)
        status = jnp.where(diverged, fallback, status)
        return (
            new._replace(status=status.astype(jnp.int32), iteration=st.iteration + 1),
            best,
            best_opt,
            best_prog,
        )

    return lax.while_loop(cond, body, (st0, st0, *merits(st0)))[0]
