r"""solve_lp's exact path: LPs whose equality rows leave at most one free direction.

When A (p, n) has full row rank p ≥ n − 1 (the one-DoF mechanism LPs: n = 10, p = 9),
its solutions are the line (or point) :math:`x(t) = x_0 + t\,u`, with :math:`x_0` one
solution and u a unit null vector, both from one Householder QR of
:math:`(D_r A D_c)^\top` (rows, then columns, scaled to unit ∞-norm). Each
row of :math:`\hat G x \le \hat h` (G, then the finite bounds as −x ≤ −l and x ≤ u)
becomes :math:`a_k t \le r_k`, with :math:`a = \hat G u`, :math:`r = \hat h - \hat G x_0`,
so the feasible set is an interval and the LP

.. math::

    \min_t\; (c^\top u)\, t \quad\text{s.t.}\quad t_- \le t \le t_+

is decided by a ratio test, with no iterations: the optimum is at the end the cost
descends to, ``k`` the row that ends it, with multiplier
:math:`\lambda_k = -c^\top u / a_k \ge 0` (the others 0) and y from
:math:`A^\top y = -(c + \hat G^\top\lambda)` on range(Aᵀ), where the right-hand side
lies since its component along u is zero.

An empty interval or an unbounded descent is left to the IPM, which certifies it on
equilibrated data: a Farkas vector built here from the two ends is exact along the
line, but whether its residual matters depends on the scale of x, which only
equilibration estimates (on badly scaled data such a vector can pass a componentwise
test for a feasible LP).

The optimum is a candidate: ``_lp`` accepts it only if it passes the re-check an
interior-point result must, and runs the IPM on the rest.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from . import _linalg
from ._status import RUNNING, LPStatus


class LineCandidate(NamedTuple):
    """A proposed result in original units (the fields of ``_lp._Raw``)."""

    x: Array  # (n,)
    y: Array  # (p,)
    zhat: Array  # (M,) multipliers of [G; −I; I] (M = m + 2n)
    shat: Array  # (M,) slacks ĥ − Ĝx (SOLVED; 0 otherwise)
    status: Array  # () SOLVED, INVALID_INPUT, or RUNNING: left to the IPM


def applies(n: int, p: int) -> bool:
    """Whether full-rank equality rows of this static shape leave at most a line."""
    return p <= n <= p + 1


def rows(orig, v: Array, absolute: bool = False) -> Array:
    """Ĝ v (M,) for Ĝ = [G; −I; I] with the masked rows zero (``absolute``: |Ĝ| v)."""
    _c, _A, _b, G, _h, _l, _u, _g_on, has_lb, has_ub = orig
    sl = 1.0 if absolute else -1.0
    Gv = (jnp.abs(G) if absolute else G) @ v
    return jnp.concatenate([Gv, jnp.where(has_lb, sl * v, 0.0), jnp.where(has_ub, v, 0.0)])


def rows_t(orig, z: Array, absolute: bool = False) -> Array:
    """Ĝᵀ z (n,) for z (M,), z on masked rows ignored (``absolute``: |Ĝ|ᵀ z)."""
    _c, _A, _b, G, _h, _l, _u, g_on, has_lb, has_ub = orig
    m, n = G.shape
    sl = 1.0 if absolute else -1.0
    zg = jnp.where(g_on, z[:m], 0.0)
    return (
        (jnp.abs(G) if absolute else G).T @ zg
        + sl * jnp.where(has_lb, z[m : m + n], 0.0)
        + jnp.where(has_ub, z[m + n :], 0.0)
    )


def line_candidate(orig, valid: Array, feas: float, rank_tol: float, tiny: float) -> LineCandidate:
    """The ratio-test result of one LP (``orig``: ``_lp._orig_from_data``'s masked data)."""
    c, A, b, G, h, lbf, ubf, g_on, has_lb, has_ub = orig
    p, n = A.shape
    m = G.shape[0]
    dt = c.dtype
    eps = jnp.finfo(dt).eps
    # Rows of A scaled to unit ∞-norm, then its columns (Ã = D_r A D_c; x and y are
    # scaled back: with columns of very different sizes an unscaled QR loses accuracy
    # in x0 and the objective; docs/benchmarks.md), then Ãᵀ = Q_r T.
    amax = jnp.max(jnp.abs(A), axis=1) if n else jnp.zeros(p, dt)
    ra = 1.0 / jnp.where(amax > 0, amax, 1.0)
    As, bs = A * ra[:, None], b * ra
    cmax = jnp.max(jnp.abs(As), axis=0, initial=0.0)
    ca = 1.0 / jnp.where(cmax > 0, cmax, 1.0)
    As = As * ca
    Q, T = _linalg.householder_qr(As.T)
    diag = jnp.abs(jnp.diagonal(T))
    full = jnp.all(diag > rank_tol * jnp.sqrt(n)) & jnp.all(amax > 0)
    T = jnp.where(full, T, jnp.eye(p, dtype=dt))  # any nonsingular T where not full rank
    Qr = Q[:, :p]
    x0 = Qr @ _linalg.solve_lower(T.T, bs)
    x0 = ca * (x0 + Qr @ _linalg.solve_lower(T.T, bs - As @ x0))  # one refinement pass
    u = ca * Q[:, p] if n > p else jnp.zeros(n, dt)
    u = u / jnp.maximum(jnp.linalg.norm(u), tiny)  # a unit direction, as the tolerances ask

    # The rows along the line: a t ≤ r (masked rows: a = 0, r = 1).
    on_row = jnp.concatenate([g_on, has_lb, has_ub])
    hhat = jnp.concatenate([h, -lbf, ubf])
    a = rows(orig, u)
    r = jnp.where(on_row, hhat - rows(orig, x0), 1.0)
    gnorm = jnp.max(jnp.abs(G), axis=1) if n else jnp.zeros(m, dt)
    flat_tol = 64.0 * n * eps * jnp.concatenate([gnorm, jnp.ones(2 * n, dt)])
    pos, neg = a > flat_tol, a < -flat_tol
    ratio = r / jnp.where(pos | neg, a, 1.0)
    hi_all = jnp.where(pos, ratio, jnp.inf)
    lo_all = jnp.where(neg, ratio, -jnp.inf)
    # The ends and their rows (the first on a tie) by plain min/max reductions: XLA
    # vectorises those, not the (value, index) reduction of argmin.
    e = jnp.arange(a.shape[0])
    t_hi, t_lo = jnp.min(hi_all), jnp.max(lo_all)
    at_j = e == jnp.min(jnp.where(hi_all == t_hi, e, e.shape[0] - 1))
    at_k = e == jnp.min(jnp.where(lo_all == t_lo, e, e.shape[0] - 1))
    rnorm = jnp.max(jnp.abs(jnp.concatenate([hhat * on_row, b, jnp.zeros(1, dt)])))
    flat_ok = jnp.min(jnp.where(pos | neg, jnp.inf, r)) >= -feas * (1.0 + rnorm)
    # Ends apart by less than what the tolerance allows count as touching (a tie at a
    # vertex rounds either way); the re-check decides.
    a_jk = jnp.sum(jnp.where(at_j, jnp.abs(a), 0.0)) + jnp.sum(jnp.where(at_k, jnp.abs(a), 0.0))
    gap_tol = feas * (1.0 + rnorm) / jnp.maximum(a_jk, tiny)
    feasible = flat_ok & (t_lo <= t_hi + gap_tol)

    d = c @ u
    cnorm = jnp.max(jnp.abs(jnp.concatenate([c, jnp.zeros(1, dt)])))
    flat_cost = jnp.abs(d) <= 0.1 * feas * cnorm  # relative to the cost's own scale
    end = jnp.where(d < 0, t_hi, t_lo)  # the end the cost descends to
    bounded = jnp.isfinite(end)
    t = jnp.where(
        bounded,
        jnp.where(t_lo <= t_hi, end, 0.5 * (t_lo + t_hi)),
        jnp.clip(0.0, t_lo, jnp.maximum(t_lo, t_hi)),
    )
    binding = jnp.where(d < 0, at_j, at_k)
    lam = jnp.where(bounded & binding & on_row, -d / jnp.where(binding, a, 1.0), 0.0)
    # Aᵀy = −(c + Ĝᵀλ), whose right-hand side is on range(Aᵀ): its part along u is 0.
    y = ra * _linalg.solve_upper(T, Qr.T @ (ca * -(c + rows_t(orig, lam))))

    status = jnp.select(
        [~valid, full & feasible & (bounded | flat_cost)],
        [LPStatus.INVALID_INPUT, LPStatus.SOLVED],
        RUNNING,
    ).astype(jnp.int32)
    solved = status == LPStatus.SOLVED
    s_opt = jnp.where(on_row & (lam == 0), jnp.maximum(r - a * t, 0.0), 0.0)
    return LineCandidate(
        x=jnp.where(solved, x0 + t * u, 0.0),
        y=jnp.where(solved, y, 0.0),
        zhat=jnp.where(solved, lam, 0.0),
        shat=jnp.where(solved, s_opt, 0.0),
        status=status,
    )
