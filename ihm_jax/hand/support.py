r"""Support-finger contact forces: the force optimisation problem of §4.2 as an SOCP.

Per instant, M point contacts at p_i (from the object's COM, world axes) with contact
frames Q_i = [t₁ t₂ n_i] (n_i the inward normal) and friction μ_i hold the object
against the external wrench w = (f_ext, τ_ext) about its COM (Eqs 4.2–4.17):

.. math::

    \min_{f, t}\; t \quad\text{s.t.}\quad \sum_i A_i f_i + w = 0,\qquad
    \|(f_{x,i}, f_{y,i})\| \le \mu_i f_{z,i},\qquad \|f_i\| \le t,

with :math:`A_i = [Q_i;\ \hat p_i Q_i]` (Eq 4.5) and f_i in the contact frame, so t is
the largest contact-force norm F^max (Eq 4.16). In the form of
:func:`ihm_jax.opt.solve_socp`, x = [f_1 … f_M, t] (3M+1), ``A_eq = [A_1 … A_M 0]``,
``b_eq = −w`` and the cones are the M friction cones (μf_z, f_x, f_y) then the M
epigraph cones (t, f). With ``out_of_plane="zero"`` M more equality rows
n_Bᵢᵀ Q_i f_i = 0 keep each force in its finger's plane (n_Bᵢ the plane normal).

Two point contacts cannot resist a moment about the line through them: A has rank 5
and a wrench with such a moment is infeasible (certified, not an error).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..opt import SOCPStatus, solve_socp
from ..status import SupportStatus
from ._two_contact import two_contact
from .rigid import contact_matrix

__all__ = [
    "OUT_OF_PLANE",
    "SupportForces",
    "SupportProblem",
    "SupportStatus",
    "solve_support",
    "support_socp",
    "support_status",
]

OUT_OF_PLANE = ("load", "zero")
SOLVERS = ("auto", "socp")


class SupportProblem(NamedTuple):
    """One instant's support-force data (any leading batch axes; M contacts).

    All vectors in world axes; moments about the object's COM.
    """

    p: Array  # (..., M, 3) contact points relative to the COM [m]
    Q: Array  # (..., M, 3, 3) contact frames [t₁ t₂ n], n inward
    mu: Array  # (..., M) friction coefficients
    wrench: Array  # (..., 6) external wrench (f, τ) to be resisted [N, N m]
    plane_normal: Array  # (..., M, 3) normal of each support finger's plane


class SupportForces(NamedTuple):
    """Solved support forces (leading batch axes as the problem's)."""

    f_local: Array  # (..., M, 3) in the contact frames (f_x, f_y tangential, f_z normal)
    f_world: Array  # (..., M, 3) Q_i f_i: the force each finger applies to the object
    max_force: Array  # (...,) F^max = max_i ‖f_i‖ (Eq 4.16)
    cone_margin: Array  # (..., M) μ f_z − ‖(f_x, f_y)‖ (≥ 0 inside the cone)
    out_of_plane: Array  # (..., M) f_world · n_B: the part the planar finger cannot actuate
    wrench_residual: Array  # (...,) max |Σ A_i f_i + w|, from the data
    socp_status: Array  # (...,) SOCPStatus
    iterations: Array  # (...,)


def support_socp(pr: SupportProblem, out_of_plane: str = "load") -> dict:
    """The SOCP data of one instance (no batch axes): c, A_eq, b_eq, G, h."""
    M = pr.mu.shape[-1]
    n = 3 * M + 1
    dt = pr.wrench.dtype
    A = jnp.concatenate(
        [contact_matrix(pr.p[i], pr.Q[i]) for i in range(M)] + [jnp.zeros((6, 1), dt)], axis=1
    )  # Eqs 4.5–4.6
    b = -pr.wrench  # Eq 4.8
    if out_of_plane == "zero":
        rows = jnp.zeros((M, n), dt)
        for i in range(M):
            rows = rows.at[i, 3 * i : 3 * i + 3].set(pr.Q[i].T @ pr.plane_normal[i])
        A = jnp.concatenate([A, rows], axis=0)
        b = jnp.concatenate([b, jnp.zeros(M, dt)])
    G = jnp.zeros((7 * M, n), dt)
    for i in range(M):  # Eq 4.15: h − G x = (μ f_z, f_x, f_y)
        G = G.at[3 * i, 3 * i + 2].set(-pr.mu[i])
        G = G.at[3 * i + 1, 3 * i].set(-1.0)
        G = G.at[3 * i + 2, 3 * i + 1].set(-1.0)
    for i in range(M):  # Eq 4.16: h − G x = (t, f)
        r = 3 * M + 4 * i
        G = G.at[r, n - 1].set(-1.0)
        G = G.at[r + 1 : r + 4, 3 * i : 3 * i + 3].set(-jnp.eye(3, dtype=dt))
    c = jnp.zeros(n, dt).at[n - 1].set(1.0)
    return dict(c=c, A_eq=A, b_eq=b, G=G, h=jnp.zeros(7 * M, dt))


def _measure(pr: SupportProblem, f: Array) -> tuple:
    """World forces, cone margins, out-of-plane parts and the wrench residual of one instance."""
    M = pr.mu.shape[-1]
    fw = jnp.einsum("mij,mj->mi", pr.Q, f)
    wr = sum(contact_matrix(pr.p[i], pr.Q[i]) @ f[i] for i in range(M)) + pr.wrench
    tang = jnp.sqrt(jnp.sum(f[:, :2] ** 2, axis=1))
    margin = pr.mu * f[:, 2] - tang
    oop = jnp.sum(fw * pr.plane_normal, axis=1)
    return fw, margin, oop, jnp.max(jnp.abs(wr))


def solve_support(
    pr: SupportProblem,
    out_of_plane: str = "load",
    *,
    tol: float | None = None,
    solver: str = "auto",
    **socp,
) -> SupportForces:
    """Minimise the largest contact-force norm for every instance, in one batched call.

    Args:
      pr: :class:`SupportProblem` with any leading axes (steps, grasps, …), M static.
      out_of_plane: "load" (the force component normal to a support finger's plane is
        carried by its joint bearings: unconstrained, reported) or "zero" (constrained
        to vanish).
      tol: feasibility and gap tolerance (default 1e-11 in float64, so that the wrench
        balance holds to ≲ 1e-10 N; ``solve_socp``'s own default, 1e-4, in float32).
      solver: "auto": two contacts with the out-of-plane load free are solved in closed
        form (:mod:`ihm_jax.hand._two_contact`: the squeeze along the line through the
        contacts is the one free parameter), and only the instances it leaves
        undecided go to ``solve_socp``; any other problem goes to ``solve_socp``.
        "socp": ``solve_socp`` for every instance.
      **socp: further ``solve_socp`` options (``max_iter``, …).

    Returns:
      :class:`SupportForces` (``iterations`` 0 where the closed form decided). Nothing
      raises inside jit/vmap: read ``socp_status``.
    """
    if out_of_plane not in OUT_OF_PLANE:
        raise ValueError(f"out_of_plane must be one of {OUT_OF_PLANE}, got {out_of_plane!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    batch = pr.wrench.shape[:-1]
    M = pr.mu.shape[-1]
    flat = SupportProblem(
        *jax.tree.map(lambda a, k: a.reshape((-1,) + a.shape[a.ndim - k :]), pr, _CORE)
    )
    if tol is None and pr.wrench.dtype == jnp.float64:
        tol = 1e-11

    def ipm(_=None):
        data = jax.vmap(lambda x: support_socp(x, out_of_plane))(flat)
        sol = solve_socp(**data, q=(3,) * M + (4,) * M, tol_feas=tol, tol_gap=tol, **socp)
        return sol.x[:, : 3 * M].reshape(-1, M, 3), sol.status, sol.iterations

    if solver == "socp" or M != 2 or out_of_plane != "load":
        f, status, iterations = ipm()
    else:
        f, status, iterations = _closed_form_first(flat, 1e-4 if tol is None else tol, ipm)
    fw, margin, oop, resid = jax.vmap(_measure)(flat, f)
    out = SupportForces(
        f_local=f,
        f_world=fw,
        max_force=jnp.max(jnp.linalg.norm(f, axis=-1), axis=-1),
        cone_margin=margin,
        out_of_plane=oop,
        wrench_residual=resid,
        socp_status=status,
        iterations=iterations,
    )
    return jax.tree.map(lambda a: a.reshape(batch + a.shape[1:]), out)


def _closed_form_first(flat: SupportProblem, tol: float, ipm):
    """(f, status, iterations) of a flat batch of two-contact problems: the closed form
    where it decides, ``ipm()`` (the whole batch, run only if some instance is left
    undecided) elsewhere. Outside a transformation the test is made on the host, so
    the SOCP program is neither traced nor run when nothing needs it."""
    tc = _closed_form(flat, tol)
    status = jnp.where(tc.solved, SOCPStatus.SOLVED, SOCPStatus.PRIMAL_INFEASIBLE).astype(jnp.int32)
    decided = tc.solved | tc.infeasible
    zero = jnp.zeros(status.shape, jnp.int32)
    if not isinstance(decided, jax.core.Tracer):
        if bool(jnp.all(decided)):
            return tc.f_local, status, zero
        f_i, st_i, it_i = ipm()
    else:

        def skip(_):
            return jnp.zeros_like(tc.f_local), zero, zero

        f_i, st_i, it_i = jax.lax.cond(jnp.all(decided), skip, ipm, None)
    keep = decided[:, None, None]
    return (
        jnp.where(keep, tc.f_local, f_i),
        jnp.where(decided, status, st_i),
        jnp.where(decided, zero, it_i),
    )


@jax.jit
def _closed_form(flat: SupportProblem, tol):
    """:func:`two_contact` over a flat batch (inside a caller's trace: inlined)."""
    return jax.vmap(lambda p, Q, mu, w: two_contact(p, Q, mu, w, tol))(
        flat.p, flat.Q, flat.mu, flat.wrench
    )


# Core rank of each field (p, Q, mu, wrench, plane_normal): ints in the Array slots.
_CORE = SupportProblem._make((2, 3, 1, 1, 2))


def support_status(socp_status: Array) -> Array:
    """SupportStatus from the SOCP's status (any shape)."""
    return jnp.select(
        [
            socp_status == SOCPStatus.SOLVED,
            socp_status == SOCPStatus.PRIMAL_INFEASIBLE,
            socp_status == SOCPStatus.INVALID_INPUT,
        ],
        [SupportStatus.OK, SupportStatus.INFEASIBLE, SupportStatus.INVALID_INPUT],
        SupportStatus.SOLVER_FAILED,
    ).astype(jnp.int32)
