r"""Exact solution of an LP restricted to a line (no iterations).

When the equality constraints leave one degree of freedom, :math:`x(t) = x_0 + t\,d`,
an LP with a convex piecewise-linear objective in a few affine terms becomes

.. math::

    \min_t\; f(t) \quad\text{s.t.}\quad g_k t \le r_k, \qquad
    f(t) = \sum_i |\alpha_i + \beta_i t| \;\text{ or }\; \max_i |\alpha_i + \beta_i t|.

The feasible set is an interval :math:`[t_-, t_+]`; f is convex and piecewise linear,
so its minimum over the interval is at an endpoint or at a kink inside it. All
candidates are evaluated and the best kept: O(rows + terms²) flops, branch-free, so it
vectorises over any batch.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._status import LPStatus


class LineSolution(NamedTuple):
    t: Array  # () the minimiser
    objective: Array  # () f(t)
    t_lower: Array  # () interval ends
    t_upper: Array
    status: Array  # () LPStatus.SOLVED or PRIMAL_INFEASIBLE (NaN data: INVALID_INPUT)


def solve_line_lp(
    g: Array, r: Array, alpha: Array, beta: Array, kind: str = "sum", rtol: float = 1e-10
) -> LineSolution:
    """Minimise f(t) over {t : g t ≤ r}.

    Args:
      g, r: (m,) the constraints along the line (``r = +inf`` drops a row).
      alpha, beta: (k,) the affine terms of the objective.
      kind: ``"sum"`` (Σ|·|) or ``"max"`` (max|·|), static.
      rtol: relative feasibility slack on ``g t ≤ r`` (scaled by ``1 + |r|``).
    """
    dt = g.dtype
    scale = jnp.max(jnp.abs(g)) + jnp.asarray(1e-300 if dt == jnp.float64 else 1e-30, dt)
    finite_r = jnp.isfinite(r)
    r_f = jnp.where(finite_r, r, 0.0)
    slack = rtol * (1.0 + jnp.abs(r_f))
    tiny = 1e-14 * scale
    pos, neg = g > tiny, g < -tiny
    safe_g = jnp.where(pos | neg, g, 1.0)
    # Rows with r = ±inf: the same bound, with no gradient (∂(r/g)/∂g = inf there, and
    # inf · 0 would make every gradient of the solution NaN).
    bound = jnp.where(finite_r, (r_f + slack) / safe_g, jax.lax.stop_gradient(r / safe_g))
    t_hi = jnp.min(jnp.where(pos, bound, jnp.inf), initial=jnp.inf)
    t_lo = jnp.max(jnp.where(neg, bound, -jnp.inf), initial=-jnp.inf)
    flat_ok = jnp.all(jnp.where(pos | neg, True, r + slack >= 0))
    feasible = flat_ok & (t_lo <= t_hi)
    finite_data = (
        jnp.all(~jnp.isnan(g))
        & jnp.all(~jnp.isnan(r))
        & jnp.all(jnp.isfinite(alpha))
        & jnp.all(jnp.isfinite(beta))
    )

    def clip(t):
        return jnp.clip(t, t_lo, t_hi)

    bscale = jnp.max(jnp.abs(beta)) + jnp.asarray(1e-300 if dt == jnp.float64 else 1e-30, dt)
    nz = jnp.abs(beta) > 1e-14 * bscale
    kinks = [jnp.where(nz, -alpha / jnp.where(nz, beta, 1.0), 0.0)]
    if kind == "max":  # |αi + βi t| = |αj + βj t| crossings
        i, j = jnp.triu_indices(alpha.shape[0], 1)
        for sgn in (1.0, -1.0):
            den = beta[i] - sgn * beta[j]
            ok = jnp.abs(den) > 1e-14 * bscale
            kinks.append(jnp.where(ok, (sgn * alpha[j] - alpha[i]) / jnp.where(ok, den, 1.0), 0.0))
    ends = jnp.stack(
        [
            jnp.where(jnp.isfinite(t_lo), t_lo, clip(0.0)),
            jnp.where(jnp.isfinite(t_hi), t_hi, clip(0.0)),
            clip(0.0),
        ]
    )
    cand = clip(jnp.concatenate([ends, *kinks]))
    vals = jnp.abs(alpha[None, :] + beta[None, :] * cand[:, None])
    f = jnp.sum(vals, axis=1) if kind == "sum" else jnp.max(vals, axis=1)
    f = jnp.where(jnp.isfinite(f), f, jnp.inf)
    best = jnp.argmin(f)
    t = jnp.where(feasible, cand[best], 0.0)
    status = jnp.where(
        ~finite_data,
        LPStatus.INVALID_INPUT,
        jnp.where(feasible, LPStatus.SOLVED, LPStatus.PRIMAL_INFEASIBLE),
    )
    return LineSolution(
        t=t,
        objective=jnp.where(feasible, f[best], jnp.inf),
        t_lower=t_lo,
        t_upper=t_hi,
        status=status.astype(jnp.int32),
    )


class LineMaximin(NamedTuple):
    t: Array  # () the maximiser (0 where there is none)
    value: Array  # () min_i (r_i − g_i t) there
    bounded: Array  # () False when the value grows without bound (or the data are NaN)


def solve_line_maximin(g: Array, r: Array, t_lower: Array, t_upper: Array) -> LineMaximin:
    r"""Maximise the smallest slack :math:`m(t) = \min_i (r_i - g_i t)` over an interval.

    m is concave and piecewise linear, so its maximum over :math:`[t_-, t_+]` is at a
    finite end or where two slacks of opposite slopes cross: every candidate is
    evaluated, O(k²) flops for k rows, branch-free. It is unbounded when the interval
    is open on a side along which every slack grows (all :math:`g_i < 0` with
    :math:`t_+ = \infty`, or all :math:`g_i > 0` with :math:`t_- = -\infty`).

    Rows with :math:`|g_i| \le 10^{-14} \max_j |g_j|` count as flat. NaN data give a
    NaN point and value (the planner's line LP flags such data INVALID_INPUT first).

    Args:
      g, r: (k,) the slack rows (k ≥ 1, finite).
      t_lower, t_upper: () the interval (ends may be ±inf; t_lower ≤ t_upper).
    """
    dt = g.dtype
    scale = jnp.max(jnp.abs(g)) + jnp.asarray(1e-300 if dt == jnp.float64 else 1e-30, dt)
    tiny = 1e-14 * scale
    unbounded = (jnp.isinf(t_upper) & jnp.all(g < -tiny)) | (jnp.isinf(t_lower) & jnp.all(g > tiny))
    i, j = jnp.triu_indices(g.shape[0], 1)
    den = g[i] - g[j]
    ok = jnp.abs(den) > tiny
    cross = jnp.where(ok, (r[i] - r[j]) / jnp.where(ok, den, 1.0), jnp.nan)
    fallback = jnp.clip(0.0, t_lower, t_upper)
    ends = jnp.stack([t_lower, t_upper, fallback])
    cand = jnp.clip(jnp.concatenate([ends, cross]), t_lower, t_upper)
    cand = jnp.where(jnp.isfinite(cand), cand, fallback)
    vals = jnp.min(r[None, :] - g[None, :] * cand[:, None], axis=1)
    best = jnp.argmax(jnp.where(jnp.isnan(vals), -jnp.inf, vals))
    bad = jnp.any(jnp.isnan(g)) | jnp.any(jnp.isnan(r)) | jnp.isnan(t_lower) | jnp.isnan(t_upper)
    nan = jnp.asarray(jnp.nan, dt)
    return LineMaximin(
        t=jnp.where(bad, nan, jnp.where(unbounded, 0.0, cand[best])),
        value=jnp.where(bad, nan, jnp.where(unbounded, jnp.inf, vals[best])),
        bounded=~unbounded & ~bad,
    )
