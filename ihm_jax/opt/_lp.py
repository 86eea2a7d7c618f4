r"""Primal–dual interior-point LP solver on the homogeneous self-dual embedding.

One instance of :math:`\min_x c^\top x` s.t. :math:`Ax = b,\ Gx \le h,\ l \le x \le u` is
solved in the canonical form :math:`Ax = b,\ \hat G x + s = \hat h,\ s \ge 0`,
:math:`\hat G = [G; -I; I]` (infinite bounds masked), by the homogeneous self-dual
embedding (Ye–Todd–Mizuno; the ECOS/Clarabel variant)

.. math::

    \begin{bmatrix}0\\0\\s\\\kappa\end{bmatrix} =
    \begin{bmatrix} 0 & A^\top & \hat G^\top & c\\ -A & 0 & 0 & b\\
    -\hat G & 0 & 0 & \hat h\\ -c^\top & -b^\top & -\hat h^\top & 0\end{bmatrix}
    \begin{bmatrix}x\\y\\z\\\tau\end{bmatrix},\qquad s, z, \tau, \kappa \ge 0,

which always has a solution: τ > 0 gives the optimum (x, y, z)/τ, κ > 0 a certificate
of primal (bᵀy + ĥᵀz < 0) or dual (cᵀx < 0) infeasibility. Each iteration is a
Mehrotra predictor–corrector step; its Newton system
:math:`[\hat G^\top W^{-2}\hat G,\ A^\top;\ A,\ 0]\,(\Delta x, \Delta y) = r`,
:math:`W^2 = \mathrm{diag}(s/z)`, is eliminated on null(A) after one pivoted QR of Aᵀ
(``kkt="nullspace"``, CPU default) or factorised by pivoted LU with ±δ regularisation
(``kkt="lu"``), then refined (:func:`_kkt_factor`). Redundant equality rows are handled
by the numerical rank; inconsistent ones give an exact Farkas certificate. Data are
Ruiz-equilibrated; a claimed optimum that fails the re-check on the original data is
NUMERICAL_ERROR (statuses: docs/solvers.md). An LP whose full-rank equality rows leave
at most one free direction (n − p ≤ 1) is first solved along its line by a ratio test
(``_lp_line``), kept if it passes the re-check; the IPM decides and certifies the rest.

Gradients (implicit differentiation of the KKT conditions at the returned point, custom
VJP) are exact at a non-degenerate optimum; at a degenerate one (a constraint active
with zero multiplier) those of the central-path point at the final μ, one-sided as
μ → 0; zero for elements that are not SOLVED.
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
from . import _ipm, _linalg, _lp_line
from ._status import RUNNING, LPStatus
from ._validate import check_options, iteration_cap, prepare

INF_BOUND = 1e20  # |bound| ≥ this means infinite (the HiGHS convention)
CPU_CHUNK = 128  # LPs per vmapped chunk on CPU, sized for the cache (docs/benchmarks.md)
_BATCH_AXIS = "lp_batch"  # solve_lp's vmap, over which _begin and _advance pick KKT paths
COMPACT_MIN = 256  # one-vmap batches above this gather the line path's leftovers (_gathered)


@dataclasses.dataclass(frozen=True)
class LPOptions:
    """Static solver settings. ``None`` tolerances are chosen from the dtype.

    Attributes:
      tol_feas: relative primal and dual residual tolerance (1e-9 float64, 3e-5 float32).
      tol_gap: relative duality-gap tolerance (same defaults).
      tol_infeas: relative tolerance of infeasibility certificates (1e-9 / 1e-6).
      kkt: ``"nullspace"`` (unrolled: the equalities eliminated by one QR, a Cholesky
        per iteration of the null-space block, in float64 batches of size
        n − min(n, p) for an LP whose equality rows have full rank; no LAPACK),
        ``"lu"`` (pivoted LU of the quasi-definite system: in JAX on the CPU, no LAPACK;
        cuSOLVER on a GPU) or ``"auto"``: nullspace on the CPU, lu elsewhere (the
        unrolled program compiles too slowly on a GPU; docs/benchmarks.md).
      refine: iterative-refinement passes per KKT solve (0: the null-space Cholesky is
        backward stable, so refinement is off by default; docs/benchmarks.md).
      ruiz_iters: Ruiz equilibration passes over [A; G].
      step_fraction: fraction of the step to the boundary that is taken.
      exact_line: solve an LP whose equality rows have full rank n − 1 or n (its
        feasible set is a line or a point, as for the one-DoF mechanism LPs) by a ratio
        test along the line, with no iterations (``_lp_line``). Its optimum is kept
        only if it passes the re-check on the original data at the IPM's tolerances;
        the IPM solves (and certifies) the rest.
    """

    tol_feas: float | None = None
    tol_gap: float | None = None
    tol_infeas: float | None = None
    kkt: str = "auto"
    refine: int = 0
    ruiz_iters: int = 8
    step_fraction: float = 0.99
    exact_line: bool = True

    def resolved(self, dtype) -> _Tols:
        f64 = jnp.dtype(dtype) == jnp.float64
        return _Tols(
            feas=self.tol_feas if self.tol_feas is not None else (1e-9 if f64 else 3e-5),
            gap=self.tol_gap if self.tol_gap is not None else (1e-9 if f64 else 3e-5),
            infeas=self.tol_infeas if self.tol_infeas is not None else (1e-9 if f64 else 1e-6),
            static_reg=1e-8 if f64 else 1e-5,
            rank_tol=1e-10 if f64 else 1e-5,
            tiny=1e-150 if f64 else 1e-18,
        )


class _Tols(NamedTuple):
    feas: float
    gap: float
    infeas: float
    static_reg: float
    rank_tol: float
    tiny: float


class LPSolution(NamedTuple):
    """Result of :func:`solve_lp` (leading batch axes on every field).

    The duals satisfy, at an optimum,
    ``c + A_eqᵀ y + Gᵀ z − z_lower + z_upper = 0`` with ``z, z_lower, z_upper ≥ 0``
    (so ``∂objective/∂b_eq = −y`` and ``∂objective/∂h = −z``).

    For PRIMAL_INFEASIBLE, ``x = 0`` and (y, z, z_lower, z_upper) is a Farkas
    certificate scaled so that ``b_eqᵀy + hᵀz − lᵀz_lower + uᵀz_upper = −1``;
    ``objective = +inf`` (also for an LP that is dual infeasible too). For
    DUAL_INFEASIBLE (the LP is feasible and unbounded below), ``x`` is a recession
    direction with ``cᵀx = −1``, the duals are 0 and ``objective = −inf``. For
    MAX_ITERATIONS and NUMERICAL_ERROR the last sound iterate is returned. What each
    status guarantees, and in which scales it is measured: docs/solvers.md. For
    INVALID_INPUT everything is 0 and ``objective = nan``.
    """

    x: Array
    y: Array
    z: Array
    z_lower: Array
    z_upper: Array
    objective: Array
    status: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array
    gap: Array


class _Problem(NamedTuple):
    """Scaled canonical data of one instance (all arrays)."""

    c: Array  # (n,)  cs · E c
    A: Array  # (p, n) D_A A E
    b: Array  # (p,)
    G: Array  # (m, n) D_G G E, inactive rows zeroed
    h: Array  # (M,) = [D_G h ; -l/E ; u/E], inactive rows = 1
    row_on: Array  # (M,) 1.0 for real constraints, 0.0 for masked ones
    ml: Array  # (n,) lower bound present (float mask)
    mu: Array  # (n,) upper bound present (float mask)
    dA: Array  # (p,) row scaling of A
    dG: Array  # (m,) row scaling of G
    E: Array  # (n,) column scaling
    cs: Array  # () cost scaling
    Q: Array  # (n, n) orthogonal, first columns span range(Aᵀ) (_linalg.EqualityBasis)
    Rr: Array  # (kk, p) w_r = Rr q2 solves A Q w_r = q2 on the pivot rows
    Ry: Array  # (p, kk) dy = Ry g solves Aᵀdy = Q g on the range rows
    null: Array  # (n,) 1.0 on null(A) directions of Q
    GQ: Array  # (m, n) G Q
    full_rank: Array  # () bool: null(A) = span Q[:, kk:], kk = min(n, p)


class IPMState(NamedTuple):
    x: Array
    y: Array
    z: Array  # (M,)
    s: Array  # (M,)
    tau: Array
    kappa: Array
    iteration: Array
    status: Array
    phase: Array  # () int32 _ipm.Phase: the LP, or its feasibility problem after a ray
    ray: Array  # (n,) the recession ray found in phase 0 (zeros before)
    ray_s: Array  # (M,) its slacks −Ĝ ray


def _cost(P: _Problem, st: IPMState) -> _Problem:
    """``P`` with the cost of ``st``'s phase: c, or 0 on the feasibility problem."""
    return P._replace(c=jnp.where(st.phase == _ipm.Phase.FEASIBILITY, jnp.zeros_like(P.c), P.c))


