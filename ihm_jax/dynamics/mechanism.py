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
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .finger import FingerParams

N_VARS = 10
N_EQ = 9
N_INEQ = 12  # 2 finger cone, 2 ground, 3 transmission, 4 torque limits, 1 normal-force limit

KINDS = ("sliding", "rolling", "tipping")
GROUND_MODELS = ("thesis", "edges")
CONES = ("world", "contact")


@dataclasses.dataclass(frozen=True)
class Scene:
    """Continuous parameters of one primitive (a pytree: every field an array).

    Attributes:
      finger: the 2R finger.
      size: (2,) object width and height [m] (a disk: (2r, 2r)).
      mass, inertia: object mass [kg] and planar inertia about its COM [kg m²].
      start: (2,) object COM at the start of the motion, world frame [m].
      contact: (2,) finger contact point, body vector from the object COM [m].
      normal: (2,) outward contact normal in body axes (unit) for contact-frame cones.
      mu_finger, mu_ground: friction coefficients (finger–object, object–ground).
      c_range: (2,) [c_min, c_max] of the transmission coefficient c = T1/T2 (±inf: none).
      torque_limit: (2,) |T1|, |T2| limits [N m] (inf: none).
      force_limit: () limit on the contact normal force [N] (inf: none).
    """

    finger: FingerParams
    size: Array
    mass: Array
    inertia: Array
    start: Array
    contact: Array
    normal: Array
    mu_finger: Array
    mu_ground: Array
    c_range: Array
    torque_limit: Array
    force_limit: Array


jax.tree_util.register_dataclass(
    Scene,
    data_fields=[f.name for f in dataclasses.fields(Scene)],
    meta_fields=[],
)


class ObjectMotion(NamedTuple):
    """World pose (x, y, θ) of the object COM and its derivatives, each (3,)."""

    pose: Array
    vel: Array
    acc: Array


def object_motion(kind: str, scene: Scene, s: Array, v: Array, a: Array) -> ObjectMotion:
    """Object pose from the primitive's path coordinate (s, ṡ, s̈).

    sliding: s is the COM x.  rolling: s is the centre x, no slip, θ = −(s − s₀)/r
    (clockwise for +x).  tipping: s is the tilt φ (CCW, towards the base) about the
    bottom corner nearest the base, pivot = start − (w/2, h/2).
    """
    zero = jnp.zeros_like(s)
    x0, y0 = scene.start[0], scene.start[1]
    if kind == "sliding":
        return ObjectMotion(
            jnp.stack([s, y0 + zero, zero]), jnp.stack([v, zero, zero]), jnp.stack([a, zero, zero])
        )
    if kind == "rolling":
        r = 0.5 * scene.size[1]
        return ObjectMotion(
            jnp.stack([s, y0 + zero, -(s - x0) / r]),
            jnp.stack([v, zero, -v / r]),
            jnp.stack([a, zero, -a / r]),
        )
    if kind == "tipping":
        rho = 0.5 * scene.size  # COM relative to the pivot at φ = 0
        c, sn = jnp.cos(s), jnp.sin(s)
        rot = jnp.stack([c * rho[0] - sn * rho[1], sn * rho[0] + c * rho[1]])
        perp = jnp.stack([-rot[1], rot[0]])
        pivot = scene.start - rho
        com = pivot + rot
        vel = v * perp
        acc = a * perp - v**2 * rot
        return ObjectMotion(
            jnp.stack([com[0], com[1], s]),
            jnp.stack([vel[0], vel[1], v]),
            jnp.stack([acc[0], acc[1], a]),
        )
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def _rot(theta: Array, r: Array) -> Array:
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * r[0] - s * r[1], s * r[0] + c * r[1]])


def ground_contacts(kind: str, ground_model: str, scene: Scene, pose: Array) -> Array:
    """World vectors R34 from the object COM to its ground contact(s), (2, 2).

    Row 0 is the single contact (or the left corner for edges); row 1 the right corner
    (edges only; otherwise equal to row 0).
    """
    w, h = scene.size[0], scene.size[1]
    if kind == "sliding":
        if ground_model == "edges":
            return jnp.stack([jnp.stack([-0.5 * w, -0.5 * h]), jnp.stack([0.5 * w, -0.5 * h])])
        r = jnp.zeros(2, pose.dtype)  # thesis: reaction at the COM (§2.3.1)
        return jnp.stack([r, r])
    if kind == "rolling":
        r = jnp.stack([jnp.zeros_like(h), -0.5 * h])  # lowest point
        return jnp.stack([r, r])
    # tipping: pivot fixed in the world
    pivot = scene.start - 0.5 * scene.size
    r = pivot - pose[:2]
    return jnp.stack([r, r])


class StepLP(NamedTuple):
    """One step's LP over the physical unknowns x (10,): A x = b, G x ≤ h."""

    A: Array  # (9, 10)
    b: Array  # (9,)
    G: Array  # (12, 10)
    h: Array  # (12,)
    normal: Array  # (2,) world contact normal used by the finger cone
    R34: Array  # (2, 2) ground contact vectors (see ground_contacts)
    slide_sign: Array  # () s in the kinetic friction law (0 when static)


