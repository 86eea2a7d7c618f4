r"""Primal–dual interior-point solver for second-order cone programs (SOCPs).

One instance of the standard conic form (the ECOS/CVXOPT convention)

.. math::

    \min_x\; c^\top x \quad\text{s.t.}\quad A x = b,\quad h - G x = s \in \mathcal K,
    \qquad \mathcal K = \mathbb R_+^{l} \times Q^{q_1} \times \dots \times Q^{q_k},

with :math:`Q^d = \{(u_0, u_1) \in \mathbb R \times \mathbb R^{d-1} : u_0 \ge \|u_1\|\}`
(first entry the norm bound; the cone sizes are static), is solved on the homogeneous
self-dual embedding of :mod:`ihm_jax.opt._lp` (G, h for Ĝ, ĥ; s, z ∈ K; τ, κ ≥ 0):
τ > 0 gives the optimum (x, y, z)/τ, κ > 0 a certificate of primal (bᵀy + hᵀz < 0,
Aᵀy + Gᵀz = 0, z ∈ K) or dual (cᵀx < 0, Ax = 0, −Gx ∈ K) infeasibility. Each iteration
is a Mehrotra predictor–corrector step in the Nesterov–Todd scaling: per cone block a
symmetric W with :math:`W^{-1}s = Wz = \lambda` (for Qᵈ, :math:`W = \beta(2 v v^\top - J)`,
J = diag(1, −I), vᵀJv = 1) and the linearised complementarity
:math:`\lambda \circ (W^{-1}\Delta s + W\Delta z) = r` in the cone's Jordan algebra.
The Newton system :math:`[G^\top W^{-2} G,\ A^\top;\ A,\ 0]\,(\Delta x, \Delta y) = r`
is solved as in the LP's ``nullspace`` mode: one unrolled pivoted Householder QR
:math:`A^\top = Q R \Pi^\top` per problem fixes the range part of Δx, and the SPD block
:math:`Q_n^\top (G^\top W^{-2} G + \delta I) Q_n` on null(A) is inverted by unrolled
Gauss–Jordan, so each of the six solves per iteration is one matrix–vector product.
Redundant rows are handled by the numerical rank, inconsistent ones give an exact Farkas
certificate. Data are Ruiz-equilibrated (one scale per cone block, so the cones are
kept); a claimed optimum or certificate that fails the re-check on the original data is
NUMERICAL_ERROR (statuses: docs/solvers.md). Gradients (implicit differentiation of the
KKT conditions, custom VJP, the complementarity linearised in the final NT scaling) are
exact at a strictly complementary optimum, else those of the central path at the final
barrier parameter (e.g. at a cone apex), always finite, and zero where not SOLVED.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from .. import _devices
from . import _ipm, _linalg
from ._status import RUNNING, SOCPStatus
from ._validate import (
    LPInputError,
    check_options,
    concrete,
    first_bad,
    is_integer,
    iteration_cap,
    prepare,
)

CPU_CHUNK = 64  # SOCPs per vmapped chunk on CPU, sized for the cache (docs/benchmarks.md)


class SOCPInputError(LPInputError):
    """Invalid SOCP data, naming the offending array and index (or the cone sizes)."""


# ----------------------------------------------------------------------------
# Options and result


@dataclasses.dataclass(frozen=True)
class SOCPOptions:
    """Static solver settings. ``None`` tolerances are chosen from the dtype.

    Attributes:
      tol_feas: relative primal and dual residual tolerance (1e-9 float64, 1e-4 float32).
      tol_gap: relative duality-gap tolerance (same defaults).
      tol_infeas: relative tolerance of infeasibility certificates (1e-9 / 1e-6).
      refine: iterative-refinement passes per KKT solve, against the unreduced system
        (near the optimum one pass gains several digits in the residuals). The
        predictor's solve takes none: its direction only sets the centring and the
        second-order term (docs/benchmarks.md).
      ruiz_iters: Ruiz equilibration passes over [A; G].
      step_fraction: fraction of the step to the cone boundary that is taken.
    """

    tol_feas: float | None = None
    tol_gap: float | None = None
    tol_infeas: float | None = None
    refine: int = 1
    ruiz_iters: int = 8
    step_fraction: float = 0.99

    def resolved(self, dtype) -> _Tols:
        f64 = jnp.dtype(dtype) == jnp.float64
        return _Tols(
            feas=self.tol_feas if self.tol_feas is not None else (1e-9 if f64 else 1e-4),
            gap=self.tol_gap if self.tol_gap is not None else (1e-9 if f64 else 1e-4),
            infeas=self.tol_infeas if self.tol_infeas is not None else (1e-9 if f64 else 1e-6),
            static_reg=1e-10 if f64 else 1e-6,
            rank_tol=1e-10 if f64 else 1e-5,
            tiny=1e-150 if f64 else 1e-18,
            eps=float(jnp.finfo(dtype).eps),
        )


class _Tols(NamedTuple):
    feas: float
    gap: float
    infeas: float
    static_reg: float
    rank_tol: float
    tiny: float
    eps: float


class SOCPSolution(NamedTuple):
    """Result of :func:`solve_socp` (leading batch axes on every field).

    At an optimum ``c + A_eqᵀ y + Gᵀ z = 0``, ``s = h − G x ∈ K``, ``z ∈ K`` and
    ``sᵀz = 0`` (so ``∂objective/∂b_eq = −y`` and ``∂objective/∂h = −z``).

    For PRIMAL_INFEASIBLE, ``x = s = 0`` and (y, z) is a Farkas certificate scaled so that
    ``b_eqᵀy + hᵀz = −1`` (``A_eqᵀy + Gᵀz ≈ 0``, ``z ∈ K``); ``objective = +inf``. It is
    also the answer for an SOCP both primal and dual infeasible. DUAL_INFEASIBLE means
    feasible and unbounded below: ``x`` is a recession direction with ``cᵀx = −1``
    (``A_eq x ≈ 0``, ``−G x ∈ K``), a feasible point was found by a second phase on
    c = 0, the duals are 0 and ``objective = −inf``. For MAX_ITERATIONS and
    NUMERICAL_ERROR the last iterate is returned. For INVALID_INPUT everything is 0 and
    ``objective = nan``.
    """

    x: Array
    s: Array
    y: Array
    z: Array
    objective: Array
    status: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array
    gap: Array


# ----------------------------------------------------------------------------
# The cone K = R₊^l × Q^{q1} × … and its Jordan algebra


@dataclasses.dataclass(frozen=True)
class _Cone:
    """Static cone sizes. SOC blocks are grouped into runs of equal size."""

    l: int
    q: tuple[int, ...]

    @property
    def m(self) -> int:
        return self.l + sum(self.q)

    @property
    def degree(self) -> int:
        return self.l + len(self.q)

    @property
    def runs(self) -> tuple[tuple[int, int, int], ...]:
        """(start row, block size d, number of blocks k) of each run of equal sizes."""
        out, start, i = [], self.l, 0
        while i < len(self.q):
            d, k = self.q[i], 1
            while i + k < len(self.q) and self.q[i + k] == d:
                k += 1
            out.append((start, d, k))
            start += d * k
            i += k
        return tuple(out)


def _split(K: _Cone, u: Array):
    """u (m,) → (R₊ part (l,), [(k, d) per SOC run])."""
    return u[: K.l], [u[s0 : s0 + d * k].reshape(k, d) for s0, d, k in K.runs]


def _join(lin: Array, socs) -> Array:
    return jnp.concatenate([lin] + [b.reshape(-1) for b in socs])


def _safe_norm(v: Array, tiny: float) -> Array:
    """‖v‖ over the last axis with a finite gradient at 0 (the double where)."""
    sq = jnp.sum(v * v, axis=-1)
    ok = sq > tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _soc_det(B: Array, tiny: float) -> Array:
    """u₀² − ‖u₁‖² per block, as (u₀ − ‖u₁‖)(u₀ + ‖u₁‖), floored at ``tiny``."""
    n1 = _safe_norm(B[:, 1:], tiny)
    return jnp.maximum((B[:, 0] - n1) * (B[:, 0] + n1), tiny)


def _identity(K: _Cone, dt) -> Array:
    """e: ones on R₊, (1, 0, …, 0) per SOC block."""
    lin = jnp.ones(K.l, dt)
    socs = [jnp.zeros((k, d), dt).at[:, 0].set(1.0) for _, d, k in K.runs]
    return _join(lin, socs)


def _jordan_prod(K: _Cone, u: Array, v: Array) -> Array:
    """u ∘ v: elementwise on R₊; (uᵀv, u₀v₁ + v₀u₁) per SOC block."""
    ul, us = _split(K, u)
    vl, vs = _split(K, v)
    socs = [
        jnp.concatenate(
            [jnp.sum(a * b, axis=1, keepdims=True), a[:, :1] * b[:, 1:] + b[:, :1] * a[:, 1:]],
            axis=1,
        )
        for a, b in zip(us, vs)
    ]
    return _join(ul * vl, socs)


def _jordan_div(K: _Cone, lam: Array, v: Array, tiny: float) -> Array:
    """λ \\ v, the solution w of λ ∘ w = v (λ in the interior of K)."""
    ll, ls = _split(K, lam)
    vl, vs = _split(K, v)
    socs = []
    for a, b in zip(ls, vs):
        det = _soc_det(a, tiny)
        a0 = a[:, :1]
        w0 = (a0[:, 0] * b[:, 0] - jnp.sum(a[:, 1:] * b[:, 1:], axis=1)) / det
        w1 = (b[:, 1:] - a[:, 1:] * w0[:, None]) / a0
        socs.append(jnp.concatenate([w0[:, None], w1], axis=1))
    return _join(vl / ll, socs)


def _lam_min(K: _Cone, u: Array, tiny: float) -> Array:
    """Smallest 'eigenvalue' per block: u on R₊, u₀ − ‖u₁‖ on Qᵈ. Shape (degree,)."""
    ul, us = _split(K, u)
    return jnp.concatenate([ul] + [b[:, 0] - _safe_norm(b[:, 1:], tiny) for b in us])


def _cone_violation(K: _Cone, u: Array, tiny: float) -> Array:
    """max(0, −λ_min(u)) over the blocks (0 if u ∈ K)."""
    lm = _lam_min(K, u, tiny)
    return jnp.max(jnp.concatenate([-lm, jnp.zeros(1, u.dtype)])).clip(0.0)


def _max_step(K: _Cone, u: Array, du: Array, tiny: float) -> Array:
    """Largest α ≥ 0 with u + α du ∈ K (inf if unbounded), for u in the interior.

    On Qᵈ the Lorentz boost that maps ū = u/√(uᵀJu) to e gives ρ = B⁻¹du with
    ρ₀ = ūᵀJ du, ρ₁ = du₁ − (ρ₀ + du₀)/(ū₀ + 1) ū₁, and e + tρ ∈ Q ⟺ t(‖ρ₁‖ − ρ₀) ≤ 1.
    """
    ul, us = _split(K, u)
    dl, ds = _split(K, du)
    ratios = [jnp.where(dl < 0, -ul / jnp.where(dl < 0, dl, -1.0), jnp.inf)]
    for a, b in zip(us, ds):
        sq = jnp.sqrt(_soc_det(a, tiny))
        ab = a / sq[:, None]
        r0 = ab[:, 0] * b[:, 0] - jnp.sum(ab[:, 1:] * b[:, 1:], axis=1)
        r1 = b[:, 1:] - ((r0 + b[:, 0]) / (ab[:, 0] + 1.0))[:, None] * ab[:, 1:]
        t = _safe_norm(r1, tiny * tiny) - r0
        ratios.append(jnp.where(t > 0, sq / jnp.where(t > 0, t, 1.0), jnp.inf))
    return jnp.min(jnp.concatenate(ratios + [jnp.array([jnp.inf], u.dtype)]))


def _push_interior(K: _Cone, u: Array, t: _Tols) -> Array:
    """Floors against round-off: keep every block strictly inside its cone."""
    ul, us = _split(K, u)
    socs = []
    for b in us:
        n1 = _safe_norm(b[:, 1:], t.tiny)
        socs.append(b.at[:, 0].set(jnp.maximum(b[:, 0], n1 * (1 + 4 * t.eps) + t.tiny)))
    return _join(jnp.maximum(ul, t.tiny), socs)


class _NT(NamedTuple):
    """Nesterov–Todd scaling: W = diag(w) on R₊, β·B(w̄) on each Qᵈ block.

    B(u) = [[u₀, u₁ᵀ], [u₁, I + u₁u₁ᵀ/(1 + u₀)]] is the Lorentz boost with B(u)e = u
    (uᵀJu = 1); B(u)⁻¹ = B(Ju).
    """

    w: Array  # (l,) √(s/z)
    beta: list  # [(k,)] per run, (det s / det z)^{1/4}
    v: list  # [(k, d)] per run, the normalised NT point w̄, w̄ᵀJw̄ = 1


def _nt_scaling(K: _Cone, s: Array, z: Array, tiny: float) -> _NT:
    """W with W⁻¹s = Wz: w̄ = (s̄ + Jz̄)/(2γ), s̄ = s/√(sᵀJs), z̄ = z/√(zᵀJz),
    γ = √((1 + s̄ᵀz̄)/2)."""
    sl, ss = _split(K, s)
    zl, zs = _split(K, z)
    betas, vs = [], []
    for a, b in zip(ss, zs):
        da, db = _soc_det(a, tiny), _soc_det(b, tiny)
        sa, sb = jnp.sqrt(da), jnp.sqrt(db)
        abar = a / sa[:, None]
        bbar = b / sb[:, None]
        gamma = jnp.sqrt(jnp.maximum((1.0 + jnp.sum(abar * bbar, axis=1)) / 2.0, tiny))
        jb = bbar.at[:, 1:].multiply(-1.0)
        vs.append((abar + jb) / (2.0 * gamma[:, None]))
        betas.append(jnp.sqrt(sa / sb))
    return _NT(jnp.sqrt(sl / zl), betas, vs)


def _w_apply(K: _Cone, W: _NT, u: Array, inverse: bool = False) -> Array:
    """W u (or W⁻¹u = β⁻¹ B(Jw̄) u)."""
    ul, us = _split(K, u)
    socs = []
    for beta, v, b in zip(W.beta, W.v, us):
        v0 = v[:, 0]
        v1 = -v[:, 1:] if inverse else v[:, 1:]
        x0, x1 = b[:, 0], b[:, 1:]
        vx = jnp.sum(v1 * x1, axis=1)
        out0 = v0 * x0 + vx
        out1 = x0[:, None] * v1 + x1 + (vx / (1.0 + v0))[:, None] * v1
        out = jnp.concatenate([out0[:, None], out1], axis=1)
        socs.append(out / beta[:, None] if inverse else out * beta[:, None])
    return _join(ul / W.w if inverse else ul * W.w, socs)


def _w_apply_cols(K: _Cone, W: _NT, M: Array, inverse: bool = False) -> Array:
    """W M (or W⁻¹M) for M of shape (m, n)."""
    return jax.vmap(lambda u: _w_apply(K, W, u, inverse), in_axes=1, out_axes=1)(M)


def _winv2(K: _Cone, W: _NT, u: Array) -> Array:
    return _w_apply(K, W, _w_apply(K, W, u, True), True)


# ----------------------------------------------------------------------------
# Equality constraints: pivoted Householder QR, unrolled


# ----------------------------------------------------------------------------
# Scaled problem and KKT system


class _Problem(NamedTuple):
    """Scaled data of one instance (all arrays)."""

    c: Array  # (n,)  cs · E c
    A: Array  # (p, n) D_A A E
    b: Array  # (p,)
    G: Array  # (m, n) D_G G E
    h: Array  # (m,)
    dA: Array  # (p,) row scaling of A
    dG: Array  # (m,) row scaling of G (constant on each SOC block)
    E: Array  # (n,) column scaling
    cs: Array  # () cost scaling
    Q: Array  # (n, n) orthogonal, first columns span range(Aᵀ)
    Rr: Array  # (kk, p) w_r = Rr q2 solves A Q w_r = q2 on the pivot rows (Tᵀ⁻¹ Πᵀ)
    Ry: Array  # (p, kk) dy = Ry g solves Aᵀdy = Q g on the range rows (Π T⁻¹)
    null: Array  # (n,) 1.0 on null(A) directions of Q
    GQ: Array  # (m, n) G Q


class IPMState(NamedTuple):
    x: Array
    y: Array
    z: Array
    s: Array
    tau: Array
    kappa: Array
    iteration: Array
    status: Array
    phase: Array  # () int32 _ipm.Phase: the SOCP, or its feasibility problem after a ray
    ray: Array  # (n,) the recession ray found in phase 0 (zeros before)
    ray_s: Array  # (m,) its slacks −G ray


def _cost(P: _Problem, st: IPMState) -> _Problem:
    """``P`` with the cost of ``st``'s phase: c, or 0 on the feasibility problem."""
    return P._replace(c=jnp.where(st.phase == _ipm.Phase.FEASIBILITY, jnp.zeros_like(P.c), P.c))