# ----------------------------------------------------------------------------
# Canonical operators


def _g_apply(P: _Problem, x: Array) -> Array:
    """Ĝ x for Ĝ = [G; −I (masked); I (masked)]."""
    return jnp.concatenate([P.G @ x, -x * P.ml, x * P.mu])


def _g_apply_t(P: _Problem, z: Array) -> Array:
    m = P.G.shape[0]
    n = P.c.shape[0]
    return P.G.T @ z[:m] - z[m : m + n] * P.ml + z[m + n :] * P.mu


def _g_normal(P: _Problem, d: Array) -> Array:
    """Ĝᵀ diag(d) Ĝ, using that the bound rows are ±unit vectors."""
    m = P.G.shape[0]
    n = P.c.shape[0]
    dg, dl, du = d[:m], d[m : m + n], d[m + n :]
    H = (P.G * dg[:, None]).T @ P.G if m else jnp.zeros((n, n), P.c.dtype)
    return H + jnp.diag(dl * P.ml + du * P.mu)


# ----------------------------------------------------------------------------
# Ruiz equilibration


def _ruiz(A: Array, G: Array, iters: int) -> tuple[Array, Array, Array]:
    """Row scalings (dA, dG) and column scaling E so D [A; G] E has unit ∞-norms."""
    p, n = A.shape
    M = jnp.concatenate([A, G], axis=0)
    dr = jnp.ones(M.shape[0], M.dtype)
    dc = jnp.ones(n, M.dtype)

    def one(k, carry):
        dr, dc = carry
        S = jnp.abs(M) * dr[:, None] * dc[None, :]
        rn = jnp.max(S, axis=1) if n else jnp.zeros(M.shape[0], M.dtype)
        cn = jnp.max(S, axis=0) if M.shape[0] else jnp.zeros(n, M.dtype)
        dr = dr / jnp.sqrt(jnp.where(rn > 0, rn, 1.0))
        dc = dc / jnp.sqrt(jnp.where(cn > 0, cn, 1.0))
        return dr, dc

    if M.shape[0] and n:
        dr, dc = lax.fori_loop(0, iters, one, (dr, dc), unroll=True)
    return dr[:p], dr[p:], dc


# ----------------------------------------------------------------------------
# KKT system


class _KKT(NamedTuple):
    fac: tuple  # nullspace: (L, Hw); full_rank: (L, dg, dbound, δ); lu: lu_factor output
    d: Array  # (M,) W⁻² = z/s


def _kkt_factor(P: _Problem, d: Array, kind: str, t: _Tols) -> _KKT:
    """Factorise the reduced system for scaling d = W⁻² (the only part that changes).

    ``nullspace``: with Aᵀ's QR basis Q fixed for the whole solve, the equality
    constraints are eliminated exactly and only the SPD block on null(A),
    ``Qₙᵀ (ĜᵀDĜ + δI) Qₙ``, is factorised (Cholesky): masked to size n in general, and
    ``full_rank`` (A of rank kk = min(n, p), so Qₙ = Q[:, kk:]) at its true size
    n − kk, with products by ``Qᵀ(ĜᵀDĜ + δI)Q`` applied, never formed. ``lu``: the
    quasi-definite ``[[ĜᵀDĜ + δI, Aᵀ], [A, −δI]]`` by pivoted LU.
    """
    n = P.c.shape[0]
    p = P.A.shape[0]
    dt = P.c.dtype
    if kind == "full_rank":
        m, kk = P.G.shape[0], P.Rr.shape[0]
        dg, dl, du = d[:m], d[m : m + n], d[m + n :]
        dbound = dl * P.ml + du * P.mu
        GQn, Qn = P.GQ[:, kk:], P.Q[:, kk:]
        Hn = (GQn * dg[:, None]).T @ GQn + (Qn * dbound[:, None]).T @ Qn
        Hn = Hn + t.static_reg * jnp.eye(n - kk, dtype=dt)
        L = _linalg.chol_factor(Hn, t.static_reg) if n > kk else Hn
        return _KKT((L, dg, dbound, t.static_reg), d)
    if kind == "nullspace":
        m = P.G.shape[0]
        dg, dl, du = d[:m], d[m : m + n], d[m + n :]
        dbound = dl * P.ml + du * P.mu
        Hw = (P.GQ * dg[:, None]).T @ P.GQ + (P.Q * dbound[:, None]).T @ P.Q
        Hw = Hw + t.static_reg * jnp.eye(n, dtype=dt)
        nm = P.null
        Hm = Hw * nm[:, None] * nm[None, :] + jnp.diag(1.0 - nm)
        L = _linalg.chol_factor(Hm, t.static_reg)
        return _KKT((L, Hw), d)
    H = _g_normal(P, d) + t.static_reg * jnp.eye(n, dtype=dt)
    K = jnp.block([[H, P.A.T], [P.A, -t.static_reg * jnp.eye(p, dtype=dt)]]) if p else H
    return _KKT(_linalg.lu_factor(K), d)


def _reduced_apply(P: _Problem, d: Array, dx: Array, dy: Array) -> tuple[Array, Array]:
    """Unregularised [[ĜᵀDĜ, Aᵀ], [A, 0]] (dx, dy), for iterative refinement."""
    return _g_apply_t(P, d * _g_apply(P, dx)) + P.A.T @ dy, P.A @ dx


def _reduced_solve(P: _Problem, K: _KKT, q1: Array, q2: Array, kind: str):
    """Regularised reduced solve of [[ĜᵀDĜ + δI, Aᵀ], [A, ·]] (dx, dy) = (q1, q2)."""
    n = P.c.shape[0]
    if kind == "full_rank":
        L, dg, dbound, reg = K.fac
        kk = P.Rr.shape[0]

        def hw(w, qw):  # Qᵀ(ĜᵀDĜ + δI)Q w, given qw = Q w
            return P.GQ.T @ (dg * (P.GQ @ w)) + P.Q.T @ (dbound * qw) + reg * w

        wr = jnp.zeros(n, q1.dtype).at[:kk].set(P.Rr @ q2)
        vq = P.Q.T @ q1
        if n > kk:
            g = (vq - hw(wr, P.Q[:, :kk] @ wr[:kk]))[kk:]
            w = wr.at[kk:].set(_linalg.chol_solve(L, g))
        else:
            w = wr
        dx = P.Q @ w
        dy = P.Ry @ (vq - hw(w, dx))[:kk]
        return dx, dy
    if kind == "nullspace":
        L, Hw = K.fac
        nm = P.null
        kk = P.Rr.shape[0]
        # Range part of w = Qᵀdx is fixed by A dx = q2: Tᵀ w_r = Πᵀ q2.
        wr = jnp.zeros(n, q1.dtype).at[:kk].set(P.Rr @ q2)
        vq = P.Q.T @ q1
        wn = _linalg.chol_solve(L, nm * (vq - Hw @ wr))
        w = wr + wn * nm
        dx = P.Q @ w
        # Aᵀdy = q1 − H dx with dy = Π u:  T u = Qᵀ(q1 − H dx) on the range rows.
        dy = P.Ry @ (vq - Hw @ w)[:kk]
        return dx, dy
    u = _linalg.lu_solve(K.fac, jnp.concatenate([q1, q2]))
    return u[:n], u[n:]


