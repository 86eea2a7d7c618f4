r"""Planar 2R finger: kinematics, differentiated inverse kinematics, Lagrangian dynamics.

Conventions (fixed; ``docs/model.md``):

- World frame at joint 1 (the finger base), x along the ground, y up; gravity
  ``params.gravity``, by default :math:`(0, -9.80665)` m/s² (direction 3π/2).
- :math:`q = (q_1, q_2)`: :math:`q_1` the absolute angle of link 1 from +x,
  :math:`q_2` the elbow angle of link 2 relative to link 1. Link 2's absolute angle is
  :math:`\theta_2 = q_1 + q_2`, so the absolute angular velocities and accelerations are
  :math:`\omega_1 = \dot q_1,\ \omega_2 = \dot q_1 + \dot q_2` and
  :math:`\alpha_1 = \ddot q_1,\ \alpha_2 = \ddot q_1 + \ddot q_2`.
- With :math:`e(\theta) = (\cos\theta, \sin\theta)`: joint 2 at :math:`L_1 e(q_1)`, the
  tip at :math:`L_1 e(q_1) + L_2 e(q_1+q_2)`, the COMs at :math:`l_{c1} e(q_1)` and
  :math:`L_1 e(q_1) + l_{c2} e(q_1+q_2)`.
- T1 acts on link 1 at joint 1; T2 on link 2 at joint 2 with reaction −T2 on link 1, so
  (T1, T2) are the generalised forces of (q1, q2). ``F23`` is the force **on** the
  fingertip (body 2) from the object (body 3).

Everything here is written for one finger state and is pure JAX (jit, vmap, grad);
batch with ``jax.vmap``. Singular and unreachable cases are flagged, never NaN.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "STANDARD_GRAVITY",
    "Elbow",
    "FingerParams",
    "FingerPoints",
    "JointMotion",
    "LinkKinematics",
    "coriolis",
    "coriolis_matrix",
    "fingertip",
    "forward_kinematics",
    "gravity_torque",
    "inverse_dynamics",
    "inverse_kinematics",
    "joint_motion",
    "joint_rates",
    "link_kinematics",
    "mass_matrix",
    "tip_jacobian",
    "tip_jacobian_dot",
]

STANDARD_GRAVITY = 9.80665  # m/s², Tables 2.1–2.3

Elbow = Literal["up", "down"]


def _finite_float(name: str, x: object) -> float:
    """``float(x)`` for a concrete finite number, else a ValueError naming the field."""
    try:
        value = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a finite number, got {x!r}") from err
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {x!r}")
    return value


@dataclasses.dataclass(frozen=True)
class FingerParams:
    """Physical parameters of a planar 2R finger (a pytree: every field is an array).

    Build validated instances with :meth:`create` (or :meth:`thesis`); the plain
    constructor does no checks, so that JAX can rebuild it from traced leaves.

    Attributes:
      l1, l2: link lengths L1, L2 [m].
      lc1, lc2: distance of each link's COM from its proximal joint, along the link [m].
      m1, m2: link masses [kg].
      i1, i2: link inertias about their COMs [kg m²].
      gravity: ``(2,)`` gravitational acceleration in the world frame [m/s²].
    """

    l1: Array
    l2: Array
    lc1: Array
    lc2: Array
    m1: Array
    m2: Array
    i1: Array
    i2: Array
    gravity: Array

    @classmethod
    def create(
        cls,
        l1: float,
        l2: float,
        m1: float,
        m2: float,
        i1: float | None = None,
        i2: float | None = None,
        lc1: float | None = None,
        lc2: float | None = None,
        gravity: ArrayLike | tuple[float, float] = (0.0, -STANDARD_GRAVITY),
    ) -> FingerParams:
        """Validated parameters from floats.

        Defaults: COMs at mid-link (``lc = L/2``) and the thesis's slender-rod inertia
        about the COM, ``I = m L² / 12`` (§2.2.3; gives Table 2.1's 2.667e-4 and
        6.25e-5 kg m²).

        Raises:
          ValueError: a length or mass not finite and > 0, an inertia not finite and
            ≥ 0, a COM distance outside [0, L], or gravity not a finite (2,) vector.
        """
        v = {
            name: _finite_float(f"FingerParams.{name}", x)
            for name, x in (("l1", l1), ("l2", l2), ("m1", m1), ("m2", m2))
        }
        for name, x in v.items():
            if x <= 0:
                raise ValueError(f"FingerParams.{name} must be > 0, got {x!r}")
        optional = {
            "lc1": 0.5 * v["l1"] if lc1 is None else lc1,
            "lc2": 0.5 * v["l2"] if lc2 is None else lc2,
            "i1": v["m1"] * v["l1"] ** 2 / 12.0 if i1 is None else i1,
            "i2": v["m2"] * v["l2"] ** 2 / 12.0 if i2 is None else i2,
        }
        v |= {name: _finite_float(f"FingerParams.{name}", x) for name, x in optional.items()}
        for name in ("i1", "i2"):
            if v[name] < 0:
                raise ValueError(f"FingerParams.{name} must be ≥ 0, got {v[name]!r}")
        for name, length in (("lc1", "l1"), ("lc2", "l2")):
            if not 0 <= v[name] <= v[length]:
                raise ValueError(
                    f"FingerParams.{name} must lie in [0, {length}] = [0, {v[length]!r}], "
                    f"got {v[name]!r}"
                )
        bad_gravity = f"FingerParams.gravity must be a finite (2,) vector, got {gravity!r}"
        try:
            g = np.asarray(gravity, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(bad_gravity) from err
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise ValueError(bad_gravity)
        arrays = {k: jnp.asarray(x, dtype=float) for k, x in v.items()}
        return cls(gravity=jnp.asarray(g, dtype=float), **arrays)

    @classmethod
    def thesis(cls) -> FingerParams:
        """Tables 2.1–2.3: L = (0.08, 0.05) m, m = (0.5, 0.3) kg, rod inertias, mid-link COMs."""
        return cls.create(l1=0.08, l2=0.05, m1=0.5, m2=0.3)


jax.tree_util.register_dataclass(
    FingerParams,
    data_fields=["l1", "l2", "lc1", "lc2", "m1", "m2", "i1", "i2", "gravity"],
    meta_fields=[],
)


class FingerPoints(NamedTuple):
    """Points of the finger in the world frame, each ``(2,)``."""

    joint2: Array
    tip: Array
    com1: Array
    com2: Array


class JointMotion(NamedTuple):
    """Joint motion for a prescribed tip motion.

    Attributes:
      q, qd, qdd: ``(2,)`` joint angles, velocities, accelerations.
      reachable: bool, the tip target lies in the workspace annulus.
      singular: bool, ``|sin q2|`` below tolerance (J not safely invertible).
    """

    q: Array
    qd: Array
    qdd: Array
    reachable: Array
    singular: Array


class LinkKinematics(NamedTuple):
    """Link COM positions/velocities/accelerations ``(2,)`` and absolute ω, α (scalars)."""

    com1: Array
    com2: Array
    vel1: Array
    vel2: Array
    acc1: Array
    acc2: Array
    omega1: Array
    omega2: Array
    alpha1: Array
    alpha2: Array


def _e(theta: Array) -> Array:
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)])


def _e_perp(theta: Array) -> Array:
    """d e(θ) / dθ = e(θ + π/2)."""
    return jnp.stack([-jnp.sin(theta), jnp.cos(theta)])


def forward_kinematics(params: FingerParams, q: ArrayLike) -> FingerPoints:
    """Joint 2, fingertip and link COM positions.

    Args:
      params: finger parameters.
      q: ``(2,)`` joint angles (q1 absolute, q2 relative).

    Returns:
      :class:`FingerPoints`, each ``(2,)`` in the world frame.
    """
    q = jnp.asarray(q)
    e1, e12 = _e(q[0]), _e(q[0] + q[1])
    joint2 = params.l1 * e1
    return FingerPoints(
        joint2=joint2,
        tip=joint2 + params.l2 * e12,
        com1=params.lc1 * e1,
        com2=joint2 + params.lc2 * e12,
    )


def fingertip(params: FingerParams, q: ArrayLike) -> Array:
    """Fingertip position ``(2,)``: :math:`L_1 e(q_1) + L_2 e(q_1 + q_2)`."""
    return forward_kinematics(params, q).tip


def _safe_angle(p: Array) -> Array:
    """atan2(p_y, p_x), with finite gradient at the origin (double where)."""
    at_origin = jnp.sum(p**2) == 0
    ps = jnp.where(at_origin, jnp.array([1.0, 0.0], dtype=p.dtype), p)
    return jnp.where(at_origin, 0.0, jnp.arctan2(ps[1], ps[0]))


def inverse_kinematics(
    params: FingerParams, tip: ArrayLike, elbow: Elbow = "up", tol: float = 1e-12
) -> tuple[Array, Array]:
    r"""Joint angles that put the fingertip at ``tip``, on the chosen elbow branch.

    .. math::

        \cos q_2 = \frac{x^2 + y^2 - L_1^2 - L_2^2}{2 L_1 L_2}, \qquad
        q_1 = \operatorname{atan2}(y, x) - \operatorname{atan2}(L_2\sin q_2,\ L_1 + L_2\cos q_2)

    ``elbow="up"`` takes :math:`q_2 = -\arccos(\cdot) \le 0`: joint 2 lies on the
    counter-clockwise side of the base→tip line (above it for a target on +x, the
    finger pressing down on an object beside its base). ``"down"`` takes
    :math:`q_2 \ge 0`.

    Outside the annulus :math:`|L_1 - L_2| \le r \le L_1 + L_2` the cosine is clipped
    to ±1: the finger points straight at (or folds straight back towards) the target,
    which is the nearest reachable tip position, and ``reachable`` is False. Values
    and gradients stay finite everywhere (arccos and atan2 behind a double where);
    at the clipped boundary the gradient of q2 is zero.

    Args:
      params: finger parameters.
      tip: ``(2,)`` target in the world frame.
      elbow: static branch, ``"up"`` or ``"down"``.
      tol: slack on ``|cos q2| ≤ 1`` for the reachable flag.

    Returns:
      ``(q (2,), reachable ())``.
    """
    if elbow not in ("up", "down"):
        raise ValueError(f"elbow must be 'up' or 'down', got {elbow!r}")
    p = jnp.asarray(tip)
    l1, l2 = params.l1, params.l2
    c2 = (jnp.sum(p**2) - l1**2 - l2**2) / (2.0 * l1 * l2)
    reachable = jnp.abs(c2) <= 1.0 + tol
    interior = jnp.abs(c2) < 1.0
    c2_safe = jnp.where(interior, c2, 0.0)
    q2_mag = jnp.where(interior, jnp.arccos(c2_safe), jnp.where(c2 > 0, 0.0, jnp.pi))
    q2 = -q2_mag if elbow == "up" else q2_mag
    q1 = _safe_angle(p) - jnp.arctan2(l2 * jnp.sin(q2), l1 + l2 * jnp.cos(q2))
    return jnp.stack([q1, q2]), reachable


def tip_jacobian(params: FingerParams, q: ArrayLike) -> Array:
    r"""Fingertip Jacobian :math:`J = \partial p_{tip} / \partial q`, ``(2, 2)``.

    .. math::

        J = \begin{bmatrix} -L_1 s_1 - L_2 s_{12} & -L_2 s_{12} \\
                              L_1 c_1 + L_2 c_{12} &  L_2 c_{12} \end{bmatrix},
        \qquad \det J = L_1 L_2 \sin q_2
    """
    q = jnp.asarray(q)
    d1, d12 = _e_perp(q[0]), _e_perp(q[0] + q[1])
    return jnp.stack([params.l1 * d1 + params.l2 * d12, params.l2 * d12], axis=1)


def tip_jacobian_dot(params: FingerParams, q: ArrayLike, qd: ArrayLike) -> Array:
    r"""Time derivative :math:`\dot J(q, \dot q)`, ``(2, 2)``.

    .. math::

        \dot J = -\begin{bmatrix} L_1 c_1 \omega_1 + L_2 c_{12}\omega_2 & L_2 c_{12}\omega_2\\
                                  L_1 s_1 \omega_1 + L_2 s_{12}\omega_2 & L_2 s_{12}\omega_2
                  \end{bmatrix}, \quad \omega_1 = \dot q_1,\ \omega_2 = \dot q_1 + \dot q_2
    """
    q, qd = jnp.asarray(q), jnp.asarray(qd)
    w1, w2 = qd[0], qd[0] + qd[1]
    e1, e12 = _e(q[0]), _e(q[0] + q[1])
    col2 = -params.l2 * w2 * e12
    return jnp.stack([-params.l1 * w1 * e1 + col2, col2], axis=1)


def joint_rates(
    params: FingerParams,
    q: ArrayLike,
    tip_vel: ArrayLike,
    tip_acc: ArrayLike,
    singular_tol: float = 1e-6,
) -> tuple[Array, Array, Array]:
    r"""Joint velocities and accelerations for a tip velocity and acceleration.

    .. math:: \dot q = J^{-1}\dot p, \qquad \ddot q = J^{-1}(\ddot p - \dot J \dot q)

    The 2×2 inverse is the adjugate over :math:`\det J = L_1 L_2 \sin q_2`. Where
    :math:`|\sin q_2| <` ``singular_tol`` (near-straight or folded finger) the
    determinant is clamped to ±``singular_tol``·L1·L2 so the outputs stay finite, and
    ``singular`` is True: those values are not to be trusted.

    Args:
      params: finger parameters.
      q: ``(2,)`` joint angles.
      tip_vel, tip_acc: ``(2,)`` tip velocity and acceleration in the world frame.
      singular_tol: threshold on ``|sin q2|``.

    Returns:
      ``(qd (2,), qdd (2,), singular ())``.
    """
    q = jnp.asarray(q)
    pd, pdd = jnp.asarray(tip_vel), jnp.asarray(tip_acc)
    J = tip_jacobian(params, q)
    det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    floor = singular_tol * params.l1 * params.l2
    singular = jnp.abs(jnp.sin(q[1])) < singular_tol
    det_safe = jnp.where(singular, jnp.where(det >= 0, floor, -floor), det)
    adj = jnp.array([[J[1, 1], -J[0, 1]], [-J[1, 0], J[0, 0]]])
    qd = adj @ pd / det_safe
    qdd = adj @ (pdd - tip_jacobian_dot(params, q, qd) @ qd) / det_safe
    return qd, qdd, singular


def joint_motion(
    params: FingerParams,
    tip: ArrayLike,
    tip_vel: ArrayLike,
    tip_acc: ArrayLike,
    elbow: Elbow = "up",
    singular_tol: float = 1e-6,
) -> JointMotion:
    """Inverse kinematics and its derivatives along a prescribed tip motion.

    :func:`inverse_kinematics` for ``q``, then :func:`joint_rates` for ``qd, qdd``.
    Exact: no finite differences (the thesis finite-differences q(t) instead, §2.3.1).
    """
    q, reachable = inverse_kinematics(params, tip, elbow)
    qd, qdd, singular = joint_rates(params, q, tip_vel, tip_acc, singular_tol)
    return JointMotion(q=q, qd=qd, qdd=qdd, reachable=reachable, singular=singular)


def link_kinematics(
    params: FingerParams, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike
) -> LinkKinematics:
    r"""COM positions, velocities, accelerations and absolute ω, α of both links.

    With :math:`e = e(\theta)`, :math:`e^\perp = de/d\theta`:

    .. math::

        r_1 = l_{c1} e_1, \quad v_1 = l_{c1}\omega_1 e_1^\perp, \quad
        a_1 = l_{c1}(\alpha_1 e_1^\perp - \omega_1^2 e_1)

        r_2 = L_1 e_1 + l_{c2} e_{12}, \quad
        a_2 = L_1(\alpha_1 e_1^\perp - \omega_1^2 e_1)
            + l_{c2}(\alpha_2 e_{12}^\perp - \omega_2^2 e_{12})

    with :math:`\omega_1 = \dot q_1, \omega_2 = \dot q_1 + \dot q_2,
    \alpha_1 = \ddot q_1, \alpha_2 = \ddot q_1 + \ddot q_2`.
    """
    q, qd, qdd = jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)
    th1, th2 = q[0], q[0] + q[1]
    w1, w2 = qd[0], qd[0] + qd[1]
    al1, al2 = qdd[0], qdd[0] + qdd[1]
    e1, e12, p1, p12 = _e(th1), _e(th2), _e_perp(th1), _e_perp(th2)
    l1, lc1, lc2 = params.l1, params.lc1, params.lc2
    acc_joint2 = l1 * (al1 * p1 - w1**2 * e1)
    return LinkKinematics(
        com1=lc1 * e1,
        com2=l1 * e1 + lc2 * e12,
        vel1=lc1 * w1 * p1,
        vel2=l1 * w1 * p1 + lc2 * w2 * p12,
        acc1=lc1 * (al1 * p1 - w1**2 * e1),
        acc2=acc_joint2 + lc2 * (al2 * p12 - w2**2 * e12),
        omega1=w1,
        omega2=w2,
        alpha1=al1,
        alpha2=al2,
    )


def mass_matrix(params: FingerParams, q: ArrayLike) -> Array:
    r"""Joint-space inertia matrix :math:`M(q)`, ``(2, 2)``.

    .. math::

        M_{11} = I_1 + I_2 + m_1 l_{c1}^2 + m_2(L_1^2 + l_{c2}^2 + 2 L_1 l_{c2} \cos q_2),\quad
        M_{12} = I_2 + m_2(l_{c2}^2 + L_1 l_{c2}\cos q_2),\quad
        M_{22} = I_2 + m_2 l_{c2}^2
    """
    q = jnp.asarray(q)
    p = params
    c2 = jnp.cos(q[1])
    m22 = p.i2 + p.m2 * p.lc2**2
    m12 = m22 + p.m2 * p.l1 * p.lc2 * c2
    m11 = p.i1 + p.m1 * p.lc1**2 + p.m2 * p.l1**2 + 2.0 * m12 - m22
    return jnp.array([[m11, m12], [m12, m22]])


def coriolis_matrix(params: FingerParams, q: ArrayLike, qd: ArrayLike) -> Array:
    r"""Coriolis/centrifugal matrix :math:`C(q,\dot q)` from Christoffel symbols, ``(2, 2)``.

    With :math:`h = m_2 L_1 l_{c2} \sin q_2`:
    :math:`C = \begin{bmatrix} -h\dot q_2 & -h(\dot q_1 + \dot q_2)\\ h\dot q_1 & 0\end{bmatrix}`,
    for which :math:`\dot M - 2C` is skew-symmetric.
    """
    q, qd = jnp.asarray(q), jnp.asarray(qd)
    h = params.m2 * params.l1 * params.lc2 * jnp.sin(q[1])
    return jnp.array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], 0.0 * h]])


def coriolis(params: FingerParams, q: ArrayLike, qd: ArrayLike) -> Array:
    r"""The Coriolis/centrifugal **vector** :math:`C(q,\dot q)\,\dot q`, ``(2,)``.

    :math:`(-h(2\dot q_1\dot q_2 + \dot q_2^2),\ h\dot q_1^2)` with
    :math:`h = m_2 L_1 l_{c2}\sin q_2`. The matrix is :func:`coriolis_matrix`.
    """
    return coriolis_matrix(params, q, qd) @ jnp.asarray(qd)


def gravity_torque(params: FingerParams, q: ArrayLike) -> Array:
    r"""Gravity term :math:`g(q) = \partial V / \partial q`, ``(2,)``.

    :math:`V = -m_1\,\mathbf g\cdot r_1 - m_2\,\mathbf g\cdot r_2`, so
    :math:`g(q) = -J_{c1}^\top m_1 \mathbf g - J_{c2}^\top m_2 \mathbf g` with the COM
    Jacobians :math:`J_{c1} = [l_{c1} e_1^\perp,\ 0]`,
    :math:`J_{c2} = [L_1 e_1^\perp + l_{c2} e_{12}^\perp,\ l_{c2} e_{12}^\perp]`. For
    :math:`\mathbf g = (0, -g)`:
    :math:`g_1 = g(m_1 l_{c1} c_1 + m_2(L_1 c_1 + l_{c2} c_{12}))`,
    :math:`g_2 = g\, m_2 l_{c2} c_{12}`.
    """
    q = jnp.asarray(q)
    p = params
    p1, p12 = _e_perp(q[0]), _e_perp(q[0] + q[1])
    f1, f2 = p.m1 * p.gravity, p.m2 * p.gravity
    g1 = -(p.lc1 * p1 @ f1) - (p.l1 * p1 + p.lc2 * p12) @ f2
    g2 = -(p.lc2 * p12 @ f2)
    return jnp.stack([g1, g2])


def inverse_dynamics(
    params: FingerParams,
    q: ArrayLike,
    qd: ArrayLike,
    qdd: ArrayLike,
    tip_force: ArrayLike,
) -> Array:
    r"""Joint torques (T1, T2) for a motion and a contact force on the fingertip.

    .. math:: \tau = M(q)\ddot q + C(q,\dot q)\dot q + g(q) - J(q)^\top F_{23}

    the Euler–Lagrange equations with generalised force :math:`\tau + J^\top F_{23}`.
    This is the independent check of the Newton–Euler equations of links 1 and 2
    (docs/model.md, Eqs 2.23–2.28 corrected).

    Args:
      params: finger parameters.
      q, qd, qdd: ``(2,)`` joint angles, velocities, accelerations.
      tip_force: ``(2,)`` F23, the force on the fingertip exerted by the object.

    Returns:
      ``(2,)`` array ``[T1, T2]``.
    """
    q, qd, qdd = jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)
    f = jnp.asarray(tip_force)
    return (
        mass_matrix(params, q) @ qdd
        + coriolis(params, q, qd)
        + gravity_torque(params, q)
        - tip_jacobian(params, q).T @ f
    )
