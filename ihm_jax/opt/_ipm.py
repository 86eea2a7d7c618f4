"""The outer loop shared by the interior-point solvers (LP and SOCP).

Each solver supplies one Newton step and its stopping measures; this loop runs the
steps under ``lax.while_loop`` until a status is reached or ``max_iter`` runs out,
and keeps the most nearly optimal iterate as a fallback for the precision floor.
The batch drivers run a solve over a batch in ``lax.map`` chunks (:func:`map_chunks`)
or, where iteration counts vary, in phases that regroup the slow elements
(:func:`map_phased`), on each device (:func:`map_batch`, :func:`solve_batch`).
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax

from .. import _devices
from ._status import RUNNING


def map_batch(
    fn: Callable,
    arrays,
    axes,
    chunk: int | None,
    shards: _devices.Shards = 1,
    axis_name: str | None = None,
):
    """:func:`map_chunks` on each of ``shards`` devices (``_devices.over_shards``)."""
    return _devices.over_shards(
        lambda *a: map_chunks(fn, a, axes, chunk, axis_name), arrays, axes, shards
    )


def solve_batch(single: Callable, phased: Callable, finish: Callable, arrays, axes, chunk, shards):
    """A solver over a batch, on each of ``shards`` devices.

    A batch of more than one chunk runs ``phased(arrays) → raw`` (:func:`map_phased`
    under the solver's own VJP) block by block, then ``finish(raw_i, *data_i)`` per
    element; a smaller one (or an unbatched call) runs ``single(*data_i)`` per element.
    """

    def run(*a):
        B = 0 if all(ax is None for ax in axes) else batch_size(a, axes)
        if chunk is None or B <= chunk:
            return map_chunks(single, a, axes, chunk)
        # Phases hold a block's problems and iterates at once: blocks of whole chunks,
        # at most 64 chunks and 2¹⁶ elements each, in a lax.map over the blocks.
        nb = -(-B // (chunk * max(1, min(64, 2**16 // chunk))))
        block = -(-B // (nb * chunk)) * chunk
        if nb == 1:
            raw = phased(a)
        else:
            batched = [i for i, ax in enumerate(axes) if ax == 0]
            xs = tuple(_pad(a[i], nb * block) for i in batched)
            raw = _unpad(_over_chunks(lambda xs: phased(_fill(a, batched, xs)), xs, block), B)
        return map_chunks(finish, (raw, *a), (0, *axes), chunk)

    return _devices.over_shards(run, arrays, axes, shards)


def map_chunks(fn: Callable, arrays, axes, chunk: int | None, axis_name: str | None = None):
    """``vmap(fn)`` over the arguments whose axis is 0 (None: shared), in ``lax.map`` chunks.

    ``chunk`` elements per vmapped chunk keep a chunk's intermediates in cache on the
    CPU, and each chunk's while loop stops with its own slowest element. The batch is
    padded to a whole number of chunks with copies of its first element, so one chunk
    shape is compiled. ``None`` (or a batch no larger than ``chunk``) is one vmap. The
    chunks are independent solves: results agree with one vmap to the solver's
    tolerance (the chunk shape changes only the rounding path). ``axis_name`` names the
    vmap, so that ``fn`` may reduce over its chunk (:func:`by_kind`); with no batched
    argument there is no vmap.
    """
    if all(ax is None for ax in axes):
        return fn(*arrays)
    B = batch_size(arrays, axes)
    if chunk is None or B <= chunk:
        return jax.vmap(fn, in_axes=axes, axis_name=axis_name)(*arrays)
    nc = -(-B // chunk)
    batched = [i for i, ax in enumerate(axes) if ax == 0]

    def one_chunk(xs):
        return jax.vmap(fn, in_axes=axes, axis_name=axis_name)(*_fill(arrays, batched, xs))

    xs = tuple(_pad(arrays[i], nc * chunk) for i in batched)
    return _unpad(_over_chunks(one_chunk, xs, chunk), B)


def by_kind(
    fast_ok: Array,
    active: Array,
    batch_axis: str | None,
    fast: Callable,
    general: Callable,
    ops,
    only: Callable | None = None,
):
    """``fast(ops)`` if every ``active`` element of the vmap named ``batch_axis`` is
    ``fast_ok``, else ``general(ops)``; both must give the same results up to rounding.

    Inactive elements (decided, or invalid data) do not count. The count is a
    ``lax.psum`` over the vmap, so it is unbatched and ``lax.cond`` runs one branch;
    the branch then depends on the other elements. With ``only(ops, keep)`` (``ops``
    with the elements not kept made inactive, so that loops over them stop at once)
    each element goes through its own kind's branch instead, both running on their own
    elements, and an element's result does not depend on the others. Without a named
    vmap (one problem, or inside a caller's own ``vmap``, where a ``cond`` would run
    both) ``general`` runs.
    """
    if batch_axis is None:
        return general(ops)
    if only is not None:
        a, b = fast(only(ops, fast_ok)), general(only(ops, ~fast_ok))
        return jax.tree.map(lambda u, v: jnp.where(fast_ok, u, v), a, b)
    bad = lax.psum((active & ~fast_ok).astype(jnp.int32), batch_axis)
    return lax.cond(bad == 0, fast, general, ops)


def _fill(arrays, batched, xs) -> tuple:
    """``arrays`` with the batched positions replaced by ``xs`` (a chunk of them)."""
    full = list(arrays)
    for i, x in zip(batched, xs):
        full[i] = x
    return tuple(full)


def batch_size(arrays, axes) -> int:
    """Length of axis 0 of the first batched argument (a pytree)."""
    a = next(a for a, ax in zip(arrays, axes) if ax == 0)
    return jax.tree.leaves(a)[0].shape[0]


def _pad(tree, size: int):
    """Pad every leaf's axis 0 to ``size`` with copies of its first element."""

    def one(a):
        pad = size - a.shape[0]
        if not pad:
            return a
        return jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad, *a.shape[1:]))])

    return jax.tree.map(one, tree)


