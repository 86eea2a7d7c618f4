r"""Single-actuator fingers: which primitives a fixed transmission coefficient realises,
and the c and link lengths that realise the most.

A finger with one actuator and a fixed coupling produces :math:`T_1 = c\,T_2` at every
instant. Per step, the torques the mechanism admits form a segment
:math:`\tau(t) = \tau_0 + t\,d\tau,\ t\in[t_-, t_+]`
(:func:`ihm_jax.planner.torque_segments`), so the step is realisable with c iff the
line :math:`\{\lambda (c, 1)\}` meets that segment. Both signs of the actuator effort
λ are allowed. In the angle :math:`\psi = \arctan c \in (-\pi/2, \pi/2]` (c = ∞ is
ψ = π/2, T2 = 0) the segment covers an arc of directions, modulo π: from
:math:`\varphi_P = \operatorname{atan2}(P_1, P_2)` over the signed sweep
:math:`\Delta = \operatorname{atan2}(P_2 Q_1 - P_1 Q_2,\ P\cdot Q)` (the turn from
P to Q in that angle), P and Q the segment's ends. An infinite end is the direction
∓dτ, a limit the segment approaches but never reaches: that end of the arc is open.
The step's *margin* is the signed angular distance of ψ to the arc's nearest end:
positive inside, negative outside, in radians. A primitive's margin is the smallest
over its steps; it is realised iff that is ≥ 0.

Unlike a range ``[c_min, c_max]`` checked on the minimum-torque plan
(:mod:`ihm_jax.design.study`), this is exact: with T1 = c T2 imposed the step's
plan is the point where the line meets the segment (unique unless the segment lies on
the line or passes through τ = 0), and it exists iff the margin is ≥ 0 (> 0 at an
open end). The tests recount it with the planner's LP, c imposed as a range of
width 2e-6 (1 + |c|).

Design: maximise the mean smooth coverage :math:`\sigma(M_i/\tau)` (τ annealed) over
:math:`(z, \psi)` with :math:`L_k = L_k^{(0)} e^{z_k}` (:func:`scale_links`), by Adam
(optax, ``apply_if_finite``) on exact reverse-mode gradients (the segments are in
closed form, no LP iterations). The result is the best iterate by exact coverage, with
c then re-chosen on a grid of ψ for its lengths (the iterate's own c if that is
better).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..planner import PlanOptions, Primitive, TorqueSegments, torque_segments
from . import optimise
from .links import scale_links
from .metrics import design_steps, smooth_min

__all__ = [
    "ArcStatus",
    "FixedCDesign",
    "FixedCDesignResult",
    "StepArcs",
    "best_fixed_c",
    "coverage",
    "design_fixed_c",
    "exact_feasibility_map",
    "fixed_c_margins",
    "most_robust_maximum",
    "narrowest_exact_range",
    "psi_grid",
    "range_requirements",
    "step_arcs",
    "step_margins",
]

_HALF_PI = math.pi / 2
# How far past an open arc end [rad of ψ] a range must reach to realise it.
OPEN_END_RAD = 1e-9


def _wrap_half(a):
    """a modulo π, in (−π/2, π/2]."""
    return _HALF_PI - jnp.mod(_HALF_PI - a, math.pi)


class ArcStatus(enum.IntEnum):
    """What a step's arc says of c."""

    CONSTRAINS = 1  # a step of the motion: c must lie in its arc
    PADDING = 0  # a grid step past the motion: no constraint
    NO_C = -1  # a step that no c realises (unreachable, singular or infeasible)


class StepArcs(NamedTuple):
    """The c values each step admits, as arcs of ψ = arctan c modulo π."""

    start: jax.Array  # (n,) the arc's first direction, in (−π/2, π/2]
    width: jax.Array  # (n,) its extent in [0, π] (π: every c)
    status: jax.Array  # (n,) int32 ArcStatus
    open_start: jax.Array  # (n,) bool: the first direction is a limit (infinite end)