def _restart(K: _Cone, st0: IPMState):
    """Phase 1 (:func:`_ipm.phase_one`, as the LP solver's) from ``st0``'s primal point
    with y = 0, z = e: the initial point of the feasibility problem."""
    start = st0._replace(y=jnp.zeros_like(st0.y), z=_identity(K, st0.z.dtype))
    return _ipm.phase_one(start, SOCPStatus.DUAL_INFEASIBLE)


def _ruiz(K: _Cone, A: Array, G: Array, iters: int):
    """Row scalings (dA, dG) and column scaling E so D [A; G] E has unit ∞-norms.

    G's row scaling is one number per SOC block (the block's largest row norm), so
    D_G K = K.
    """
    p, n = A.shape
    M = jnp.concatenate([A, G], axis=0)
    dr = jnp.ones(M.shape[0], M.dtype)
    dc = jnp.ones(n, M.dtype)

    def block_max(rg):
        lin, socs = _split(K, rg)
        return _join(
            lin, [jnp.broadcast_to(jnp.max(b, axis=1, keepdims=True), b.shape) for b in socs]
        )

    def one(_, carry):
        dr, dc = carry
        S = jnp.abs(M) * dr[:, None] * dc[None, :]
        rn = jnp.max(S, axis=1)
        cn = jnp.max(S, axis=0)
        rn = jnp.concatenate([rn[:p], block_max(rn[p:])])
        dr = dr / jnp.sqrt(jnp.where(rn > 0, rn, 1.0))
        dc = dc / jnp.sqrt(jnp.where(cn > 0, cn, 1.0))
        return dr, dc

    if M.shape[0] and n:
        dr, dc = lax.fori_loop(0, iters, one, (dr, dc), unroll=True)
    return dr[:p], dr[p:], dc


