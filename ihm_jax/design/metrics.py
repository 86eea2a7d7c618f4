r"""Differentiable plan metrics as functions of a :class:`~ihm_jax.planner.Primitive`.

A plan is sampled on the planner's grid :math:`t_k = k\,dt` (``trajectory.time_grid``),
which does not move when the durations change: a longer primitive has more valid
steps, a shorter one more padding. The metrics therefore run on a fixed padded grid
(``PlanOptions.n_steps``, static) and use the ``valid`` mask, so one compiled function
serves every duration that fits the grid. With at least one padding step, the first
padding sample sits exactly at :math:`t = T = \sum_k T_k` (times are clamped there).

Metrics (exact reductions over the valid steps whose status is OK):

- peak torque :math:`\max_k \max_i |T_i(t_k)|` [N m];
- RMS torque :math:`\sqrt{\tfrac{1}{T}\int_0^T \tfrac12 (T_1^2 + T_2^2)\,dt}`, trapezoids on
  the grid plus the partial last interval :math:`[t_m, T]` closed by the sample at
  :math:`T`; this stays continuous when a grid point enters or leaves :math:`[0, T]`;
- c range :math:`[\min_k c_k, \max_k c_k]` of :math:`c = T_1/T_2` where it is defined;
- smallest friction margin :math:`\min_k \min(\text{finger}, \text{ground margin})` [N]
  (the plan's margins: :math:`\mu N - |F_t|`; for sliding the ground entry is N);
- total time :math:`T`.

Derivatives go through the planner's LP solutions: on the exact path the solution
is the selected candidate (interval end or kink) of the line LP, whose gradient is the
derivative of the LP solution wherever the optimal vertex does not change. Every
metric above is piecewise smooth; its gradient is exact almost everywhere.

Smoothing (for optimisation only; reporting always uses the exact reductions): with a
temperature :math:`\tau > 0` in the units of the reduced quantity,

.. math::

    \operatorname{smax}_\tau(x) = \tau \log \sum_{k\,\text{valid}} e^{x_k/\tau},
    \qquad \max_k x_k \le \operatorname{smax}_\tau(x) \le \max_k x_k + \tau \log n,

and :math:`\operatorname{smin}_\tau(x) = -\operatorname{smax}_\tau(-x)`. The peak torque
(over steps and both joints), the c range ends and the friction margin use these when
``temperature`` is given. The LP solutions themselves are not smoothed.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..planner import Plan, PlanOptions, Primitive, StepStatus, plan
from ..trajectory import padded_steps

__all__ = [
    "PlanMetrics",
    "Temperatures",
    "design_steps",
    "metrics_of_plan",
    "plan_metrics",
    "smooth_max",
    "smooth_min",
]


class PlanMetrics(NamedTuple):
    """Scalar metrics of one plan (batch axes lead when vmapped)."""

    peak_torque: Array  # () [N m]
    rms_torque: Array  # () [N m]
    c_min: Array  # () (+inf when c is nowhere defined)
    c_max: Array  # () (−inf when c is nowhere defined)
    c_width: Array  # () c_max − c_min
    friction_margin: Array  # () [N] min of the two below
    finger_margin: Array  # () [N]
    ground_margin: Array  # () [N]
    total_time: Array  # () [s]
    feasible: Array  # () bool: every valid step OK and the grid holds the whole motion
    n_failed: Array  # () int: valid steps whose status is not OK


class Temperatures(NamedTuple):
    """Temperatures of the smooth reductions, each in its quantity's units (None: exact)."""

    torque: float | Array | None = None  # [N m]
    c: float | Array | None = None  # [1]
    margin: float | Array | None = None  # [N]


def smooth_max(x: Array, mask: Array, temperature) -> Array:
    """τ log Σ_{mask} exp(x/τ) over the last axis (−inf when the mask is empty)."""
    xm = jnp.where(mask, x, -jnp.inf)
    top = jax.lax.stop_gradient(jnp.max(xm, axis=-1, keepdims=True))
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    z = jnp.where(mask, (x - top) / temperature, -jnp.inf)
    return top[..., 0] + temperature * jax.nn.logsumexp(z, axis=-1)