def _kkt_solve(P: _Problem, K: _KKT, r1: Array, r2: Array, r3: Array, kind: str, refine: int):
    """Solve [[0, Aᵀ, Ĝᵀ], [A, 0, 0], [Ĝ, 0, −W²]] (dx, dy, dz) = (r1, r2, r3)."""
    q1 = r1 + _g_apply_t(P, K.d * r3)
    dx, dy = _reduced_solve(P, K, q1, r2, kind)
    for _ in range(refine):
        e1, e2 = _reduced_apply(P, K.d, dx, dy)
        cx, cy = _reduced_solve(P, K, q1 - e1, r2 - e2, kind)
        dx, dy = dx + cx, dy + cy
    dz = K.d * (_g_apply(P, dx) - r3)
    return dx, dy, dz


# ----------------------------------------------------------------------------
# Residuals in the original units


class _Metrics(NamedTuple):
    pres: Array
    dres: Array
    gap: Array
    pobj: Array
    dobj: Array
    pinf: Array  # bool: primal infeasibility certificate holds
    dinf: Array  # bool: dual infeasibility certificate holds
    cert: Array  # how far the better certificate is from holding (≤ 1: holds)


def _split_rows(P: _Problem, v: Array):
    m = P.G.shape[0]
    n = P.c.shape[0]
    return v[:m], v[m : m + n], v[m + n :]


def _unscale_primal_rows(P: _Problem, r: Array) -> Array:
    """Scaled inequality-row residual → original units (masked rows zeroed)."""
    rg, rl, ru = _split_rows(P, r)
    return jnp.concatenate([rg / P.dG, rl * P.E, ru * P.E]) * P.row_on


class _Scales(NamedTuple):
    """The problem's own scales, in which every stopping measure is taken.

    The measures are those of the problem with every constraint row and the cost
    scaled to unit ∞-norm: residuals of row i are divided by its norm, the dual
    residual and objectives by ‖c‖∞. So a status means the same whatever the units of
    the rows and of the cost (a row or c × 10⁻⁸ is the same problem); an all-zero row
    or cost keeps the scale 1.
    """

    rA: Array  # (p,) ‖A_i‖∞
    rhat: Array  # (M,) ‖Ĝ_i‖∞: G's rows, then 1 for the bound rows
    cn: Array  # () ‖c‖∞
    bn: Array  # () ‖(b_i/‖A_i‖, h_i/‖G_i‖, l, u)‖∞ over the rows present


def _scales(orig) -> _Scales:
    """:class:`_Scales` of the masked original data (``_orig_from_data``)."""
    oc, oA, ob, oG, oh, olb, oub, g_on, _has_lb, _has_ub = orig
    n, dt = oc.shape[0], oc.dtype

    rA = _ipm.norm_or_one(jnp.max(jnp.abs(oA), axis=1) if n else jnp.zeros(oA.shape[0], dt))
    rG = _ipm.norm_or_one(jnp.max(jnp.abs(oG), axis=1) if n else jnp.zeros(oG.shape[0], dt))
    rhat = jnp.concatenate([rG, jnp.ones(2 * n, dt)])
    cn = _ipm.norm_or_one(jnp.max(jnp.abs(jnp.concatenate([oc, jnp.zeros(1, dt)]))))
    rhs = jnp.concatenate([ob / rA, oh * g_on / rG, olb, oub, jnp.zeros(1, dt)])
    return _Scales(rA, rhat, cn, jnp.max(jnp.abs(rhs)))


def _metrics(P: _Problem, st: IPMState, t: _Tols, sc: _Scales) -> _Metrics:
    r"""Stopping measures of an iterate, on the original data in its own scales
    (:class:`_Scales`): relative primal and dual residuals and gap,

    .. math::

        \frac{\max_i |r_{p,i}|/\|a_i\|_\infty}{1 + \|\tilde b\|_\infty},\quad
        \frac{\|r_d\|_\infty}{2\|c\|_\infty},\quad
        \frac{|c^\top x - d|}{\|c\|_\infty + |c^\top x| + |d|},

    and the infeasibility certificates measured the same way (of the phase's problem:
    with c = 0 in phase 1, :func:`_restart`).
    """
    P = _cost(P, st)
    x, y, z, s, tau, _kappa = st.x, st.y, st.z, st.s, st.tau, st.kappa
    tau_safe = jnp.maximum(tau, t.tiny)
    hz = P.h * P.row_on  # masked rows carry no data
    zero = jnp.zeros(1, x.dtype)
    p = P.A.shape[0]
    # Optimality, at (x, y, z, s) / τ.
    rp_eq = (P.A @ x - P.b * tau) / P.dA / sc.rA / tau_safe if p else jnp.zeros(0, x.dtype)
    rp_in = _unscale_primal_rows(P, _g_apply(P, x) + s - P.h * tau) / sc.rhat / tau_safe
    rd = (P.c * tau + P.A.T @ y + _g_apply_t(P, z)) / P.E / P.cs / tau_safe
    pres = jnp.max(jnp.abs(jnp.concatenate([rp_eq, rp_in, zero]))) / (1 + sc.bn)
    dres = jnp.max(jnp.abs(jnp.concatenate([rd, zero]))) / (2 * sc.cn)
    pobj = (P.c @ x) / P.cs / tau_safe
    dobj = -(P.b @ y + hz @ z) / P.cs / tau_safe
    gap = _ipm.relative_gap(pobj, dobj, sc.cn)
    # Infeasibility certificates, on the unnormalised iterate.
    byhz = P.b @ y + hz @ z
    aty = (P.A.T @ y + _g_apply_t(P, z * P.row_on)) / P.E
    aty_max = jnp.max(jnp.abs(jnp.concatenate([aty, zero])))
    pinf = (byhz < 0) & (aty_max <= -t.infeas * byhz)
    ctx = P.c @ x / P.cs / sc.cn
    ax = P.A @ x / P.dA / sc.rA if p else jnp.zeros(0, x.dtype)
    gxs = _unscale_primal_rows(P, _g_apply(P, x) + s) / sc.rhat
    axs_max = jnp.max(jnp.abs(jnp.concatenate([ax, gxs, zero])))
    dinf = (ctx < 0) & (axs_max <= -t.infeas * ctx)

    cert = _ipm.certificate_distance(t, aty_max, byhz, axs_max, ctx)
    return _Metrics(pres, dres, gap, pobj, dobj, pinf, dinf, cert)


def _classify(mt: _Metrics, st: IPMState, t: _Tols) -> Array:
    solved = (mt.pres <= t.feas) & (mt.dres <= t.feas) & (mt.gap <= t.gap)
    finite = jnp.all(jnp.isfinite(jnp.concatenate([st.x, st.y, st.z, st.s]))) & jnp.isfinite(
        st.tau + st.kappa
    )
    return jnp.select(
        [~finite, solved, mt.pinf, mt.dinf],
        [
            LPStatus.NUMERICAL_ERROR,
            LPStatus.SOLVED,
            LPStatus.PRIMAL_INFEASIBLE,
            LPStatus.DUAL_INFEASIBLE,
        ],
        RUNNING,
    ).astype(jnp.int32)