class _KKT(NamedTuple):
    Linv: Array  # L⁻¹, L the Cholesky factor of the masked null-space block
    Hw: Array  # Qᵀ(GᵀW⁻²G + δI)Q
    W: _NT


def _kkt_factor(K: _Cone, P: _Problem, W: _NT, t: _Tols) -> _KKT:
    n = P.c.shape[0]
    U = _w_apply_cols(K, W, P.GQ, inverse=True)
    Hw = U.T @ U + t.static_reg * jnp.eye(n, dtype=P.c.dtype)
    nm = P.null
    Hm = Hw * nm[:, None] * nm[None, :] + jnp.diag(1.0 - nm)
    L = _linalg.chol_factor(Hm, t.static_reg)
    return _KKT(_linalg.gauss_jordan_inverse(L, t.tiny), Hw, W)


def _reduced_solve(P: _Problem, F: _KKT, q1: Array, q2: Array):
    """[[GᵀW⁻²G + δI, Aᵀ], [A, ·]] (dx, dy) = (q1, q2) on the pivot rows of A."""
    n, kk = P.c.shape[0], P.Rr.shape[0]
    # Range part of w = Qᵀdx is fixed by A dx = q2: Tᵀ w_r = Πᵀ q2.
    wr = jnp.zeros(n, q1.dtype).at[:kk].set(P.Rr @ q2)
    vq = P.Q.T @ q1
    nm = P.null
    wn = F.Linv.T @ (F.Linv @ (nm * (vq - F.Hw @ wr)))
    w = wr + wn * nm
    dx = P.Q @ w
    # Aᵀdy = q1 − H dx with dy = Π u:  T u = Qᵀ(q1 − H dx) on the range rows.
    g = vq - F.Hw @ w
    dy = P.Ry @ g[:kk]
    return dx, dy


