r"""The design studies' one optimisation loop, composed from optax.

Every gradient design here (segment timings, link lengths, a fixed c) is the same
loop: evaluate an objective and its gradient at the iterate, keep the best iterate by
an exact score, transform the gradient with an optax chain, step, and project the
iterate back onto its domain. The pieces are optax transformations:

- :func:`adam` builds the chain: ``optax.scale(-1)`` to ascend, an element mask (frozen
  parameters get a zero update), Adam, and either ``optax.apply_if_finite`` (a
  non-finite gradient skips the step) or :func:`retreat_if_nonfinite`;
- :func:`retreat_if_nonfinite` wraps a transformation: a non-finite gradient pulls the
  iterate halfway back to the last finite one and halves later steps (a per-problem
  backtracking for objectives that are NaN where a plan is infeasible);
- :func:`make_step` is one iteration (jit- and vmap-safe), :func:`run` the Python loop
  around it, with a per-iteration callback for progress and history.

A schedule of the objective (a temperature annealed over the run) is an optax
schedule, passed to the objective as its second argument.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

__all__ = [
    "LoopState",
    "adam",
    "init_state",
    "make_step",
    "retreat_if_nonfinite",
    "run",
]

NEVER_GIVE_UP = 1 << 30  # apply_if_finite's error budget: skip bad steps, never stop


def _finite(tree) -> Array:
    return jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def _times(mask) -> optax.GradientTransformation:
    """Multiply every update by ``mask`` (0: a frozen parameter)."""
    return optax.stateless(lambda updates, params=None: jax.tree.map(lambda u: u * mask, updates))


class RetreatState(NamedTuple):
    inner: Any  # the wrapped transformation's state
    last_good: Any  # the last iterate whose gradient was finite
    scale: Array  # () step scale, halved at every non-finite gradient


def retreat_if_nonfinite(inner: optax.GradientTransformation) -> optax.GradientTransformation:
    r"""``inner``, except where the gradient is not finite: then ``inner``'s state is
    kept, the update moves the iterate halfway back to the last iterate with a finite
    gradient, :math:`u = \tfrac12 (z_{good} - z)`, and every later update is scaled by
    half as much again. Needs ``params`` in ``update``."""

    def init(params):
        return RetreatState(
            inner.init(params), params, jnp.ones((), jax.tree.leaves(params)[0].dtype)
        )

    def update(updates, state, params=None):
        if params is None:
            raise ValueError("retreat_if_nonfinite needs the parameters in update()")
        ok = _finite(updates)
        safe = jax.tree.map(lambda u: jnp.where(ok, u, 0.0), updates)
        step, inner_state = inner.update(safe, state.inner, params)
        inner_state = jax.tree.map(lambda a, b: jnp.where(ok, a, b), inner_state, state.inner)
        out = jax.tree.map(
            lambda s, z, g: jnp.where(ok, state.scale * s, 0.5 * (g - z)),
            step,
            params,
            state.last_good,
        )
        good = jax.tree.map(lambda z, g: jnp.where(ok, z, g), params, state.last_good)
        scale = jnp.where(ok, state.scale, 0.5 * state.scale)
        return out, RetreatState(inner_state, good, scale)

    return optax.GradientTransformation(init, update)


def adam(
    learning_rate: float,
    *,
    maximise: bool = False,
    mask: Array | None = None,
    on_nonfinite: str = "skip",
) -> optax.GradientTransformation:
    """The designs' chain: [scale(−1) to ascend] → [mask] → Adam → [mask], wrapped in
    ``optax.apply_if_finite`` (``on_nonfinite="skip"``) or
    :func:`retreat_if_nonfinite` (``"retreat"``)."""
    if on_nonfinite not in ("skip", "retreat"):
        raise ValueError(f"on_nonfinite must be 'skip' or 'retreat', got {on_nonfinite!r}")
    parts = [optax.scale(-1.0)] if maximise else []
    core = optax.adam(learning_rate)
    if mask is not None:
        parts.append(_times(mask))
        core = optax.chain(core, _times(mask))
    tx = optax.chain(*parts, core) if parts else core
    if on_nonfinite == "skip":
        return optax.apply_if_finite(tx, max_consecutive_errors=NEVER_GIVE_UP)
    return retreat_if_nonfinite(tx)


class LoopState(NamedTuple):
    """The loop's carry (leaves per problem; a leading axis under vmap)."""

    params: Any
    opt_state: Any
    best_params: Any
    best_score: Array  # () the best exact score so far
    rejected: Array  # () int32 iterations with a non-finite value or gradient


def init_state(tx: optax.GradientTransformation, params, worst: float) -> LoopState:
    """The carry before the first iteration; ``worst`` is a score every iterate beats
    (−1 for a fraction to maximise, +inf for a loss)."""
    dtype = jax.tree.leaves(params)[0].dtype
    return LoopState(
        params, tx.init(params), params, jnp.asarray(worst, dtype), jnp.zeros((), jnp.int32)
    )


def make_step(
    objective: Callable[..., tuple[Array, Array, Any]],
    tx: optax.GradientTransformation,
    *,
    project: Callable[[Any], Any] | None = None,
    maximise_score: bool = True,
) -> Callable[..., tuple[LoopState, tuple[Array, Array, Any]]]:
    """One iteration: ``step(state, t, *args) → (state, (value, score, params))``.

    ``objective(params, t, *args) → (value, score, grad)``: the smooth value the
    gradient is of, the exact score the best iterate is chosen by (ties keep the
    earlier one; a non-finite score never wins), and the gradient. ``t`` is the
    schedule's value at this iteration. The update is ``tx``'s, then ``project``
    (the domain: bounds, angles on a circle). The returned ``params`` are those the
    value and score were taken at.
    """

    def step(state: LoopState, t, *args):
        value, score, grad = objective(state.params, t, *args)
        ok = jnp.isfinite(value) & _finite(grad)
        better = score > state.best_score if maximise_score else score < state.best_score
        better = better & jnp.isfinite(score)
        best_params = jax.tree.map(
            lambda z, b: jnp.where(better, z, b), state.params, state.best_params
        )
        best_score = jnp.where(better, score, state.best_score)
        updates, opt_state = tx.update(grad, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        if project is not None:
            params = project(params)
        rejected = state.rejected + (~ok).astype(jnp.int32)
        new = LoopState(params, opt_state, best_params, best_score, rejected)
        return new, (value, score, state.params)

    return step


def run(
    step: Callable[..., tuple[LoopState, Any]],
    state: LoopState,
    iterations: int,
    *args,
    schedule: Callable[[int], Any] | None = None,
    on_iteration: Callable[[int, Any], None] | None = None,
) -> LoopState:
    """``iterations`` calls of a (jitted) ``step``; ``schedule(i)`` (an optax schedule,
    default 0) feeds the objective, and ``on_iteration(i, (value, score, params))``
    sees each iteration's record (history, progress)."""
    for i in range(iterations):
        t = 0.0 if schedule is None else schedule(i)
        state, record = step(state, t, *args)
        if on_iteration is not None:
            on_iteration(i, record)
    return state
