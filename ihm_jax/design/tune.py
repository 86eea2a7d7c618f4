r"""Timing tuner: segment durations optimised with optax, many primitives at once.

Parametrisations (positive by construction), from unconstrained :math:`z \in R^S`:

- ``peak-torque`` and ``c-range`` keep the time budget :math:`B = \sum_k T_k^{(0)}` and
  redistribute it, :math:`T = B\,\operatorname{softmax}(z)` (without a budget, slower is
  always gentler and the optimum is an infinitely slow motion);
- ``time`` frees the total, :math:`T = e^{z}`.

Both start from :math:`z = \log T^{(0)}`. Objectives (dimensionless, per primitive):

- ``peak-torque``: :math:`\operatorname{smax}_\tau |T_i(t_k)| / P_0` with
  :math:`\tau = \text{temperature}\cdot P_0` (:mod:`ihm_jax.design.metrics`);
- ``c-range``: the smooth width :math:`(\operatorname{smax} c - \operatorname{smin} c)
  / \max(W_0, 1)`, the range a mechanism must offer;
- ``time``: :math:`\sum_k T_k / B + 10\,\max(0, \operatorname{smax}|T|/L - 0.95)^2`
  with the torque limit L (by default 1.25 × the initial peak) imposed on the LPs
  (``Scene.torque_limit``), so a plan that needs more torque is infeasible, never accepted.

An iterate whose plan is infeasible (a step not OK, or the motion longer than the
grid) has a NaN loss; the loop's :func:`~ihm_jax.design.optimise.retreat_if_nonfinite`
then skips the Adam update and pulls the iterate halfway back to the last feasible one
with the step size halved (a per-primitive backtracking). The result is the best
feasible iterate, re-planned with the exact (unsmoothed) metrics. Gradients are
forward-mode (S tangents): with a few durations and one loss this compiles and runs
faster than reverse mode.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import params
from ..planner import PlanOptions, Primitive
from . import optimise
from .metrics import PlanMetrics, Temperatures, design_steps, plan_metrics

__all__ = ["OBJECTIVES", "TuneOptions", "TuneResult", "tune"]

OBJECTIVES = ("peak-torque", "c-range", "time")


@dataclasses.dataclass(frozen=True)
class TuneOptions:
    """Tuner settings (validated on construction).

    Attributes:
      objective: "peak-torque", "c-range" or "time".
      iterations: Adam iterations.
      learning_rate: Adam step on z (log-durations).
      temperature: smooth max/min temperature relative to the initial value's scale.
      torque_limit: "time" only: |T_i| limit [N m]; None: ``torque_limit_factor`` times
        the initial plan's peak torque.
      torque_limit_factor: see ``torque_limit``.
    """

    objective: str = "peak-torque"
    iterations: int = 150
    learning_rate: float = 0.05
    temperature: float = 0.01
    torque_limit: float | None = None
    torque_limit_factor: float = 1.25

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be an integer ≥ 1, got {self.iterations!r}")
        for name in ("learning_rate", "temperature", "torque_limit_factor"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        lim = self.torque_limit
        if lim is not None and not (math.isfinite(lim) and lim > 0):
            raise ValueError(f"torque_limit must be finite and > 0, got {lim!r}")


class TuneResult(NamedTuple):
    """Tuning of B primitives (numpy arrays, batch axis first)."""

    durations: np.ndarray  # (B, S) tuned
    initial_durations: np.ndarray  # (B, S)
    before: PlanMetrics  # exact metrics of the initial plans, each (B,)
    after: PlanMetrics  # exact metrics of the tuned plans, each (B,)
    objective_before: np.ndarray  # (B,) the objective's loss at the start
    objective_after: np.ndarray  # (B,) at the returned iterate
    history: np.ndarray  # (iterations, B) loss per iteration (NaN: rejected)
    rejected: np.ndarray  # (B,) iterations whose plan was infeasible
    torque_limit: np.ndarray  # (B,) the limit imposed on the LPs (inf: none)
    n_steps: int  # the padded grid used


def _weights(objective: str) -> np.ndarray:
    return np.eye(3)[OBJECTIVES.index(objective)]


def _loss(z, prim: Primitive, opts: PlanOptions, n_steps: int, aux):
    """Loss of one primitive at z (S,); NaN when its plan is infeasible."""
    w, budget, peak0, width0, limit, temp = aux
    free = w[2] > 0
    T = jnp.where(free, jnp.exp(z), budget * jax.nn.softmax(z))
    p = params.replace(
        prim, {"durations": T, "scene.torque_limit": lambda lim: jnp.minimum(lim, limit)}
    )
    c_scale = jnp.maximum(width0, 1.0)
    m = plan_metrics(p, opts, n_steps, Temperatures(torque=temp * peak0, c=temp * c_scale))
    peak = m.peak_torque / peak0
    width = m.c_width / c_scale
    over = jnp.maximum(m.peak_torque / limit - 0.95, 0.0)
    time = m.total_time / budget + 10.0 * over**2
    loss = w[0] * peak + w[1] * jnp.where(jnp.isfinite(width), width, 0.0) + w[2] * time
    return jnp.where(m.feasible, loss, jnp.nan)


def _value_and_grad(z, prim, opts, n_steps, aux):
    """Loss and its gradient by S forward-mode tangents."""
    basis = jnp.eye(z.shape[0], dtype=z.dtype)
    vals, tans = jax.vmap(
        lambda v: jax.jvp(lambda zz: _loss(zz, prim, opts, n_steps, aux), (z,), (v,))
    )(basis)
    return vals[0], tans


def _make_step(opts: PlanOptions, n_steps: int, lr: float):
    """One jitted, vmapped iteration of the loop (:mod:`ihm_jax.design.optimise`) for
    every primitive: the loss is NaN where the plan is infeasible, and such an iterate
    retreats halfway to the last feasible one."""

    def objective(z, _t, prim, aux):
        loss, g = _value_and_grad(z, prim, opts, n_steps, aux)
        ok = jnp.isfinite(loss) & jnp.all(jnp.isfinite(g))
        return loss, jnp.where(ok, loss, jnp.nan), jnp.where(ok, g, jnp.nan)

    tx = optimise.adam(lr, on_nonfinite="retreat")
    step = optimise.make_step(objective, tx, maximise_score=False)
    return tx, jax.jit(jax.vmap(step, in_axes=(0, None, 0, 0)))


_STEPS: dict = {}
_METRICS: dict = {}


def _exact_metrics(prims: Primitive, opts: PlanOptions, n_steps: int) -> PlanMetrics:
    key = (opts, n_steps)
    if key not in _METRICS:
        _METRICS[key] = jax.jit(jax.vmap(lambda p: plan_metrics(p, opts, n_steps)))
    return _METRICS[key](prims)


def tune(
    prims: Primitive,
    opts: PlanOptions,
    options: TuneOptions = TuneOptions(),
    progress: Callable[[int, np.ndarray], None] | None = None,
) -> TuneResult:
    """Tune the durations of a batch of primitives (a leading axis on every leaf).

    Args:
      prims: B primitives of one kind with S segments each.
      opts: their plan options (the solver path used for the gradients).
      options: objective and optimiser settings.
      progress: called as ``progress(iteration, losses (B,))`` every 10 iterations.
    """
    T0 = np.asarray(prims.durations, dtype=np.float64)
    if T0.ndim != 2 or not np.all(np.isfinite(T0) & (T0 > 0)):
        raise ValueError("prims.durations must be (B, S), finite and > 0")
    budget = T0.sum(axis=1)
    n_steps = design_steps(float(budget.max()), opts.dt)
    before = _exact_metrics(prims, opts, n_steps)
    if not np.all(np.asarray(before.feasible)):
        bad = np.flatnonzero(~np.asarray(before.feasible))
        raise ValueError(
            f"primitive {int(bad[0])} is infeasible before tuning "
            f"({int(np.asarray(before.n_failed)[bad[0]])} steps not OK); nothing to tune"
        )
    peak0 = np.asarray(before.peak_torque)
    width0 = np.nan_to_num(np.asarray(before.c_width), nan=0.0, posinf=0.0)
    B = T0.shape[0]
    if options.objective == "time":
        lim = options.torque_limit if options.torque_limit is not None else None
        limit = np.full(B, lim) if lim is not None else options.torque_limit_factor * peak0
    else:
        limit = np.full(B, np.inf)
    w = np.broadcast_to(_weights(options.objective), (B, 3))
    dtype = jnp.asarray(T0).dtype
    aux = tuple(
        jnp.asarray(a, dtype)
        for a in (w, budget, peak0, width0, limit, np.full(B, options.temperature))
    )
    key = (opts, n_steps, options.learning_rate)
    if key not in _STEPS:
        _STEPS[key] = _make_step(opts, n_steps, options.learning_rate)
    tx, step = _STEPS[key]
    z0 = jnp.log(jnp.asarray(T0))
    state = jax.vmap(lambda z: optimise.init_state(tx, z, worst=jnp.inf))(z0)
    history = []

    def record(it, rec):
        history.append(np.asarray(rec[1]))  # the loss, NaN where infeasible
        if progress and (it % 10 == 9 or it == options.iterations - 1):
            progress(it + 1, history[-1])

    state = optimise.run(step, state, options.iterations, prims, aux, on_iteration=record)
    hist = np.stack(history)
    best_z = state.best_params
    free = options.objective == "time"
    T = np.asarray(jnp.exp(best_z) if free else budget[:, None] * jax.nn.softmax(best_z, axis=1))
    tuned = params.replace(
        prims,
        {
            "durations": T,
            "scene.torque_limit": lambda lim: jnp.minimum(lim, jnp.asarray(limit)[:, None]),
        },
    )
    after = _exact_metrics(tuned, opts, n_steps)
    return TuneResult(
        durations=T,
        initial_durations=T0,
        before=PlanMetrics._make(np.asarray(a) for a in before),
        after=PlanMetrics._make(np.asarray(a) for a in after),
        objective_before=hist[0],
        objective_after=np.asarray(state.best_score),
        history=hist,
        rejected=np.asarray(state.rejected),
        torque_limit=limit,
        n_steps=n_steps,
    )
