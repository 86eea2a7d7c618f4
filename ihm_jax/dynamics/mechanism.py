r"""The closed four-bar mechanism of a motion primitive, one time step at a time.

Bodies: 1 proximal link, 2 distal link, 3 object, 4 ground. ``F_ij`` is the force on
body i from body j; ``R_ij`` the vector from body i's COM to its joint/contact with j;
``r × f = r_x f_y − r_y f_x`` (docs/model.md). Unknowns, in this order,

    x = [F14x, F14y, F12x, F12y, F23x, F23y, X6, X7, T1, T2]

with ``(X6, X7) = F34`` for rolling, tipping and thesis sliding, and the normal forces
``(N_L, N_R)`` of the two bottom corners for sliding with ``ground_model="edges"``.
The nine equalities are (docs/model.md, "Newton–Euler, written once correctly")

    link 1:  F14 + F12 = m1 (a1 − g)            T1 − T2 + R14×F14 + R12×F12 = I1 α1
    link 2: −F12 + F23 = m2 (a2 − g)            T2 − R21×F12 + R23×F23      = I2 α2
    object: −F23 + F34 = m3 (a3 − g)           −R32×F23 + R34×F34           = I3 α3

For thesis sliding the ground reaction acts at the COM and the object's moment row is
replaced by kinetic friction, ``F34x + s μ_g F34y = 0`` with s = sign(v) (Eq 2.47 with
the sign corrected). For edges sliding each corner carries ``(−s μ_g N_k, N_k)``.
Nine rows, ten unknowns: one free direction, the finger's underactuation.

What the kind decides (the object's motion, its ground contacts and ground force, the
moment row, the ground's inequality rows) is the primitive's :class:`Law`
(:mod:`ihm_jax.dynamics.primitives`); every function here takes one.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .primitives import GROUND_MODELS, KINDS, Kind, Law, law
from .scene import ObjectMotion, Scene, StepGeometry, cross, planning_mu, rotate

__all__ = [
    "CONES",
    "GROUND_MODELS",
    "KINDS",
    "N_EQ",
    "N_INEQ",
    "N_VARS",
    "Kind",
    "Law",
    "ObjectMotion",
    "Scene",
    "StepGeometry",
    "StepLP",
    "assemble",
    "contact_forces",
    "cross",
    "dense_lp",
    "equality_lhs",
    "inequality_lhs",
    "inequality_rhs",
    "law",
    "line_of_solutions",
    "planning_mu",
    "step_geometry",
]

N_VARS = 10
N_EQ = 9
# 2 finger cone, 2 ground, 3 transmission, 4 torque limits, 1 normal-force limit, 2 floors
N_INEQ = 14

CONES = ("world", "contact")


class StepLP(NamedTuple):
    """One step's LP over the physical unknowns x (10,): A x = b, G x ≤ h."""

    A: Array  # (9, 10)
    b: Array  # (9,)
    G: Array  # (14, 10)
    h: Array  # (14,)
    normal: Array  # (2,) world contact normal used by the finger cone
    R34: Array  # (2, 2) ground contact vectors (see ground_contacts)
    slide_sign: Array  # () s in the kinetic friction law (0 when static)


def step_geometry(
    law: Law,
    cone: str,
    scene: Scene,
    *,
    com1: Array,
    com2: Array,
    joint2: Array,
    tip: Array,
    acc1: Array,
    acc2: Array,
    alpha1: Array,
    alpha2: Array,
    motion: ObjectMotion,
) -> StepGeometry:
    """Lever arms, contact normal and Newton–Euler right-hand sides of one step."""
    f = scene.finger
    g = f.gravity
    dt = tip.dtype
    com3 = motion.pose[:2]
    # Kinetic friction sign: motion direction, else the direction it starts to move.
    vx, ax = motion.vel[0], motion.acc[0]
    eps = 1e-12
    s = jnp.where(jnp.abs(vx) > eps, jnp.sign(vx), jnp.where(jnp.abs(ax) > eps, jnp.sign(ax), 0.0))
    moment3 = law.moment_rhs(scene, motion)
    b = jnp.stack(
        [
            f.m1 * (acc1[0] - g[0]),
            f.m1 * (acc1[1] - g[1]),
            f.i1 * alpha1,
            f.m2 * (acc2[0] - g[0]),
            f.m2 * (acc2[1] - g[1]),
            f.i2 * alpha2,
            scene.mass * (motion.acc[0] - g[0]),
            scene.mass * (motion.acc[1] - g[1]),
            moment3,
        ]
    ).astype(dt)
    # Finger cone about the contact normal n (world y for the thesis's cone).
    n = jnp.array([0.0, 1.0], dt) if cone == "world" else rotate(motion.pose[2], scene.normal)
    return StepGeometry(
        R14=-com1,
        R12=joint2 - com1,
        R21=joint2 - com2,
        R23=tip - com2,
        R32=tip - com3,
        R34=law.ground_contacts(scene, motion.pose),
        b=b,
        normal=n.astype(dt),
        slide_sign=s.astype(dt),
    )


