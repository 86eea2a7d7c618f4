r"""The whole hand's closed loop in 3-D, written in JAX: the manipulating finger re-plans
its primitive, the support fingers hold the rest of the object's pose.

Two rates (:class:`HandLoopOptions`):

- **Every control period Δ** (the planar loop's, :mod:`ihm_jax.sim.control`). The
  object's measured 3-D pose is read in the manipulating finger's plane,
  :math:`(x, y) = E^T R_B^T (c - p_B)`, θ the turn of the body's y axis about the plane
  normal :math:`n = R_B e_x`, and their rates, and
  :func:`~ihm_jax.sim.control.control_step` gives the finger's torques and the contact
  force F23 of the step it applies. The support fingers' **nominal forces** balance
  that step (§4.2, :func:`~ihm_jax.hand.support.solve_support`): the object at the
  primitive's pose for the measured path coordinate s (the law's, placed by Eq 4.1),
  the manipulating finger's force :math:`F_m = R_B E(-F_{23})` at its planned contact,
  gravity and the commanded acceleration, as :mod:`ihm_jax.hand.placement` places a
  plan. They are the planned forces of that instant, so a plan's SOCP is what a
  faithful execution applies.
- **Every support period** (default 1 ms). The support fingers add a feedback wrench on
  the object's pose error off the path, and apply :math:`\tau_j = J_j^T f_j + b_j(q,
  \dot q)` (the contact force through the fingertip Jacobian, Eq 4.18, plus the
  finger's own gravity and velocity terms). The error is the twist
  :math:`e = (c - c_d,\ \mathrm{vee}(\tfrac12 (R R_d^T - R_d R^T)))` against the
  primitive's pose :math:`(c_d, R_d)` at the measured s, and :math:`\dot e` its rate.
  The direction the manipulating finger drives, the path's tangent :math:`t = \partial
  (c, \omega)/\partial \dot s`, is projected out in the metric of the grasp's inertia
  W, :math:`P = I - t\,t^T W / (t^T W t)`, and

  .. math:: w_{fb} = -W P (\omega_s^2 e + 2 \zeta_s \omega_s \dot e),\qquad
            \Delta f = G^+ w_{fb},

  with :math:`G = [I\ \cdots\ I;\ \hat r_1 \cdots \hat r_M]` (6, 3M), the world forces'
  wrench about the COM (its pseudo-inverse leaves out what the contacts cannot resist,
  e.g. a moment about the line through two of them). W is the inertia the supports
  move: the object's, :math:`\mathrm{diag}(m I_3, R I_b R^T)`, plus each support
  fingertip's apparent inertia :math:`\Lambda_j = (J_j M_j^{-1} J_j^T)^+` carried by
  the object's twist, :math:`T_j^T \Lambda_j T_j`, :math:`T_j = [I,\ -\hat r_j]`. The
  fingers' links are heavy beside the object (0.8 kg against 0.05 kg in the default
  hand): with the object's inertia alone the gains would be 10–50 × too weak. Once the
  primitive's motion is over, an integral term :math:`-W\omega_s^2\omega_i\int P e\,dt`
  removes the offset a held friction force leaves.

Both functions are pure and jit/vmap-friendly; :mod:`ihm_jax.sim.hand_rollout` drives
them from MuJoCo's C engine, and reads the observations (:class:`HandObservation`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..dynamics.objects import body_point_kinematics
from ..hand.model import PLANE, Grasp, Hand, contact_frame, plane_normal
from ..hand.rigid import rot_x, skew
from ..hand.support import SupportProblem, solve_support, support_status
from ..planner import PlanModel
from ..status import SupportStatus
from .control import ClosedLoopOptions, ControlState, control_step

__all__ = [
    "HandLoopOptions",
    "HandObservation",
    "HandPlant",
    "hand_plant",
    "manipulator_period",
    "support_hold",
    "support_torques",
]


@dataclasses.dataclass(frozen=True)
class HandLoopOptions:
    r"""Settings of the hand's closed loop (static, hashable).

    Attributes:
      loop: the manipulating finger's :class:`~ihm_jax.sim.control.ClosedLoopOptions`
        (its ``period`` is the control period Δ; the plan's dt by default).
      support_period: the support fingers' feedback period [s], a whole number of
        physics steps that divides Δ.
      support_bandwidth: ω_s [rad/s] of the pose-error dynamics the supports impose.
      support_damping: ζ_s.
      support_integral: ω_i [rad/s], the corner of the feedback's integral action on
        the projected pose error, :math:`-W \omega_s^2 \omega_i \int P e\,dt` (0: none),
        once the motion is over: it removes the offset a held friction force leaves.
      lost_force: a finger's normal force below it [N] counts as a lost contact.
    """

    loop: ClosedLoopOptions | None = None
    support_period: float = 1e-3
    support_bandwidth: float = 60.0
    support_damping: float = 1.0
    support_integral: float = 15.0
    lost_force: float = 1e-3

    def __post_init__(self):
        for name in ("support_period", "support_bandwidth", "support_damping", "lost_force"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"HandLoopOptions.{name} must be a finite number > 0, got {v!r}")
        v = self.support_integral
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise ValueError(f"HandLoopOptions.support_integral must be finite and ≥ 0, got {v!r}")


class HandPlant(NamedTuple):
    """What the controller knows of the hand and the grasp (JAX arrays; M supports).

    Attributes:
      base: (4, 4) the manipulating finger's base pose g_WB.
      contacts: (M, 3) support contact points, object body frame.
      frames: (M, 3, 3) their contact frames [t₁ t₂ n] (n inward), body frame.
      mu: (M,) support friction.
      plane_normals: (M, 3) each support finger's plane normal, world.
      mass: () object mass; inertia: (3,) its principal moments (body x, y, z).
      gravity: (3,) world.
    """

    base: Array
    contacts: Array
    frames: Array
    mu: Array
    plane_normals: Array
    mass: Array
    inertia: Array
    gravity: Array


class HandObservation(NamedTuple):
    """The measured state the controller reads (world axes; F fingers of the model).

    Attributes:
      com, vel: (3,) object COM and its velocity.
      R: (3, 3) object orientation; omega: (3,) its angular velocity (world).
      jac: (F, 3, 2) each fingertip's positional Jacobian in its finger's two joints.
      mass: (F, 2, 2) each finger's joint-space inertia.
      bias: (F, 2) each finger's gravity and velocity torques (MuJoCo's qfrc_bias).
    """

    com: Array | np.ndarray
    vel: Array | np.ndarray
    R: Array | np.ndarray
    omega: Array | np.ndarray
    jac: Array | np.ndarray
    mass: Array | np.ndarray
    bias: Array | np.ndarray


def hand_plant(hand: Hand, grasp: Grasp, scene, box_inertia) -> HandPlant:
    """The :class:`HandPlant` of a grasp (``box_inertia`` (3,): the simulated object's
    principal moments, :func:`~ihm_jax.sim.hand3d.object_inertia`)."""
    dt = jnp.asarray(hand.gravity).dtype
    return HandPlant(
        base=jnp.asarray(hand.bases[grasp.manipulator]),
        contacts=jnp.asarray(grasp.contacts),
        frames=jax.vmap(contact_frame)(jnp.asarray(grasp.normals)),
        mu=jnp.asarray(grasp.mu),
        plane_normals=jnp.stack([plane_normal(hand.bases[i]) for i in grasp.supports]),
        mass=jnp.asarray(scene.mass, dt),
        inertia=jnp.asarray(box_inertia, dt),
        gravity=jnp.asarray(hand.gravity),
    )


def _in_plane(plant: HandPlant, obs: HandObservation) -> tuple[Array, Array]:
    """The object's planar pose (x, y, θ) and rate in the manipulating finger's plane."""
    RB, pB = plant.base[:3, :3], plant.base[:3, 3]
    to_plane = jnp.asarray(PLANE, RB.dtype).T @ RB.T
    yb = RB.T @ obs.R[:, 1]
    pose = jnp.concatenate([to_plane @ (obs.com - pB), jnp.arctan2(yb[2], yb[1])[None]])
    vel = jnp.concatenate([to_plane @ obs.vel, (RB[:, 0] @ obs.omega)[None]])
    return pose, vel


def _placed(plant: HandPlant, pose: Array, vel: Array, acc: Array):
    """Planar pose, rate, acceleration (3,) → COM, R, v, ω, a, α in 3-D (Eq 4.1)."""
    RB, pB = plant.base[:3, :3], plant.base[:3, 3]
    E = jnp.asarray(PLANE, RB.dtype)
    n = RB[:, 0]
    return (
        pB + RB @ E @ pose[:2],
        RB @ rot_x(pose[2]),
        RB @ E @ vel[:2],
        vel[2] * n,
        RB @ E @ acc[:2],
        acc[2] * n,
    )


def manipulator_period(
    model: PlanModel,
    cl: ClosedLoopOptions,
    plant: HandPlant,
    t: Array,
    obs: HandObservation,
    state: ControlState,
    first: Array,
) -> tuple[Array, Array, Array, Array, ControlState]:
    """One control period: the manipulating finger's torques and the supports' nominal
    forces (module docstring).

    Returns:
      (tau (2,), f_nominal (M, 3) world forces of the supports on the object, status ()
      StepStatus of the finger's step, support_status () SupportStatus of its SOCP, new
      control state). Where the SOCP fails the supports' nominal forces are zero and
      the status says so.
    """
    pose, vel = _in_plane(plant, obs)
    tau, status, new, _ = control_step(model, cl, t, pose, vel, state, first)
    scene, law = model.primitive.scene, model.options.law
    motion = law.object_motion(scene, pose[0], vel[0], new.a_cmd)
    com, R, _, _, acc, alpha = _placed(plant, motion.pose, motion.vel, motion.acc)
    RB, pB = plant.base[:3, :3], plant.base[:3, 3]
    E = jnp.asarray(PLANE, RB.dtype)
    tip = (
        pB
        + RB
        @ E
        @ body_point_kinematics(motion.pose, motion.vel, motion.acc, scene.contact).position
    )
    F_m = RB @ E @ (-new.F23)
    m = plant.mass
    inertia = R @ jnp.diag(plant.inertia) @ R.T
    wrench = jnp.concatenate(
        [F_m + m * plant.gravity - m * acc, jnp.cross(tip - com, F_m) - inertia @ alpha]
    )
    pr = SupportProblem(
        p=plant.contacts @ R.T,
        Q=jnp.einsum("ij,mjk->mik", R, plant.frames),
        mu=plant.mu,
        wrench=wrench,
        plane_normal=plant.plane_normals,
    )
    sol = solve_support(pr, "load")
    sup = support_status(sol.socp_status)
    f = jnp.where(sup == SupportStatus.OK, sol.f_world, 0.0)
    return tau, f, status, sup, new


def support_torques(
    model: PlanModel,
    opts: HandLoopOptions,
    plant: HandPlant,
    supports: tuple[int, ...],
    obs: HandObservation,
    f_nominal: Array,
    integral: Array,
    integrate: Array,
) -> tuple[Array, Array, Array]:
    """The support fingers' joint torques (M, 2) for one support period, the world
    forces (M, 3) they aim to apply and the updated error integral (6,) (module
    docstring).

    Args:
      supports: index of each support finger in the observation's F (static).
      f_nominal: (M, 3) the period's nominal forces (:func:`manipulator_period`).
      integral: (6,) the projected pose error integrated so far (zeros at the start).
      integrate: () bool, whether this period adds to it (the callers: once the
        primitive's motion is over; through the motion the integral winds up).
    """
    scene, law = model.primitive.scene, model.options.law
    pose, vel = _in_plane(plant, obs)
    zero = jnp.zeros((), pose.dtype)
    ref = law.object_motion(scene, pose[0], vel[0], zero)
    c_d, R_d, v_d, w_d, _, _ = _placed(plant, ref.pose, ref.vel, ref.vel * 0)
    unit = law.object_motion(scene, pose[0], jnp.ones((), pose.dtype), zero)
    _, _, v_t, w_t, _, _ = _placed(plant, unit.pose, unit.vel, unit.vel * 0)
    tangent = jnp.concatenate([v_t, w_t])
    ref6 = (c_d, R_d, v_d, w_d)
    return _feedback(opts, plant, supports, obs, f_nominal, ref6, tangent, integral, integrate)


def support_hold(
    opts: HandLoopOptions,
    plant: HandPlant,
    supports: tuple[int, ...],
    obs: HandObservation,
    com: Array,
    R: Array,
    integral: Array,
) -> tuple[Array, Array, Array, Array]:
    """The support fingers holding the object alone at rest at (com (3,), R (3, 3)), as
    in a switch between primitives: nominal forces from the SOCP against gravity at that
    pose, and the feedback on the whole pose error (no direction left to a manipulating
    finger).

    Returns:
      (tau (M, 2), the world forces (M, 3) aimed at, the updated error integral (6,),
      SupportStatus () of the SOCP).
    """
    dt = jnp.result_type(obs.com)
    pr = SupportProblem(
        p=plant.contacts @ R.T,
        Q=jnp.einsum("ij,mjk->mik", R, plant.frames),
        mu=plant.mu,
        wrench=jnp.concatenate([plant.mass * plant.gravity, jnp.zeros(3, dt)]),
        plane_normal=plant.plane_normals,
    )
    sol = solve_support(pr, "load")
    sup = support_status(sol.socp_status)
    f_nom = jnp.where(sup == SupportStatus.OK, sol.f_world, 0.0)
    z = jnp.zeros(3, dt)
    ref6 = (com, R, z, z)
    tau, f, integral = _feedback(opts, plant, supports, obs, f_nom, ref6, None, integral, True)
    return tau, f, integral, sup


def _feedback(opts, plant, supports, obs, f_nominal, reference, tangent, integral, integrate):
    """τ_j = J_jᵀ (f_nominal + Δf)_j + b_j with Δf = G⁺ w_fb (module docstring);
    ``tangent`` (6,) is the direction left out of the error (None: none)."""
    c_d, R_d, v_d, w_d = reference
    Re = obs.R @ R_d.T
    skew_part = 0.5 * (Re - Re.T)
    e = jnp.concatenate(
        [obs.com - c_d, jnp.stack([skew_part[2, 1], skew_part[0, 2], skew_part[1, 0]])]
    )
    de = jnp.concatenate([obs.vel - v_d, obs.omega - w_d])
    r = plant.contacts @ obs.R.T  # (M, 3) contacts from the COM, world
    eye = jnp.eye(3, dtype=e.dtype)
    W = jax.scipy.linalg.block_diag(plant.mass * eye, obs.R @ jnp.diag(plant.inertia) @ obs.R.T)
    for j, i in enumerate(supports):
        J = obs.jac[i]
        lam = jnp.linalg.pinv(J @ jnp.linalg.solve(obs.mass[i], J.T), hermitian=True)
        T = jnp.concatenate([eye, -skew(r[j])], axis=1)
        W = W + T.T @ lam @ T
    P = jnp.eye(6, dtype=e.dtype)
    if tangent is not None:
        P = P - jnp.outer(tangent, tangent @ W) / (tangent @ W @ tangent)
    w_s, z_s = opts.support_bandwidth, opts.support_damping
    integral = integral + jnp.where(integrate, opts.support_period, 0.0) * (P @ e)
    k_i = w_s * w_s * opts.support_integral
    w_fb = -W @ P @ (w_s * w_s * e + 2.0 * z_s * w_s * de) - W @ (k_i * integral)
    G = jnp.concatenate([jnp.concatenate([eye, skew(rj)], axis=0) for rj in r], axis=1)
    f = f_nominal + (jnp.linalg.pinv(G) @ w_fb).reshape(-1, 3)
    tau = jnp.stack([obs.jac[i].T @ f[j] + obs.bias[i] for j, i in enumerate(supports)])
    return tau, f, integral


manipulator_period_jit = jax.jit(manipulator_period, static_argnames=("cl",))
support_torques_jit = jax.jit(support_torques, static_argnames=("opts", "supports"))
support_hold_jit = jax.jit(support_hold, static_argnames=("opts", "supports"))