def _cross_coeffs(r: Array) -> Array:
    """Coefficients (c_x, c_y) with r × F = c_x F_x + c_y F_y."""
    return jnp.stack([-r[1], r[0]])


def assemble(
    kind: str,
    ground_model: str,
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
    actuation: float,
) -> StepLP:
    """Newton–Euler rows and the friction/sign/transmission/limit rows of one step.

    ``actuation`` (static ±1) is the sign branch of T2 used by the transmission rows
    ``c_min s T2 ≤ s T1 ≤ c_max s T2, s T2 ≥ 0`` (Eq 2.32 made linear).
    """
    f = scene.finger
    g = f.gravity
    dt = tip.dtype
    com3 = motion.pose[:2]
    R14 = -com1
    R12 = joint2 - com1
    R21 = joint2 - com2
    R23 = tip - com2
    R32 = tip - com3
    R34 = ground_contacts(kind, ground_model, scene, motion.pose)
    z2 = jnp.zeros(2, dt)
    one = jnp.ones((), dt)
    zero = jnp.zeros((), dt)
    I2 = jnp.eye(2, dtype=dt)

    def row(*blocks):
        return jnp.concatenate([jnp.atleast_1d(b) for b in blocks])

    # Kinetic friction sign: motion direction, else the direction it starts to move.
    vx, ax = motion.vel[0], motion.acc[0]
    eps = 1e-12
    s = jnp.where(jnp.abs(vx) > eps, jnp.sign(vx), jnp.where(jnp.abs(ax) > eps, jnp.sign(ax), 0.0))
    mu_g = scene.mu_ground
    m3 = scene.mass

    rows = [
        row(I2[0], I2[0], z2, z2, zero, zero),
        row(I2[1], I2[1], z2, z2, zero, zero),
        row(_cross_coeffs(R14), _cross_coeffs(R12), z2, z2, one, -one),
        row(z2, -I2[0], I2[0], z2, zero, zero),
        row(z2, -I2[1], I2[1], z2, zero, zero),
        row(z2, -_cross_coeffs(R21), _cross_coeffs(R23), z2, zero, one),
    ]
    rhs = [
        f.m1 * (acc1[0] - g[0]),
        f.m1 * (acc1[1] - g[1]),
        f.i1 * alpha1,
        f.m2 * (acc2[0] - g[0]),
        f.m2 * (acc2[1] - g[1]),
        f.i2 * alpha2,
    ]
    if kind == "sliding" and ground_model == "edges":
        k = jnp.stack([R34[0, 0] + s * mu_g * R34[0, 1], R34[1, 0] + s * mu_g * R34[1, 1]])
        rows += [
            row(z2, z2, -I2[0], -s * mu_g * jnp.ones(2, dt), zero, zero),
            row(z2, z2, -I2[1], jnp.ones(2, dt), zero, zero),
            row(z2, z2, -_cross_coeffs(R32), k, zero, zero),
        ]
    else:
        rows += [row(z2, z2, -I2[0], I2[0], zero, zero), row(z2, z2, -I2[1], I2[1], zero, zero)]
        if kind == "sliding":  # thesis: F34x = −s μ_g F34y replaces the moment row
            rows.append(row(z2, z2, z2, jnp.stack([one, s * mu_g]), zero, zero))
        else:
            rows.append(row(z2, z2, -_cross_coeffs(R32), _cross_coeffs(R34[0]), zero, zero))
    rhs += [m3 * (motion.acc[0] - g[0]), m3 * (motion.acc[1] - g[1])]
    rhs.append(
        zero if (kind == "sliding" and ground_model == "thesis") else scene.inertia * motion.acc[2]
    )
    A = jnp.stack(rows)
    b = jnp.stack([jnp.asarray(v, dt) for v in rhs])

    # Finger cone about the contact normal n (world y for the thesis's cone).
    if cone == "world":
        n = jnp.array([0.0, 1.0], dt)
    else:
        n = _rot(motion.pose[2], scene.normal)
    t = jnp.stack([n[1], -n[0]])
    mu = scene.mu_finger
    G_rows = [row(z2, z2, t - mu * n, z2, zero, zero), row(z2, z2, -t - mu * n, z2, zero, zero)]
    h_rows = [zero, zero]
    inf = jnp.asarray(jnp.inf, dt)
    if kind == "sliding":
        if ground_model == "edges":  # N_L, N_R ≥ 0: the no-tipping condition
            G_rows += [
                row(z2, z2, z2, jnp.stack([-one, zero]), zero, zero),
                row(z2, z2, z2, jnp.stack([zero, -one]), zero, zero),
            ]
            h_rows += [zero, zero]
        else:
            G_rows += [row(z2, z2, z2, jnp.stack([zero, -one]), zero, zero), jnp.zeros(N_VARS, dt)]
            h_rows += [zero, inf]
    else:  # static friction at the ground contact (rolling without slip, pivot holds)
        G_rows += [
            row(z2, z2, z2, jnp.stack([one, -mu_g]), zero, zero),
            row(z2, z2, z2, jnp.stack([-one, -mu_g]), zero, zero),
        ]
        h_rows += [zero, zero]
    # Transmission range c_min ≤ T1/T2 ≤ c_max on the branch s_a T2 ≥ 0 (Eq 2.32).
    sa = float(actuation)
    cmin, cmax = scene.c_range[0], scene.c_range[1]
    on_min, on_max = jnp.isfinite(cmin), jnp.isfinite(cmax)
    active = on_min | on_max
    G_rows += [
        row(z2, z2, z2, z2, zero, jnp.where(active, -sa, 0.0)),
        row(z2, z2, z2, z2, jnp.where(on_min, -sa, 0.0), jnp.where(on_min, sa * cmin, 0.0)),
        row(z2, z2, z2, z2, jnp.where(on_max, sa, 0.0), jnp.where(on_max, -sa * cmax, 0.0)),
    ]
    h_rows += [
        jnp.where(active, 0.0, inf),
        jnp.where(on_min, 0.0, inf),
        jnp.where(on_max, 0.0, inf),
    ]
    # Torque and normal-force limits.
    lim = scene.torque_limit
    G_rows += [
        row(z2, z2, z2, z2, one, zero),
        row(z2, z2, z2, z2, -one, zero),
        row(z2, z2, z2, z2, zero, one),
        row(z2, z2, z2, z2, zero, -one),
        row(z2, z2, n, z2, zero, zero),
    ]
    h_rows += [lim[0], lim[0], lim[1], lim[1], scene.force_limit]
    G = jnp.stack(G_rows)
    h = jnp.stack([jnp.asarray(v, dt) for v in h_rows])
    return StepLP(A, b, G, h, n, R34, s)


