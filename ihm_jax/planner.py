"""Motion primitive → per-step mechanism LPs → a plan of torques and forces.

Data flow: SVAJ path of the primitive's coordinate → object pose (x, y, θ) → contact
point → finger joint motion (IK, exact or finite-difference derivatives) → link
kinematics → one LP per time step (:mod:`ihm_jax.dynamics.mechanism`) → solved, all
steps at once, by the exact line solver or the interior-point LP → :class:`Plan`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
from jax import Array

from . import _devices, params
from .dynamics import mechanism as mech
from .dynamics.finger import (
    Elbow,
    forward_kinematics,
    inverse_kinematics,
    joint_rates,
    link_kinematics,
)
from .dynamics.objects import body_point_kinematics
from .dynamics.primitives import Kind, Law, law
from .opt import LPStatus, solve_line_lp, solve_line_maximin, solve_lp
from .status import StepStatus
from .trajectory import sample_svaj, svaj_coefficients, time_grid

OBJECTIVES = ("sum", "max", "lightest", "margin")


@dataclasses.dataclass(frozen=True)
class PlanOptions:
    """Static choices (hashable): every field is a Python value, not an array.

    Attributes:
      kind: the primitive's :class:`~ihm_jax.dynamics.primitives.Kind` ("sliding",
        "rolling" or "tipping" are accepted and stored as the enum).
      ground_model: sliding only; "thesis" (reaction at the COM, moment row dropped) or
        "edges" (two corner contacts, N ≥ 0 at both: no tipping).
      derivatives: "analytic" (from the polynomials and differentiated IK) or
        "finite_difference" (central differences of positions, the thesis's way).
      objective: the point of each step's feasible interval of torques that is planned:
        "sum" (least |T1| + |T2|), "max" (least max |Ti|), "lightest" (least finger
        normal force: the end where the finger force sits on its cone edge, or on
        another limit) or "margin" (largest smallest friction-cone margin
        μN/s − |F_t| of the planning cones over the contacts whose friction is
        static, within the torque and force limits: it needs a limit that binds,
        else the step is UNBOUNDED).
      cone: finger friction cone in "world" axes (thesis) or about the "contact" normal.
      elbow: IK branch, "up" or "down".
      actuation: sign branch of T2 for the transmission range: "positive", "negative"
        or "either" (both solved, the better kept).
      solver: "exact" (line LP, no iterations) or "ipm" (the general interior-point LP).
      dt: time step [s].
      n_steps: static grid length (padded batches); None: from the total duration.
    """

    kind: Kind = Kind.SLIDING
    ground_model: str = "thesis"
    derivatives: str = "analytic"
    objective: str = "sum"
    cone: str = "world"
    elbow: Elbow = "up"
    actuation: str = "either"
    solver: str = "exact"
    dt: float = 0.01
    n_steps: int | None = None

    def __post_init__(self):
        if self.kind not in mech.KINDS:
            raise ValueError(f"PlanOptions.kind must be one of {mech.KINDS}, got {self.kind!r}")
        object.__setattr__(self, "kind", Kind(self.kind))
        choices = {
            "ground_model": mech.GROUND_MODELS,
            "derivatives": ("analytic", "finite_difference"),
            "objective": OBJECTIVES,
            "cone": mech.CONES,
            "elbow": ("up", "down"),
            "actuation": ("positive", "negative", "either"),
            "solver": ("exact", "ipm"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"PlanOptions.{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )
        if not (self.dt > 0):
            raise ValueError(f"PlanOptions.dt must be > 0, got {self.dt!r}")

    @property
    def law(self) -> Law:
        """The primitive's :class:`~ihm_jax.dynamics.primitives.Law` (kind, ground model)."""
        return law(self.kind, self.ground_model)


@dataclasses.dataclass(frozen=True)
class Primitive:
    """A motion primitive: the scene and the SVAJ path of its coordinate (a pytree).

    Attributes:
      scene: :class:`ihm_jax.dynamics.mechanism.Scene`.
      waypoints: (S+1,) path coordinate at each waypoint (COM x for sliding/rolling,
        tilt angle for tipping), rest to rest.
      durations: (S,) segment durations [s].
    """

    scene: mech.Scene
    waypoints: Array
    durations: Array


jax.tree_util.register_dataclass(
    Primitive, data_fields=["scene", "waypoints", "durations"], meta_fields=[]
)


@dataclasses.dataclass(frozen=True)
class PlanModel:
    """What a plan is made of: the primitive's arrays, its path's SVAJ coefficients
    (computed once, from the waypoints and durations) and the static options (the kind
    among them). A pytree: the options are static, the rest are leaves, so a batch of
    models is a vmapped :func:`make_model`.

    Attributes:
      primitive: the :class:`Primitive` (scene, waypoints (S+1,), durations (S,)).
      coefficients: (S, order+1) per-segment polynomial coefficients in normalised time
        (:func:`ihm_jax.trajectory.svaj_coefficients`).
      options: the :class:`PlanOptions` (static).
    """

    primitive: Primitive
    coefficients: Array
    options: PlanOptions

    @property
    def law(self) -> Law:
        """The primitive's :class:`~ihm_jax.dynamics.primitives.Law`."""
        return self.options.law

    @property
    def n_steps(self) -> int | None:
        """The grid's length (static), or None where the durations are traced."""
        return self.options.n_steps

    def path(self, t: Array):
        """The path coordinate s and its rates v, a, j at times ``t`` (any shape):
        the stored SVAJ sampled, the goal at rest past the motion
        (:func:`ihm_jax.trajectory.sample_svaj`)."""
        return sample_svaj(self.coefficients, self.primitive.durations, t)


jax.tree_util.register_dataclass(
    PlanModel, data_fields=["primitive", "coefficients"], meta_fields=["options"]
)


def make_model(source, opts: PlanOptions | None = None) -> PlanModel:
    """The :class:`PlanModel` of a primitive planned with ``opts`` (jit- and vmap-safe;
    differentiable in every leaf of the primitive).

    ``source`` is a :class:`Primitive` (``opts`` default ``PlanOptions()``) or a config
    (:class:`ihm_jax.config.Config`: its primitive and options; ``opts`` must be None).
    Where ``opts.n_steps`` is None and the durations are concrete, the model's options
    carry the grid's length by the grid rule (:func:`ihm_jax.trajectory.grid_size`);
    traced durations (under jit or vmap) leave it None for the caller to set.
    """
    if not isinstance(source, Primitive):
        if opts is not None:
            raise ValueError("a config carries its options: call make_model(config)")
        source, opts = source.primitive_arrays(), source.options()
    prim, opts = source, PlanOptions() if opts is None else opts
    if opts.n_steps is None and not isinstance(prim.durations, jax.core.Tracer):
        opts = dataclasses.replace(opts, n_steps=_n_steps(prim, opts))
    return PlanModel(prim, svaj_coefficients(prim.waypoints, prim.durations), opts)


class Plan(NamedTuple):
    """A planned primitive, one row per time step (n steps; batch axes lead), with the
    :class:`PlanModel` it was planned from.

    Forces are in the world frame; ``F_ij`` acts on body i from body j.
    """

    t: Array  # (n,)
    valid: Array  # (n,) False on padding
    # (n, 4) s, v, a, j: the primitive's path coordinate (x, or the tilt φ for tipping)
    # and its rates at t: the SVAJ the plan follows (padding rows repeat the last)
    path: Array
    object_pose: Array  # (n, 3) x, y, θ of the object COM
    object_vel: Array  # (n, 3)
    object_acc: Array  # (n, 3)
    tip: Array  # (n, 2) contact point = fingertip
    q: Array  # (n, 2) q1 absolute, q2 relative
    qd: Array  # (n, 2)
    qdd: Array  # (n, 2)
    F14: Array  # (n, 2)
    F12: Array  # (n, 2)
    F23: Array  # (n, 2)
    F34: Array  # (n, 2) total ground force on the object
    ground_normals: Array  # (n, 2) N_L, N_R (edges sliding), else (N, N)
    tau: Array  # (n, 2) T1, T2 (the rows of S_m, Eq 2.12)
    c: Array  # (n,) T1/T2, NaN where undefined
    c_defined: Array  # (n,)
    finger_margin: Array  # (n,) μ N − |F_t| at the finger contact (≥ 0 inside the cone)
    ground_margin: Array  # (n,) same at the ground (static), or the normal force (sliding)
    # (n,) |T1|+|T2|, max|Ti|, the finger normal force [N] or the smallest margin of the
    # planning cones (μ/s) [N], by PlanOptions.objective; ±inf where a step is not OK
    objective: Array
    ne_residual: Array  # (n,) max |A x − b| of the Newton–Euler rows
    status: Array  # (n,) StepStatus
    # what was planned: the PlanModel (its options' n_steps the grid's length), so a
    # consumer needs nothing else (plan(p.model) plans it again)
    model: PlanModel | None = None

    def steps(self) -> dict[str, Array]:
        """The per-step fields by name (every field but ``model``)."""
        return {f: getattr(self, f) for f in STEP_FIELDS}


STEP_FIELDS = tuple(f for f in Plan._fields if f != "model")


def _central_diff(y: Array, dt: float) -> tuple[Array, Array]:
    """First and second derivatives along axis 0: central inside, one-sided at the ends."""
    v = cast(Array, jnp.gradient(y, dt, axis=0))  # one axis: one array, not a list
    a = cast(Array, jnp.gradient(v, dt, axis=0))
    return v, a


def _kinematics(model: PlanModel, t: Array):
    prim, opts = model.primitive, model.options
    path = model.path(t)
    scene = prim.scene
    motion = jax.vmap(lambda s, v, a: opts.law.object_motion(scene, s, v, a))(
        path.s, path.v, path.a
    )
    fd = opts.derivatives == "finite_difference"
    if fd:
        v, a = _central_diff(motion.pose, opts.dt)
        motion = mech.ObjectMotion(motion.pose, v, a)
    pk = jax.vmap(lambda p, v, a: body_point_kinematics(p, v, a, scene.contact))(
        motion.pose, motion.vel, motion.acc
    )
    q, reachable = jax.vmap(lambda p: inverse_kinematics(scene.finger, p, opts.elbow))(pk.position)
    qd, qdd, singular = jax.vmap(lambda q_, v, a: joint_rates(scene.finger, q_, v, a))(
        q, pk.velocity, pk.acceleration
    )
    if fd:
        qd, qdd = _central_diff(q, opts.dt)
    return path, motion, pk, q, qd, qdd, reachable, singular


def _geometry(scene: mech.Scene, opts: PlanOptions, q, qd, qdd, motion) -> mech.StepGeometry:
    pts = forward_kinematics(scene.finger, q)
    lk = link_kinematics(scene.finger, q, qd, qdd)
    return mech.step_geometry(
        opts.law,
        opts.cone,
        scene,
        com1=lk.com1,
        com2=lk.com2,
        joint2=pts.joint2,
        tip=pts.tip,
        acc1=lk.acc1,
        acc2=lk.acc2,
        alpha1=lk.alpha1,
        alpha2=lk.alpha2,
        motion=motion,
    )


def step_lp(
    scene: mech.Scene,
    opts: PlanOptions,
    q: Array,
    qd: Array,
    qdd: Array,
    motion: mech.ObjectMotion,
    actuation: float,
) -> mech.StepLP:
    """The mechanism LP of one step from the joint state (q, q̇, q̈) (2,) and object motion."""
    geo = _geometry(scene, opts, q, qd, qdd, motion)
    return mech.dense_lp(opts.law, scene, geo, actuation)


def _ipm_data(lp: mech.StepLP, objective: str, friction_rows: tuple[int, ...] | None = None):
    """The step LP for ``solve_lp``: x̂ = [x (10), a1, a2], minimising the step's cost.

    sum: a1 + a2 with |T1| ≤ a1, |T2| ≤ a2. max: a1 with |Ti| ≤ a1 (a2 fixed at 0).
    lightest: the finger normal force n·F23 (a1, a2 fixed at 0). margin: −a1 with
    a1 ≤ μN − |F_t| on every row of ``friction_rows`` (the law's friction cones; a2
    fixed at 0), i.e. the largest
    smallest margin. Its cost is the one the exact path minimises (:func:`_line_choice`),
    so the two paths compare directly.
    """
    dt = lp.A.dtype
    z = jnp.zeros
    A = jnp.concatenate([lp.A, z((mech.N_EQ, 2), dt)], axis=1)
    G = jnp.concatenate([lp.G, z((mech.N_INEQ, 2), dt)], axis=1)
    e = jnp.eye(12, dtype=dt)
    h_aux = z(4, dt)
    lb = jnp.full(12, -jnp.inf, dt).at[10:].set(0.0)
    ub = jnp.full(12, jnp.inf, dt).at[11].set(0.0)
    if objective == "sum":
        aux = jnp.stack([e[8] - e[10], -e[8] - e[10], e[9] - e[11], -e[9] - e[11]])
        c = e[10] + e[11]
        ub = jnp.full(12, jnp.inf, dt)
    elif objective == "max":
        aux = jnp.stack([e[8] - e[10], -e[8] - e[10], e[9] - e[10], -e[9] - e[10]])
        c = e[10]
    elif objective == "lightest":
        aux = z((4, 12), dt)
        h_aux = jnp.full(4, 1e30, dt)
        c = jnp.zeros(12, dt).at[4:6].set(lp.normal)
        ub = ub.at[10].set(0.0)
    elif objective == "margin":
        if friction_rows is None:
            raise ValueError("_ipm_data: objective 'margin' needs the law's friction rows")
        rows = friction_rows
        aux = jnp.stack([G[i] + e[10] for i in rows] + [z(12, dt)] * (4 - len(rows)))
        h_aux = jnp.concatenate([lp.h[jnp.asarray(rows)], jnp.full(4 - len(rows), 1e30, dt)])
        c = -e[10]
        lb = lb.at[10].set(-jnp.inf)
    else:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    G = jnp.concatenate([G, aux])
    h = jnp.concatenate([jnp.where(jnp.isfinite(lp.h), lp.h, 1e30), h_aux])
    return dict(c=c, A_eq=A, b_eq=lp.b, G=G, h=h, lb=lb, ub=ub)


def _reported(objective: str, cost: Array) -> Array:
    """Plan.objective from the minimised cost: the margin itself for "margin"."""
    return -cost if objective == "margin" else cost


def _best_branch(results):
    """The lowest-cost SOLVED result over the actuation branches; if any branch is
    unbounded (DUAL_INFEASIBLE), so is the step; else the first branch's status."""
    x, obj, st = results[0]
    obj = jnp.where((st == LPStatus.SOLVED) & ~jnp.isnan(obj), obj, jnp.inf)
    for x2, obj2, st2 in results[1:]:
        obj2 = jnp.where((st2 == LPStatus.SOLVED) & ~jnp.isnan(obj2), obj2, jnp.inf)
        unb, unb2 = st == LPStatus.DUAL_INFEASIBLE, st2 == LPStatus.DUAL_INFEASIBLE
        take = ((obj2 < obj) & ~unb) | (unb2 & ~unb)
        x = jnp.where(take[..., None], x2, x)
        st = jnp.where(take, st2, st)
        obj = jnp.where(take, obj2, obj)
    return x, obj, st


def _line_choice(objective: str, friction_rows: tuple[int, ...], geo, x0, d, g, r):
    """The planned point t () on one branch's line x0 + t d (10,), its cost () and its
    LPStatus (); g, r (14,) are the inequality rows along the line (g t ≤ r).

    The feasible interval and the sum/max optimum come from :func:`solve_line_lp`;
    "lightest" takes the end with the least finger normal force n·F23 (the least-torque
    point where that force is constant along the line); "margin" maximises the
    smallest friction slack over the interval (:func:`solve_line_maximin`).
    """
    line_kind = objective if objective in ("sum", "max") else "sum"
    sol = solve_line_lp(g, r, x0[8:10], d[8:10], line_kind)
    solved = sol.status == LPStatus.SOLVED
    if objective in ("sum", "max"):
        return sol.t, sol.objective, sol.status
    lo, hi = sol.t_lower, sol.t_upper
    if objective == "lightest":
        n = geo.normal
        fn0 = n[0] * x0[4] + n[1] * x0[5]
        fnd = n[0] * d[4] + n[1] * d[5]
        tiny = 1e-12 * (jnp.abs(d[4]) + jnp.abs(d[5]))
        end = jnp.where(fnd > 0, lo, hi)
        t = jnp.where(jnp.abs(fnd) > tiny, end, sol.t)
        bounded = jnp.isfinite(t)
        t = jnp.where(solved & bounded, t, 0.0)
        cost = fn0 + fnd * t
    else:
        rows = jnp.asarray(friction_rows)
        mm = solve_line_maximin(g[rows], r[rows], lo, hi)
        bounded = mm.bounded
        t = jnp.where(solved & bounded, mm.t, 0.0)
        cost = -mm.value
    status = jnp.where(solved & ~bounded, LPStatus.DUAL_INFEASIBLE, sol.status)
    cost = jnp.where(status == LPStatus.SOLVED, cost, jnp.inf)
    return t, cost, status


def _exact_step(scene: mech.Scene, opts: PlanOptions, geo: mech.StepGeometry, branches):
    """One step by the line LP: x (10,), cost (), LPStatus (); no matrices formed."""
    lw = opts.law
    x0, d, ok = mech.line_of_solutions(lw, scene, geo)
    h = mech.inequality_rhs(lw, scene)
    results = []
    for sa in branches:
        g = mech.inequality_lhs(lw, scene, geo, d, sa)
        r = h - mech.inequality_lhs(lw, scene, geo, x0, sa)
        t, cost, status = _line_choice(opts.objective, lw.friction_rows, geo, x0, d, g, r)
        status = jnp.where(ok, status, LPStatus.NUMERICAL_ERROR)
        results.append((x0 + t * d, cost, status))
    return _best_branch(results)


def _ipm_steps(scene: mech.Scene, opts: PlanOptions, geos: mech.StepGeometry, branches):
    """All steps through ``solve_lp``: x (n, 10), cost (n,), LPStatus (n,)."""
    # Tighter than the solver default so the IPM path matches the exact one to ~1e-10.
    tol = 1e-11 if geos.b.dtype == jnp.float64 else None
    results = []
    for sa in branches:

        def data_of(g, sa=sa):
            return _ipm_data(
                mech.dense_lp(opts.law, scene, g, sa), opts.objective, opts.law.friction_rows
            )

        data = jax.vmap(data_of)(geos)
        ipm = solve_lp(**data, tol_feas=tol, tol_gap=tol)
        results.append((ipm.x[:, :10], ipm.objective, ipm.status))
    return _best_branch(results)


_BRANCHES = {"positive": (1.0,), "negative": (-1.0,), "either": (1.0, -1.0)}


def _step_status(lp_status: Array, reachable: Array, singular: Array, valid=True) -> Array:
    """StepStatus from the LP's status and the kinematic flags (any shape)."""
    from_lp = jnp.select(
        [
            lp_status == LPStatus.SOLVED,
            lp_status == LPStatus.PRIMAL_INFEASIBLE,
            lp_status == LPStatus.INVALID_INPUT,
            lp_status == LPStatus.DUAL_INFEASIBLE,
        ],
        [StepStatus.OK, StepStatus.INFEASIBLE, StepStatus.INVALID_INPUT, StepStatus.UNBOUNDED],
        StepStatus.SOLVER_FAILED,
    )
    return jnp.select(
        [~jnp.asarray(valid), ~reachable, singular],
        [StepStatus.PADDING, StepStatus.UNREACHABLE, StepStatus.SINGULAR],
        from_lp,
    ).astype(jnp.int32)


class StepSolution(NamedTuple):
    """One time step solved from the object motion alone (see :func:`solve_step`)."""

    x: Array  # (10,) [F14, F12, F23, X6, X7, T1, T2] (mechanism.py)
    tau: Array  # (2,) T1, T2
    objective: Array  # ()
    status: Array  # () StepStatus


def solve_step(
    scene: mech.Scene,
    opts: PlanOptions,
    motion: mech.ObjectMotion,
    slide_sign: Array | None = None,
) -> StepSolution:
    """The plan of one instant: contact point → IK → joint rates → the step's LP.

    Exact derivatives of the IK (``opts.derivatives`` does not apply to a single step);
    both actuation branches as ``opts.actuation`` says. For feedback loops that re-plan
    from a measured state (:mod:`ihm_jax.sim`); jit- and vmap-friendly.

    Args:
      slide_sign: () the direction s ∈ {−1, 0, 1} of sliding on the ground (kinetic
        friction −s μ N; 0: at rest, no friction needed). Default: the sign of the
        object's velocity, else of its acceleration. A loop with a noisy measured
        rate near zero passes its own (with a dead band).
    """
    pk = body_point_kinematics(motion.pose, motion.vel, motion.acc, scene.contact)
    q, reachable = inverse_kinematics(scene.finger, pk.position, opts.elbow)
    qd, qdd, singular = joint_rates(scene.finger, q, pk.velocity, pk.acceleration)
    geo = _geometry(scene, opts, q, qd, qdd, motion)
    if slide_sign is not None:
        geo = geo._replace(slide_sign=jnp.asarray(slide_sign, geo.slide_sign.dtype))
    branches = _BRANCHES[opts.actuation]
    if opts.solver == "exact":
        x, obj, st = _exact_step(scene, opts, geo, branches)
    else:
        one = jax.tree.map(lambda a: a[None], geo)
        x, obj, st = jax.tree.map(lambda a: a[0], _ipm_steps(scene, opts, one, branches))
    obj = _reported(opts.objective, obj)
    return StepSolution(x, x[8:10], obj, _step_status(st, reachable, singular))


def _plan_arrays(prim: Primitive, opts: PlanOptions, n_steps: int) -> Plan:
    return _plan_model(make_model(prim, opts), n_steps)


def _plan_model(model: PlanModel, n_steps: int) -> Plan:
    model = dataclasses.replace(model, options=dataclasses.replace(model.options, n_steps=n_steps))
    prim, opts = model.primitive, model.options
    total = jnp.sum(prim.durations)
    grid = time_grid(total, opts.dt, n_steps)
    t = grid.times
    path, motion, pk, q, qd, qdd, reachable, singular = _kinematics(model, t)
    scene = prim.scene
    geos = jax.vmap(lambda a, b, c, m: _geometry(scene, opts, a, b, c, m))(q, qd, qdd, motion)
    branches = _BRANCHES[opts.actuation]
    if opts.solver == "exact":
        x, obj, st = jax.vmap(lambda g: _exact_step(scene, opts, g, branches))(geos)
    else:
        x, obj, st = _ipm_steps(scene, opts, geos, branches)
    # Materialise the solution once: without the barrier XLA re-fuses (and recomputes)
    # the whole per-step solve into each of the Plan's many outputs (docs/benchmarks.md).
    x, obj, st, geos = jax.lax.optimization_barrier((x, obj, st, geos))
    lw = opts.law
    F23, F34 = jax.vmap(lambda g, xx: mech.contact_forces(lw, scene, g, xx))(geos, x)
    tau = x[:, 8:10]
    T1, T2 = tau[:, 0], tau[:, 1]
    c_defined = jnp.abs(T2) > 1e-9 + 1e-6 * jnp.abs(T1)
    c = jnp.where(c_defined, T1 / jnp.where(c_defined, T2, 1.0), jnp.nan)
    n = geos.normal
    tang = jnp.stack([n[:, 1], -n[:, 0]], axis=1)
    finger_margin = scene.mu_finger * jnp.sum(n * F23, 1) - jnp.abs(jnp.sum(tang * F23, 1))
    ground_margin, normals = lw.ground_report(scene, x, F34)
    lhs = jax.vmap(lambda g, xx: mech.equality_lhs(lw, scene, g, xx))
    resid = jnp.max(jnp.abs(lhs(geos, x) - geos.b), axis=1)
    status = _step_status(st, reachable, singular, grid.valid)
    return Plan(
        t=t,
        valid=grid.valid,
        path=jnp.stack([path.s, path.v, path.a, path.j], axis=-1),
        object_pose=motion.pose,
        object_vel=motion.vel,
        object_acc=motion.acc,
        tip=pk.position,
        q=q,
        qd=qd,
        qdd=qdd,
        F14=x[:, 0:2],
        F12=x[:, 2:4],
        F23=F23,
        F34=F34,
        ground_normals=normals,
        tau=tau,
        c=c,
        c_defined=c_defined,
        finger_margin=finger_margin,
        ground_margin=ground_margin,
        objective=_reported(opts.objective, obj),
        ne_residual=resid,
        status=status,
        model=model,
    )


class TorqueSegments(NamedTuple):
    """The torques each step admits, before any transmission constraint.

    Per step the Newton–Euler rows leave a line of solutions, and the friction (with
    the scene's safety factors), sign, floor, torque- and force-limit rows cut it to an
    interval, so the feasible joint torques
    form the segment τ(t) = τ0 + t dτ, t ∈ [t_lower, t_upper] (ends may be ±inf).
    Each field has a leading time axis (n,).
    """

    t: Array  # (n,) step times
    valid: Array  # (n,) inside the motion (False: padding)
    ok: Array  # (n,) reachable, non-singular, object block regular
    tau0: Array  # (n, 2) τ at t = 0 of the line
    dtau: Array  # (n, 2) dτ/dt along the line
    t_lower: Array  # (n,)
    t_upper: Array  # (n,)
    feasible: Array  # (n,) ok and the interval is not empty


def _torque_segments(prim: Primitive, opts: PlanOptions, n_steps: int) -> TorqueSegments:
    lw = opts.law
    inf = jnp.full(2, jnp.inf, prim.scene.mass.dtype)
    scene = params.replace(prim.scene, {"c_range": jnp.stack([-inf[0], inf[1]])})
    grid = time_grid(jnp.sum(prim.durations), opts.dt, n_steps)
    kin = _kinematics(make_model(prim, opts), grid.times)
    _path, motion, _pk, q, qd, qdd, reachable, singular = kin
    geos = jax.vmap(lambda a, b, c, m: _geometry(scene, opts, a, b, c, m))(q, qd, qdd, motion)

    def one(geo):
        x0, d, regular = mech.line_of_solutions(lw, scene, geo)
        g = mech.inequality_lhs(lw, scene, geo, d, 1.0)
        r = mech.inequality_rhs(lw, scene) - mech.inequality_lhs(lw, scene, geo, x0, 1.0)
        sol = solve_line_lp(g, r, x0[8:10], d[8:10], "sum")  # the interval only
        return x0[8:10], d[8:10], sol.t_lower, sol.t_upper, regular, sol.status

    tau0, dtau, lo, hi, regular, st = jax.vmap(one)(geos)
    ok = reachable & ~singular & regular
    return TorqueSegments(
        grid.times, grid.valid, ok, tau0, dtau, lo, hi, ok & (st == LPStatus.SOLVED)
    )


_torque_segments_jit = jax.jit(_torque_segments, static_argnames=("opts", "n_steps"))


def torque_segments(prim: Primitive, opts: PlanOptions = PlanOptions()) -> TorqueSegments:
    """Every step's feasible joint torques, as a segment (see :class:`TorqueSegments`).

    The scene's c range is ignored: this is the set a transmission must select from.
    A single-actuator finger with a fixed c realises a step iff the line T1 = c T2
    meets the segment (:mod:`ihm_jax.design.transmission`). Differentiable in every array
    leaf of ``prim``; vmap over a batch (with ``opts.n_steps`` set) for many at once.
    """
    return _torque_segments_jit(prim, opts, _n_steps(prim, opts))


def _n_steps(prim: Primitive, opts: PlanOptions) -> int:
    if opts.n_steps is not None:
        return int(opts.n_steps)
    import numpy as np

    from .trajectory import grid_size

    with jax.ensure_compile_time_eval():  # concrete durations stay concrete under a trace
        total = np.asarray(jnp.sum(prim.durations, axis=-1)).max()
    return grid_size(float(total), opts.dt)


_plan_jit = _devices.TunedJit(_plan_arrays, static_argnames=("opts", "n_steps"))
_plan_model_jit = _devices.TunedJit(_plan_model, static_argnames=("n_steps",))


def _plan_chunks(
    leaves, tree, opts: PlanOptions, n_steps: int, chunk: int | None, shards: _devices.Shards
) -> Plan:
    one = functools.partial(_plan_arrays, opts=opts, n_steps=n_steps)

    def block(*ls):
        prims = jax.tree.unflatten(tree, ls)
        if chunk is None:
            return jax.vmap(one)(prims)
        return jax.lax.map(one, prims, batch_size=chunk)

    return _devices.over_shards(block, leaves, (0,) * len(leaves), shards)


_plan_batch_jit = _devices.TunedJit(
    _plan_chunks, static_argnames=("tree", "opts", "n_steps", "chunk", "shards")
)

# Primitives per vmapped chunk on CPU: a chunk's intermediates stay in cache
# (docs/benchmarks.md); on an accelerator the whole batch goes in one vmap.
CPU_CHUNK = 128


def plan(model: PlanModel | Primitive, opts: PlanOptions | None = None) -> Plan:
    """Plan one primitive: every time step's LP solved in one jitted call.

    ``plan(model)`` plans a :class:`PlanModel` (its path's coefficients as they are,
    its options); ``plan(prim, opts)`` (``opts`` default ``PlanOptions()``) is
    ``plan(make_model(prim, opts))``, the model built inside the call.
    """
    if isinstance(model, PlanModel):
        if opts is not None:
            raise ValueError("a PlanModel carries its options: call plan(model)")
        return _plan_model_jit(model, _n_steps(model.primitive, model.options))
    opts = PlanOptions() if opts is None else opts
    return _plan_jit(model, opts, _n_steps(model, opts))


def plan_batch(
    prims: Primitive,
    opts: PlanOptions = PlanOptions(),
    chunk: int | None = -1,
    devices: int | None = None,
) -> Plan:
    """Plan a batch of primitives (leading axis on every leaf) in one call.

    Primitives of different durations share the grid of the longest (``n_steps``);
    the tail of a shorter one is marked PADDING and ``valid = False``.

    Args:
      chunk: primitives per vmapped chunk (``lax.map`` over chunks; results agree for
        any chunk to rounding); None: one vmap over the whole batch; -1 (default):
        :data:`CPU_CHUNK` on the CPU, None elsewhere.
      devices: spread the batch over at most this many local devices (None: all;
        CPU cores count only after :func:`ihm_jax.use_cpu_cores`), at least one chunk
        per device, as :func:`ihm_jax.opt.solve_lp` does.
    """
    chunk = _devices.resolve_chunk(chunk, CPU_CHUNK)
    n_steps = _n_steps(prims, opts)
    leaves, tree = jax.tree.flatten(prims)
    return _devices.spread(
        lambda ls, shards: _plan_batch_jit(ls, tree, opts, n_steps, chunk, shards),
        leaves,
        (0,) * len(leaves),
        leaves[0].shape[0],
        chunk,
        devices,
        bucket=True,
    )