def _kkt_solve(K: _Cone, P: _Problem, F: _KKT, r1, r2, r3, refine: int):
    """Solve [[0, Aᵀ, Gᵀ], [A, 0, 0], [G, 0, −W²]] (dx, dy, dz) = (r1, r2, r3).

    Refinement is against this unreduced system: its residual involves W² (small where
    W⁻² is huge), so it is computed accurately where the reduced one is not.
    """

    def once(r1, r2, r3):
        q1 = r1 + P.G.T @ _winv2(K, F.W, r3)
        dx, dy = _reduced_solve(P, F, q1, r2)
        return dx, dy, _winv2(K, F.W, P.G @ dx - r3)

    dx, dy, dz = once(r1, r2, r3)
    for _ in range(refine):
        e1 = r1 - P.A.T @ dy - P.G.T @ dz
        e2 = r2 - P.A @ dx
        e3 = r3 - P.G @ dx + _w_apply(K, F.W, _w_apply(K, F.W, dz))
        cx, cy, cz = once(e1, e2, e3)
        dx, dy, dz = dx + cx, dy + cy, dz + cz
    return dx, dy, dz


# ----------------------------------------------------------------------------
# Residuals in the original units


class _Metrics(NamedTuple):
    pres: Array
    dres: Array
    gap: Array
    pinf: Array  # bool: primal infeasibility certificate holds
    dinf: Array  # bool: dual infeasibility certificate holds
    cert: Array  # how far the better certificate is from holding (≤ 1: holds)


class _Scales(NamedTuple):
    """The problem's own scales, in which every stopping measure is taken (as the LP
    solver's ``_Scales``): each equality row, each linear row of G and each SOC block
    of G (one number per block, so the cone is kept) and the cost at unit ∞-norm."""

    rA: Array  # (p,) ‖A_i‖∞
    rG: Array  # (m,) ‖G_i‖∞ on linear rows, the block's largest on SOC rows
    cn: Array  # () ‖c‖∞
    bn: Array  # () ‖(b_i/rA_i, h_i/rG_i)‖∞


def _scales(K: _Cone, orig) -> _Scales:
    """:class:`_Scales` of the original data (an all-zero row or cost keeps 1)."""
    oc, oA, ob, oG, oh = orig
    n, dt = oc.shape[0], oc.dtype

    rA = _ipm.norm_or_one(jnp.max(jnp.abs(oA), axis=1) if n else jnp.zeros(oA.shape[0], dt))
    rows = jnp.max(jnp.abs(oG), axis=1) if n else jnp.zeros(oG.shape[0], dt)
    lin, socs = _split(K, rows)
    blocks = [jnp.max(b, axis=1) for b in socs]
    rG = _ipm.norm_or_one(
        _join(lin, [jnp.broadcast_to(m[:, None], b.shape) for m, b in zip(blocks, socs)])
    )
    cn = _ipm.norm_or_one(jnp.max(jnp.abs(jnp.concatenate([oc, jnp.zeros(1, dt)]))))
    bn = jnp.max(jnp.abs(jnp.concatenate([ob / rA, oh / rG, jnp.zeros(1, dt)])))
    return _Scales(rA, rG, cn, bn)


def _metrics(P: _Problem, st: IPMState, t: _Tols, sc: _Scales) -> _Metrics:
    """Stopping measures of an iterate in the problem's own scales (:class:`_Scales`;
    the same measures as the LP solver's ``_metrics``), of its phase's problem."""
    P = _cost(P, st)
    x, y, z, s, tau = st.x, st.y, st.z, st.s, st.tau
    zero = jnp.zeros(1, x.dtype)
    tau_safe = jnp.maximum(tau, t.tiny)
    rp_eq = (P.A @ x - P.b * tau) / P.dA / sc.rA
    rp_in = (P.G @ x + s - P.h * tau) / P.dG / sc.rG
    rd = (P.c * tau + P.A.T @ y + P.G.T @ z) / P.E / P.cs
    pres = jnp.max(jnp.abs(jnp.concatenate([rp_eq, rp_in, zero]))) / (1 + sc.bn) / tau_safe
    dres = jnp.max(jnp.abs(jnp.concatenate([rd, zero]))) / (2 * sc.cn) / tau_safe
    pobj = (P.c @ x) / P.cs / tau_safe
    dobj = -(P.b @ y + P.h @ z) / P.cs / tau_safe
    gap = _ipm.relative_gap(pobj, dobj, sc.cn)
    # Certificates on the unnormalised iterate, in the problem's own scales.
    byhz = P.b @ y + P.h @ z
    aty = (P.A.T @ y + P.G.T @ z) / P.E
    aty_max = jnp.max(jnp.abs(jnp.concatenate([aty, zero])))
    pinf = (byhz < 0) & (aty_max <= -t.infeas * byhz)
    ctx = P.c @ x / P.cs / sc.cn
    ax = P.A @ x / P.dA / sc.rA
    gxs = (P.G @ x + s) / P.dG / sc.rG
    axs_max = jnp.max(jnp.abs(jnp.concatenate([ax, gxs, zero])))
    dinf = (ctx < 0) & (axs_max <= -t.infeas * ctx)
    cert = _ipm.certificate_distance(t, aty_max, byhz, axs_max, ctx)
    return _Metrics(pres, dres, gap, pinf, dinf, cert)


def _classify(mt: _Metrics, st: IPMState, t: _Tols) -> Array:
    solved = (mt.pres <= t.feas) & (mt.dres <= t.feas) & (mt.gap <= t.gap)
    finite = jnp.all(jnp.isfinite(jnp.concatenate([st.x, st.y, st.z, st.s]))) & jnp.isfinite(
        st.tau + st.kappa
    )
    return jnp.select(
        [~finite, solved, mt.pinf, mt.dinf],
        [
            SOCPStatus.NUMERICAL_ERROR,
            SOCPStatus.SOLVED,
            SOCPStatus.PRIMAL_INFEASIBLE,
            SOCPStatus.DUAL_INFEASIBLE,
        ],
        RUNNING,
    ).astype(jnp.int32)


# ----------------------------------------------------------------------------
# Iteration


