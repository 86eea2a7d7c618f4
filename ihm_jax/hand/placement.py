r"""From 2D to 3D: a planned primitive placed in its finger's plane as object wrenches.

The manipulating finger (base pose g_WB) performs the planar primitive in its plane
(Eq 4.1 plus the finger's rotation, :mod:`ihm_jax.hand.model`). Per step, with the
planar object pose (x, y, θ) and its derivatives:

- COM :math:`c = p_B + R_B E (x, y)`, orientation :math:`R = R_B R_x(θ)` (θ turns the
  body about the plane normal :math:`n = R_B e_x`), :math:`\omega = \dot θ n`,
  :math:`\alpha = \ddot θ n`;
- the manipulating finger's force on the object :math:`F_m = R_B E (-F_{23})` at its
  contact :math:`r_m` (F23 is the force on the fingertip);
- the external wrench about the COM that the support fingers resist (Eqs 4.9–4.11
  with the manipulating finger moved into w, §4.2):

.. math::

    w = \begin{bmatrix} F_m + m g - m a \\ (r_m - c) \times F_m - I_3 \alpha\end{bmatrix}
    \quad(\texttt{"newton\_euler"}),\qquad
    w = \begin{bmatrix} F_m + m g \\ (r_m - c) \times F_m\end{bmatrix}
    \quad(\texttt{"static"}, \text{Eq 4.11 as written}).

With "newton_euler" (d'Alembert) the support forces sum to the placed object–ground
force F34 of the planar plan: the ground's work is what the support fingers now do.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .model import Grasp, Hand, contact_frame, plane_normal, vector_to_world
from .model import point_to_world as _point_to_world
from .rigid import rot_x

__all__ = ["WRENCH_MODELS", "PlacedPrimitive", "place_primitive"]

WRENCH_MODELS = ("newton_euler", "static")


class PlacedPrimitive(NamedTuple):
    """The primitive in the hand frame, one row per step (world axes)."""

    com: Array  # (n, 3) object COM
    R: Array  # (n, 3, 3) object orientation (body x depth, y width, z height)
    vel: Array  # (n, 3) COM velocity
    acc: Array  # (n, 3) COM acceleration
    omega: Array  # (n, 3) angular velocity
    alpha: Array  # (n, 3) angular acceleration
    manip_contact: Array  # (n, 3) manipulating finger's contact point
    manip_force: Array  # (n, 3) its force on the object
    ground_force: Array  # (n, 3) the planar plan's F34 (ground on object), placed
    wrench: Array  # (n, 6) external wrench (f, τ) about the COM to be resisted
    support_points: Array  # (n, M, 3) support contact points
    support_frames: Array  # (n, M, 3, 3) support contact frames [t₁ t₂ n] in W


def place_primitive(plan, scene, hand: Hand, grasp: Grasp, wrench: str = "newton_euler"):
    """Place a :class:`~ihm_jax.planner.Plan` (n steps) on the hand.

    Args:
      plan: the planar plan (object_pose/vel/acc (n, 3), tip (n, 2), F23, F34 (n, 2)).
      scene: its :class:`~ihm_jax.dynamics.mechanism.Scene` (mass, inertia).
      hand, grasp: :class:`Hand`, :class:`Grasp` (one grasp, no batch axes).
      wrench: "newton_euler" (default) or "static".

    Returns:
      :class:`PlacedPrimitive`.
    """
    if wrench not in WRENCH_MODELS:
        raise ValueError(f"wrench must be one of {WRENCH_MODELS}, got {wrench!r}")
    base = hand.bases[grasp.manipulator]
    RB = base[:3, :3]
    n = plane_normal(base)
    pose, vel2, acc2 = plan.object_pose, plan.object_vel, plan.object_acc
    to_pt = lambda uv: _point_to_world(base, uv)  # noqa: E731
    to_vec = lambda uv: vector_to_world(base, uv)  # noqa: E731
    com = _rows(to_pt, pose[:, :2])
    R = jnp.einsum("ij,njk->nik", RB, _rows(rot_x, pose[:, 2]))
    vel = _rows(to_vec, vel2[:, :2])
    acc = _rows(to_vec, acc2[:, :2])
    omega = vel2[:, 2:3] * n
    alpha = acc2[:, 2:3] * n
    r_m = _rows(to_pt, plan.tip)
    F_m = _rows(to_vec, -plan.F23)
    F34 = _rows(to_vec, plan.F34)
    m = scene.mass
    f_ext = F_m + m * hand.gravity
    tau_ext = jnp.cross(r_m - com, F_m)
    if wrench == "newton_euler":
        f_ext = f_ext - m * acc
        tau_ext = tau_ext - scene.inertia * alpha
    Qb = _rows(contact_frame, grasp.normals)  # (M, 3, 3) body
    r = jnp.einsum("nij,mj->nmi", R, grasp.contacts)
    Q = jnp.einsum("nij,mjk->nmik", R, Qb)
    return PlacedPrimitive(
        com=com,
        R=R,
        vel=vel,
        acc=acc,
        omega=omega,
        alpha=alpha,
        manip_contact=r_m,
        manip_force=F_m,
        ground_force=F34,
        wrench=jnp.concatenate([f_ext, tau_ext], axis=1),
        support_points=com[:, None, :] + r,
        support_frames=Q,
    )


def _rows(fn, a):
    return jax.vmap(fn)(a)
