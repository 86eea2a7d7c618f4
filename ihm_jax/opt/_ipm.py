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

from ._status import RUNNING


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