# ----------------------------------------------------------------------------
# Iteration


def _max_step(v: Array, dv: Array) -> Array:
    """Largest α ∈ [0, ∞) with v + α dv ≥ 0 (inf if dv ≥ 0)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.min(jnp.concatenate([ratio.ravel(), jnp.array([jnp.inf], v.dtype)]))


def _initial_point(P: _Problem, kind: str, t: _Tols, refine: int) -> IPMState:
    n, p, M = P.c.shape[0], P.A.shape[0], P.h.shape[0]
    dt = P.c.dtype
    K = _kkt_factor(P, jnp.ones(M, dt), kind, t)
    # Primal: min ‖s‖ s.t. Ax = b, Ĝx + s = ĥ.   Dual: min ‖z‖ s.t. Aᵀy + Ĝᵀz + c = 0.
    # (Two solves: one solve of two right-hand sides, vmapped over them, is slower.)
    x, _, sz = _kkt_solve(P, K, jnp.zeros(n, dt), P.b, P.h, kind, refine)
    _, y, z = _kkt_solve(P, K, -P.c, jnp.zeros(p, dt), jnp.zeros(M, dt), kind, refine)
    s = -sz

    def shift(v):
        a = -jnp.min(v) if v.shape[0] else jnp.zeros((), dt)
        return jnp.where(a < 0, v, v + 1 + a)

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
        ray_s=jnp.zeros(M, dt),
    )


def _restart(st0: IPMState):
    """Phase 1 (:func:`_ipm.phase_one`) from ``st0``'s primal point with y = 0, z = 1,
    τ = κ = 1: the initial point of the feasibility problem (its primal part does not
    depend on c)."""
    start = st0._replace(
        y=jnp.zeros_like(st0.y),
        z=jnp.ones_like(st0.z),
        tau=jnp.ones_like(st0.tau),
        kappa=jnp.ones_like(st0.kappa),
    )
    return _ipm.phase_one(start, LPStatus.DUAL_INFEASIBLE)


def _ipm_step(
    P: _Problem, st: IPMState, kind: str, t: _Tols, opts: LPOptions
) -> tuple[IPMState, Array]:
    P = _cost(P, st)
    x, y, z, s, tau, kappa = st.x, st.y, st.z, st.s, st.tau, st.kappa
    M = s.shape[0]
    mu = (s @ z + tau * kappa) / (M + 1)
    r1 = P.A.T @ y + _g_apply_t(P, z) + P.c * tau
    r2 = -(P.A @ x) + P.b * tau
    r3 = s + _g_apply(P, x) - P.h * tau
    r4 = kappa + P.c @ x + P.b @ y + P.h @ z

    K = _kkt_factor(P, z / s, kind, t)

    def direction(eta, rsz, rtk, u1):
        """Newton direction for residual reduction η and complementarity rhs."""
        u2 = _kkt_solve(P, K, -eta * r1, eta * r2, -eta * r3 - rsz / z, kind, opts.refine)
        cbh1 = P.c @ u1[0] + P.b @ u1[1] + P.h @ u1[2]
        cbh2 = P.c @ u2[0] + P.b @ u2[1] + P.h @ u2[2]
        den = cbh1 - kappa / tau
        den = jnp.where(jnp.abs(den) > t.tiny, den, -t.tiny)
        dtau = (-eta * r4 - rtk / tau - cbh2) / den
        dx, dy, dz = (a + dtau * b for a, b in zip(u2, u1))
        ds = (rsz - s * dz) / z
        dkappa = (rtk - kappa * dtau) / tau
        return dx, dy, dz, ds, dtau, dkappa

    def step_length(dz, ds, dtau, dkappa):
        return jnp.minimum(
            jnp.minimum(_max_step(z, dz), _max_step(s, ds)),
            jnp.minimum(_max_step(tau[None], dtau[None]), _max_step(kappa[None], dkappa[None])),
        )

    u1 = _kkt_solve(P, K, -P.c, P.b, P.h, kind, opts.refine)
    # Predictor (affine scaling): η = 1, target complementarity 0.
    aff = direction(1.0, -s * z, -tau * kappa, u1)
    a_aff = jnp.minimum(1.0, step_length(aff[2], aff[3], aff[4], aff[5]))
    sigma = jnp.clip((1.0 - a_aff) ** 3, 0.0, 1.0)
    # Corrector: centring σμ plus Mehrotra's second-order term.
    rsz = -s * z + sigma * mu - aff[3] * aff[2]
    rtk = -tau * kappa + sigma * mu - aff[4] * aff[5]
    dx, dy, dz, ds, dtau, dkappa = direction(1.0 - sigma, rsz, rtk, u1)
    alpha = jnp.minimum(1.0, opts.step_fraction * step_length(dz, ds, dtau, dkappa))

    new = IPMState(
        x=x + alpha * dx,
        y=y + alpha * dy,
        # Floors against underflow (float32): z/s and rsz/z must stay finite.
        z=jnp.maximum(z + alpha * dz, t.tiny),
        s=jnp.maximum(s + alpha * ds, t.tiny),
        tau=jnp.maximum(tau + alpha * dtau, t.tiny),
        kappa=jnp.maximum(kappa + alpha * dkappa, t.tiny),
        iteration=st.iteration + 1,
        status=st.status,
        phase=st.phase,
        ray=st.ray,
        ray_s=st.ray_s,
    )
    stalled = ~(alpha > 1e-10)
    return new, stalled


# ----------------------------------------------------------------------------
# One instance, end to end


class _Raw(NamedTuple):
    x: Array
    y: Array
    zhat: Array  # (M,) duals of [G; lower; upper] in original units
    shat: Array  # (M,) slacks ĥ − Ĝx in original units
    status: Array
    iterations: Array


def _canonicalise(c, A, b, G, h, lb, ub, opts: LPOptions, batch_axis=None, skip=False):
    """Mask infinite rows/bounds, flag invalid data, equilibrate (``skip``: the
    result will be discarded)."""
    n = c.shape[0]
    dt = c.dtype
    orig, valid = _orig_from_data(c, A, b, G, h, lb, ub)
    c, A, b, G, h, lbf, ubf, g_on, has_lb, has_ub = orig

    dA, dG, E = _ruiz(A, G, opts.ruiz_iters)
    As = A * dA[:, None] * E[None, :]
    Gs = G * dG[:, None] * E[None, :]
    cE = c * E
    cmax = jnp.max(jnp.abs(cE)) if n else jnp.zeros((), dt)
    # The cost at unit scale, whatever its units (a zero cost keeps 1).
    cs = 1.0 / jnp.clip(cmax, opts.resolved(dt).tiny ** 0.5, opts.resolved(dt).tiny ** -0.5)
    cs = jnp.where(cmax > 0, cs, 1.0)
    ml = has_lb.astype(dt)
    mu = has_ub.astype(dt)
    hs = jnp.concatenate(
        [dG * h, jnp.where(has_lb, -lbf / E, 1.0), jnp.where(has_ub, ubf / E, 1.0)]
    )
    row_on = jnp.concatenate([g_on.astype(dt), ml, mu])
    t = opts.resolved(dt)
    eb = _linalg.equality_basis(
        As, dA * b, t.rank_tol, t.tiny, t.feas, batch_axis, valid & ~jnp.asarray(skip)
    )
    P = _Problem(
        cE * cs,
        As,
        dA * b,
        Gs,
        hs,
        row_on,
        ml,
        mu,
        dA,
        dG,
        E,
        cs,
        eb.Q,
        eb.Rr,
        eb.Ry,
        eb.null,
        Gs @ eb.Q,
        eb.full_rank,
    )
    return P, valid, orig, eb.consistent, eb.b_perp


def _kkt_kind(opts: LPOptions) -> str:
    """``opts.kkt``, with ``"auto"`` resolved: nullspace on the CPU, lu elsewhere."""
    if opts.kkt != "auto":
        return opts.kkt
    return "nullspace" if jax.default_backend() == "cpu" else "lu"


def _begin(c, A, b, G, h, lb, ub, opts: LPOptions, batch_axis=None, skip=None):
    """Canonical problem, IPM loop state and the original data of one LP (``skip``:
    decided already, so it does not iterate)."""
    t = opts.resolved(c.dtype)
    kind = _kkt_kind(opts)
    # With ``skip`` this runs inside a lax.cond branch, where a psum over the vmap fails
    # to trace under linearisation (jax 0.10): the range test then always runs.
    axis, discard = (batch_axis, False) if skip is None else (None, skip)
    P, valid, orig, consistent, b_perp = _canonicalise(c, A, b, G, h, lb, ub, opts, axis, discard)
    norms = _scales(orig)

    st0 = _initial_point(P, kind, t, opts.refine)
    # Inconsistent redundant equalities: b ∉ range(A). The residual direction is an exact
    # Farkas certificate (Aᵀy = 0, bᵀy = −1), so no iteration is needed.
    y_cert = -b_perp / jnp.maximum(b_perp @ b_perp, t.tiny)
    status0 = jnp.select(
        [~valid, ~consistent],
        [LPStatus.INVALID_INPUT, LPStatus.PRIMAL_INFEASIBLE],
        _classify(_metrics(P, st0, t, norms), st0, t),
    ).astype(jnp.int32)
    restart = _restart(st0)
    st0, status0, _ = restart(st0, status0)
    st0 = st0._replace(
        y=jnp.where(valid & ~consistent, y_cert, st0.y),
        z=jnp.where(valid & ~consistent, 0.0, st0.z),
        status=status0,
    )
    carry = _ipm.start(lambda st: _metrics(P, st, t, norms), st0, t)
    if skip is not None:
        carry = _ipm.only_running(carry, ~skip)
    return (P, norms, restart), carry, orig


def _advance(problem, carry, cap, opts: LPOptions, batch_axis: str | None = None):
    """IPM steps from ``carry`` until the LP is decided or ``iteration ≥ cap``.

    With ``kkt="nullspace"`` in float64, inside the vmap named ``batch_axis``, an LP whose equality
    rows have full rank iterates on the ``full_rank`` KKT path and the others on the
    masked one, each whatever else is in its chunk (:func:`_ipm.by_kind`; a chunk of
    one kind runs one loop). Both paths solve the same systems.
    """
    P, norms, restart = problem
    t = opts.resolved(P.c.dtype)
    kind = _kkt_kind(opts)

    def run(kind, carry):
        return _ipm.advance(
            lambda st: _ipm_step(P, st, kind, t, opts),
            lambda st: _metrics(P, st, t, norms),
            lambda mt, st: _classify(mt, st, t),
            carry,
            cap,
            t,
            LPStatus.SOLVED,
            LPStatus.NUMERICAL_ERROR,
            restart,
        )

    if kind != "nullspace" or P.c.dtype != jnp.float64:
        # float64 only: in float32 the full-rank path solves fewer LPs than the float32
        # accuracy test requires (docs/benchmarks.md).
        return run(kind, carry)
    return _ipm.by_kind(
        P.full_rank,
        _ipm.running(carry),
        batch_axis,
        functools.partial(run, "full_rank"),
        functools.partial(run, "nullspace"),
        carry,
        _ipm.only_running,
    )


def _solve_one(
    c, A, b, G, h, lb, ub, max_iter, opts: LPOptions, batch_axis=None
) -> tuple[_Raw, tuple]:
    """One LP: the exact line path where it applies and decides, else the IPM.

    In the vmap named ``batch_axis`` the IPM runs only in chunks with an LP the line
    path left undecided, and only on those LPs; an LP's result never depends on the
    others in its chunk.
    """
    n, p = c.shape[0], A.shape[0]
    if not (opts.exact_line and _lp_line.applies(n, p)):
        return _solve_ipm(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis)
    orig, valid = _orig_from_data(c, A, b, G, h, lb, ub)
    line, decided = _line_result(orig, valid, opts.resolved(c.dtype))

    def ipm(_):
        raw, _ = _solve_ipm(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis, skip=decided)
        return jax.tree.map(lambda u, v: jnp.where(decided, u, v), line, raw)

    raw = _ipm.by_kind(decided, jnp.ones((), bool), batch_axis, lambda _: line, ipm, None)
    return raw, orig


def _solve_ipm(c, A, b, G, h, lb, ub, max_iter, opts: LPOptions, batch_axis=None, skip=None):
    problem, carry, orig = _begin(c, A, b, G, h, lb, ub, opts, batch_axis, skip)
    carry = _advance(problem, carry, max_iter, opts, batch_axis)
    return _end(problem, carry, orig, opts)


def _line_result(orig, valid: Array, t: _Tols) -> tuple[_Raw, Array]:
    """The line path's result (``_lp_line``) and whether it is accepted: invalid data,
    or an optimum that passes the re-check at the IPM's own tolerances (not the 10×
    band :func:`_finish` allows an IPM result, which in float32 would widen the tail of
    the line path's objective errors)."""
    cand = _lp_line.line_candidate(orig, valid, t.feas, t.rank_tol, t.tiny)
    raw = _Raw(cand.x, cand.y, cand.zhat, cand.shat, cand.status, jnp.zeros((), jnp.int32))
    pres, dres, gap, _ = _recheck(raw, orig, t)
    solved_ok = (pres <= t.feas) & (dres <= t.feas) & (gap <= t.gap)
    decided = (cand.status == LPStatus.INVALID_INPUT) | (
        (cand.status == LPStatus.SOLVED) & solved_ok
    )
    return raw, decided


