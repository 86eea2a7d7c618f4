r"""Multi-segment SVAJ polynomials: position, velocity, acceleration, jerk (thesis §2.2.2).

A path of ``S`` segments passes through ``S + 1`` waypoints :math:`s_0, \dots, s_S`
with durations :math:`T_0, \dots, T_{S-1}`. Segment ``k`` starts at
:math:`t_k = \sum_{i<k} T_i` and is a polynomial in the normalised time
:math:`u = (t - t_k) / T_k \in [0, 1]`:

.. math::

    s(u) = \sum_{i=0}^{n} C_i u^i, \qquad
    v = \frac{1}{T_k}\frac{ds}{du}, \quad a = \frac{1}{T_k^2}\frac{d^2 s}{du^2}, \quad
    j = \frac{1}{T_k^3}\frac{d^3 s}{du^3}.

Order 5 (the thesis's 3-4-5 polynomial, Eqs 2.14–2.22) fixes position, velocity and
acceleration at both ends; order 7 (the 4-5-6-7 polynomial) fixes jerk too (Eq 2.13).
Written in ``u`` the boundary-condition matrix of Eq 2.19 becomes a constant
:math:`B` (``x_i = 0``, ``x_f = 1``), inverted once in numpy; the physical boundary
conditions are scaled by powers of the duration,

.. math::

    b = [\,s_i,\; T v_i,\; T^2 a_i,\; (T^3 j_i),\; s_f,\; T v_f,\; T^2 a_f,\; (T^3 j_f)\,],
    \qquad C = B^{-1} b,

so the coefficients are smooth (polynomial) functions of waypoints, boundary
derivatives and durations, and differentiate and vmap cleanly. The thesis's Eq 2.19
uses the raw time ``x``; with ``x_i = 0`` and ``x_f = T`` the two are the same
polynomial, but the normalised form is well conditioned for any ``T``.

Boundary velocities/accelerations/jerks are given per waypoint, shared by the two
segments that meet there, so the path is C² (order 5) or C³ (order 7). Unspecified
ones are zero: rest-to-rest segments, for which order 5 gives the closed form
:math:`s = s_0 + (s_1 - s_0)(10u^3 - 15u^4 + 6u^5)`.

Each path is scalar (each motion primitive has one degree of freedom); vector paths
or batches of paths are ``jax.vmap`` of these functions. Validation
(:func:`validate_svaj`) is Python-level and runs only in :meth:`SVAJ.from_waypoints`,
never inside ``jit``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "GRID_EPS",
    "SVAJ",
    "SVAJSample",
    "TimeGrid",
    "boundary_matrix",
    "grid_size",
    "padded_steps",
    "sample_svaj",
    "svaj_coefficients",
    "time_grid",
    "validate_svaj",
    "whole_steps",
]

_ORDERS = (5, 7)


def boundary_matrix(order: int) -> np.ndarray:
    r"""The normalised boundary-condition matrix :math:`B` (Eq 2.19 with u ∈ [0, 1]).

    Rows are the derivatives ``d = 0 … m-1`` of the monomials :math:`u^i` at
    ``u = 0``, then the same at ``u = 1``, where ``m = (order + 1) / 2``:
    :math:`B_{d,i} = \frac{i!}{(i-d)!} u^{i-d}` (zero for ``i < d``).

    Args:
      order: polynomial degree, 5 (s, v, a at both ends) or 7 (s, v, a, j).

    Returns:
      ``(order + 1, order + 1)`` float64 numpy array.
    """
    if order not in _ORDERS:
        raise ValueError(f"order must be 5 or 7, got {order!r}")
    n = order + 1
    m = n // 2
    b = np.zeros((n, n))
    for d in range(m):
        b[d, d] = math.factorial(d)  # u = 0: only the i == d term survives
        for i in range(d, n):
            b[m + d, i] = math.factorial(i) // math.factorial(i - d)  # u = 1
    return b


# Eq 2.22, c = A⁻¹ b, with the constant inverse of the normalised matrix.
_BOUNDARY_INVERSE = {k: np.linalg.inv(boundary_matrix(k)) for k in _ORDERS}


class SVAJSample(NamedTuple):
    """Position, velocity, acceleration and jerk at the sampled times (each ``t.shape``)."""

    s: Array
    v: Array
    a: Array
    j: Array


class TimeGrid(NamedTuple):
    """A fixed-length time grid: ``times (N,)`` clamped to the end, ``valid (N,)`` bool."""

    times: Array
    valid: Array


def svaj_coefficients(
    waypoints: ArrayLike,
    durations: ArrayLike,
    velocities: ArrayLike | None = None,
    accelerations: ArrayLike | None = None,
    jerks: ArrayLike | None = None,
    order: int = 5,
) -> Array:
    r"""Polynomial coefficients of every segment (Eqs 2.19–2.22, normalised time).

    Pure JAX: differentiable and vmappable in all array arguments; ``order`` and which
    arguments are ``None`` are static. No validation (see :func:`validate_svaj`).

    Args:
      waypoints: ``(S+1,)`` positions :math:`s_0 … s_S`.
      durations: ``(S,)`` segment durations :math:`T_k > 0`.
      velocities: ``(S+1,)`` velocity at each waypoint, or ``None`` for zeros.
      accelerations: ``(S+1,)`` acceleration at each waypoint, or ``None`` for zeros.
      jerks: ``(S+1,)`` jerk at each waypoint (``order=7`` only), or ``None`` for zeros.
      order: 5 (quintic, 3-4-5) or 7 (septic, 4-5-6-7).

    Returns:
      ``(S, order+1)`` coefficients :math:`C_{k,i}` of :math:`s_k(u) = \sum_i C_{k,i} u^i`,
      in the units of the waypoints (not divided by powers of T).
    """
    if order not in _ORDERS:
        raise ValueError(f"order must be 5 or 7, got {order!r}")
    if order == 5 and jerks is not None:
        raise ValueError("jerk boundary conditions need order=7 (a 4-5-6-7 polynomial)")
    s = _as_float(waypoints)
    T = jnp.asarray(durations, dtype=s.dtype)

    def per_waypoint(x: ArrayLike | None) -> Array:
        return jnp.zeros_like(s) if x is None else jnp.asarray(x, dtype=s.dtype)

    derivs = [per_waypoint(velocities), per_waypoint(accelerations)]
    if order == 7:
        derivs.append(per_waypoint(jerks))
    # Boundary values in u: d^k s / du^k = T^k d^k s / dt^k.
    start = [s[:-1]] + [d[:-1] * T ** (k + 1) for k, d in enumerate(derivs)]
    end = [s[1:]] + [d[1:] * T ** (k + 1) for k, d in enumerate(derivs)]
    b = jnp.stack(start + end, axis=-1)  # (S, order+1), ordered as Eq 2.21
    b_inv = jnp.asarray(_BOUNDARY_INVERSE[order], dtype=b.dtype)
    return b @ b_inv.T


def _as_float(x: ArrayLike) -> Array:
    """``x`` as a JAX array, integers promoted to the default float dtype."""
    arr = jnp.asarray(x)
    return arr if jnp.issubdtype(arr.dtype, jnp.floating) else arr.astype(float)


def _horner(c: Array, u: Array) -> Array:
    """Σ_i c[..., i] u^i by Horner's rule (finite gradients at u = 0)."""
    out = c[..., -1]
    for i in range(c.shape[-1] - 2, -1, -1):
        out = out * u + c[..., i]
    return out