def step_arcs(seg: TorqueSegments) -> StepArcs:
    """Arcs of each step's admissible c (see the module doc); (n,) per field."""
    lo_fin, hi_fin = jnp.isfinite(seg.t_lower), jnp.isfinite(seg.t_upper)
    tl = jnp.where(lo_fin, seg.t_lower, 0.0)
    th = jnp.where(hi_fin, seg.t_upper, 0.0)
    P = jnp.where(lo_fin[:, None], seg.tau0 + tl[:, None] * seg.dtau, -seg.dtau)
    Q = jnp.where(hi_fin[:, None], seg.tau0 + th[:, None] * seg.dtau, seg.dtau)
    # τ = 0 admissible (the segment through the origin, or ending on it), or a whole
    # line (both ends infinite): every c. Zero or masked vectors go through the angles
    # as a dummy direction, so that no NaN reaches a gradient through ``where``.
    zero_end = (jnp.max(jnp.abs(P), 1) == 0) | (jnp.max(jnp.abs(Q), 1) == 0)
    usable = seg.feasible & ~zero_end & jnp.all(jnp.isfinite(P) & jnp.isfinite(Q), axis=1)
    dummy = jnp.array([0.0, 1.0], P.dtype)
    P = jnp.where(usable[:, None], P, dummy)
    Q = jnp.where(usable[:, None], Q, dummy)
    # Directions as atan2(T1, T2), so that tan = T1/T2 = c; the turn from P to Q in
    # that angle is atan2(P2 Q1 − P1 Q2, P · Q).
    cross = P[:, 1] * Q[:, 0] - P[:, 0] * Q[:, 1]
    sweep = jnp.arctan2(cross, P[:, 0] * Q[:, 0] + P[:, 1] * Q[:, 1])
    phi_p = jnp.arctan2(P[:, 0], P[:, 1])
    forward = sweep >= 0
    start = _wrap_half(jnp.where(forward, phi_p, phi_p + sweep))
    open_start = jnp.where(forward, ~lo_fin, ~hi_fin)
    width = jnp.abs(sweep)
    every = zero_end | (width >= math.pi * (1 - 1e-12)) | (~lo_fin & ~hi_fin)
    width = jnp.where(every, math.pi, width)
    status = jnp.where(
        seg.valid,
        jnp.where(seg.feasible, ArcStatus.CONSTRAINS, ArcStatus.NO_C),
        ArcStatus.PADDING,
    )
    return StepArcs(start, width, status.astype(jnp.int32), open_start & ~every)


def step_margins(seg: TorqueSegments, psi) -> jax.Array:
    """Signed angular margin (n,) [rad] of each step for c = tan ψ (see module doc).

    Steps outside the motion are +π/2 (they do not constrain); steps that are
    unreachable, singular or infeasible at every c are −π/2.
    """
    arcs = step_arcs(seg)
    delta = jnp.mod(psi - arcs.start, math.pi)
    inside = jnp.minimum(delta, arcs.width - delta)
    outside = -jnp.minimum(delta - arcs.width, math.pi - delta)
    m = jnp.where(delta <= arcs.width, inside, outside)
    m = jnp.where(arcs.width >= math.pi, _HALF_PI, m)
    return _by_status(arcs, m, _HALF_PI, -_HALF_PI)


def _step_upper_ends(arcs: StepArcs, alpha) -> jax.Array:
    """β_k(α) (n,): the smallest arctan c_max that lets step k meet [tan α, c_max]."""
    in_arc = (jnp.mod(alpha - arcs.start, math.pi) <= arcs.width) | (arcs.width >= math.pi)
    # An open start is never reached: the range must reach a hair beyond it.
    first = jnp.where(arcs.open_start, arcs.start + OPEN_END_RAD, arcs.start)
    b = jnp.where(in_arc, alpha, jnp.where(arcs.start > alpha, first, jnp.inf))
    # +inf (beyond ψ = π/2): no range with this lower end; −inf: no constraint.
    return _by_status(arcs, b, -jnp.inf, jnp.inf)


def _by_status(arcs: StepArcs, constrains, padding, no_c) -> jax.Array:
    """Per step: ``constrains`` where the arc constrains c, else the constant for padding
    steps or for steps no c realises."""
    return jnp.where(
        arcs.status == ArcStatus.CONSTRAINS,
        constrains,
        jnp.where(arcs.status == ArcStatus.PADDING, padding, no_c),
    )