def _unpad(tree, size: int):
    return jax.tree.map(lambda a: a[:size], tree)


def _over_chunks(fn: Callable, tree, chunk: int):
    """``lax.map(fn)`` over consecutive ``chunk``-element blocks of axis 0 (a whole number)."""
    nc = jax.tree.leaves(tree)[0].shape[0] // chunk
    split = jax.tree.map(lambda a: a.reshape(nc, chunk, *a.shape[1:]), tree)
    out = lax.map(fn, split)
    return jax.tree.map(lambda o: o.reshape(nc * chunk, *o.shape[2:]), out)


class Stages(NamedTuple):
    """One interior-point solve cut where its iterations can be paused.

    Attributes:
      begin: ``(*data) → (problem, carry, aux)``: canonical problem, loop state, and
        whatever ``end`` needs.
      advance: ``(problem, carry, cap) → carry``: iterate until decided or
        ``iteration ≥ cap``.
      running: ``carry → bool``: still undecided.
      end: ``(problem, carry, aux) → output``.
    """

    begin: Callable
    advance: Callable
    running: Callable
    end: Callable


# A phased batch (map_phased) moves its still-running elements to other lanes of the
# vmap. XLA:CPU runs the lanes of a full SIMD vector with the same instructions but the
# remainder of a width that is not a whole number of vectors with others, which round
# differently in the last bits (docs/solvers.md). Chunks of whole 16-lane groups
# (AVX-512 float32, the widest) keep an element's result independent of the lane it
# lands in.
LANES = 16