def _polished(
    P: _Problem, st: IPMState, status: Array, t: _Tols, sc: _Scales
) -> tuple[IPMState, Array]:
    r"""Certificates read off an iterate the IPM could not finish (NUMERICAL_ERROR or
    MAX_ITERATIONS, ``status``): the state with the certificate in place, and its status.

    Near an infeasibility certificate the KKT systems grow ill-conditioned (τ → 0) and
    a step can stall one digit short of the test. A certificate is checkable whatever
    produced it, so the iterate's is made exact where it can be:

    * Farkas: the duals on their support S (z_i ≥ 10⁻⁶ max z) are projected onto the
      null space of :math:`M = [A^\top\; \hat G_S^\top]`,
      :math:`v \leftarrow v - M^\top (M M^\top + \delta I)^{-1} M v` (two passes),
      which keeps bᵀy + ĥᵀz near its value and makes Aᵀy + Ĝᵀz vanish;
    * ray: x is projected onto null(A) (the QR basis), with s = max(−Ĝx, 0).

    Each is kept only if it passes the same test as an iterate's certificate
    (:func:`_metrics`, z ≥ 0 on the rows present); else the state and status are
    unchanged.
    """
    n = P.c.shape[0]
    dt = P.c.dtype
    zr = st.z * P.row_on
    on = (zr >= 1e-6 * jnp.max(jnp.concatenate([zr, jnp.zeros(1, dt)]))) & (P.row_on > 0)
    S = on.astype(dt)
    H = P.A.T @ P.A + _g_normal(P, S) + t.static_reg * jnp.eye(n, dtype=dt)
    # Pivoted LU (SPD H): a fori_loop on the CPU, cuSOLVER on a GPU; an unrolled
    # Cholesky here would lengthen the whole solver's GPU compile (docs/benchmarks.md).
    fac = _linalg.lu_factor(H)
    y, z = st.y, zr * S
    for _ in range(2):
        w = _linalg.lu_solve(fac, P.A.T @ y + _g_apply_t(P, z))
        y, z = y - P.A @ w, (z - _g_apply(P, w)) * S
    zero = jnp.zeros(1, dt)
    byhz = P.b @ y + (P.h * P.row_on) @ z
    aty = (P.A.T @ y + _g_apply_t(P, z)) / P.E
    farkas = (
        (byhz < 0)
        & jnp.all(z >= 0)
        & (jnp.max(jnp.abs(jnp.concatenate([aty, zero]))) <= -t.infeas * byhz)
    )
    x = P.Q @ (P.null * (P.Q.T @ st.x)) if P.A.shape[0] else st.x
    gx = _g_apply(P, x) * P.row_on
    s = jnp.maximum(-gx, 0.0)
    ctx = P.c @ x / P.cs / sc.cn
    ax = P.A @ x / P.dA / sc.rA if P.A.shape[0] else jnp.zeros(0, dt)
    gxs = _unscale_primal_rows(P, gx + s) / sc.rhat
    ray = (ctx < 0) & (jnp.max(jnp.abs(jnp.concatenate([ax, gxs, zero]))) <= -t.infeas * ctx)
    ray = ray & ~farkas & (st.phase == _ipm.Phase.PROBLEM)
    out = st._replace(
        y=jnp.where(farkas, y, st.y),
        z=jnp.where(farkas, z, jnp.where(ray, jnp.ones_like(st.z), st.z)),
        x=jnp.where(ray, x, st.x),
        s=jnp.where(ray, s, st.s),
    )
    status = jnp.select(
        [farkas, ray], [LPStatus.PRIMAL_INFEASIBLE, LPStatus.DUAL_INFEASIBLE], status
    )
    return out, status.astype(jnp.int32)


