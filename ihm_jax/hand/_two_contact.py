r"""Two support contacts in closed form: the support SOCP of :mod:`.support` for M = 2
with the out-of-plane load free (``out_of_plane="load"``).

Two point contacts at p₁, p₂ balance the wrench w = (f, τ) with world forces F₁, F₂:

.. math::

    F_1 + F_2 = -f,\qquad d \times F_1 = m := -\tau + p_2 \times f,\qquad d = p_1 - p_2 .

The moment about the line through the contacts, e·m (e = d/‖d‖), is one no pair of
point contacts can resist: the problem is infeasible unless e·m = 0. Then every balancing
pair is F₁(s) = F₁⁰ + s e, F₂(s) = F₂⁰ − s e (s the squeeze along the line), with
F₁⁰ = m × d / ‖d‖² ⊥ e and F₂⁰ = −f − F₁⁰. With γ = e·F₂⁰ and P₁, P₂ the squared parts
of F₁⁰, F₂⁰ normal to e,

.. math::

    \|F_1(s)\|^2 = P_1 + s^2,\qquad \|F_2(s)\|^2 = P_2 + (s - \gamma)^2,

two parabolas with one crossing. Their maximum, convex in s, is least at
s₀ = clip((P₂ − P₁ + γ²) / 2γ, [min(0, γ), max(0, γ)]). Each friction cone meets the line
in an interval of s (the roots of a quadratic), so the optimum under the cones is s₀
clipped to the intersection [s_lo, s_hi] of the two intervals; an empty one is
infeasible. Every case is decided with a margin (``tol``); borderline ones (an axis
moment or an interval gap near the tolerance, a line along a cone's surface,
coincident contacts, non-finite data) are left undecided for the SOCP solver.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

# A decision is left to the SOCP solver within this factor of the tolerance: an axis
# moment or an interval gap between tol·scale and MARGIN·tol·scale.
MARGIN = 100.0


class TwoContact(NamedTuple):
    """Closed-form outcome of one instance (see the module docstring)."""

    f_local: Array  # (2, 3) contact forces in their frames (zeros unless solved)
    solved: Array  # () bool: the optimum, re-checked
    infeasible: Array  # () bool: no balancing forces inside the cones (with margin)


class _Interval(NamedTuple):
    lo: Array  # () −inf for an open end; lo > hi: the line misses the cone
    hi: Array  # () +inf for an open end
    err: Array  # () bound on the round-off of a finite end
    best: Array  # () max over the line of the cone margin μ f_z − ‖f_t‖ (+inf: unbounded)
    ok: Array  # () bool: False for a line along the cone's surface (too close to call)


def _cone_interval(a: Array, b: Array, mu: Array, scale: Array, eps: float) -> _Interval:
    """Where a + s b (3,), in a contact frame (‖b‖ = 1), lies in the friction cone
    μ f_z ≥ ‖(f_x, f_y)‖; ``scale`` bounds the force, whose round-off sets ``err``.

    With f_z = α + sβ: μ² f_z² − ‖f_t‖² = A s² + 2B s + C ≥ 0 on the nappe f_z ≥ 0.
    A > 0: the line's direction is inside the cone; it is in the forward nappe on one
    side of a root. A < 0: between the roots, in one nappe or none, and the margin is
    at most μ f_z(s_c) − r √(1 − k²) (s_c the point nearest the axis, r its distance,
    k = μβ/‖b_t‖). A discriminant 0 within its round-off (a line through the apex, or
    tangent) gives the one point −B/A, where the roots would spread by √eps; ``err``
    is then linear in the round-off of a at the apex, √-like at a tangent.
    """
    al, be = a[2], b[2]
    at, bt = a[:2], b[:2]
    k2 = 1.0 + mu**2
    A = mu**2 * be**2 - jnp.sum(bt**2)
    B = mu**2 * al * be - jnp.dot(at, bt)
    C = mu**2 * al**2 - jnp.sum(at**2)
    disc = B * B - A * C
    # Round-off: of disc itself, and of a (from the data, about eps · scale per entry).
    na = jnp.sqrt(jnp.sum(a**2)) + scale
    da = 4 * eps * na
    band = 8 * eps * (B * B + jnp.abs(A * C)) + 2 * k2 * da * (jnp.abs(B) + jnp.abs(A) * na)
    safe = lambda x: jnp.where(x == 0, 1.0, x)  # noqa: E731
    pos = disc > 0  # the double where keeps the gradient finite at a tangent
    root = jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1.0)), 0.0)
    q = -(B + jnp.where(B >= 0, root, -root))  # the stable pair of roots q/A, C/q
    r1 = q / safe(A)
    r2 = jnp.where(q != 0, C / safe(q), r1)  # q = 0: a double root
    touch = jnp.abs(disc) <= band
    vertex = -B / safe(A)
    lo = jnp.where(touch, vertex, jnp.minimum(r1, r2))
    hi = jnp.where(touch, vertex, jnp.maximum(r1, r2))
    # Near the apex the cone is a cone: the point moves with the data, linearly. Near
    # a tangent elsewhere its curvature makes the ends move like √(round-off of disc).
    lin = 2 * k2 * da / jnp.abs(safe(A))
    apex = touch & (jnp.sqrt(jnp.sum((a + vertex * b) ** 2)) <= lin)
    err = jnp.where(
        apex, lin, lin + band / (jnp.sqrt(jnp.abs(disc)) + jnp.sqrt(band)) / jnp.abs(safe(A))
    )
    inf = jnp.asarray(jnp.inf, a.dtype)
    forward = al + be * 0.5 * (lo + hi) >= -da * k2  # at the apex: either nappe
    meets = (pos | touch) & forward
    cap = A > 0
    lo, hi = (
        jnp.where(cap, jnp.where(be > 0, hi, -inf), jnp.where(meets, lo, inf)),
        jnp.where(cap, jnp.where(be > 0, inf, lo), jnp.where(meets, hi, -inf)),
    )
    u2 = jnp.sum(bt**2)
    sc = -jnp.dot(at, bt) / safe(u2)
    r = jnp.sqrt(jnp.maximum(jnp.sum(at**2) - jnp.dot(at, bt) ** 2 / safe(u2), 0.0))
    kk = jnp.minimum(mu**2 * be**2 / safe(u2), 1.0)
    best = jnp.where(cap, inf, mu * (al + be * sc) - r * jnp.sqrt(1.0 - kk))
    ok = jnp.abs(A) > 1e3 * eps * k2  # ‖b‖ = 1: A is O(1) unless degenerate
    return _Interval(lo, hi, err, best, ok)


def two_contact(p: Array, Q: Array, mu: Array, wrench: Array, tol: float) -> TwoContact:
    """The support forces of two contacts in closed form (one instance; vmap for batches).

    Args:
      p: (2, 3) contact points from the COM; Q: (2, 3, 3) contact frames [t₁ t₂ n];
      mu: (2,) friction coefficients; wrench: (6,) external wrench (f, τ).
      tol: relative tolerance of the decisions (residuals against 1 + max |w|).

    Returns:
      :class:`TwoContact`; neither ``solved`` nor ``infeasible``: undecided.
    """
    dt = wrench.dtype
    eps = float(jnp.finfo(dt).eps)
    f, tau = wrench[:3], wrench[3:]
    scale = 1.0 + jnp.max(jnp.abs(wrench))
    d = p[0] - p[1]
    D2 = jnp.dot(d, d)
    span = jnp.sqrt(D2)
    lever = 1.0 + jnp.max(jnp.abs(p))
    sep_ok = span > 1e3 * eps * lever  # coincident contacts: rank < 5
    e = d / jnp.where(sep_ok, span, 1.0)
    m = -tau + jnp.cross(p[1], f)
    axis_moment = jnp.abs(jnp.dot(e, m))  # [N m]
    tol_m = tol * scale * lever
    F1 = jnp.cross(m, d) / jnp.where(sep_ok, D2, 1.0)
    F1 = F1 - jnp.dot(F1, e) * e  # ⊥ e exactly (round-off)
    F2 = -f - F1
    gamma = jnp.dot(e, F2)
    P1 = jnp.dot(F1, F1)
    F2n = F2 - gamma * e
    P2 = jnp.dot(F2n, F2n)
    cross = (P2 - P1 + gamma**2) / jnp.where(gamma == 0, 1.0, 2.0 * gamma)
    s0 = jnp.clip(cross, jnp.minimum(0.0, gamma), jnp.maximum(0.0, gamma))  # γ = 0: s₀ = 0
    # The friction intervals, in each contact's frame: F₁ = F₁⁰ + s e, F₂ = F₂⁰ − s e.
    force = jnp.sqrt(jnp.maximum(P1, P2)) + jnp.abs(gamma) + jnp.max(jnp.abs(wrench))
    I1 = _cone_interval(Q[0].T @ F1, Q[0].T @ e, mu[0], force, eps)
    I2 = _cone_interval(Q[1].T @ F2, -(Q[1].T @ e), mu[1], force, eps)
    lo, hi = jnp.maximum(I1.lo, I2.lo), jnp.minimum(I1.hi, I2.hi)
    tol_f = tol * scale
    s = jnp.clip(s0, lo, hi)
    fw = jnp.stack([F1 + s * e, F2 - s * e])
    f_loc = jnp.einsum("mji,mj->mi", Q, fw)  # Qᵢᵀ Fᵢ
    # Re-check on the data: the balance and both cones, at the tolerance; and the
    # round-off of the interval end that s sits on.
    res_f = jnp.max(jnp.abs(fw[0] + fw[1] + f))
    res_t = jnp.max(jnp.abs(jnp.cross(p[0], fw[0]) + jnp.cross(p[1], fw[1]) + tau))
    margin = mu * f_loc[:, 2] - jnp.sqrt(jnp.sum(f_loc[:, :2] ** 2, axis=1))
    on = lambda I: jnp.where((s == I.lo) | (s == I.hi), I.err, 0.0)  # noqa: E731
    finite = (
        jnp.all(jnp.isfinite(p))
        & jnp.all(jnp.isfinite(Q))
        & jnp.all(jnp.isfinite(mu))
        & jnp.all(jnp.isfinite(wrench))
    )
    clear = finite & sep_ok & I1.ok & I2.ok
    consistent = axis_moment <= tol_m
    solved = (
        clear
        & consistent
        & (lo <= hi)
        & (on(I1) + on(I2) <= tol_f)
        & (jnp.maximum(res_f, res_t) <= tol_f)
        & (jnp.min(margin) >= -tol_f)
        & jnp.all(jnp.isfinite(f_loc))
    )
    # Infeasible, with margin: a moment about the contact line; a line that misses a
    # cone by more than the margin; or two intervals apart by more than it.
    misses = lambda I, m: (I.lo > I.hi) & (I.best < -MARGIN * tol_f * (1.0 + m))  # noqa: E731
    apart = (I1.lo <= I1.hi) & (I2.lo <= I2.hi) & (lo - hi - I1.err - I2.err > MARGIN * tol_f)
    infeasible = clear & (
        (axis_moment > MARGIN * tol_m)
        | (consistent & (misses(I1, mu[0]) | misses(I2, mu[1]) | apart))
    )
    f_loc = jnp.where(solved, f_loc, jnp.zeros_like(f_loc))
    return TwoContact(f_loc, solved, infeasible & ~solved)