def _derivative(c: Array) -> Array:
    """Coefficients of d/du of Σ_i c_i u^i."""
    n = c.shape[-1]
    return c[..., 1:] * jnp.arange(1, n, dtype=c.dtype)


def sample_svaj(coeffs: ArrayLike, durations: ArrayLike, t: ArrayLike) -> SVAJSample:
    r"""Exact s, v, a, j of a multi-segment polynomial at arbitrary times.

    Times are clamped to ``[0, Σ T]``: before the start the path rests at its first
    position, after the end at its last (v = a = j = 0 there). Inside, segment ``k``
    with :math:`t_k \le t < t_{k+1}` is used (right-continuous at interior waypoints,
    which matters only for the jerk of order 5, discontinuous there); ``t = Σ T`` is the
    end of the last segment, with its end boundary values.

    Args:
      coeffs: ``(S, n+1)`` from :func:`svaj_coefficients`.
      durations: ``(S,)`` segment durations, the same used for ``coeffs``.
      t: times of any shape.

    Returns:
      :class:`SVAJSample` of arrays shaped like ``t``.
    """
    c = _as_float(coeffs)
    T = jnp.asarray(durations, dtype=c.dtype)
    t = jnp.asarray(t, dtype=c.dtype)
    ends = jnp.cumsum(T)
    starts = ends - T
    total = ends[-1]
    inside = (t >= 0) & (t <= total)
    tc = jnp.clip(t, 0.0, total)
    k = jnp.clip(jnp.searchsorted(starts, tc, side="right") - 1, 0, T.shape[0] - 1)
    Tk = T[k]
    u = (tc - starts[k]) / Tk
    ck = c[k]  # t.shape + (n+1,)
    c1 = _derivative(ck)
    c2 = _derivative(c1)
    c3 = _derivative(c2)
    s = _horner(ck, u)
    v = _horner(c1, u) / Tk
    a = _horner(c2, u) / Tk**2
    j = _horner(c3, u) / Tk**3
    zero = jnp.zeros_like(s)
    return SVAJSample(
        s=s,
        v=jnp.where(inside, v, zero),
        a=jnp.where(inside, a, zero),
        j=jnp.where(inside, j, zero),
    )