def _end(problem, carry, orig, opts: LPOptions) -> tuple[_Raw, tuple]:
    """The raw result in original units (or the normalised certificate), and ``orig``."""
    P, sc, _restart_fn = problem
    st = carry[0]
    n, p = P.c.shape[0], P.A.shape[0]
    c = P.c
    t = opts.resolved(c.dtype)
    oc, _oA, ob, _oG, oh, olb, oub, g_on, _has_lb, _has_ub = orig
    status = jnp.where(st.status == RUNNING, LPStatus.MAX_ITERATIONS, st.status).astype(jnp.int32)
    unfinished = (status == LPStatus.MAX_ITERATIONS) | (status == LPStatus.NUMERICAL_ERROR)
    st_c, status_c = _polished(P, st, status, t, sc)
    st = jax.tree.map(lambda a, b: jnp.where(unfinished, a, b), st_c, st)
    status = jnp.where(unfinished, status_c, status)
    # Phase 1 (_restart) found the LP feasible: it is unbounded along the kept ray.
    unbounded = (st.phase == _ipm.Phase.FEASIBILITY) & (status == LPStatus.SOLVED)
    status = jnp.where(unbounded, LPStatus.DUAL_INFEASIBLE, status).astype(jnp.int32)
    st = st._replace(x=jnp.where(unbounded, st.ray, st.x), s=jnp.where(unbounded, st.ray_s, st.s))

    # Back to original units.
    tau = jnp.maximum(st.tau, t.tiny)
    E, cs = P.E, P.cs
    dhat = jnp.concatenate([P.dG, 1.0 / E, 1.0 / E])  # ĥ_orig = ĥ_scaled / dhat
    x_opt = E * st.x / tau
    y_opt = P.dA * st.y / (cs * tau)
    z_opt = dhat * st.z / (cs * tau) * P.row_on
    s_opt = st.s / dhat / tau * P.row_on

    # Certificates, normalised.
    hz_orig = jnp.concatenate([oh * g_on, -olb, oub])
    y_c = P.dA * st.y
    z_c = dhat * st.z * P.row_on
    nrm = -(ob @ y_c + hz_orig @ z_c)
    nrm = jnp.where(nrm > 0, nrm, 1.0)
    x_r = E * st.x
    cx = oc @ x_r
    cx = jnp.where(cx < 0, -cx, 1.0)

    is_ = lambda s_: status == s_  # noqa: E731
    zero_n = jnp.zeros(n, c.dtype)
    x = jnp.select(
        [
            is_(LPStatus.PRIMAL_INFEASIBLE),
            is_(LPStatus.DUAL_INFEASIBLE),
            is_(LPStatus.INVALID_INPUT),
        ],
        [zero_n, x_r / cx, zero_n],
        x_opt,
    )
    y = jnp.select(
        [
            is_(LPStatus.PRIMAL_INFEASIBLE),
            is_(LPStatus.DUAL_INFEASIBLE) | is_(LPStatus.INVALID_INPUT),
        ],
        [y_c / nrm, jnp.zeros(p, c.dtype)],
        y_opt,
    )
    zh = jnp.select(
        [
            is_(LPStatus.PRIMAL_INFEASIBLE),
            is_(LPStatus.DUAL_INFEASIBLE) | is_(LPStatus.INVALID_INPUT),
        ],
        [z_c / nrm, jnp.zeros_like(z_c)],
        z_opt,
    )
    sh = jnp.where(is_(LPStatus.SOLVED), s_opt, jnp.zeros_like(s_opt))
    raw = _Raw(x, y, zh, sh, status, st.iteration)
    return raw, orig


def _recheck(raw: _Raw, orig, t: _Tols):
    """Independent residuals of the returned point on the original data."""
    oc, oA, ob, oG, oh, olb, oub, g_on, has_lb, has_ub = orig
    n, m = oc.shape[0], oG.shape[0]
    x, y, zh = raw.x, raw.y, raw.zhat
    z, zl, zu = zh[:m], zh[m : m + n], zh[m + n :]
    zero = jnp.zeros(1, x.dtype)
    sc = _scales(orig)
    viol = jnp.concatenate(
        [
            jnp.abs(oA @ x - ob) / sc.rA,
            jnp.maximum(oG @ x - oh, 0.0) * g_on / sc.rhat[:m],
            jnp.maximum(olb - x, 0.0) * has_lb,
            jnp.maximum(x - oub, 0.0) * has_ub,
            zero,
        ]
    )
    pres = jnp.max(viol) / (1 + sc.bn)
    rd = oc + oA.T @ y + oG.T @ z - zl + zu
    dres = jnp.max(jnp.abs(jnp.concatenate([rd, zero]))) / (2 * sc.cn)
    pobj = oc @ x
    dobj = -(ob @ y) - (oh * g_on) @ z + olb @ zl - oub @ zu
    gap = _ipm.relative_gap(pobj, dobj, sc.cn)
    return pres, dres, gap, pobj


def _finish(raw: _Raw, orig, opts: LPOptions) -> LPSolution:
    t = opts.resolved(raw.x.dtype)
    n = raw.x.shape[0]
    m = orig[3].shape[0]
    pres, dres, gap, pobj = _recheck(raw, orig, t)
    status = raw.status
    ok = (pres <= 10 * t.feas) & (dres <= 10 * t.feas) & (gap <= 10 * t.gap)
    status = jnp.where((status == LPStatus.SOLVED) & ~ok, LPStatus.NUMERICAL_ERROR, status)
    objective = jnp.select(
        [
            status == LPStatus.PRIMAL_INFEASIBLE,
            status == LPStatus.DUAL_INFEASIBLE,
            status == LPStatus.INVALID_INPUT,
        ],
        [jnp.inf, -jnp.inf, jnp.nan],
        pobj,
    ).astype(raw.x.dtype)
    zh = raw.zhat
    return LPSolution(
        x=raw.x,
        y=raw.y,
        z=zh[:m],
        z_lower=zh[m : m + n],
        z_upper=zh[m + n :],
        objective=objective,
        status=status.astype(jnp.int32),
        iterations=raw.iterations,
        primal_residual=pres,
        dual_residual=dres,
        gap=gap,
    )