def smooth_min(x: Array, mask: Array, temperature) -> Array:
    """−smax_τ(−x): a lower bound of min within τ log n."""
    return -smooth_max(-x, mask, temperature)


def _max(x, mask, temperature):
    if temperature is None:
        return jnp.max(jnp.where(mask, x, -jnp.inf), axis=-1)
    return smooth_max(x, mask, temperature)


def _min(x, mask, temperature):
    if temperature is None:
        return jnp.min(jnp.where(mask, x, jnp.inf), axis=-1)
    return smooth_min(x, mask, temperature)


def design_steps(max_total: float, dt: float) -> int:
    """Static grid length holding a motion of ``max_total`` seconds plus one padding step
    (the RMS integral's end sample)."""
    return padded_steps(max_total, dt, pad=1)


def metrics_of_plan(
    p: Plan, total_time: Array, dt: float, temperatures: Temperatures | None = None
) -> PlanMetrics:
    """The metrics of one plan on a padded grid (see the module docstring).

    Args:
      p: a :class:`Plan` of one primitive, (n,) per field, with ≥ 1 padding step.
      total_time: () Σ durations.
      dt: the grid step.
      temperatures: smooth reductions (optimisation) or exact (all None).
    """
    temperatures = temperatures or Temperatures()
    ok = p.valid & (p.status == StepStatus.OK)
    n_failed = jnp.sum(p.valid & ~ok)
    has_pad = ~p.valid[-1]  # the grid holds the motion and its end sample
    tau = jnp.where(ok[:, None], p.tau, 0.0)
    abs_tau = jnp.abs(tau)
    both = jnp.concatenate([ok, ok])
    peak = _max(jnp.concatenate([abs_tau[:, 0], abs_tau[:, 1]]), both, temperatures.torque)
    # RMS: ∫ f dt over [0, T], f = (T1² + T2²)/2; the end sample is the first padding row.
    f = 0.5 * jnp.sum(jnp.where(ok[:, None] | ~p.valid[:, None], p.tau, 0.0) ** 2, axis=1)
    v = p.valid
    full = v[:-1] & v[1:]
    integral = jnp.sum(jnp.where(full, 0.5 * dt * (f[:-1] + f[1:]), 0.0))
    m = jnp.sum(v) - 1  # valid is a prefix of the grid
    f_end = f[jnp.minimum(m + 1, f.shape[0] - 1)]
    integral = integral + (total_time - p.t[m]) * 0.5 * (f[m] + f_end)
    rms = jnp.sqrt(jnp.maximum(integral, 0.0) / total_time)
    c_ok = ok & p.c_defined
    c = jnp.where(c_ok, p.c, 0.0)
    c_min = _min(c, c_ok, temperatures.c)
    c_max = _max(c, c_ok, temperatures.c)
    fing = _min(jnp.where(ok, p.finger_margin, 0.0), ok, temperatures.margin)
    grnd = _min(jnp.where(ok, p.ground_margin, 0.0), ok, temperatures.margin)
    both_m = jnp.concatenate([p.finger_margin, p.ground_margin])
    fm = _min(jnp.where(both, both_m, 0.0), both, temperatures.margin)
    return PlanMetrics(
        peak_torque=peak,
        rms_torque=rms,
        c_min=c_min,
        c_max=c_max,
        c_width=c_max - c_min,
        friction_margin=fm,
        finger_margin=fing,
        ground_margin=grnd,
        total_time=total_time,
        feasible=(n_failed == 0) & has_pad,
        n_failed=n_failed,
    )


def plan_metrics(
    prim: Primitive,
    opts: PlanOptions,
    n_steps: int,
    temperatures: Temperatures | None = None,
) -> PlanMetrics:
    """Plan one primitive on a fixed grid of ``n_steps`` (static) and reduce it.

    Differentiable in every array leaf of ``prim`` (durations, waypoints, the scene:
    link lengths and masses, μ, contact position, c range, limits); jit/vmap-safe.
    Build ``n_steps`` with :func:`design_steps` so that the grid holds the longest
    total duration the caller will try, plus one padding step.
    """
    o = dataclasses.replace(opts, n_steps=int(n_steps))
    p = plan(prim, o)
    return metrics_of_plan(p, jnp.sum(prim.durations), opts.dt, temperatures)