def whole_lanes(chunk: int | None) -> int | None:
    """``chunk`` rounded up to a multiple of :data:`LANES` (None stays None)."""
    return None if chunk is None else -(-chunk // LANES) * LANES


def map_phased(stages: Stages, arrays, axes, chunk: int, caps):
    r"""``vmap`` of the whole solve over a batch, in ``chunk``-element chunks, in phases.

    A chunk's while loop runs until its slowest element is decided, so one slow
    element keeps ``chunk − 1`` finished ones iterating (masked). Here the batch runs
    to ``caps[0]`` iterations, the still-running elements are sorted to the front, the
    batch runs on to ``caps[1]``, and so on (the last cap is the iteration limit).
    Chunks whose elements are all decided stop at once, so the late phases cost
    about the slow elements only. Every element takes exactly the
    iterations it would alone (the same steps, in another lane): results match
    :func:`map_chunks` of the whole solve, bit for bit when ``chunk`` is a whole number
    of :data:`LANES` (:func:`whole_lanes`).

    Args:
      stages: the cut solve.
      arrays, axes: as :func:`map_chunks`; at least one argument batched.
      chunk: elements per chunk.
      caps: increasing iteration counts (ints or traced scalars) ending the phases,
        none above the iteration limit, which is the last.
    """
    B = batch_size(arrays, axes)
    size = -(-B // chunk) * chunk
    batched = [i for i, ax in enumerate(axes) if ax == 0]

    def begin(xs):
        return jax.vmap(stages.begin, in_axes=axes)(*_fill(arrays, batched, xs))

    problem, carry, aux = _over_chunks(begin, tuple(_pad(arrays[i], size) for i in batched), chunk)

    def phase(state, cap):
        problem, carry, order = state
        # Still-running elements first (stable: the rest keep their order).
        perm = jnp.argsort(~jax.vmap(stages.running)(carry), stable=True)
        problem, carry = _take((problem, carry), perm)
        step = functools.partial(_advance_chunk, stages.advance, cap)
        return (problem, _over_chunks(step, (problem, carry), chunk), order[perm]), None

    # One traced loop body for every phase (a Python loop would compile one per cap).
    caps = jnp.stack([jnp.asarray(c, jnp.int32) for c in caps])
    (problem, carry, order), _ = lax.scan(phase, (problem, carry, jnp.arange(size)), caps)
    problem, carry = _take((problem, carry), jnp.argsort(order))
    out = _over_chunks(lambda pca: jax.vmap(stages.end)(*pca), (problem, carry, aux), chunk)
    return _unpad(out, B)


def _take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


def _advance_chunk(advance: Callable, cap, problem_carry):
    return jax.vmap(advance, in_axes=(0, 0, None))(*problem_carry, cap)


def norm_or_one(v: Array) -> Array:
    """A norm, or 1 where it is 0 (an empty row or a zero cost has no scale to undo)."""
    return jnp.where(v > 0, v, 1.0)


def relative_gap(pobj: Array, dobj: Array, cost_scale: Array) -> Array:
    """|pobj − dobj| / (‖c‖∞ + |pobj| + |dobj|): the duality gap of the problem with its
    cost at unit scale, relative to 1 + its objectives, so that it reads the same for c
    and for 10⁻⁸·c (‖c‖∞ is the objective's change for a unit move of x)."""
    return jnp.abs(pobj - dobj) / (cost_scale + jnp.abs(pobj) + jnp.abs(dobj))


def certificate_distance(t, aty_max, byhz, axs_max, ctx) -> Array:
    """How far the better infeasibility certificate is from holding (≤ 1: it holds).

    Primal: ‖Aᵀy + Gᵀz‖∞ ≤ −ε (bᵀy + hᵀz); dual: ‖(Ax, Gx + s)‖∞ ≤ −ε cᵀx.
    """

    def ratio(num, den):
        return jnp.where(den > 0, num / (t.infeas * jnp.where(den > 0, den, 1.0)), jnp.inf)

    return jnp.minimum(ratio(aty_max, -byhz), ratio(axs_max, -ctx))


def _merits(metrics: Callable, t, st):
    mt = metrics(st)
    optimality = jnp.maximum(jnp.maximum(mt.pres, mt.dres) / t.feas, mt.gap / t.gap)
    optimality = jnp.where(jnp.isfinite(optimality), optimality, jnp.inf)
    progress = jnp.minimum(optimality, jnp.where(jnp.isfinite(mt.cert), mt.cert, jnp.inf))
    return optimality, progress


def start(metrics: Callable, st0, t):
    """Loop state of :func:`advance`: (state, best state, its optimality, best progress).

    The starting point is kept as the fallback iterate, but its progress is not a
    reference for divergence: it is no step's result, and on a badly scaled problem
    the first step's measures can exceed it many times on the way to the optimum."""
    optimality, _ = _merits(metrics, t, st0)
    return (st0, st0, optimality, jnp.full_like(optimality, jnp.inf))


class Phase(enum.IntEnum):
    """Which problem an IPM state iterates on."""

    PROBLEM = 0  # the problem as given
    FEASIBILITY = 1  # its feasibility problem (c = 0), after a recession ray was found


def phase_one(start, ray_status: int) -> Callable:
    """The :func:`advance` restart hook of a second phase. A problem whose cost descends
    along a recession ray is unbounded only if it is feasible, so when a phase-0
    iterate is classified ``ray_status`` its ray (x, s) is kept and the loop restarts
    from ``start`` (the feasibility problem's initial point, c = 0) in phase 1. There,
    SOLVED means unbounded along the kept ray, and PRIMAL_INFEASIBLE stands (primal and
    dual infeasible: the Farkas certificate is the answer). States carry ``phase``,
    ``ray`` and ``ray_s``."""

    def restart(st, status: Array):
        go = (status == ray_status) & (st.phase == Phase.PROBLEM)
        fresh = start._replace(
            iteration=st.iteration,
            status=jnp.array(RUNNING, jnp.int32),
            phase=jnp.asarray(Phase.FEASIBILITY, jnp.int32),
            ray=st.x,
            ray_s=st.s,
        )
        new = jax.tree.map(lambda a, b: jnp.where(go, a, b), fresh, st)
        return new, jnp.where(go, RUNNING, status).astype(jnp.int32), go

    return restart


def running(carry) -> Array:
    return carry[0].status == RUNNING


def only_running(carry, keep: Array):
    """``carry`` (:func:`start`) with the elements not in ``keep`` no longer running."""
    st = carry[0]
    status = jnp.where(keep | (st.status != RUNNING), st.status, RUNNING + 1)
    return (st._replace(status=status), *carry[1:])


def advance(
    step: Callable,
    metrics: Callable,
    classify: Callable,
    carry,
    cap,
    t,
    solved: int,
    numerical_error: int,
    restart: Callable | None = None,
):
    """Run ``step`` from ``carry`` (:func:`start`) until ``classify`` leaves RUNNING or
    ``iteration ≥ cap``; ``carry`` can be advanced again with a higher cap.

    Args:
      step: state → (new state, stalled flag).
      metrics: state → measures with ``pres``, ``dres``, ``gap`` (relative) and
        ``cert`` (:func:`certificate_distance`).
      classify: (measures, state) → status (RUNNING while undecided).
      carry: :func:`start` of a state with ``status`` and ``iteration``, or an earlier
        result of this function.
      cap: iteration limit (int or traced).
      t: tolerances with ``feas`` and ``gap``.
      solved, numerical_error: the solver's status codes for the fallback.
      restart: optional (state, status) → (state, status, restarted): a status that
        opens another problem (phase 1) returns its start, RUNNING; the fallback's
        record starts afresh there.

    At the precision floor (float32 especially) the iterates can stall or blow up
    after reaching the best they can do: the loop stops and falls back to the most
    nearly optimal iterate seen, SOLVED only within the 10× band the solvers' final
    re-check on the original data also allows; a failed end returns the last sound
    iterate (NUMERICAL_ERROR). Growth of the optimality residuals
    alone is not divergence: on the way to an infeasibility certificate τ → 0 and
    they grow; progress counts the certificates too.
    """

    def merits(st):
        return _merits(metrics, t, st)

    def cond(carry):
        st = carry[0]
        return (st.status == RUNNING) & (st.iteration < cap)

    def body(carry):
        st, best, best_opt, best_prog = carry
        new, stalled = step(st)
        status = classify(metrics(new), new)
        opt_new, prog_new = merits(new)
        # Growth is divergence only once an iterate was within 10³ of the tolerances:
        # before that the measures of a badly scaled problem can swing by orders of
        # magnitude on the way to the optimum. Past it, a dual that blows up near the
        # optimum (a rare grasp SOCP that stalls short of the gap tolerance) ends
        # NUMERICAL_ERROR at once instead of iterating to the cap, which on a GPU, one
        # vmap, every lane waits for (docs/benchmarks.md).
        blew_up = (prog_new > 1e3 * best_prog) & (best_opt <= 1e3)
        diverged = (status == RUNNING) & (stalled | blew_up)
        fallback = jnp.where(best_opt <= 10.0, solved, numerical_error)
        improved = opt_new < best_opt
        best = jax.tree.map(lambda a, b: jnp.where(improved, a, b), new, best)
        best_opt = jnp.minimum(best_opt, opt_new)
        best_prog = jnp.minimum(best_prog, prog_new)
        new = jax.tree.map(lambda a, b: jnp.where(diverged, a, b), best, new)
        status = jnp.where(diverged, fallback, status)
        # A failed end (non-finite or diverged, and not near an optimum) keeps the last
        # sound iterate: the solver's end can still read a certificate off it.
        failed = status == numerical_error
        new = jax.tree.map(lambda a, b: jnp.where(failed, a, b), st, new)
        if restart is not None:
            # A restart's start is no fallback (its measures are not evaluated: that
            # would be a second evaluation in every iteration of every lane).
            new, status, fresh = restart(new, status)
            best = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), new, best)
            best_opt = jnp.where(fresh, jnp.inf, best_opt)
            best_prog = jnp.where(fresh, jnp.inf, best_prog)
        return (
            new._replace(status=status.astype(jnp.int32), iteration=st.iteration + 1),
            best,
            best_opt,
            best_prog,
        )

    return lax.while_loop(cond, body, carry)