# ----------------------------------------------------------------------------
# Implicit differentiation


@functools.partial(jax.custom_vjp, nondiff_argnums=(8, 9))
def _solve_diff(c, A, b, G, h, lb, ub, max_iter, opts: LPOptions, batch_axis):
    raw, _ = _solve_one(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis)
    return raw


def _solve_diff_fwd(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis):
    raw, orig = _solve_one(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis)
    return raw, (raw, orig)


def _solve_diff_bwd(opts, batch_axis, res, g):
    raw, orig = res
    oc, oA, _ob, oG, _oh, _olb, _oub, g_on, has_lb, has_ub = orig
    n, p, m = oc.shape[0], oA.shape[0], oG.shape[0]
    M = m + 2 * n
    dt = oc.dtype
    x, y, zh, sh = raw.x, raw.y, raw.zhat, raw.shat
    I = jnp.eye(n, dtype=dt)
    Ghat = jnp.concatenate([oG * g_on[:, None], -I * has_lb[:, None], I * has_ub[:, None]])
    on = jnp.concatenate([g_on, has_lb, has_ub])
    # Masked rows, and rows with no multiplier at the exact path's vertex (z = 0 and
    # s = 0: treated as inactive, the one-sided derivative): z = 0, s = 1 keeps the
    # system nonsingular and decoupled.
    zh = jnp.where(on, zh, 0.0)
    sh = jnp.where(on & ((zh != 0) | (sh > 0)), sh, 1.0)
    eps = 1e-13 if dt == jnp.float64 else 1e-7
    # Jᵀ λ = −g for F = [c + Aᵀy + Ĝᵀz ; Ax − b ; z∘(Ĝx − ĥ)].
    JT = jnp.block(
        [
            [jnp.zeros((n, n), dt), oA.T, Ghat.T * zh[None, :]],
            [oA, -eps * jnp.eye(p, dtype=dt), jnp.zeros((p, M), dt)],
            [Ghat, jnp.zeros((M, p), dt), -jnp.diag(sh)],
        ]
    )
    gz = jnp.where(on, g.zhat, 0.0)
    rhs = -jnp.concatenate([g.x, g.y, gz])
    lam = _linalg.lu_solve(_linalg.lu_factor(JT), rhs)
    l1, l2, l3 = lam[:n], lam[n : n + p], lam[n + p :]
    ok = raw.status == LPStatus.SOLVED
    mask = lambda a: jnp.where(ok & jnp.all(jnp.isfinite(lam)), a, jnp.zeros_like(a))  # noqa: E731
    g_c = l1
    g_b = -l2
    g_hhat = -zh * l3
    g_A = jnp.outer(y, l1) + jnp.outer(l2, x)
    g_Ghat = jnp.outer(zh, l1) + jnp.outer(zh * l3, x)
    g_G = g_Ghat[:m] * g_on[:, None]
    g_h = g_hhat[:m] * g_on
    g_lb = -g_hhat[m : m + n] * has_lb
    g_ub = g_hhat[m + n :] * has_ub
    return (*(mask(a) for a in (g_c, g_A, g_b, g_G, g_h, g_lb, g_ub)), None)


_solve_diff.defvjp(_solve_diff_fwd, _solve_diff_bwd)


def _solve_single(c, A, b, G, h, lb, ub, max_iter, opts: LPOptions, batch_axis=None) -> LPSolution:
    raw = _solve_diff(c, A, b, G, h, lb, ub, max_iter, opts, batch_axis)
    # The re-check and the objective are ordinary differentiable functions of (x, data).
    orig, _ = _orig_from_data(c, A, b, G, h, lb, ub)
    return _finish(raw, orig, opts)


def _orig_from_data(c, A, b, G, h, lb, ub):
    """The masked original data, as :func:`_canonicalise` builds it (differentiable)."""
    # Finite data, h and ub < +inf allowed, lb > −inf: a · 0 is NaN exactly where a is
    # NaN or ±inf, so one sum of zeros tests every entry (a float reduction, which XLA
    # vectorises better than reductions of booleans).
    zeros = (c, A, b, G, jnp.minimum(h, 0.0), jnp.maximum(lb, 0.0), jnp.minimum(ub, 0.0))
    valid = sum(jnp.sum(lax.stop_gradient(a) * 0.0) for a in zeros) == 0.0
    z0 = lambda a: jnp.where(valid, a, jnp.zeros_like(a))  # noqa: E731
    c, A, b, G = z0(c), z0(A), z0(b), z0(G)
    g_on = (h < INF_BOUND) & valid
    G = G * g_on[:, None]
    h = jnp.where(g_on, h, 1.0)
    has_lb = (lb > -INF_BOUND) & valid
    has_ub = (ub < INF_BOUND) & valid
    lbf = jnp.where(has_lb, lb, 0.0)
    ubf = jnp.where(has_ub, ub, 0.0)
    return (c, A, b, G, h, lbf, ubf, g_on, has_lb, has_ub), valid


# ----------------------------------------------------------------------------
# A batch of several chunks (or one large vmap): the line path on all, the IPM on the
# gathered rest