def range_requirements(prims: Primitive, opts: PlanOptions, c_min: np.ndarray) -> np.ndarray:
    """For each primitive and each c_min, the smallest c_max of a realising range.

    A mechanism with range [a, b] realises a primitive iff every step admits some
    c ∈ [a, b] (both actuation signs, as ``actuation = "either"``): exact, the range
    imposed, not checked on the free plan. Per step that is the arc test of
    :func:`step_arcs`; the smallest b for a given a is the largest over the steps.

    Args:
      prims: a batch (leading axis), one kind.
      c_min: (A,) lower ends a.

    Returns:
      (B, A) smallest b: +inf where only b = +inf will do (a step's arc starts at
      ψ = π/2, c = ∞), NaN where no b will (a step admits no c ≥ a, or no torques at
      all). Where an arc's first direction is open (an infinite segment end), b is
      that direction plus ``OPEN_END_RAD`` in ψ.
    """
    n = _batch_steps(prims, opts)
    segs = _segments_jit(prims, opts, n)
    dt = segs.tau0.dtype
    psi = np.asarray(_requirements_jit(segs, jnp.arctan(jnp.asarray(c_min, dt))))
    out = np.tan(np.minimum(psi, _HALF_PI))
    return np.where(psi > _HALF_PI, np.nan, np.where(psi == _HALF_PI, np.inf, out))


def _requirements(segs: TorqueSegments, alphas) -> jax.Array:
    arcs = jax.vmap(step_arcs)(segs)  # (B, n) per field

    def one(alpha):
        need = jax.vmap(lambda a: _step_upper_ends(a, alpha))(arcs)  # (B, n)
        return jnp.maximum(alpha, jnp.max(need, axis=1))

    return jax.lax.map(one, alphas).T  # (B, A)


_requirements_jit = jax.jit(_requirements)


def exact_feasibility_map(need: np.ndarray, c_min: np.ndarray, c_max: np.ndarray) -> np.ndarray:
    """(A, M) fraction of a batch realised by [c_min_i, c_max_j] (NaN where a > b).

    ``need`` (B, A): :func:`range_requirements` at ``c_min``; batches of several
    kinds may be stacked along B.
    """
    frac = (need[:, :, None] <= c_max[None, None, :]).mean(axis=0)
    return np.where(c_min[:, None] <= c_max[None, :], frac, np.nan)


def narrowest_exact_range(
    need: np.ndarray, c_min: np.ndarray, target: float
) -> tuple[float, float] | None:
    """The narrowest [a, b] over the grid of lower ends ``c_min`` (A,) realising at least
    ``target`` of the batch; None if no finite range does. Exact in b, gridded in a."""
    B = need.shape[0]
    k = math.ceil(target * B - 1e-9)
    if not 1 <= k <= B:
        return None
    b = np.sort(np.where(np.isnan(need), np.inf, need), axis=0)[k - 1]  # k-th smallest per a
    b = np.maximum(b, c_min)  # tan(arctan a) may round below a
    width = np.where(np.isfinite(b), b - c_min, np.inf)
    j = int(np.argmin(width))
    return None if not np.isfinite(width[j]) else (float(c_min[j]), float(b[j]))


def _segments(prims: Primitive, opts: PlanOptions, n_steps: int) -> TorqueSegments:
    fixed = dataclasses.replace(opts, n_steps=int(n_steps))  # the padded grid, static
    return jax.vmap(lambda p: torque_segments(p, fixed))(prims)


def _primitive_margins(segs: TorqueSegments, psi, temperature: float | None) -> jax.Array:
    m = jax.vmap(lambda s: step_margins(s, psi))(segs)  # (B, n)
    if temperature is None:
        return jnp.min(m, axis=1)
    return smooth_min(m, segs.valid, temperature)


def fixed_c_margins(prims: Primitive, opts: PlanOptions, c: float) -> np.ndarray:
    """Margin (B,) [rad] of each primitive of a batch for a fixed c: realised iff ≥ 0."""
    n = _batch_steps(prims, opts)
    segs = _segments_jit(prims, opts, n)
    return np.asarray(_margins_jit(segs, jnp.arctan(jnp.asarray(c, segs.tau0.dtype))))


