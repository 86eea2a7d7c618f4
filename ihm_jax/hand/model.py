r"""A hand of planar 2R fingers placed in SE(3), and a grasp of a box by that hand.

Each finger acts in its own plane: the yz-plane of its base frame B (pose
:math:`g_{WB}` in the hand/world frame W). A point or vector (u, v) of the finger's
planar model (x along its ground line, y up; :mod:`ihm_jax.dynamics.finger`) is, in B,

.. math:: E\,(u, v) = (0, u, v), \qquad E = \begin{bmatrix}0&0\\1&0\\0&1\end{bmatrix}
   \qquad\text{(Eq 4.1: local x → y, local y → z)}

and in W :math:`p_B + R_B E (u, v)` (points) or :math:`R_B E (u, v)` (vectors). The
plane's normal is :math:`n = R_B e_x`, the axis of both joints.

The object is a box. Its 3D body frame is the planar primitive's body frame embedded the
same way: body x along the box's depth (normal to the manipulating finger's plane),
body y along its width and body z along its height (the planar x, y).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..dynamics.finger import FingerParams, fingertip, tip_jacobian

__all__ = [
    "PLANE",
    "Grasp",
    "Hand",
    "contact_frame",
    "finger_jacobian",
    "finger_params",
    "finger_tip",
    "plane_normal",
    "point_to_plane",
    "point_to_world",
    "vector_to_world",
]

# E of Eq 4.1, (3, 2); NumPy, so that importing the module does not start a JAX backend.
PLANE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@dataclasses.dataclass(frozen=True)
class Hand:
    """Fingers of a hand (a pytree; continuous parameters are arrays, F fingers).

    Attributes:
      bases: (F, 4, 4) base pose g_WB of each finger (Eq 2.2).
      fingers: :class:`FingerParams` with a leading (F,) axis on every leaf (their
        ``gravity`` is unused: the in-plane gravity follows from ``gravity``).
      gravity: (3,) gravitational acceleration in W [m/s²].
      names: finger names (static).
      elbows: inverse-kinematics branch of each finger, "up" or "down" (static).
    """

    bases: Array
    fingers: FingerParams
    gravity: Array
    names: tuple[str, ...]
    elbows: tuple[str, ...]

    @property
    def n_fingers(self) -> int:
        return len(self.names)


jax.tree_util.register_dataclass(
    Hand, data_fields=["bases", "fingers", "gravity"], meta_fields=["names", "elbows"]
)


@dataclasses.dataclass(frozen=True)
class Grasp:
    """Which finger performs the primitive and where the others hold the box (a pytree).

    Points and normals are in the object's 3D body frame (origin at the COM; x depth,
    y width, z height), M support contacts.

    Attributes:
      contacts: (M, 3) support contact points [m].
      normals: (M, 3) unit inward normals (the z axis of each contact frame).
      mu: (M,) friction coefficients of the support contacts.
      depth: () box extent along body x [m].
      manipulator: index of the manipulating finger in the hand (static).
      supports: hand index of the finger at each support contact (static, length M).
    """

    contacts: Array
    normals: Array
    mu: Array
    depth: Array
    manipulator: int
    supports: tuple[int, ...]


jax.tree_util.register_dataclass(
    Grasp,
    data_fields=["contacts", "normals", "mu", "depth"],
    meta_fields=["manipulator", "supports"],
)


def finger_params(hand: Hand, i: int) -> FingerParams:
    """The planar parameters of finger i, with its in-plane gravity Eᵀ R_Bᵀ g."""
    p = jax.tree.map(lambda a: a[i], hand.fingers)
    g2 = jnp.asarray(PLANE).T @ hand.bases[i, :3, :3].T @ hand.gravity
    return dataclasses.replace(p, gravity=g2)


def point_to_world(base: ArrayLike, uv: ArrayLike) -> Array:
    """Eq 4.1 + base pose: p_B + R_B E (u, v), (3,)."""
    base = jnp.asarray(base)
    return base[:3, 3] + base[:3, :3] @ (jnp.asarray(PLANE) @ jnp.asarray(uv))


def vector_to_world(base: ArrayLike, uv: ArrayLike) -> Array:
    """Eq 4.1 + base rotation: R_B E (u, v), (3,) (forces, velocities)."""
    base = jnp.asarray(base)
    return base[:3, :3] @ (jnp.asarray(PLANE) @ jnp.asarray(uv))


def point_to_plane(base: ArrayLike, p: ArrayLike) -> tuple[Array, Array]:
    """(u, v) (2,) of the world point p in the finger's plane, and its signed distance
    from that plane () along n = R_B e_x."""
    base = jnp.asarray(base)
    local = base[:3, :3].T @ (jnp.asarray(p) - base[:3, 3])
    return local[1:], local[0]


def plane_normal(base: ArrayLike) -> Array:
    """n = R_B e_x (3,): the finger plane's normal, the axis of both joints."""
    return jnp.asarray(base)[:3, 0]


def finger_tip(params: FingerParams, base: ArrayLike, q: ArrayLike) -> Array:
    """Fingertip in W (3,) at joint angles q (2,)."""
    return point_to_world(base, fingertip(params, q))


def finger_jacobian(params: FingerParams, base: ArrayLike, q: ArrayLike) -> Array:
    """J = ∂p_tip/∂q in W, (3, 2) = R_B E J_planar. τ = Jᵀ f is Eq 4.18; the component
    of f along the plane normal is in the null space of Jᵀ."""
    base = jnp.asarray(base)
    return base[:3, :3] @ jnp.asarray(PLANE) @ tip_jacobian(params, q)


def contact_frame(normal: ArrayLike) -> Array:
    """Contact frame Q = [t₁ t₂ n] (3, 3) for a unit inward normal n (§4.2: z along n).

    t₁ is the body x axis (box depth) projected onto the tangent plane, or body y where
    n is within ~25° of x; t₂ = n × t₁.
    """
    n = jnp.asarray(normal)
    ex, ey = jnp.eye(3, dtype=n.dtype)[0], jnp.eye(3, dtype=n.dtype)[1]
    a = jnp.where(jnp.abs(n[0]) > 0.9, ey, ex)
    t1 = a - jnp.dot(a, n) * n
    t1 = t1 / jnp.linalg.norm(t1)
    return jnp.stack([t1, jnp.cross(n, t1), n], axis=1)