def _round_size(B: int, chunk: int | None) -> int:
    """LPs per IPM round of :func:`_gathered`: the chunk; for one vmap B/64, at least
    min(B, COMPACT_MIN)."""
    if chunk is not None:
        return min(B, chunk)
    return max(min(B, COMPACT_MIN), -(-B // 64))


_FLOATS = tuple(f for f in LPSolution._fields if f not in ("status", "iterations"))


def _line_solution(opts: LPOptions, *data) -> tuple[_Raw, Array, LPSolution]:
    """One LP's line-path result, whether it is decided, and its finished solution."""
    orig, valid = _orig_from_data(*data)
    raw, decided = _line_result(orig, valid, opts.resolved(data[0].dtype))
    return raw, decided, _finish(raw, orig, opts)


def _ipm_solution(max_iter, opts: LPOptions, keep, *data) -> tuple[_Raw, LPSolution]:
    """One LP's IPM result (``keep`` False: an empty slot of the round, not iterated)."""
    c, A, b, G, h, lb, ub = data
    raw, orig = _solve_ipm(c, A, b, G, h, lb, ub, max_iter, opts, _BATCH_AXIS, skip=~keep)
    return raw, _finish(raw, orig, opts)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _gathered(arrays, max_iter, opts: LPOptions, axes, chunk):
    return _gathered_fwd(arrays, max_iter, opts, axes, chunk)[0]


def _gathered_fwd(arrays, max_iter, opts: LPOptions, axes, chunk):
    """The line path on the whole batch (B,) in chunks, then IPM rounds of S =
    ``_round_size(B, chunk)`` LPs, each on the next S it left undecided, until none is
    left.

    Running the IPM in the chunk (or the vmap) that holds an undecided LP would make
    the whole chunk iterate: a few undecided LPs would make most chunks, and in one
    vmap the whole batch, run the IPM (docs/benchmarks.md). Each LP is solved by the
    same path as in :func:`_solve_one`; only its neighbours in the IPM's vmap differ.
    """
    line, decided, sol = _ipm.map_chunks(
        functools.partial(_line_solution, opts), arrays, axes, chunk
    )
    B = decided.shape[0]
    S = _round_size(B, chunk)
    order = jnp.nonzero(~decided, size=B + S, fill_value=B)[0]  # B: an empty slot
    count = jnp.sum(~decided)
    ipm = jax.vmap(
        functools.partial(_ipm_solution, max_iter, opts),
        in_axes=(0, *axes),
        axis_name=_BATCH_AXIS,
    )

    def round_(state):
        r, raw, sol = state
        idx = lax.dynamic_slice(order, (r * S,), (S,))
        safe = jnp.minimum(idx, B - 1)
        data = tuple(a[safe] if ax == 0 else a for a, ax in zip(arrays, axes))
        put = lambda full, part: full.at[idx].set(part, mode="drop")  # noqa: E731
        return r + 1, *jax.tree.map(put, (raw, sol), ipm(idx < B, *data))

    _, raw, sol = lax.while_loop(lambda s: s[0] * S < count, round_, (jnp.int32(0), line, sol))
    return sol, (raw, arrays)


def _gathered_bwd(opts: LPOptions, axes, chunk, res, g):
    """Per LP: the cotangent through :func:`_finish` (explicit in x and the data), then
    the implicit-differentiation backward (:func:`_solve_diff_bwd`) for the rest;
    data shared by the batch sum their gradients."""
    raw, arrays = res

    def one(r, g_floats, *data):
        def floats(xyzs, data):
            orig, _ = _orig_from_data(*data)
            out = _finish(r._replace(x=xyzs[0], y=xyzs[1], zhat=xyzs[2]), orig, opts)
            return tuple(getattr(out, f) for f in _FLOATS), orig

        _, pull, orig = jax.vjp(floats, (r.x, r.y, r.zhat), data, has_aux=True)
        (gx, gy, gz), g_direct = pull(g_floats)
        g_raw = r._replace(x=gx, y=gy, zhat=gz)
        g_implicit = _solve_diff_bwd(opts, None, (r, orig), g_raw)[:7]
        return tuple(u + v for u, v in zip(g_implicit, g_direct))

    g_floats = tuple(getattr(g, f) for f in _FLOATS)
    grads = _ipm.map_chunks(one, (raw, g_floats, *arrays), (0, 0, *axes), chunk)
    shared = lambda a, ax: a if ax == 0 else jnp.sum(a, axis=0)  # noqa: E731
    return tuple(shared(a, ax) for a, ax in zip(grads, axes)), None


_gathered.defvjp(_gathered_fwd, _gathered_bwd)


def _gathers(arrays, axes, chunk, opts: LPOptions) -> bool:
    """Whether a batch takes :func:`_gathered`: the line path on, LPs of its shape, and
    more than one chunk (one vmap: more than COMPACT_MIN LPs)."""
    if not opts.exact_line or all(ax is None for ax in axes):
        return False
    n, p = arrays[0].shape[-1], arrays[1].shape[-2]
    least = COMPACT_MIN if chunk is None else chunk
    return _lp_line.applies(n, p) and _ipm.batch_size(arrays, axes) > least


# ----------------------------------------------------------------------------
# Public entry point


@_devices.tuned_jit(static_argnames=("opts", "axes", "chunk", "shards"))
def _solve_batched(arrays, max_iter, opts: LPOptions, axes, chunk, shards):
    # Full-precision products: float32 tolerances do not survive TF32 matrix units.
    with jax.default_matmul_precision("highest"):
        if _gathers(arrays, axes, chunk, opts):
            return _devices.over_shards(
                lambda *a: _gathered(a, max_iter, opts, axes, chunk), arrays, axes, shards
            )
        # No phases (_ipm.map_phased): mechanism-sized LPs take few iterations, so a
        # chunk's slowest element costs little, and keeping each chunk's whole solve in
        # cache is faster (docs/benchmarks.md).
        name = _BATCH_AXIS if any(ax == 0 for ax in axes) else None
        return _ipm.map_batch(
            functools.partial(_solve_single, max_iter=max_iter, opts=opts, batch_axis=name),
            arrays,
            axes,
            chunk,
            shards,
            axis_name=name,
        )


def solve_lp(
    c,
    A_eq=None,
    b_eq=None,
    G=None,
    h=None,
    lb=None,
    ub=None,
    *,
    max_iter: int = 50,
    tol_feas: float | None = None,
    tol_gap: float | None = None,
    tol_infeas: float | None = None,
    kkt: str = "auto",
    refine: int = 0,
    ruiz_iters: int = 8,
    exact_line: bool = True,
    chunk: int | None = -1,
    devices: int | None = None,
    validate: bool = False,
) -> LPSolution:
    r"""Solve ``min cᵀx s.t. A_eq x = b_eq, G x ≤ h, lb ≤ x ≤ ub`` (batched).

    Args:
      c: (..., n) cost.
      A_eq, b_eq: (..., p, n) and (..., p) equality constraints (omit both for none).
      G, h: (..., m, n) and (..., m) inequality constraints (omit both for none);
        ``h ≥ 1e20`` drops the row.
      lb, ub: (..., n) bounds; ``±inf`` or ``|bound| ≥ 1e20`` means none. Default free.
      max_iter: IPM iteration cap, reaching it gives MAX_ITERATIONS (a traced value:
        changing it does not recompile; an LP the line path decides reports 0
        iterations).
      tol_feas, tol_gap, tol_infeas, kkt, refine, ruiz_iters, exact_line: see
        :class:`LPOptions`.
      chunk: LPs per vmapped chunk of a ``lax.map`` (results agree to the
        solver's tolerance for any chunk);
        None: one vmap over the batch; -1 (default): ``CPU_CHUNK`` on CPU, one vmap on
        GPU.
      devices: spread the batch over at most this many local devices (None: all of
        the default backend's; CPU cores count only after
        :func:`ihm_jax.use_cpu_cores`), each device getting at least one chunk. Only
        top-level calls on uncommitted data are spread; inside a caller's
        transformation, or on data committed to a device, the call stays on one.
        A batch already split over k ≤ ``devices`` devices along the batch axis (a
        1-D mesh's ``NamedSharding``) is solved where it lies, with no padding or copy.
      validate: if True and the data are concrete (not traced), raise
        :class:`LPInputError` naming the first non-finite entry instead of returning
        INVALID_INPUT for it.

    Leading batch axes broadcast against each other; an array without them is shared by
    every element. Works under ``jit``, ``vmap`` and ``grad``; never raises for bad values
    inside a transformation: each element carries its own ``status``.

    Returns:
      :class:`LPSolution`.
    """
    check_options(
        {"tol_feas": tol_feas, "tol_gap": tol_gap, "tol_infeas": tol_infeas},
        refine=refine,
        ruiz_iters=ruiz_iters,
    )
    arrays, axes, batch_shape = _prepare(c, A_eq, b_eq, G, h, lb, ub)
    if validate:
        from ._validate import validate_lp

        validate_lp(c=c, A_eq=A_eq, b_eq=b_eq, G=G, h=h, lb=lb, ub=ub)
    if kkt not in ("auto", "nullspace", "lu"):
        raise ValueError(f"kkt must be 'auto', 'nullspace' or 'lu', got {kkt!r}")
    cap = iteration_cap(max_iter)  # traced: changing it does not recompile
    opts = LPOptions(
        tol_feas=tol_feas,
        tol_gap=tol_gap,
        tol_infeas=tol_infeas,
        kkt=kkt,
        refine=refine,
        ruiz_iters=ruiz_iters,
        exact_line=exact_line,
    )
    chunk = _devices.resolve_chunk(chunk, CPU_CHUNK)
    B = int(np.prod(batch_shape)) if batch_shape else 0
    sol = _devices.spread(
        lambda a, shards: _solve_batched(a, cap, opts, tuple(axes), chunk, shards),
        arrays,
        axes,
        B,
        chunk,
        devices,
        bucket=True,
    )
    if batch_shape and len(batch_shape) != 1:
        sol = jax.tree.map(lambda a: a.reshape(batch_shape + a.shape[1:]), sol)
    return sol


def _prepare(c, A_eq, b_eq, G, h, lb, ub):
    """Defaults for omitted blocks, shape checks, batch broadcasting (static only)."""
    return prepare(c, A_eq, b_eq, G, h, rows="inequalities", bounds=(lb, ub))