def equality_lhs(law: Law, scene: Scene, geo: StepGeometry, x: Array) -> Array:
    """A x (9,): the Newton–Euler rows of the module docstring, in that order; the
    ground force and the object's moment row are the law's."""
    F14, F12, F23, X, T1, T2 = x[0:2], x[2:4], x[4:6], x[6:8], x[8], x[9]
    F34 = law.ground_force(scene, geo, X)
    moment3 = law.moment_row(scene, geo, F23, X)
    return jnp.concatenate(
        [
            F14 + F12,
            jnp.stack([T1 - T2 + cross(geo.R14, F14) + cross(geo.R12, F12)]),
            -F12 + F23,
            jnp.stack([T2 - cross(geo.R21, F12) + cross(geo.R23, F23)]),
            -F23 + F34,
            jnp.stack([moment3]),
        ]
    )


def inequality_lhs(law: Law, scene: Scene, geo: StepGeometry, x: Array, actuation: float) -> Array:
    """G x (14,): finger cone (2), ground (2), transmission (3), torque (4), normal-force
    limit (1), normal-force floors (2: finger, ground).

    The cones use the planning coefficients of :func:`planning_mu`. Ground rows: static
    friction (rolling, tipping), the corners' N ≥ floor (edges sliding) or N ≥ floor
    (thesis sliding); the last row is the ground's floor where its rows 2–3 are a cone.
    ``actuation`` (static ±1) is the sign branch of T2 used by the transmission rows
    ``c_min s T2 ≤ s T1 ≤ c_max s T2, s T2 ≥ 0`` (Eq 2.32 made linear); rows that a
    bound does not use are zero (their h is +inf).
    """
    F23, X, T1, T2 = x[4:6], x[6:8], x[8], x[9]
    n = geo.normal
    t = jnp.stack([n[1], -n[0]])
    mu, mu_g = planning_mu(scene)
    fn = n[0] * F23[0] + n[1] * F23[1]
    ft = t[0] * F23[0] + t[1] * F23[1]
    zero = jnp.zeros_like(T1)
    g2, g3, ground_floor = law.ground_rows(X, mu_g, zero)
    ground = [g2, g3]
    sa = float(actuation)
    cmin, cmax = scene.c_range[0], scene.c_range[1]
    on_min, on_max = jnp.isfinite(cmin), jnp.isfinite(cmax)
    active = on_min | on_max
    transmission = [
        jnp.where(active, -sa * T2, 0.0),
        jnp.where(on_min, sa * (jnp.where(on_min, cmin, 0.0) * T2 - T1), 0.0),
        jnp.where(on_max, sa * (T1 - jnp.where(on_max, cmax, 0.0) * T2), 0.0),
    ]
    return jnp.stack(
        [ft - mu * fn, -ft - mu * fn, *ground, *transmission, T1, -T1, T2, -T2, fn, -fn]
        + [ground_floor]
    )


def inequality_rhs(law: Law, scene: Scene) -> Array:
    """h (14,) of :func:`inequality_lhs` (+inf where a row is unused)."""
    dt = scene.mass.dtype
    zero = jnp.zeros((), dt)
    inf = jnp.asarray(jnp.inf, dt)
    floor = -jnp.asarray(scene.normal_floor, dt)
    h2, h3, ground_floor = law.ground_rhs(floor, zero, inf)
    ground = [h2, h3]
    cmin, cmax = scene.c_range[0], scene.c_range[1]
    on_min, on_max = jnp.isfinite(cmin), jnp.isfinite(cmax)
    lim = scene.torque_limit
    return jnp.stack(
        [
            zero,
            zero,
            *ground,
            jnp.where(on_min | on_max, zero, inf),
            jnp.where(on_min, zero, inf),
            jnp.where(on_max, zero, inf),
            lim[0],
            lim[0],
            lim[1],
            lim[1],
            scene.force_limit,
            floor,
            ground_floor,
        ]
    ).astype(dt)


def _matrix(linear_map, n: int, dt) -> Array:
    """Dense matrix of a linear map of R^n: its columns are the images of e_1 … e_n."""
    return jax.vmap(linear_map, out_axes=1)(jnp.eye(n, dtype=dt))


