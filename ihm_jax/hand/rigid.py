r"""Rigid-body tools in SE(3): rotations, homogeneous transforms, skew, wrench adjoint.

Conventions (thesis §2.1, §4.2):

- :math:`R = R_z(\gamma) R_y(\beta) R_x(\alpha)` (Eq 2.6) from roll–pitch–yaw
  ``rpy = (α, β, γ)`` [rad], each basic rotation by the right-hand rule (Eqs 2.3–2.5).
- :math:`g_{ab} = \begin{bmatrix} R_{ab} & p_{ab}\\ 0 & 1\end{bmatrix}` (Eq 2.2) is the
  pose of frame b in frame a; :math:`g^{-1} = \begin{bmatrix} R^\top & -R^\top p\\
  0 & 1\end{bmatrix}` (Eq 2.8).
- Wrenches are ``(f, τ)``: force first, then moment (Eq 4.14). A wrench :math:`F_c`
  in frame c is the wrench :math:`F_b = \mathrm{Ad}^\top F_c` in frame b with
  :math:`\mathrm{Ad}^\top = \begin{bmatrix} R_{bc} & 0\\ \hat p_{bc} R_{bc} & R_{bc}
  \end{bmatrix}` (Eqs 4.12–4.13; the thesis writes the map from c to b).

Pure JAX, written for one instance (batch with ``jax.vmap``).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "contact_matrix",
    "inverse_transform",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_rpy",
    "skew",
    "transform",
    "transform_point",
    "wrench_adjoint",
]


def rot_x(alpha: ArrayLike) -> Array:
    """Eq 2.3: rotation by α about x, (3, 3)."""
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def rot_y(beta: ArrayLike) -> Array:
    """Eq 2.4: rotation by β about y, (3, 3)."""
    c, s = jnp.cos(beta), jnp.sin(beta)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(gamma: ArrayLike) -> Array:
    """Eq 2.5: rotation by γ about z, (3, 3)."""
    c, s = jnp.cos(gamma), jnp.sin(gamma)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def rotation_rpy(rpy: ArrayLike) -> Array:
    """Eq 2.6: R = R_z(γ) R_y(β) R_x(α) for ``rpy = (α, β, γ)`` (3,), (3, 3)."""
    rpy = jnp.asarray(rpy)
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def transform(R: ArrayLike, p: ArrayLike) -> Array:
    """Eq 2.2: g = [[R, p], [0, 1]], (4, 4) from R (3, 3) and p (3,)."""
    R, p = jnp.asarray(R), jnp.asarray(p)
    top = jnp.concatenate([R, p[:, None]], axis=1)
    bottom = jnp.concatenate([jnp.zeros((1, 3), R.dtype), jnp.ones((1, 1), R.dtype)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def inverse_transform(g: ArrayLike) -> Array:
    """Eq 2.8: g⁻¹ = [[Rᵀ, −Rᵀp], [0, 1]] for g (4, 4) in SE(3)."""
    g = jnp.asarray(g)
    R, p = g[:3, :3], g[:3, 3]
    return transform(R.T, -R.T @ p)


def transform_point(g: ArrayLike, x: ArrayLike) -> Array:
    """g applied to a point x (3,): R x + p (the homogeneous [x; 1] mapped)."""
    g = jnp.asarray(g)
    return g[:3, :3] @ jnp.asarray(x) + g[:3, 3]


def skew(p: ArrayLike) -> Array:
    """Eq 4.4: p̂ (3, 3) with p̂ v = p × v."""
    p = jnp.asarray(p)
    z = jnp.zeros_like(p[0])
    return jnp.array([[z, -p[2], p[1]], [p[2], z, -p[0]], [-p[1], p[0], z]])


def wrench_adjoint(g_bc: ArrayLike) -> Array:
    """Eq 4.13: Adᵀ = [[R, 0], [p̂ R, R]] (6, 6); maps a wrench (f, τ) in frame c to frame b."""
    g = jnp.asarray(g_bc)
    R, p = g[:3, :3], g[:3, 3]
    z = jnp.zeros((3, 3), R.dtype)
    return jnp.block([[R, z], [skew(p) @ R, R]])


def contact_matrix(p: ArrayLike, Q: ArrayLike) -> Array:
    """Eq 4.5: A_i = [Q; p̂ Q] (6, 3): the object wrench of a point-contact force f (in the
    contact frame Q (3, 3), at p (3,) from the reference point). It is the first three
    columns of Adᵀ of the contact frame."""
    Q = jnp.asarray(Q)
    return jnp.concatenate([Q, skew(p) @ Q], axis=0)