GRID_EPS = 1e-9
"""Slack of the grid rule: a duration within 1e-9 steps of a whole number of steps is
that whole number (0.7 / 0.01 = 69.999… is 70 steps)."""


def whole_steps(total_duration: ArrayLike, dt: float) -> np.ndarray:
    r"""The grid rule: the number of whole steps of ``dt`` in ``total_duration``,
    :math:`\lfloor T/dt + 10^{-9} \rfloor`, in float64 (NumPy level, any shape).

    Every consumer counts steps with it: the planner's grid (:func:`grid_size`), the
    padded batch grids (:func:`padded_steps`), and the closed loop's control periods
    (:func:`ihm_jax.sim.control.loop_counts`), so the C engine and MJX run the same
    counts for the same configuration whatever the simulation's precision.

    Returns:
      int64 array of ``total_duration``'s shape (``int(...)`` of a scalar).
    """
    total = np.asarray(total_duration, dtype=np.float64)
    step = float(dt)
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if not np.all(np.isfinite(total) & (total >= 0)):
        raise ValueError(f"total_duration must be finite and ≥ 0, got {total_duration!r}")
    return np.floor(total / step + GRID_EPS).astype(np.int64)


def grid_size(total_duration: float, dt: float) -> int:
    """Number of grid points ``k dt`` with ``0 ≤ k dt ≤ total_duration`` (Python level):
    :func:`whole_steps` + 1."""
    return int(whole_steps(float(total_duration), dt)) + 1


def padded_steps(max_total: float, dt: float, pad: int = 0, multiple: int = 1) -> int:
    """Static grid length for a batch whose longest motion lasts ``max_total``:
    :func:`grid_size` plus ``pad`` steps, rounded up to a multiple of ``multiple`` (so
    that nearby batches share one compiled shape)."""
    if pad < 0 or multiple < 1:
        raise ValueError(f"pad must be ≥ 0 and multiple ≥ 1, got {pad!r}, {multiple!r}")
    n = grid_size(max_total, dt) + int(pad)
    return -(-n // int(multiple)) * int(multiple)


def time_grid(total_duration: ArrayLike, dt: ArrayLike, n_steps: int | None = None) -> TimeGrid:
    r"""Uniform times :math:`t_k = k\,dt`, ``k = 0 … n_steps-1``, for padded batches.

    With ``n_steps`` given (static), the grid has that fixed length whatever the
    duration, so paths of different durations share one shape: times past the end are
    clamped to ``total_duration`` and marked ``valid = False``. This form is
    jit/vmap-safe in ``total_duration`` and ``dt``. With ``n_steps=None`` the length is
    :func:`grid_size` (needs concrete values; every point valid).

    Args:
      total_duration: scalar, the path's total duration.
      dt: scalar time step.
      n_steps: static grid length, or ``None``.

    Returns:
      :class:`TimeGrid` with ``times (n_steps,)`` and ``valid (n_steps,)``.
    """
    if n_steps is None:
        try:
            n_steps = grid_size(total_duration, dt)  # type: ignore[arg-type]
        except jax.errors.ConcretizationTypeError as err:
            raise ValueError(
                "time_grid needs a static n_steps when total_duration or dt is traced "
                "(under jit or vmap); compute it with grid_size() outside"
            ) from err
    if n_steps < 1:
        raise ValueError(f"n_steps must be ≥ 1, got {n_steps}")
    total = _as_float(total_duration)
    raw = jnp.arange(n_steps, dtype=total.dtype) * jnp.asarray(dt, dtype=total.dtype)
    valid = raw <= total + GRID_EPS * jnp.asarray(dt, dtype=total.dtype)  # whole_steps
    return TimeGrid(times=jnp.minimum(raw, total), valid=valid)


def _as_vector(name: str, x: ArrayLike, length: int) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] != length:
        raise ValueError(f"{name} must have shape ({length},), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{name} must be finite; {name}[{bad[0]}] = {float(arr[bad[0]])!r}")
    return arr