def dense_lp(law: Law, scene: Scene, geo: StepGeometry, actuation: float) -> StepLP:
    """The step's LP as matrices (for the interior-point path and HiGHS)."""
    dt = geo.b.dtype
    A = _matrix(lambda x: equality_lhs(law, scene, geo, x), N_VARS, dt)
    G = _matrix(lambda x: inequality_lhs(law, scene, geo, x, actuation), N_VARS, dt)
    h = inequality_rhs(law, scene)
    return StepLP(A, geo.b, G, h, geo.normal, geo.R34, geo.slide_sign)


def assemble(
    law: Law,
    cone: str,
    scene: Scene,
    *,
    actuation: float,
    **kinematics: Any,
) -> StepLP:
    """Newton–Euler rows and the friction/sign/transmission/limit rows of one step.

    ``kinematics``: the keyword arguments of :func:`step_geometry`.
    """
    geo = step_geometry(law, cone, scene, **kinematics)
    return dense_lp(law, scene, geo, actuation)


def contact_forces(law: Law, scene: Scene, geo: StepGeometry, x: Array) -> tuple[Array, Array]:
    """F23 (on the finger from the object) and the total ground force F34 on the object."""
    return x[4:6], law.ground_force(scene, geo, x[6:8])


def _dot(u, v):
    """Σ u_i v_i over lists of scalars (no dot op: element-wise under vmap)."""
    return functools.reduce(jnp.add, [a * b for a, b in zip(u, v)])


def _max_abs(u):
    return functools.reduce(jnp.maximum, [jnp.abs(a) for a in u])


def _det3(M) -> Array:
    """Determinant of a 3×3 matrix given as nested lists of scalars."""
    return (
        M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1])
        - M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0])
        + M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0])
    )


def _adj3(M):
    """Adjugate of a 3×3 (nested lists of scalars): M adj(M) = det(M) I."""

    def cof(i, j):
        i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
        return M[i1][j1] * M[i2][j2] - M[i1][j2] * M[i2][j1]

    return [[cof(j, i) for j in range(3)] for i in range(3)]


def line_of_solutions(law: Law, scene: Scene, geo: StepGeometry) -> tuple[Array, Array, Array]:
    """x(t) = x0 + t d solving the nine rows exactly, by block elimination.

    The object rows (6–8) involve only F23 and the ground unknowns: a 3×4 system B
    whose null vector is the generalised cross product of its rows and whose
    minimum-norm particular solution is Bᵀ(BBᵀ)⁻¹b. The link rows then give F12
    (rows 3–4: −F12 + F23), T2 (row 5), F14 (rows 0–1: F14 + F12) and T1 (row 2) in
    turn: each has a unit coefficient on the unknown it determines. Closed-form 3×3
    determinants and adjugates only: element-wise under vmap, no LAPACK.

    Returns:
      (x0 (10,), d (10,), ok ()) with ``ok`` False when the object block is singular.
    """
    dt = geo.b.dtype
    lhs = lambda x: equality_lhs(law, scene, geo, x)  # noqa: E731
    z2 = jnp.zeros(2, dt)
    z1 = jnp.zeros(1, dt)

    def embed(v4, F14=z2, F12=z2, T1=z1, T2=z1):
        return jnp.concatenate([F14, F12, v4, T1, T2])

    B = _matrix(lambda v4: lhs(embed(v4))[6:9], 4, dt)  # (3, 4)
    Bs = [[B[i, j] for j in range(4)] for i in range(3)]  # scalars: element-wise under vmap
    rb = [geo.b[6 + i] for i in range(3)]
    d4 = [
        ((-1) ** j) * _det3([[row[k] for k in range(4) if k != j] for row in Bs]) for j in range(4)
    ]
    BBt = [[_dot(Bs[i], Bs[j]) for j in range(3)] for i in range(3)]
    det = _det3(BBt)
    scale = _max_abs([v for row in Bs for v in row]) ** 6 + 1e-300
    ok = jnp.abs(det) > 1e-13 * scale
    inv_det = 1.0 / jnp.where(ok, det, 1.0)
    w = [_dot(row, rb) * inv_det for row in _adj3(BBt)]  # (BBᵀ)⁻¹ b
    x4 = jnp.stack([_dot([Bs[i][j] for i in range(3)], w) for j in range(4)])
    d4 = jnp.stack(d4) / (_max_abs(d4) + 1e-300)

    def propagate(v4, bb):
        F12 = v4[0:2] - bb[3:5]
        T2 = bb[5] - lhs(embed(v4, F12=F12))[5]
        F14 = bb[0:2] - F12
        T1 = bb[2] - lhs(embed(v4, F14=F14, F12=F12, T2=T2[None]))[2]
        return embed(v4, F14, F12, T1[None], T2[None])

    return propagate(x4, geo.b), propagate(d4, jnp.zeros_like(geo.b)), ok