def _initial_point(K: _Cone, P: _Problem, t: _Tols, refine: int) -> IPMState:
    """Least-norm s and z (W = I), shifted into the interior of K (CVXOPT/ECOS)."""
    n, p, m = P.c.shape[0], P.A.shape[0], P.h.shape[0]
    dt = P.c.dtype
    e = _identity(K, dt)
    W = _nt_scaling(K, e, e, t.tiny)
    F = _kkt_factor(K, P, W, t)
    one = lambda r1, r2, r3: _kkt_solve(K, P, F, r1, r2, r3, refine)  # noqa: E731
    x, _, sz = one(jnp.zeros(n, dt), P.b, P.h)
    _, y, z = one(-P.c, jnp.zeros(p, dt), jnp.zeros(m, dt))
    s = -sz

    def shift(v):
        lm = _lam_min(K, v, t.tiny)
        a = -jnp.min(lm) if lm.shape[0] else jnp.zeros((), dt)
        return jnp.where(a < 0, v, v + (1 + a) * e)

    return IPMState(
        x=x,
        y=y,
        z=shift(z),
        s=shift(s),
        tau=jnp.ones((), dt),
        kappa=jnp.ones((), dt),
        iteration=jnp.zeros((), jnp.int32),
        status=jnp.array(RUNNING, jnp.int32),
        phase=jnp.asarray(_ipm.Phase.PROBLEM, jnp.int32),
        ray=jnp.zeros(n, dt),
        ray_s=jnp.zeros(m, dt),
    )


def _ipm_step(K: _Cone, P: _Problem, st: IPMState, t: _Tols, opts: SOCPOptions):
    P = _cost(P, st)
    x, y, z, s, tau, kappa = st.x, st.y, st.z, st.s, st.tau, st.kappa
    dt = x.dtype
    mu = (s @ z + tau * kappa) / (K.degree + 1)
    r1 = P.A.T @ y + P.G.T @ z + P.c * tau
    r2 = -(P.A @ x) + P.b * tau
    r3 = s + P.G @ x - P.h * tau
    r4 = kappa + P.c @ x + P.b @ y + P.h @ z

    W = _nt_scaling(K, s, z, t.tiny)
    lam = _w_apply(K, W, z)
    F = _kkt_factor(K, P, W, t)
    solve = lambda a, b, c, refine=opts.refine: _kkt_solve(K, P, F, a, b, c, refine)  # noqa: E731
    e = _identity(K, dt)

    def direction(eta, d_s, rtk, u1, refine=opts.refine):
        """Newton direction for residual reduction η and complementarity λ∘(·) = d_s."""
        zeta = _jordan_div(K, lam, d_s, t.tiny)  # W⁻¹ds + W dz = ζ
        u2 = solve(-eta * r1, eta * r2, -eta * r3 - _w_apply(K, W, zeta), refine)
        cbh1 = P.c @ u1[0] + P.b @ u1[1] + P.h @ u1[2]
        cbh2 = P.c @ u2[0] + P.b @ u2[1] + P.h @ u2[2]
        den = cbh1 - kappa / tau
        den = jnp.where(jnp.abs(den) > t.tiny, den, -t.tiny)
        dtau = (-eta * r4 - rtk / tau - cbh2) / den
        dx, dy, dz = (a + dtau * b for a, b in zip(u2, u1))
        # From the linearised primal rows (exact, unlike W(ζ − W dz), whose round-off
        # grows like cond(W)² near the boundary).
        ds = -eta * r3 - P.G @ dx + P.h * dtau
        dkappa = (rtk - kappa * dtau) / tau
        return dx, dy, dz, ds, dtau, dkappa

    def step_length(dz, ds, dtau, dkappa):
        tk = jnp.minimum(
            jnp.where(dtau < 0, -tau / jnp.where(dtau < 0, dtau, -1.0), jnp.inf),
            jnp.where(dkappa < 0, -kappa / jnp.where(dkappa < 0, dkappa, -1.0), jnp.inf),
        )
        return jnp.minimum(
            jnp.minimum(_max_step(K, z, dz, t.tiny), _max_step(K, s, ds, t.tiny)), tk
        )

    u1 = solve(-P.c, P.b, P.h)
    # Predictor (affine scaling): η = 1, target complementarity 0; unrefined, as only
    # σ and the second-order term below depend on it.
    aff = direction(1.0, -_jordan_prod(K, lam, lam), -tau * kappa, u1, refine=0)
    a_aff = jnp.minimum(1.0, step_length(aff[2], aff[3], aff[4], aff[5]))
    sigma = jnp.clip((1.0 - a_aff) ** 3, 0.0, 1.0)
    # Corrector: centring σμe plus Mehrotra's second-order term (W⁻¹Δs_a)∘(WΔz_a).
    corr = _jordan_prod(K, _w_apply(K, W, aff[3], inverse=True), _w_apply(K, W, aff[2]))
    d_s = -_jordan_prod(K, lam, lam) - corr + sigma * mu * e
    rtk = -tau * kappa + sigma * mu - aff[4] * aff[5]
    dx, dy, dz, ds, dtau, dkappa = direction(1.0 - sigma, d_s, rtk, u1)
    alpha = jnp.minimum(1.0, opts.step_fraction * step_length(dz, ds, dtau, dkappa))

    new = st._replace(
        x=x + alpha * dx,
        y=y + alpha * dy,
        z=_push_interior(K, z + alpha * dz, t),
        s=_push_interior(K, s + alpha * ds, t),
        tau=jnp.maximum(tau + alpha * dtau, t.tiny),
        kappa=jnp.maximum(kappa + alpha * dkappa, t.tiny),
        iteration=st.iteration + 1,
    )
    return new, ~(alpha > 1e-10)


# ----------------------------------------------------------------------------
# One instance, end to end


class _Raw(NamedTuple):
    x: Array
    y: Array
    z: Array
    s: Array
    status: Array
    iterations: Array


def _orig_from_data(c, A, b, G, h):
    """Original data, zeroed where invalid (differentiable), and the validity flag."""
    valid = (
        jnp.all(jnp.isfinite(c))
        & jnp.all(jnp.isfinite(A))
        & jnp.all(jnp.isfinite(b))
        & jnp.all(jnp.isfinite(G))
        & jnp.all(jnp.isfinite(h))
    )
    z0 = lambda a: jnp.where(valid, a, jnp.zeros_like(a))  # noqa: E731
    return (z0(c), z0(A), z0(b), z0(G), z0(h)), valid


def _canonicalise(K: _Cone, c, A, b, G, h, opts: SOCPOptions):
    """Flag invalid data, equilibrate, factor the equality constraints."""
    n = c.shape[0]
    dt = c.dtype
    t = opts.resolved(dt)
    orig, valid = _orig_from_data(c, A, b, G, h)
    c, A, b, G, h = orig
    dA, dG, E = _ruiz(K, A, G, opts.ruiz_iters)
    As = A * dA[:, None] * E[None, :]
    Gs = G * dG[:, None] * E[None, :]
    cE = c * E
    cmax = jnp.max(jnp.abs(cE)) if n else jnp.zeros((), dt)
    # The cost at unit scale, whatever its units (a zero cost keeps 1).
    cs = jnp.where(cmax > 0, 1.0 / jnp.clip(cmax, t.tiny**0.5, t.tiny**-0.5), 1.0)
    bs = dA * b
    eb = _linalg.equality_basis(As, bs, t.rank_tol, t.tiny, t.feas)
    Q, Rr, Ry, null, consistent, b_perp, _full_rank = eb
    P = _Problem(cE * cs, As, bs, Gs, dG * h, dA, dG, E, cs, Q, Rr, Ry, null, Gs @ Q)
    return P, valid, orig, consistent, b_perp


