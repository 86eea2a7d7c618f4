r"""Support forces and joint torques for a whole planned primitive on a hand.

Pipeline (data flow one way): planar :class:`~ihm_jax.planner.Plan` →
:func:`~ihm_jax.hand.placement.place_primitive` (3D poses, wrench per step) → support
fingers' kinematics (each contact in its finger's plane, IK) → one batched
:func:`~ihm_jax.hand.support.solve_support` over all steps (and grasps) → joint torques
τ = Jᵀ f (Eq 4.18) → :class:`SupportPlan`.

The out-of-plane force. A support finger's two joints turn about its plane's normal
n_B, so Jᵀ n_B = 0: the component f·n_B of its contact force produces no joint torque
and cannot be produced by torque. With ``out_of_plane="load"`` (default) it is a
**structural load**: the joint bearings and links carry it, as any planar linkage
carries loads normal to its plane; it is reported (``out_of_plane``, and the bearing
moment |f·n_B|·‖p_tip − p_base‖ it puts on joint 1), never turned into torque. With
``"zero"`` it is a **constraint**: f·n_B = 0 is added to the SOCP.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .. import _devices
from ..dynamics.finger import inverse_dynamics, inverse_kinematics, joint_rates
from ..status import StepStatus
from .model import PLANE, Grasp, Hand, finger_jacobian, finger_params, plane_normal, point_to_plane
from .placement import WRENCH_MODELS, PlacedPrimitive, place_primitive
from .support import (
    OUT_OF_PLANE,
    SOLVERS,
    SupportProblem,
    SupportStatus,
    solve_support,
    support_status,
)

__all__ = ["SupportOptions", "SupportPlan", "support_plan", "support_plan_batch", "support_plans"]


@dataclasses.dataclass(frozen=True)
class SupportOptions:
    """Static choices.

    Attributes:
      wrench: "newton_euler" (the object's inertia included: the supports supply what
        the ground supplied) or "static" (Eq 4.11 as written: gravity and the
        manipulating finger only).
      out_of_plane: "load" (structural, reported) or "zero" (constrained).
      plane_tol: largest distance [m] of a support contact from its finger's plane.
      solver: "auto" (two supports with the out-of-plane load free in closed form, the
        SOCP where that leaves an instance undecided) or "socp" (the SOCP throughout);
        see :func:`~ihm_jax.hand.support.solve_support`.
    """

    wrench: str = "newton_euler"
    out_of_plane: str = "load"
    plane_tol: float = 1e-6
    solver: str = "auto"

    def __post_init__(self):
        if self.wrench not in WRENCH_MODELS:
            raise ValueError(f"SupportOptions.wrench must be one of {WRENCH_MODELS}")
        if self.out_of_plane not in OUT_OF_PLANE:
            raise ValueError(f"SupportOptions.out_of_plane must be one of {OUT_OF_PLANE}")
        if self.solver not in SOLVERS:
            raise ValueError(f"SupportOptions.solver must be one of {SOLVERS}")
        if not self.plane_tol > 0:
            raise ValueError(f"SupportOptions.plane_tol must be > 0, got {self.plane_tol}")


class SupportPlan(NamedTuple):
    """Support forces and torques, one row per step (n steps, M support fingers).

    Forces are those the fingers apply to the object.
    """

    t: Array  # (n,)
    status: Array  # (n,) SupportStatus
    socp_status: Array  # (n,) SOCPStatus
    f_local: Array  # (n, M, 3) support forces in their contact frames (z: normal)
    f_world: Array  # (n, M, 3) support forces in W
    max_force: Array  # (n,) F^max (Eq 4.16)
    cone_margin: Array  # (n, M) μ f_z − ‖f_t‖
    out_of_plane: Array  # (n, M) f · n_B
    bearing_moment: Array  # (n, M) |f · n_B| ‖p_tip − p_base‖ at joint 1 [N m]
    wrench_residual: Array  # (n,) max |Σ A_i f_i + w|
    tau: Array  # (n, M, 2) support joint torques Jᵀ f (Eq 4.18) [N m]
    tau_dynamic: Array  # (n, M, 2) with the finger's own M q̈ + C q̇ + g(q) added
    q: Array  # (n, M, 2) support finger joint angles
    reachable: Array  # (n, M) contact in the finger's workspace and plane
    plane_offset: Array  # (n, M) distance of each contact from its finger's plane
    manip_q: Array  # (n, 2) manipulating finger joint angles (from the plan)
    manip_tau: Array  # (n, 2) its torques (from the plan)
    placed: PlacedPrimitive


def _support_kinematics(hand: Hand, grasp: Grasp, placed: PlacedPrimitive, tol: float):
    """Per support finger: q, q̇, q̈ (n, 2), reachable, plane offset (n,)."""
    rel = placed.support_points - placed.com[:, None, :]
    v = placed.vel[:, None, :] + jnp.cross(placed.omega[:, None, :], rel)
    a = (
        placed.acc[:, None, :]
        + jnp.cross(placed.alpha[:, None, :], rel)
        + jnp.cross(placed.omega[:, None, :], jnp.cross(placed.omega[:, None, :], rel))
    )
    out = []
    for j, i in enumerate(grasp.supports):
        base, params, elbow = hand.bases[i], finger_params(hand, i), hand.elbows[i]
        to_plane = jnp.asarray(PLANE).T @ base[:3, :3].T
        uv, off = jax.vmap(lambda p, b=base: point_to_plane(b, p))(placed.support_points[:, j])
        q, ok = jax.vmap(lambda u, pr=params, e=elbow: inverse_kinematics(pr, u, e))(uv)
        qd, qdd, _ = jax.vmap(lambda qq, vv, aa, pr=params: joint_rates(pr, qq, vv, aa))(
            q, v[:, j] @ to_plane.T, a[:, j] @ to_plane.T
        )
        out.append((q, qd, qdd, ok & (jnp.abs(off) <= tol), off))
    return [jnp.stack(z, axis=1) for z in zip(*out)]


def _problem(plan, scene, hand: Hand, grasp: Grasp, opts: SupportOptions):
    placed = place_primitive(plan, scene, hand, grasp, opts.wrench)
    kin = _support_kinematics(hand, grasp, placed, opts.plane_tol)
    normals = jnp.stack([plane_normal(hand.bases[i]) for i in grasp.supports])
    n = placed.com.shape[0]
    pr = SupportProblem(
        p=placed.support_points - placed.com[:, None, :],
        Q=placed.support_frames,
        mu=jnp.broadcast_to(grasp.mu, (n,) + grasp.mu.shape),
        wrench=placed.wrench,
        plane_normal=jnp.broadcast_to(normals, (n,) + normals.shape),
    )
    return placed, kin, pr


def _finish(plan, hand: Hand, grasp: Grasp, placed, kin, sol) -> SupportPlan:
    q, qd, qdd, reachable, off = kin
    taus, dyn, moments = [], [], []
    for j, i in enumerate(grasp.supports):
        base, params = hand.bases[i], finger_params(hand, i)
        fw = sol.f_world[:, j]
        J = jax.vmap(lambda qq, b=base, pr=params: finger_jacobian(pr, b, qq))(q[:, j])
        tau = jnp.einsum("nij,ni->nj", J, fw)  # Eq 4.18
        f_plane = fw @ (jnp.asarray(PLANE).T @ base[:3, :3].T).T  # in-plane part, planar axes
        tau_d = jax.vmap(lambda a, b, c, f, pr=params: inverse_dynamics(pr, a, b, c, -f))(
            q[:, j], qd[:, j], qdd[:, j], f_plane
        )
        reach = jnp.linalg.norm(placed.support_points[:, j] - base[:3, 3], axis=1)
        taus.append(tau)
        dyn.append(tau_d)
        moments.append(jnp.abs(sol.out_of_plane[:, j]) * reach)
    status = jnp.where(
        reachable.all(axis=1), support_status(sol.socp_status), SupportStatus.UNREACHABLE
    )
    status = jnp.where(plan.status == StepStatus.OK, status, SupportStatus.PRIMITIVE_FAILED)
    status = status.astype(jnp.int32)
    return SupportPlan(
        t=plan.t,
        status=status,
        socp_status=sol.socp_status,
        f_local=sol.f_local,
        f_world=sol.f_world,
        max_force=sol.max_force,
        cone_margin=sol.cone_margin,
        out_of_plane=sol.out_of_plane,
        bearing_moment=jnp.stack(moments, axis=1),
        wrench_residual=sol.wrench_residual,
        tau=jnp.stack(taus, axis=1),
        tau_dynamic=jnp.stack(dyn, axis=1),
        q=q,
        reachable=reachable,
        plane_offset=off,
        manip_q=plan.q,
        manip_tau=plan.tau,
        placed=placed,
    )


def _support_plan(plan, scene, hand, grasp, opts):
    placed, kin, pr = _problem(plan, scene, hand, grasp, opts)
    sol = solve_support(pr, opts.out_of_plane, solver=opts.solver)
    return _finish(plan, hand, grasp, placed, kin, sol)


def _support_plans_over(plan, scene, hand, grasp, opts, axes):
    """Support plans over a batch, ``axes`` = vmap axes of (plan, scene, grasp) (0:
    batched, None: shared): one solve_support call over (batch, steps), so the
    two-contact closed form's fallback runs only if some step of some element needs it
    (under an outer vmap it would run for every element)."""
    pa, sa, ga = axes
    placed, kin, pr = jax.vmap(
        lambda p, sc, g: _problem(p, sc, hand, g, opts), in_axes=(pa, sa, ga)
    )(plan, scene, grasp)
    sol = solve_support(pr, opts.out_of_plane, solver=opts.solver)
    return jax.vmap(
        lambda p, g, pl, k, s: _finish(p, hand, g, pl, k, s), in_axes=(pa, ga, 0, 0, 0)
    )(plan, grasp, placed, kin, sol)


def _support_plan_batch(plan, scene, hand, grasps, opts):
    """One plan, a batch of grasps."""
    return _support_plans_over(plan, scene, hand, grasps, opts, (None, None, 0))


def _support_plans(plans, scenes, hand, grasp, opts):
    """Plans and scenes with a leading batch axis, one grasp."""
    return _support_plans_over(plans, scenes, hand, grasp, opts, (0, 0, None))


_jit = _devices.TunedJit(_support_plan, static_argnames=("opts",))
_jit_batch = _devices.TunedJit(_support_plan_batch, static_argnames=("opts",))
_jit_plans = _devices.TunedJit(_support_plans, static_argnames=("opts",))


def support_plan(plan, scene, hand: Hand, grasp: Grasp, opts=SupportOptions()) -> SupportPlan:
    """Support forces and torques for every step of a planar plan (one jitted call)."""
    return _jit(plan, scene, hand, grasp, opts)


def support_plan_batch(
    plan, scene, hand: Hand, grasps: Grasp, opts=SupportOptions()
) -> SupportPlan:
    """The same for a batch of grasps (leading axis on every array leaf of ``grasps``):
    all grasps × steps go through one ``solve_socp`` call. Fields gain a leading axis."""
    return _jit_batch(plan, scene, hand, grasps, opts)


def support_plans(plans, scenes, hand: Hand, grasp: Grasp, opts=SupportOptions()) -> SupportPlan:
    """The same for a batch of planar plans with their scenes (a leading axis on every
    array leaf of ``plans`` and ``scenes``) held by one grasp: all plans × steps go
    through one ``solve_socp`` call. Fields gain a leading axis."""
    return _jit_plans(plans, scenes, hand, grasp, opts)