def best_fixed_c(
    prims: Primitive, opts: PlanOptions, grid: int = 1024
) -> tuple[float, float, np.ndarray]:
    """The fixed c realising the most primitives, on a grid of ψ = arctan c.

    The grid is uniform in ψ over (−π/2, π/2], so it covers c = ±∞ and is finest near
    c = 0; its resolution is π / grid in ψ. Among the best grid points the middle one
    of the widest run is returned (the most robust choice).

    Returns:
      (c, coverage at c, coverage (grid,) over the grid of ψ).
    """
    n = _batch_steps(prims, opts)
    segs = _segments_jit(prims, opts, n)
    psis = psi_grid(grid)
    cov = np.asarray(_grid_coverage_jit(segs, jnp.asarray(psis, segs.tau0.dtype)))
    mid = most_robust_maximum(cov)
    return float(np.tan(psis[mid])), float(cov[mid]), cov


def psi_grid(n: int) -> np.ndarray:
    """(n,) ψ = arctan c uniform over (−π/2, π/2]: the grid of :func:`best_fixed_c`."""
    return -_HALF_PI + math.pi * (np.arange(n) + 1) / n


def most_robust_maximum(curve: np.ndarray) -> int:
    """Index in the middle of the widest run of maxima of a 1-D curve."""
    on = np.concatenate([[False], curve == curve.max(), [False]])
    starts = np.flatnonzero(~on[:-1] & on[1:])
    ends = np.flatnonzero(on[:-1] & ~on[1:])
    k = int(np.argmax(ends - starts))
    return int((starts[k] + ends[k] - 1) // 2)


def _check_actuation(opts: PlanOptions) -> None:
    if opts.actuation != "either":
        raise ValueError(
            "the transmission analysis allows both signs of the actuator effort; it needs "
            f"PlanOptions(actuation='either'), got {opts.actuation!r}"
        )


def _batch_steps(prims: Primitive, opts: PlanOptions) -> int:
    _check_actuation(opts)
    T = np.asarray(prims.durations)
    if T.ndim != 2:
        raise ValueError("prims must have a leading batch axis (durations of shape (B, S))")
    return design_steps(float(T.sum(axis=1).max()), opts.dt)


_segments_jit = jax.jit(_segments, static_argnames=("opts", "n_steps"))
_margins_jit = jax.jit(lambda segs, psi: _primitive_margins(segs, psi, None))
_grid_coverage_jit = jax.jit(
    lambda segs, psis: jax.lax.map(
        lambda psi: jnp.mean((_primitive_margins(segs, psi, None) >= 0).astype(psis.dtype)),
        psis,
    )
)


def coverage(
    prims: Primitive, opts: PlanOptions, n_steps: int, theta: jax.Array, temperature
) -> tuple[jax.Array, jax.Array]:
    """(smooth, exact) coverage of a batch at θ = (z1, z2, ψ): links e^z, c = tan ψ.

    Smooth: mean σ(M_i/τ), with the min over steps smoothed at τ / (10 log n) so that
    its bias (≤ τ' log n below the min) stays a tenth of τ. Exact: mean [M_i ≥ 0].
    """
    segs = _segments(scale_links(prims, theta[:2]), opts, n_steps)
    step_tau = 0.1 * temperature / math.log(n_steps)
    soft = jax.nn.sigmoid(_primitive_margins(segs, theta[2], step_tau) / temperature)
    hard = _primitive_margins(jax.lax.stop_gradient(segs), theta[2], None) >= 0
    return jnp.mean(soft), jnp.mean(hard.astype(soft.dtype))


@dataclasses.dataclass(frozen=True)
class FixedCDesign:
    """Settings of :func:`design_fixed_c` (validated on construction).

    Attributes:
      iterations: Adam iterations.
      learning_rate: Adam step on (z, ψ).
      temperature: (start, end) of the smooth coverage σ(M/τ) [rad], annealed
        geometrically over the iterations: a wide start gives primitives far from
        realised a gradient, a narrow end makes the smooth count the exact one.
      max_scale: |z| ≤ log(max_scale): lengths stay within [L0 / s, s L0].
      grid: ψ grid of the exact choice of c (before and after).
      design_lengths: optimise the link lengths (False: c only, the thesis finger).
    """

    iterations: int = 60
    learning_rate: float = 0.03
    temperature: tuple[float, float] = (0.2, 0.02)
    max_scale: float = 1.6
    grid: int = 1024
    design_lengths: bool = True

    def __post_init__(self):
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be an integer ≥ 1, got {self.iterations!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        t0, t1 = self.temperature
        if not (t0 > 0 and t1 > 0):
            raise ValueError(f"temperature must be two values > 0, got {self.temperature!r}")
        if not self.max_scale > 1:
            raise ValueError(f"max_scale must be > 1, got {self.max_scale!r}")
        if not (isinstance(self.grid, int) and self.grid >= 8):
            raise ValueError(f"grid must be an integer ≥ 8, got {self.grid!r}")


class FixedCDesignResult(NamedTuple):
    c_before: float  # best fixed c for the original finger (grid)
    coverage_before: float  # its exact coverage
    c: float  # best fixed c for the designed finger (grid)
    coverage: float  # its exact coverage
    scale: np.ndarray  # (2,) L / L0 of the design
    lengths: np.ndarray  # (2,) L1, L2 [m] (of the first primitive's finger)
    history: np.ndarray  # (iterations, 5): smooth, exact coverage, c, scale1, scale2


def design_fixed_c(
    prims: Primitive,
    opts: PlanOptions,
    design: FixedCDesign = FixedCDesign(),
    progress: Callable[[int, float, float, float], None] | None = None,
) -> FixedCDesignResult:
    """A fixed c, and optionally link lengths, realising the most of a library.

    Args:
      prims: a library of one kind (a leading axis on every leaf), one finger.
      opts: their plan options.
      design: optimiser settings.
      progress: called as ``progress(iteration, smooth, exact, c)`` every 10 iterations.
    """
    n = _batch_steps(prims, opts)
    c0, cov0, _ = best_fixed_c(prims, opts, design.grid)
    bound = float(np.log(design.max_scale))
    t0, t1 = design.temperature
    # The temperature is annealed geometrically from t0 to t1 over the run.
    taus = optax.exponential_decay(t0, max(design.iterations - 1, 1), t1 / t0)
    value_and_grad = jax.value_and_grad(
        lambda theta, tau: coverage(prims, opts, n, theta, tau), has_aux=True
    )

    def objective(theta, tau):
        (soft, hard), g = value_and_grad(theta, tau)
        return soft, hard, g

    def project(theta):  # log-scales within ±bound; ψ on its circle of length π
        theta = theta.at[:2].set(jnp.clip(theta[:2], -bound, bound))
        return theta.at[2].set(_wrap_half(theta[2]))

    mask = jnp.array([1.0, 1.0, 1.0]) if design.design_lengths else jnp.array([0.0, 0.0, 1.0])
    tx = optimise.adam(design.learning_rate, maximise=True, mask=mask)  # ascend the coverage
    step = jax.jit(optimise.make_step(objective, tx, project=project))
    history = []

    def record(it, rec):
        soft, hard, theta = float(rec[0]), float(rec[1]), np.asarray(rec[2])
        c_it = math.tan(float(theta[2]))
        history.append([soft, hard, c_it, *np.exp(theta[:2])])
        if progress and (it % 10 == 0 or it == design.iterations - 1):
            progress(it, soft, hard, c_it)

    theta0 = jnp.array([0.0, 0.0, math.atan(c0)])
    state = optimise.init_state(tx, theta0, worst=-1.0)
    state = optimise.run(step, state, design.iterations, schedule=taus, on_iteration=record)
    best_theta, best_hard = state.best_params, float(state.best_score)
    scaled = scale_links(prims, best_theta[:2])
    c1, cov1, _ = best_fixed_c(scaled, opts, design.grid)
    c_it = math.tan(float(best_theta[2]))
    if best_hard > cov1:  # the iterate's own c is off the grid and better
        c1, cov1 = c_it, float(np.mean(fixed_c_margins(scaled, opts, c_it) >= 0))
    f = jax.tree.map(lambda a: a[0], prims.scene.finger)
    scale = np.exp(np.asarray(best_theta[:2]))
    lengths = np.array([float(f.l1), float(f.l2)]) * scale
    return FixedCDesignResult(c0, cov0, c1, cov1, scale, lengths, np.asarray(history))