def _begin(K: _Cone, c, A, b, G, h, opts: SOCPOptions):
    """Canonical problem, IPM loop state and the original data of one SOCP."""
    dt = c.dtype
    t = opts.resolved(dt)
    P, valid, orig, consistent, b_perp = _canonicalise(K, c, A, b, G, h, opts)
    norms = _scales(K, orig)

    st0 = _initial_point(K, P, t, opts.refine)
    y_cert = -b_perp / jnp.maximum(b_perp @ b_perp, t.tiny)
    status0 = jnp.select(
        [~valid, ~consistent],
        [SOCPStatus.INVALID_INPUT, SOCPStatus.PRIMAL_INFEASIBLE],
        _classify(_metrics(P, st0, t, norms), st0, t),
    ).astype(jnp.int32)
    cert = valid & ~consistent
    st0 = st0._replace(
        y=jnp.where(cert, y_cert, st0.y),
        # A tiny interior z keeps the certificate check exact (Aᵀy = 0, z ≈ 0).
        z=jnp.where(cert, t.tiny * _identity(K, dt), st0.z),
        status=status0,
    )
    carry = _ipm.start(lambda st: _metrics(P, st, t, norms), st0, t)
    return (P, norms, st0), carry, orig


def _advance(K: _Cone, problem, carry, cap, opts: SOCPOptions):
    """IPM steps from ``carry`` until the SOCP is decided or ``iteration ≥ cap``."""
    P, norms, st0 = problem
    t = opts.resolved(P.c.dtype)
    return _ipm.advance(
        lambda st: _ipm_step(K, P, st, t, opts),
        lambda st: _metrics(P, st, t, norms),
        lambda mt, st: _classify(mt, st, t),
        carry,
        cap,
        t,
        SOCPStatus.SOLVED,
        SOCPStatus.NUMERICAL_ERROR,
        restart=_restart(K, st0),
    )


def _solve_one(K: _Cone, c, A, b, G, h, max_iter, opts: SOCPOptions) -> tuple[_Raw, tuple]:
    problem, carry, orig = _begin(K, c, A, b, G, h, opts)
    carry = _advance(K, problem, carry, max_iter, opts)
    return _end(problem, carry, orig, opts)


def _end(problem, carry, orig, opts: SOCPOptions) -> tuple[_Raw, tuple]:
    """The raw result in original units (or the normalised certificate), and what the
    VJP needs: ``(orig, P, final state)``."""
    P, _norms, _st0 = problem
    st = carry[0]
    n, p, m = P.c.shape[0], P.A.shape[0], P.G.shape[0]
    dt = P.c.dtype
    t = opts.resolved(dt)
    oc, _oA, ob, _oG, oh = orig
    status = jnp.where(st.status == RUNNING, SOCPStatus.MAX_ITERATIONS, st.status)
    # Phase 1 (_restart) found the SOCP feasible: it is unbounded along the kept ray.
    unbounded = (st.phase == _ipm.Phase.FEASIBILITY) & (status == SOCPStatus.SOLVED)
    status = jnp.where(unbounded, SOCPStatus.DUAL_INFEASIBLE, status).astype(jnp.int32)
    st = st._replace(x=jnp.where(unbounded, st.ray, st.x), s=jnp.where(unbounded, st.ray_s, st.s))

    # Back to original units.
    tau = jnp.maximum(st.tau, t.tiny)
    E, cs, dA, dG = P.E, P.cs, P.dA, P.dG
    x_opt = E * st.x / tau
    y_opt = dA * st.y / (cs * tau)
    z_opt = dG * st.z / (cs * tau)
    s_opt = st.s / dG / tau
    # Certificates, normalised.
    y_c, z_c = dA * st.y, dG * st.z
    nrm = -(ob @ y_c + oh @ z_c)
    nrm = jnp.where(nrm > 0, nrm, 1.0)
    x_r = E * st.x
    cx = oc @ x_r
    cx = jnp.where(cx < 0, -cx, 1.0)

    is_ = lambda s_: status == s_  # noqa: E731
    pinf, dinf, bad = (
        is_(SOCPStatus.PRIMAL_INFEASIBLE),
        is_(SOCPStatus.DUAL_INFEASIBLE),
        is_(SOCPStatus.INVALID_INPUT),
    )
    zn, zp, zm = jnp.zeros(n, dt), jnp.zeros(p, dt), jnp.zeros(m, dt)
    x = jnp.select([pinf, dinf, bad], [zn, x_r / cx, zn], x_opt)
    y = jnp.select([pinf, dinf | bad], [y_c / nrm, zp], y_opt)
    z = jnp.select([pinf, dinf | bad], [z_c / nrm, zm], z_opt)
    s = jnp.select([pinf | bad, dinf], [zm, st.s / dG / cx], s_opt)
    return _Raw(x, y, z, s, status, st.iteration), (orig, P, st)


def _recheck(K: _Cone, raw: _Raw, orig, t: _Tols):
    """Independent residuals of the returned point on the original data."""
    oc, oA, ob, oG, oh = orig
    x, y, z = raw.x, raw.y, raw.z
    zero = jnp.zeros(1, x.dtype)
    sc = _scales(K, orig)

    def cone_viol(u):  # u: a slack or a dual in the blocks' own scales
        return _cone_violation(K, u, t.tiny)

    s = oh - oG @ x
    viol = jnp.concatenate([jnp.abs(oA @ x - ob) / sc.rA, zero])
    pres = jnp.maximum(jnp.max(viol), cone_viol(s / sc.rG)) / (1 + sc.bn)
    rd = oc + oA.T @ y + oG.T @ z
    dres = jnp.maximum(jnp.max(jnp.abs(jnp.concatenate([rd, zero]))), cone_viol(z * sc.rG)) / (
        2 * sc.cn
    )
    pobj = oc @ x
    dobj = -(ob @ y) - oh @ z
    gap = _ipm.relative_gap(pobj, dobj, sc.cn)
    # Certificates (normalised to bᵀy + hᵀz = −1 and cᵀx = −1 by _solve_one), with the
    # rows and the cost at unit scale.
    yr, zr, xr = y * sc.rA, z * sc.rG, x * sc.cn
    aty = jnp.max(jnp.abs(jnp.concatenate([oA.T @ y + oG.T @ z, zero])))
    zsz = jnp.max(jnp.abs(jnp.concatenate([yr, zr, zero])))
    pinf_ok = (aty <= 10 * t.infeas * (1 + zsz)) & (cone_viol(zr) <= 10 * t.infeas * (1 + zsz))
    xs = jnp.max(jnp.abs(jnp.concatenate([xr, zero])))
    ax = jnp.max(jnp.abs(jnp.concatenate([oA @ xr / sc.rA, zero])))
    dinf_ok = (ax <= 10 * t.infeas * (1 + xs)) & (
        cone_viol(-(oG @ xr) / sc.rG) <= 10 * t.infeas * (1 + xs)
    )
    return pres, dres, gap, pobj, pinf_ok, dinf_ok


