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
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .finger import FingerParams

N_VARS = 10
N_EQ = 9
# 2 finger cone, 2 ground, 3 transmission, 4 torque limits, 1 normal-force limit, 2 floors
N_INEQ = 14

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
      friction_safety: (2,) safety factors s ≥ 1 (checked by the config) on the finger
        and ground friction: the
        plan's cones use μ/s (the ground's only where its friction is static: rolling,
        tipping; sliding's kinetic friction is a law, not a bound).
      normal_floor: () the least normal force every contact must carry [N] (0: none).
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
    friction_safety: Array
    normal_floor: Array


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


class StepGeometry(NamedTuple):
    """One step's LP in compact form: lever arms and right-hand sides, no matrices.

    The rows themselves are the linear maps :func:`equality_lhs` (A x) and
    :func:`inequality_lhs` (G x); :func:`assemble` turns them into dense matrices.
    """

    R14: Array  # (2,) link-1 COM → base joint
    R12: Array  # (2,) link-1 COM → joint 2
    R21: Array  # (2,) link-2 COM → joint 2
    R23: Array  # (2,) link-2 COM → contact
    R32: Array  # (2,) object COM → contact
    R34: Array  # (2, 2) object COM → ground contact(s) (see ground_contacts)
    b: Array  # (9,) Newton–Euler right-hand sides
    normal: Array  # (2,) world contact normal used by the finger cone
    slide_sign: Array  # () s in the kinetic friction law (0 when static)


class StepLP(NamedTuple):
    """One step's LP over the physical unknowns x (10,): A x = b, G x ≤ h."""

    A: Array  # (9, 10)
    b: Array  # (9,)
    G: Array  # (14, 10)
    h: Array  # (14,)
    normal: Array  # (2,) world contact normal used by the finger cone
    R34: Array  # (2, 2) ground contact vectors (see ground_contacts)
    slide_sign: Array  # () s in the kinetic friction law (0 when static)


def cross(r: Array, f: Array) -> Array:
    """Planar cross product r × f = r_x f_y − r_y f_x."""
    return r[0] * f[1] - r[1] * f[0]


def step_geometry(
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
    moment3 = (
        jnp.zeros((), dt)
        if (kind == "sliding" and ground_model == "thesis")
        else scene.inertia * motion.acc[2]
    )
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
    n = jnp.array([0.0, 1.0], dt) if cone == "world" else _rot(motion.pose[2], scene.normal)
    return StepGeometry(
        R14=-com1,
        R12=joint2 - com1,
        R21=joint2 - com2,
        R23=tip - com2,
        R32=tip - com3,
        R34=ground_contacts(kind, ground_model, scene, motion.pose),
        b=b,
        normal=n.astype(dt),
        slide_sign=s.astype(dt),
    )


def _ground_force(kind: str, ground_model: str, scene: Scene, geo: StepGeometry, X: Array):
    """Total ground force F34 on the object from the ground unknowns X = x[6:8]."""
    if kind == "sliding" and ground_model == "edges":
        N = X[0] + X[1]
        return jnp.stack([-geo.slide_sign * scene.mu_ground * N, N])
    return X


def equality_lhs(kind: str, ground_model: str, scene: Scene, geo: StepGeometry, x: Array) -> Array:
    """A x (9,): the Newton–Euler rows of the module docstring, in that order."""
    F14, F12, F23, X, T1, T2 = x[0:2], x[2:4], x[4:6], x[6:8], x[8], x[9]
    F34 = _ground_force(kind, ground_model, scene, geo, X)
    if kind == "sliding" and ground_model == "edges":
        s_mu = geo.slide_sign * scene.mu_ground
        ground_moment = sum(cross(geo.R34[k], jnp.stack([-s_mu * X[k], X[k]])) for k in range(2))
        moment3 = -cross(geo.R32, F23) + ground_moment
    elif kind == "sliding":  # thesis: kinetic friction F34x + s μ_g F34y = 0 replaces it
        moment3 = F34[0] + geo.slide_sign * scene.mu_ground * F34[1]
    else:
        moment3 = -cross(geo.R32, F23) + cross(geo.R34[0], F34)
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


def planning_mu(scene: Scene) -> tuple[Array, Array]:
    """(μ_finger / s_finger, μ_ground / s_ground): the friction coefficients of the plan's
    cones (:attr:`Scene.friction_safety`)."""
    return (
        scene.mu_finger / scene.friction_safety[0],
        scene.mu_ground / scene.friction_safety[1],
    )


def inequality_lhs(
    kind: str, ground_model: str, scene: Scene, geo: StepGeometry, x: Array, actuation: float
) -> Array:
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
    if kind == "sliding" and ground_model == "edges":  # N_L, N_R ≥ floor: no tipping
        ground = [-X[0], -X[1]]
        ground_floor = zero
    elif kind == "sliding":
        ground = [-X[1], zero]
        ground_floor = zero
    else:  # static friction at the ground contact (rolling without slip, pivot holds)
        ground = [X[0] - mu_g * X[1], -X[0] - mu_g * X[1]]
        ground_floor = -X[1]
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


def inequality_rhs(kind: str, ground_model: str, scene: Scene) -> Array:
    """h (14,) of :func:`inequality_lhs` (+inf where a row is unused)."""
    dt = scene.mass.dtype
    zero = jnp.zeros((), dt)
    inf = jnp.asarray(jnp.inf, dt)
    floor = -jnp.asarray(scene.normal_floor, dt)
    if kind == "sliding":  # rows 2–3 are the ground's sign rows: N ≥ floor there
        ground = [floor, inf if ground_model == "thesis" else floor]
        ground_floor = inf
    else:
        ground = [zero, zero]
        ground_floor = floor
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


def dense_lp(
    kind: str, ground_model: str, scene: Scene, geo: StepGeometry, actuation: float
) -> StepLP:
    """The step's LP as matrices (for the interior-point path and HiGHS)."""
    dt = geo.b.dtype
    A = _matrix(lambda x: equality_lhs(kind, ground_model, scene, geo, x), N_VARS, dt)
    G = _matrix(lambda x: inequality_lhs(kind, ground_model, scene, geo, x, actuation), N_VARS, dt)
    h = inequality_rhs(kind, ground_model, scene)
    return StepLP(A, geo.b, G, h, geo.normal, geo.R34, geo.slide_sign)


def assemble(
    kind: str,
    ground_model: str,
    cone: str,
    scene: Scene,
    *,
    actuation: float,
    **kinematics: Any,
) -> StepLP:
    """Newton–Euler rows and the friction/sign/transmission/limit rows of one step.

    ``kinematics``: the keyword arguments of :func:`step_geometry`.
    """
    geo = step_geometry(kind, ground_model, cone, scene, **kinematics)
    return dense_lp(kind, ground_model, scene, geo, actuation)


def contact_forces(
    kind: str, ground_model: str, scene: Scene, geo: StepGeometry, x: Array
) -> tuple[Array, Array]:
    """F23 (on the finger from the object) and the total ground force F34 on the object."""
    return x[4:6], _ground_force(kind, ground_model, scene, geo, x[6:8])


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


def line_of_solutions(
    kind: str, ground_model: str, scene: Scene, geo: StepGeometry
) -> tuple[Array, Array, Array]:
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
    lhs = lambda x: equality_lhs(kind, ground_model, scene, geo, x)  # noqa: E731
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