def contact_forces(
    kind: str, ground_model: str, scene: Scene, lp: StepLP, x: Array
) -> tuple[Array, Array]:
    """F23 (on the finger from the object) and the total ground force F34 on the object."""
    F23 = x[4:6]
    if kind == "sliding" and ground_model == "edges":
        N = x[6] + x[7]
        F34 = jnp.stack([-lp.slide_sign * scene.mu_ground * N, N])
    else:
        F34 = x[6:8]
    return F23, F34


def _det3(M: Array) -> Array:
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


def _adj3(M: Array) -> Array:
    """Adjugate: M adj(M) = det(M) I."""
    c = lambda i, j: (M[(i + 1) % 3, (j + 1) % 3] * M[(i + 2) % 3, (j + 2) % 3]  # noqa: E731
                      - M[(i + 1) % 3, (j + 2) % 3] * M[(i + 2) % 3, (j + 1) % 3])
    return jnp.stack([jnp.stack([c(j, i) for j in range(3)]) for i in range(3)])


def line_of_solutions(A: Array, b: Array) -> tuple[Array, Array, Array]:
    """x(t) = x0 + t d solving the nine rows exactly, by block elimination.

    The object rows (6–8) involve only F23 and the ground unknowns: a 3×4 system whose
    null vector is the generalised cross product of its rows and whose minimum-norm
    particular solution is Bᵀ(BBᵀ)⁻¹b. The link rows then give F12, T2, F14 and T1 in
    turn (each has a unit coefficient on the unknown it determines).

    Returns:
      (x0 (10,), d (10,), ok ()) with ``ok`` False when the object block is singular.
    """
    B = A[6:9, 4:8]
    rb = b[6:9]
    # Closed-form 3×3 determinants and adjugates: element-wise under vmap (no LAPACK).
    d4 = jnp.stack([((-1) ** j) * _det3(B[:, [k for k in range(4) if k != j]])
                    for j in range(4)])
    BBt = B @ B.T
    det = _det3(BBt)
    scale = jnp.max(jnp.abs(B)) ** 6 + 1e-300
    ok = jnp.abs(det) > 1e-13 * scale
    x4 = B.T @ (_adj3(BBt) @ rb / jnp.where(ok, det, 1.0))
    d4 = d4 / (jnp.max(jnp.abs(d4)) + 1e-300)

    def propagate(v4, bb):
        F23, X = v4[0:2], v4[2:4]
        F12 = F23 - bb[3:5]  # rows 3–4: −F12 + F23 = b
        T2 = bb[5] - A[5, 2:4] @ F12 - A[5, 4:6] @ F23
        F14 = bb[0:2] - F12
        T1 = bb[2] - A[2, 0:2] @ F14 - A[2, 2:4] @ F12 + T2
        return jnp.concatenate([F14, F12, F23, X, jnp.stack([T1, T2])])

    x0 = propagate(x4, b)
    d = propagate(d4, jnp.zeros_like(b))
    return x0, d, ok