def _finish(K: _Cone, raw: _Raw, orig, opts: SOCPOptions) -> SOCPSolution:
    t = opts.resolved(raw.x.dtype)
    pres, dres, gap, pobj, pinf_ok, dinf_ok = _recheck(K, raw, orig, t)
    status = raw.status
    ok = (pres <= 10 * t.feas) & (dres <= 10 * t.feas) & (gap <= 10 * t.gap)
    S = SOCPStatus
    status = jnp.where((status == S.SOLVED) & ~ok, S.NUMERICAL_ERROR, status)
    status = jnp.where((status == S.PRIMAL_INFEASIBLE) & ~pinf_ok, S.NUMERICAL_ERROR, status)
    status = jnp.where((status == S.DUAL_INFEASIBLE) & ~dinf_ok, S.NUMERICAL_ERROR, status)
    objective = jnp.select(
        [status == S.PRIMAL_INFEASIBLE, status == S.DUAL_INFEASIBLE, status == S.INVALID_INPUT],
        [jnp.inf, -jnp.inf, jnp.nan],
        pobj,
    ).astype(raw.x.dtype)
    return SOCPSolution(
        x=raw.x,
        s=raw.s,
        y=raw.y,
        z=raw.z,
        objective=objective,
        status=status.astype(jnp.int32),
        iterations=raw.iterations,
        primal_residual=pres,
        dual_residual=dres,
        gap=gap,
    )


# ----------------------------------------------------------------------------
# Implicit differentiation


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 7))
def _solve_diff(K: _Cone, c, A, b, G, h, max_iter, opts: SOCPOptions) -> _Raw:
    return _solve_one(K, c, A, b, G, h, max_iter, opts)[0]


def _solve_diff_fwd(K, c, A, b, G, h, max_iter, opts):
    raw, (orig, P, st) = _solve_one(K, c, A, b, G, h, max_iter, opts)
    return raw, (raw, orig, P, st)


def _solve_diff_bwd(K, opts, res, g):
    """VJP through F(x, y, z; θ) = [c + Aᵀy + Gᵀz; Ax − b; Gx + s(z) − h] = 0.

    In the scaled variables (x̃, ỹ, z̃) the Jacobian is the symmetric KKT matrix
    [[0, Ãᵀ, G̃ᵀ], [Ã, 0, 0], [G̃, 0, −W²]] (ds = −W²dz linearises λ∘λ = μe in the final
    NT scaling), which the solver already factorises. λ = −J⁻¹ḡ, then
    ∂ℓ/∂θ = (∂F/∂θ)ᵀλ, mapped back through the (constant) equilibration.
    """
    raw, orig, P, st = res
    _oc, _oA, _ob, oG, _oh = orig
    t = opts.resolved(raw.x.dtype)
    tau = jnp.maximum(st.tau, t.tiny)
    xs, ys, zs, ss = st.x / tau, st.y / tau, st.z / tau, st.s / tau
    E, cs, dA, dG = P.E, P.cs, P.dA, P.dG
    # s = h − Gx (to first order): its cotangent moves to x, h and G.
    gx = g.x - oG.T @ g.s
    gx_s, gy_s, gz_s = E * gx, dA * g.y / cs, dG * g.z / cs
    W = _nt_scaling(K, _push_interior(K, ss, t), _push_interior(K, zs, t), t.tiny)
    F = _kkt_factor(K, P, W, t)
    l1, l2, l3 = _kkt_solve(K, P, F, -gx_s, -gy_s, -gz_s, max(opts.refine, 2))
    g_cs, g_bs, g_hs = l1, -l2, -l3
    g_As = jnp.outer(ys, l1) + jnp.outer(l2, xs)
    g_Gs = jnp.outer(zs, l1) + jnp.outer(l3, xs)
    g_c = cs * E * g_cs
    g_b = dA * g_bs
    g_h = dG * g_hs + g.s
    g_A = dA[:, None] * g_As * E[None, :]
    g_G = dG[:, None] * g_Gs * E[None, :] - jnp.outer(g.s, raw.x)
    lam = jnp.concatenate([l1, l2, l3])
    ok = (raw.status == SOCPStatus.SOLVED) & jnp.all(jnp.isfinite(lam))
    mask = lambda a: jnp.where(ok, a, jnp.zeros_like(a))  # noqa: E731
    return (*(mask(a) for a in (g_c, g_A, g_b, g_G, g_h)), None)


_solve_diff.defvjp(_solve_diff_fwd, _solve_diff_bwd)


def _solve_single(K: _Cone, c, A, b, G, h, max_iter, opts: SOCPOptions) -> SOCPSolution:
    return _finish_on_data(K, opts, _solve_diff(K, c, A, b, G, h, max_iter, opts), c, A, b, G, h)


def _finish_on_data(K: _Cone, opts: SOCPOptions, raw: _Raw, c, A, b, G, h) -> SOCPSolution:
    # The re-check and the objective are ordinary differentiable functions of (x, data).
    orig, _ = _orig_from_data(c, A, b, G, h)
    return _finish(K, raw, orig, opts)


# ----------------------------------------------------------------------------
# Validation and the public entry point


def validate_socp(*, c, A_eq=None, b_eq=None, G=None, h=None, l=None, q=()) -> None:
    """Raise :class:`SOCPInputError` for the first NaN/inf entry or bad cone sizes.

    Every entry of c, A_eq, b_eq, G, h must be finite; ``l ≥ 0``, every ``qᵢ ≥ 1`` and
    ``l + Σ qᵢ`` must equal the number of rows of G.
    """
    arrays = {"c": c, "A_eq": A_eq, "b_eq": b_eq, "G": G, "h": h}
    for name, v in concrete(arrays, SOCPInputError, "SOCPSolution").items():
        first_bad(name, v, ~np.isfinite(v), SOCPInputError, " (must be finite)")
    m = 0 if G is None else np.shape(G)[-2]
    _cone_sizes(l, q, m)