def validate_svaj(
    waypoints: ArrayLike,
    durations: ArrayLike,
    velocities: ArrayLike | None = None,
    accelerations: ArrayLike | None = None,
    jerks: ArrayLike | None = None,
    order: int = 5,
) -> None:
    """Check one path's inputs (Python level, concrete values); raise ``ValueError``.

    Checks: ``order`` is 5 or 7; jerks only with order 7; ``durations`` is ``(S,)``
    with S ≥ 1, finite and > 0; waypoints and given boundary derivatives are
    ``(S+1,)`` and finite. Messages name the argument, the index and the value.
    """
    if order not in _ORDERS:
        raise ValueError(f"order must be 5 or 7, got {order!r}")
    if order == 5 and jerks is not None:
        raise ValueError("jerk boundary conditions need order=7 (a 4-5-6-7 polynomial)")
    T = np.asarray(durations, dtype=np.float64)
    if T.ndim != 1 or T.shape[0] < 1:
        raise ValueError(f"durations must have shape (S,) with S ≥ 1, got shape {T.shape}")
    n_seg = T.shape[0]
    T = _as_vector("durations", T, n_seg)
    nonpos = np.flatnonzero(T <= 0)
    if nonpos.size:
        raise ValueError(f"durations must be > 0; durations[{nonpos[0]}] = {float(T[nonpos[0]])!r}")
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.shape != (n_seg + 1,):
        raise ValueError(
            f"waypoints must have shape ({n_seg + 1},) for {n_seg} durations, got shape {wp.shape}"
        )
    _as_vector("waypoints", wp, n_seg + 1)
    for name, x in (("velocities", velocities), ("accelerations", accelerations), ("jerks", jerks)):
        if x is not None:
            _as_vector(name, x, n_seg + 1)


@dataclasses.dataclass(frozen=True)
class SVAJ:
    """A validated multi-segment SVAJ path (a pytree of arrays).

    Attributes:
      coeffs: ``(S, order+1)`` normalised-time coefficients (:func:`svaj_coefficients`).
      durations: ``(S,)`` segment durations.
    """

    coeffs: Array
    durations: Array

    @classmethod
    def from_waypoints(
        cls,
        waypoints: ArrayLike,
        durations: ArrayLike,
        velocities: ArrayLike | None = None,
        accelerations: ArrayLike | None = None,
        jerks: ArrayLike | None = None,
        order: int = 5,
    ) -> SVAJ:
        """Validate (:func:`validate_svaj`) and build; see :func:`svaj_coefficients`."""
        validate_svaj(waypoints, durations, velocities, accelerations, jerks, order)
        coeffs = _coefficients_jit(waypoints, durations, velocities, accelerations, jerks, order)
        return cls(coeffs=coeffs, durations=jnp.asarray(durations, dtype=coeffs.dtype))

    @property
    def order(self) -> int:
        """Polynomial degree (5 or 7), from the static coefficient shape."""
        return self.coeffs.shape[-1] - 1

    @property
    def total_duration(self) -> Array:
        """Σ T, scalar."""
        return jnp.sum(self.durations)

    def __call__(self, t: ArrayLike) -> SVAJSample:
        """Sample at times ``t`` (any shape); see :func:`sample_svaj`."""
        return _sample_jit(self.coeffs, self.durations, t)


# Compiled once per shape for eager use of SVAJ; inside a caller's jit they inline.
_coefficients_jit = jax.jit(svaj_coefficients, static_argnames="order")
_sample_jit = jax.jit(sample_svaj)

jax.tree_util.register_dataclass(SVAJ, data_fields=["coeffs", "durations"], meta_fields=[])