def _cone_sizes(l, q, m: int) -> _Cone:
    try:
        q = tuple(q)
    except TypeError as e:
        raise SOCPInputError(f"q must be a sequence of cone sizes, got {q!r}") from e
    if not all(is_integer(d) for d in q):
        raise SOCPInputError(f"q: cone sizes must be integers, got {q!r}")
    if l is not None and not is_integer(l):
        raise SOCPInputError(f"l must be an integer, got {l!r}")
    q = tuple(int(d) for d in q)
    bad = [d for d in q if d < 1]
    if bad:
        raise SOCPInputError(f"q: every second-order cone size must be ≥ 1, got {bad[0]}")
    l = m - sum(q) if l is None else int(l)
    if l < 0:
        raise SOCPInputError(f"l must be ≥ 0, got {l} (q = {q} uses {sum(q)} of {m} rows)")
    if l + sum(q) != m:
        raise SOCPInputError(
            f"cone sizes l + sum(q) = {l} + {sum(q)} = {l + sum(q)} must equal the {m} rows of G"
        )
    return _Cone(l, q)


# Iteration counts after which a chunked batch regroups its still-running SOCPs
# (_ipm.map_phased): grasp SOCPs' iteration counts spread widely, so the few slow ones
# should not keep whole chunks iterating (docs/benchmarks.md).
_PHASES = (8, 10, 12, 15)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4, 5))
def _solve_phased(arrays, max_iter, K: _Cone, opts: SOCPOptions, axes, chunk) -> _Raw:
    return _solve_phased_fwd(arrays, max_iter, K, opts, axes, chunk)[0]


def _solve_phased_fwd(arrays, max_iter, K: _Cone, opts: SOCPOptions, axes, chunk):
    stages = _ipm.Stages(
        begin=functools.partial(_begin, K, opts=opts),
        advance=lambda problem, carry, cap: _advance(K, problem, carry, cap, opts),
        running=_ipm.running,
        end=lambda problem, carry, orig: _end(problem, carry, orig, opts),
    )
    caps = (*(jnp.minimum(k, max_iter) for k in _PHASES), max_iter)
    raw, res = _ipm.map_phased(stages, arrays, axes, chunk, caps)
    return raw, (raw, *res)


def _solve_phased_bwd(K: _Cone, opts: SOCPOptions, axes, chunk, res, g):
    """The per-SOCP VJP (:func:`_solve_diff_bwd`) of every element; shared data sum."""
    g = g._replace(status=None, iterations=None)  # integer outputs: no cotangent
    grads = _ipm.map_chunks(
        lambda r, gi: _solve_diff_bwd(K, opts, r, gi)[:5], (res, g), (0, 0), chunk
    )
    grads = tuple(gr if ax == 0 else jnp.sum(gr, axis=0) for gr, ax in zip(grads, axes))
    return grads, None


_solve_phased.defvjp(_solve_phased_fwd, _solve_phased_bwd)


@_devices.tuned_jit(static_argnames=("cone", "opts", "axes", "chunk", "shards"))
def _solve_batched(arrays, max_iter, cone: _Cone, opts: SOCPOptions, axes, chunk, shards):
    with jax.default_matmul_precision("highest"):  # as solve_lp: no TF32 products
        return _ipm.solve_batch(
            functools.partial(_solve_single, cone, max_iter=max_iter, opts=opts),
            lambda a: _solve_phased(tuple(a), max_iter, cone, opts, axes, chunk),
            functools.partial(_finish_on_data, cone, opts),
            arrays,
            axes,
            chunk,
            shards,
        )


def solve_socp(
    c,
    A_eq=None,
    b_eq=None,
    G=None,
    h=None,
    *,
    l: int | None = None,
    q=(),
    max_iter: int = 50,
    tol_feas: float | None = None,
    tol_gap: float | None = None,
    tol_infeas: float | None = None,
    refine: int = 1,
    ruiz_iters: int = 8,
    chunk: int | None = -1,
    devices: int | None = None,
    validate: bool = False,
) -> SOCPSolution:
    r"""Solve ``min cᵀx s.t. A_eq x = b_eq, h − G x ∈ R₊^l × Q^{q₁} × …`` (batched).

    Args:
      c: (..., n) cost.
      A_eq, b_eq: (..., p, n) and (..., p) equality constraints (omit both for none).
      G, h: (..., m, n) and (..., m) cone constraints, rows ordered as the cones: the
        first ``l`` rows nonnegative, then one block of ``qᵢ`` rows per second-order
        cone, its first row the norm bound.
      l: number of nonnegative rows (static; default ``m − Σ q``).
      q: second-order cone sizes (static tuple).
      max_iter: iteration cap (a traced value: changing it does not recompile);
        reaching it gives MAX_ITERATIONS.
      tol_feas, tol_gap, tol_infeas, refine, ruiz_iters: see :class:`SOCPOptions`.
      chunk: SOCPs per vmapped chunk of a ``lax.map`` (results agree to the
        solver's tolerance for any chunk), rounded up to a multiple of
        ``_ipm.LANES``; None: one vmap over the batch; -1 (default): ``CPU_CHUNK`` on
        CPU, one vmap on GPU.
      devices: spread the batch over at most this many local devices, as in
        :func:`~ihm_jax.opt.solve_lp`.
      validate: if True and the data are concrete (not traced), raise
        :class:`SOCPInputError` naming the first non-finite entry instead of returning
        INVALID_INPUT for it.

    Leading batch axes broadcast against each other; an array without them is shared by
    every element. Works under ``jit``, ``vmap`` and ``grad``; never raises for bad values
    inside a transformation: each element carries its own ``status``
    (:class:`~ihm_jax.opt.SOCPStatus`). Accuracy: float64 stops at 1e-9 relative residuals
    and gap; float32 at 1e-4.

    Returns:
      :class:`SOCPSolution`.
    """
    check_options(
        {"tol_feas": tol_feas, "tol_gap": tol_gap, "tol_infeas": tol_infeas},
        refine=refine,
        ruiz_iters=ruiz_iters,
    )
    arrays, axes, batch_shape = _prepare(c, A_eq, b_eq, G, h)
    cone = _cone_sizes(l, q, arrays[3].shape[-2])
    if validate:
        validate_socp(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, l=l, q=q)
    cap = iteration_cap(max_iter)  # traced: changing it does not recompile
    opts = SOCPOptions(
        tol_feas=tol_feas,
        tol_gap=tol_gap,
        tol_infeas=tol_infeas,
        refine=refine,
        ruiz_iters=ruiz_iters,
    )
    chunk = _ipm.whole_lanes(_devices.resolve_chunk(chunk, CPU_CHUNK))
    sol = _devices.spread(
        lambda a, shards: _solve_batched(a, cap, cone, opts, tuple(axes), chunk, shards),
        arrays,
        axes,
        int(np.prod(batch_shape)) if batch_shape else 0,
        chunk,
        devices,
        bucket=True,
    )
    if batch_shape and len(batch_shape) != 1:
        sol = jax.tree.map(lambda a: a.reshape(batch_shape + a.shape[1:]), sol)
    return sol


def _prepare(c, A_eq, b_eq, G, h):
    """Defaults for omitted blocks, shape checks, batch broadcasting (static only)."""
    return prepare(c, A_eq, b_eq, G, h, rows="cone rows")
