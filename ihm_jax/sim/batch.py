r"""Batched rollouts on MJX: many plans of one scene in one jitted, vmapped call.

Each plan's torques :math:`\tau_k` (n, 2) drive a copy of the same MJX model. The
rollout is a scan over the n − 1 plan intervals, each a scan over ``substeps``
physics steps with the torques linearly interpolated (open loop), or held at the
re-planned value of :func:`ihm_jax.sim.control.control_step` (closed loop). After
each interval the object pose, the finger contact's normal force, penetration and
tangential slip speed are recorded (slip is sampled once per plan step, not every
physics step).

Each plan gets one :class:`Verdict`, the worst that applies. Nothing raises inside
jit/vmap; every flag is per element. :meth:`Thresholds.execution` is the execution
criterion of docs/validation.md, and :func:`verdict_of_metrics` applies the same limits
to a C-engine rollout's :func:`~ihm_jax.sim.rollout.tracking_metrics`.

In closed loop every world may carry its own primitive and its own model (masses,
inertias, friction: :func:`variant_models`); the loop is a scan over control periods
around a vmap over the worlds, so a progress callback runs once per period.

Both of MJX's implementations run it: ``mjx.put_model(m)`` (JAX: every contact has a
static slot) and ``mjx.put_model(m, impl="warp")`` (MuJoCo Warp, through XLA's FFI:
contacts of all worlds in one list, each world's found through its constraint rows). Warp
needs ``warp-lang`` (the ``warp`` extra); its data are sized per block of worlds at
trace time, twice ``contacts_per_world`` slots each.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from .. import _devices
from ..dynamics.primitives import law
from ..planner import Plan, PlanModel, StepStatus
from .control import (
    ClosedLoopOptions,
    at_goal,
    control_step,
    initial_control_state,
    loop_counts,
    physics_substeps,
)
from .model import SimModel

__all__ = [
    "MODEL_FIELDS",
    "BatchResult",
    "BatchRollout",
    "Thresholds",
    "Verdict",
    "make_batch_rollout",
    "variant_models",
    "verdict_counts",
    "verdict_of_metrics",
]


class Verdict(enum.IntEnum):
    """Outcome of one simulated plan (compare by name), worst first; a plan gets the
    first that applies:

    - ``PLAN_INFEASIBLE``: the plan is not OK at every valid step: it is *not* simulated
      as if valid (its torques are replaced by zeros and its metrics are NaN);
    - ``NON_FINITE``: a NaN or inf anywhere in qpos or qvel;
    - ``EXPLODED``: |qvel| above ``max_qvel`` or the object displaced by more than
      ``max_displacement`` (a diverging state that has not reached inf yet);
    - ``CONTROL_FAILED``: closed loop: the step LP of some control period was not OK
      (infeasible, unreachable, singular, unbounded): its torques were held, so the run
      is not counted as executed;
    - ``CONTACT_LOST``: finger normal force below ``lost_force`` at more than
      ``max_contact_loss`` of the recorded steps (closed loop: of every physics step);
    - ``SLIPPED``: the largest sampled slip speed above ``max_slip``;
    - ``TRACKING_ERROR``: final or max object error above its tolerance (COM position,
      or the tilt with ``Thresholds.angle``);
    - ``VALIDATED``: none of the above.
    """

    VALIDATED = 0
    TRACKING_ERROR = 1
    SLIPPED = 2
    CONTACT_LOST = 3
    EXPLODED = 4
    NON_FINITE = 5
    PLAN_INFEASIBLE = 6
    CONTROL_FAILED = 7


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Verdict limits (static).

    Attributes:
      final_error, max_error: final and largest object error along the plan: COM
        position [m], or with ``angle`` the tilt [rad].
      angle: judge the tracking by the tilt (tipping) instead of the COM position.
      max_slip: largest sampled finger slip speed [m/s] (inf: not a criterion).
      lost_force: finger normal force below which contact counts as lost [N].
      max_contact_loss: tolerated fraction of recorded steps with lost contact.
      max_qvel: |qvel| above which the state is exploding [rad/s, m/s].
      max_displacement: object displacement above which it is exploding [m].
    """

    final_error: float = 2e-3
    max_error: float = 1e-2
    angle: bool = False
    max_slip: float = 0.05
    lost_force: float = 1e-3
    max_contact_loss: float = 0.05
    max_qvel: float = 100.0
    max_displacement: float = 0.5

    @classmethod
    def execution(cls, kind: str) -> Thresholds:
        """The execution criterion (docs/validation.md): finite, finger contact on ≥ 95 %
        of physics steps, every control step OK, and the COM within 5 mm all along and
        1 mm at the end (sliding, rolling) or the tilt within 0.05 rad and 0.01 rad
        (tipping). Slip is recorded, not judged."""
        if law(kind).angular:
            return cls(final_error=0.01, max_error=0.05, angle=True, max_slip=math.inf)
        return cls(final_error=1e-3, max_error=5e-3, max_slip=math.inf)


def verdict_of_metrics(m: dict, th: Thresholds, plan_ok: bool = True) -> Verdict:
    """The :class:`Verdict` of a C-engine rollout from its
    :func:`~ihm_jax.sim.rollout.tracking_metrics`, by the same rules as the batch."""
    key = "angle_error_rad" if th.angle else "position_error_m"
    final, top = m[f"final_{key}"], m[f"max_{key}"]
    if not plan_ok:
        return Verdict.PLAN_INFEASIBLE
    if not m["finite"]:
        return Verdict.NON_FINITE
    if m["max_abs_qvel"] > th.max_qvel or m["max_displacement_m"] > th.max_displacement:
        return Verdict.EXPLODED
    if m.get("control_failure_steps", 0) > 0:
        return Verdict.CONTROL_FAILED
    if not m["contact_loss_fraction"] <= th.max_contact_loss:
        return Verdict.CONTACT_LOST
    if m["max_slip_m_s"] > th.max_slip:
        return Verdict.SLIPPED
    if not (final <= th.final_error and top <= th.max_error):
        return Verdict.TRACKING_ERROR
    return Verdict.VALIDATED


class BatchResult(NamedTuple):
    """Per-plan results (B leading).

    object_pose (B, n, 3), finger_normal (B, n), slip (B, n) are the recorded
    trajectories; the rest are (B,) metrics and the verdict. ``control_failure_steps``
    counts the physics steps run under a control step that was not OK (closed loop;
    0 open loop); ``control_periods`` the periods the world ran before it stopped at its
    goal or its :attr:`~ihm_jax.sim.control.LoopCounts.periods` ran out (closed loop; the
    plan's intervals open loop).
    """

    object_pose: Array
    finger_normal: Array
    slip: Array
    max_position_error: Array
    rms_position_error: Array
    final_position_error: Array
    max_angle_error: Array
    final_angle_error: Array
    max_slip: Array
    contact_loss_fraction: Array
    max_finger_penetration: Array
    max_abs_qvel: Array
    finite: Array
    control_failure_steps: Array
    control_periods: Array
    verdict: Array


@jax.jit
def _contact_layout(mx, qpos):
    """The contacts' geom pairs and efc addresses after ``mjx.forward`` at ``qpos``: one
    program pruned to them (run op by op, forward would compile many small programs),
    shared by every rollout of the same model."""
    from .mjx import load_mjx

    mjx = load_mjx()

    d = mjx.forward(mx, mjx.make_data(mx).replace(qpos=qpos))
    return d._impl.contact.geom, d._impl.contact.efc_address


def _contact_slots(mx, sm: SimModel):
    """Index of the finger contact and its first efc row (static, from the MJX layout)."""
    # The slots are static; the geom ids fill in during forward.
    geom, efc = (np.asarray(a) for a in _contact_layout(mx, jnp.asarray(sm.qpos0)))
    tip = sm.model.geom("fingertip").id
    obj = sm.model.geom("object").id
    idx = [i for i in range(geom.shape[0]) if {int(geom[i, 0]), int(geom[i, 1])} == {tip, obj}]
    if not idx:
        raise ValueError("no fingertip–object contact slot in the MJX model")
    i = idx[0]
    return i, int(efc[i])


def _quiet_limits(mx):
    """Warp prints a notice each step that ends at its iteration limits; these limits are
    chosen (JAX's MJX never reports them), so only capacity overflows stay reported."""
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    quiet = OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS
    impl = mx.opt._impl
    opt = mx.opt.replace(_impl=impl.replace(warn_overflow=int(impl.warn_overflow) & ~int(quiet)))
    return mx.replace(opt=opt)


def _traced(tree):
    """Uniform arrays rebuilt as broadcasts: Warp's contact list for a block of many
    worlds is tens of MB, which would otherwise be a constant in the compiled program."""

    def one(x):
        if isinstance(x, jax.core.Tracer):
            return x
        x = np.asarray(x)
        if x.size > 1 and np.all(x == x.flat[0]):
            return jnp.full(x.shape, x.flat[0], x.dtype)
        return jnp.asarray(x)

    return jax.tree.map(one, tree)


# Warp's capacity per world, in multiples of the JAX layout's slots: its box–plane
# collision writes up to 8 corners (a box sunk through the plane) where JAX has 4, and
# a world over its share would take the slots of others in the block's one list.
_WARP_HEADROOM = 2


def contacts_per_world(sm: SimModel) -> tuple[int, int]:
    """(contacts, constraint rows) of one world in MJX's static JAX layout of the same
    model: every contact its collision pairs make in a state that is not exploding
    (Warp gets ``_WARP_HEADROOM`` times these)."""
    from .mjx import load_mjx

    mjx = load_mjx()
    d = mjx.make_data(mjx.put_model(sm.model))
    return int(d._impl.ncon), int(d._impl.efc_J.shape[0])


MODEL_FIELDS = (
    "actuator_acc0",
    "body_inertia",
    "body_invweight0",
    "body_mass",
    "body_subtreemass",
    "dof_M0",
    "dof_invweight0",
    "pair_friction",
)
"""The MJX model fields a variant's masses, inertias and friction change (with what
MuJoCo derives from them); a batched model carries them per world."""

_GEOMETRY = ("size", "start", "contact", "normal")


def variant_models(sm: SimModel, scene0, scenes, progress: Callable | None = None) -> dict:
    """Per-world MJX model fields (B leading) of variant scenes of one model.

    Each variant's MJCF is built and compiled by the C engine, exactly as its own
    :func:`~ihm_jax.sim.model.build_model` would, and its :data:`MODEL_FIELDS` are
    kept. The variants must share the geometry of ``scene0`` (link lengths, object size,
    start, contact point and normal, gravity), which the batch's one contact layout
    needs; masses, inertias and friction may differ.

    Args:
      sm: the nominal compiled model (of ``scene0``); scene0: its scene.
      scenes: the variants' scenes, a leading batch axis on every leaf.
      progress: called as ``progress(done, total)`` every 256 models.

    Raises:
      ValueError: a variant's geometry differs from ``scene0``'s.
    """
    from .model import build_mjcf

    host = jax.tree.map(np.asarray, scenes)
    ref = jax.tree.map(np.asarray, scene0)
    b = int(np.shape(host.mass)[0])
    geo0 = [getattr(ref, k) for k in _GEOMETRY] + [ref.finger.l1, ref.finger.l2]
    geo0 += [ref.finger.lc1, ref.finger.lc2, ref.finger.gravity]
    out: dict[str, list] = {k: [] for k in MODEL_FIELDS}
    for i in range(b):
        sc = jax.tree.map(lambda a, i=i: a[i], host)
        geo = [getattr(sc, k) for k in _GEOMETRY] + [sc.finger.l1, sc.finger.l2]
        geo += [sc.finger.lc1, sc.finger.lc2, sc.finger.gravity]
        if not all(np.allclose(u, v, rtol=1e-12, atol=1e-15) for u, v in zip(geo, geo0)):
            raise ValueError(
                f"variant {i} changes the geometry (link lengths, object size, start, "
                "contact, normal or gravity); one batched model carries masses, inertias "
                "and friction only: simulate such variants with their own models"
            )
        xml, _q0, _ = build_mjcf(sc, sm.kind, "up" if sm.qpos0[1] <= 0 else "down", sm.options)
        m = mujoco.MjModel.from_xml_string(xml)
        for k in MODEL_FIELDS:
            out[k].append(np.array(getattr(m, k)))
        if progress is not None and ((i + 1) % 256 == 0 or i + 1 == b):
            progress(i + 1, b)
    return {k: np.stack(v) for k, v in out.items()}


def make_batch_rollout(
    sm: SimModel,
    mx,
    substeps: int,
    thresholds: Thresholds = Thresholds(),
    closed_loop: tuple[PlanModel, ClosedLoopOptions, int] | None = None,
    stop_at_goal: bool = True,
    devices: int | None = None,
    progress: Callable | None = None,
):
    """A :class:`BatchRollout`: ``(tau (B, n, 2), pose_ref (B, n, 3), plan_ok (B,),
    models=None, model_fields=None) → BatchResult``.

    The worlds are split over at most ``devices`` local devices (None: all; CPU cores
    count after :func:`ihm_jax.use_cpu_cores`), one jitted, vmapped block per device.

    Args:
      sm: the compiled C model (for ids and the initial state).
      mx: ``mujoco.mjx.put_model(sm.model)`` (its dtype sets the rollout's), or
        ``put_model(sm.model, impl="warp")`` (float32).
      substeps: physics steps per plan step (plan dt / timestep).
      thresholds: verdict limits.
      closed_loop: ``(model, cl, n_periods)``: close the loop every plan step from
        the simulated state for ``n_periods`` periods, tracking the
        :class:`~ihm_jax.planner.PlanModel` (:mod:`ihm_jax.sim.control`; torques then
        come from the controller, ``tau`` only sizes the batch). ``models`` passed to
        the call (a batch of models with a leading axis, as a batched plan carries
        them: ``plan_batch(...).model``) give every world its own.
      stop_at_goal: closed loop only: a world whose object is at the last waypoint
        within ``cl.goal_tolerance`` and at rest (mean rate over the period) after the
        primitive's time is frozen there, as :func:`ihm_jax.sim.rollout.closed_loop`
        stops.
      progress: closed loop only: ``progress(period, n_periods)`` is called from the
        running program every 10 periods (once per device block).

    The call's ``model_fields`` (:func:`variant_models`, JAX implementation only) give
    every world its own masses, inertias and friction.
    """
    from .mjx import load_mjx

    if closed_loop is not None:
        cl_period, plan_dt = closed_loop[1].period, closed_loop[0].options.dt
        h = float(sm.model.opt.timestep)
        if physics_substeps(cl_period, h) != substeps:
            raise ValueError(
                f"the control period {cl_period} s must be substeps × timestep ({substeps} × {h} s)"
            )
        if abs(cl_period - plan_dt) > 1e-9 * cl_period:
            raise ValueError(
                f"the control period {cl_period} s must be the plan's dt {plan_dt} s: the "
                "batch scores each period's end against the plan's step"
            )
    mjx = load_mjx()

    warp = mx.impl.value == "warp"
    if warp:
        mx = _quiet_limits(mx)
        ncon, nefc = contacts_per_world(sm)
        tip, obj = sm.model.geom("fingertip").id, sm.model.geom("object").id
    else:
        slot, efc = _contact_slots(mx, sm)
    link2 = sm.model.body("link2").id
    obj_body = sm.model.body("object").id
    start = jnp.asarray(sm.start)
    nu = sm.model.nu
    single = sm.options.actuation == "single"
    c = sm.options.coupling
    th = thresholds

    def to_ctrl(tau):
        if single:
            return ((c * tau[0] + tau[1]) / (c * c + 1.0))[None]
        return tau[:nu]

    # Normal force of the condim-3 finger contact: the first efc row of an elliptic
    # cone; the sum of the 4 facet forces of a pyramidal one.
    n_rows = 4 if sm.options.cone == "pyramidal" else 1

    contact_rows = [
        int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
        int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
        int(mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC),
    ]

    def finger_contact(d):
        """(normal force, point, normal, distance, touching) of the fingertip–object
        contact; touching as MuJoCo counts a contact (distance below its margin)."""
        if not warp:
            con = d._impl.contact
            fn = jnp.sum(d._impl.efc_force[efc : efc + n_rows])
            dist = con.dist[slot]
            touching = dist < con.includemargin[slot]
            return fn, con.pos[slot], con.frame[slot, 0], dist, touching
        # Warp: the contacts of every world of the block are one list, in no fixed
        # order; a world's own constraint rows name theirs (efc id), so the search is
        # over this world's rows, not over the block's list.
        w = d._impl
        cid = w.efc__id
        g = w.contact__geom[cid]
        tip_rows = (
            (jnp.arange(cid.shape[0]) < w.nefc)
            & jnp.isin(w.efc__type, jnp.asarray(contact_rows))
            & (((g[:, 0] == tip) & (g[:, 1] == obj)) | ((g[:, 0] == obj) & (g[:, 1] == tip)))
        )
        first = jnp.argmax(tip_rows)
        found = jnp.any(tip_rows)
        c = cid[first]
        if n_rows == 4:  # pyramidal: the facet rows' sum
            fn = jnp.sum(jnp.where(tip_rows, w.efc__force, 0.0))
        else:  # elliptic: the contact's first row is the normal
            fn = jnp.where(found, w.efc__force[first], 0.0)
        dist = jnp.where(found, w.contact__dist[c], jnp.inf)
        return fn, w.contact__pos[c], w.contact__frame[c, 0], dist, found

    def observe(d):
        fn, pos, n, dist, touching = finger_contact(d)
        j2, _ = mjx.jac(mx, d, pos, link2)
        j3, _ = mjx.jac(mx, d, pos, obj_body)
        dv = (j2 - j3).T @ d.qvel
        # Slip only where the contact exists, as the C engine's rollout records it.
        slip = jnp.where(touching, jnp.linalg.norm(dv - jnp.dot(dv, n) * n), 0.0)
        depth = jnp.maximum(-dist, 0.0)
        pose = jnp.concatenate([start + d.qpos[2:4], d.qpos[4:5]])
        return pose, fn, slip, depth

    def health(d, acc):
        finite, vmax = acc
        q_ok = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        return finite & q_ok, jnp.maximum(vmax, jnp.max(jnp.abs(d.qvel)))

    def judge(
        obs, pose_ref, ok, finite, vmax, lost, failures, periods, dtype, rows=None
    ) -> BatchResult:
        """Metrics and verdict of one world from its per-period observations; with
        ``rows`` (its :attr:`~ihm_jax.sim.control.LoopCounts.motion_rows`) only the rows
        ``i ≤ rows`` are scored, as the C engine's metrics score only the plan's valid
        times."""
        pose0 = jnp.concatenate([start, jnp.zeros(1, start.dtype)]).astype(dtype)
        poses = jnp.concatenate([pose0[None], obs[0]])
        fn = jnp.concatenate([jnp.full((1,), jnp.inf, dtype), obs[1]])
        slip = jnp.concatenate([jnp.zeros((1,), dtype), obs[2]])
        depth = jnp.max(obs[3])
        m = min(poses.shape[0], pose_ref.shape[0])
        valid = jnp.ones(m, bool)
        if rows is not None:  # row i is time i·Δ (Δ is the plan's dt)
            valid = jnp.arange(m) <= rows
        err = jnp.where(valid, jnp.linalg.norm(poses[:m, :2] - pose_ref[:m, :2], axis=1), 0.0)
        final = jnp.linalg.norm(poses[-1, :2] - pose_ref[-1, :2])
        ang = jnp.where(valid, jnp.abs(poses[:m, 2] - pose_ref[:m, 2]), 0.0)
        final_ang = jnp.abs(poses[-1, 2] - pose_ref[-1, 2])
        lost = jnp.mean(fn[1:] < th.lost_force) if lost is None else lost
        disp = jnp.max(jnp.abs(poses[:, :2] - start))
        finite = finite & jnp.all(jnp.isfinite(poses))
        exploded = (vmax > th.max_qvel) | (disp > th.max_displacement) | ~jnp.isfinite(vmax)
        max_err, max_ang = jnp.max(err), jnp.max(ang)
        e_final, e_max = (final_ang, max_ang) if th.angle else (final, max_err)
        verdict = jnp.select(
            [
                ~ok,
                ~finite,
                exploded,
                failures > 0,
                ~(lost <= th.max_contact_loss),
                jnp.max(slip) > th.max_slip,
                ~((e_final <= th.final_error) & (e_max <= th.max_error)),
            ],
            [
                Verdict.PLAN_INFEASIBLE,
                Verdict.NON_FINITE,
                Verdict.EXPLODED,
                Verdict.CONTROL_FAILED,
                Verdict.CONTACT_LOST,
                Verdict.SLIPPED,
                Verdict.TRACKING_ERROR,
            ],
            Verdict.VALIDATED,
        ).astype(jnp.int32)
        nan = jnp.asarray(jnp.nan, dtype)

        def mask(x):
            return jnp.where(ok, x, nan)

        return BatchResult(
            object_pose=poses,
            finger_normal=fn,
            slip=slip,
            max_position_error=mask(max_err),
            rms_position_error=mask(jnp.sqrt(jnp.sum(err**2) / jnp.sum(valid))),
            final_position_error=mask(final),
            max_angle_error=mask(max_ang),
            final_angle_error=mask(final_ang),
            max_slip=mask(jnp.max(slip)),
            contact_loss_fraction=mask(lost),
            max_finger_penetration=mask(depth),
            max_abs_qvel=mask(vmax),
            finite=finite,
            control_failure_steps=jnp.asarray(failures, jnp.int32),
            control_periods=jnp.asarray(periods, jnp.int32),
            verdict=verdict,
        )

    def open_world(tau, pose_ref, ok, d0):
        dtype = mx.opt.timestep.dtype
        tau = jnp.where(ok, tau, jnp.zeros_like(tau)).astype(dtype)
        d0 = mjx.forward(mx, d0.replace(qpos=jnp.asarray(sm.qpos0, dtype)))
        n = tau.shape[0]

        def physics(d, u):
            return mjx.step(mx, d.replace(ctrl=u)), None

        def interval(carry, k):
            d, acc = carry
            frac = jnp.arange(substeps, dtype=dtype) / substeps
            u = tau[k][None] + frac[:, None] * (tau[k + 1] - tau[k])[None]
            d, _ = jax.lax.scan(physics, d, jax.vmap(to_ctrl)(u))
            acc = health(d, acc)
            return (d, acc), observe(d)

        carry0 = (d0, (jnp.asarray(True), jnp.zeros((), dtype)))
        (_, (finite, vmax)), obs = jax.lax.scan(interval, carry0, jnp.arange(n - 1))
        zero = jnp.zeros((), jnp.int32)
        return judge(obs, pose_ref, ok, finite, vmax, None, zero, n - 1, dtype)

    def closed_block(tau, pose_ref, ok, counts, d0, models, fields):
        """The closed loop of a block of worlds: a scan over periods around a vmap."""
        assert closed_loop is not None
        model0, cl, n_periods = closed_loop
        dtype = mx.opt.timestep.dtype
        b = tau.shape[0]
        cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        model_axis = None if models is None else 0
        # Each world's model (its path's coefficients, computed once, by the planner).
        models = jax.tree.map(cast, model0 if models is None else models)
        mxb, m_axes = mx, None
        if fields:
            mxb = mx.replace(**{k: jnp.asarray(v, dtype) for k, v in fields.items()})
            m_axes = jax.tree.map(lambda _: None, mx).replace(**{k: 0 for k in fields})
        qpos0 = jnp.asarray(sm.qpos0, dtype)
        d = jax.vmap(
            lambda m: mjx.forward(m, d0.replace(qpos=qpos0)), in_axes=(m_axes,), axis_size=b
        )(mxb)
        cs0 = jax.tree.map(
            lambda x: jnp.broadcast_to(x, (b, *x.shape)), initial_control_state(dtype)
        )
        period_s = jnp.asarray(cl.period, dtype)

        def world(m, model, ok, count, d, cs, done, seen, prev, k):
            """One period of one world; a world past its own periods (or at its goal)
            stays as it is, as the C loop stops there. ``count``: its (periods,
            goal_from, motion_rows)."""
            stopped = done | (k >= count[0])
            pose = jnp.concatenate([start + d.qpos[2:4], d.qpos[4:5]]).astype(dtype)
            vel = d.qvel[2:5]
            if cl.velocity == "mean":  # the pose difference over the last period
                vel = jnp.where(k > 0, (pose - prev) / period_s, vel)
            t = k * period_s
            tau_k, status, cs, _ = control_step(model, cl, t, pose, vel, cs, k == 0)
            tau_k = jnp.where(ok, tau_k, 0.0)
            u = to_ctrl(tau_k)

            def physics(carry, _):
                d, lost = carry
                d = mjx.step(m, d.replace(ctrl=u))
                return (d, lost + (finger_contact(d)[0] < th.lost_force)), None

            (d_next, lost), _ = jax.lax.scan(
                physics, (d, jnp.zeros((), jnp.int32)), None, length=substeps
            )
            obs = observe(d_next)
            running = ~stopped
            failed = jnp.where(running & (status != StepStatus.OK), substeps, 0)
            lost = jnp.where(running, lost, 0)
            steps = jnp.where(running, substeps, 0)
            # Data.where: Warp's contact list is the block's, not the world's.
            d_next = d_next.where(stopped, d)
            obs = jax.tree.map(lambda a, b: jnp.where(stopped, a, b), seen, obs)
            if stop_at_goal:
                end = jnp.concatenate([start + d_next.qpos[2:4], d_next.qpos[4:5]])
                goal = at_goal(model.options.kind, cl, model.primitive.waypoints[-1], pose, end)
                reached = (k + 1 >= count[1]) & goal
                done = done | (running & reached)
            return d_next, cs, done, obs, pose, lost, steps, failed

        def period(carry, k):
            d, acc, cs, done, seen, prev, lost, steps, failed = carry
            d, cs, done, obs, prev, dl, ds, df = jax.vmap(
                world, in_axes=(m_axes, model_axis, 0, 0, 0, 0, 0, 0, 0, None)
            )(mxb, models, ok, counts, d, cs, done, seen, prev, k)
            acc = jax.vmap(health)(d, acc)
            if progress is not None:
                jax.lax.cond(
                    (k + 1) % 10 == 0,
                    lambda: jax.debug.callback(progress, k + 1, n_periods),
                    lambda: None,
                )
            return (d, acc, cs, done, obs, prev, lost + dl, steps + ds, failed + df), obs

        zero_i = jnp.zeros(b, jnp.int32)
        acc0 = (jnp.ones(b, bool), jnp.zeros(b, dtype))
        seen0 = jax.vmap(observe)(d)
        prev0 = seen0[0].astype(dtype)
        carry0 = (d, acc0, cs0, jnp.zeros(b, bool), seen0, prev0, zero_i, zero_i, zero_i)
        (_, (finite, vmax), _, _, _, _, lost, steps, failed), obs = jax.lax.scan(
            period, carry0, jnp.arange(n_periods)
        )
        obs = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), obs)  # (B, periods, ...)
        lost_frac = lost / jnp.maximum(steps, 1)
        periods = steps // substeps

        def judged(o, r, k, f, v, lf, fl, pe, c):
            return judge(o, r, k, f, v, lf, fl, pe, dtype, rows=c[2])

        return jax.vmap(judged)(obs, pose_ref, ok, finite, vmax, lost_frac, failed, periods, counts)

    def batched(tau, pose_ref, ok, counts, model_leaves, field_leaves, model_tree, field_names):
        """One block of worlds (one device's)."""
        b = tau.shape[0]
        if warp:  # sized for this block: every world's contacts in one list
            cap = _WARP_HEADROOM
            d0 = mjx.make_data(sm.model, impl="warp", naconmax=cap * b * ncon, njmax=cap * nefc)
            d0 = _traced(d0)
        else:
            d0 = mjx.make_data(mx)
        if closed_loop is None:
            return jax.vmap(open_world, in_axes=(0, 0, 0, None))(tau, pose_ref, ok, d0)
        models = None if model_tree is None else jax.tree.unflatten(model_tree, model_leaves)
        fields = dict(zip(field_names, field_leaves))
        return closed_block(tau, pose_ref, ok, counts, d0, models, fields)

    def program(arrays, shards, model_tree, field_names):
        n_model = 0 if model_tree is None else model_tree.num_leaves

        def block(tau, pose_ref, ok, counts, *rest):
            fixed = (rest[:n_model], rest[n_model:], model_tree, field_names)
            return batched(tau, pose_ref, ok, counts, *fixed)

        return _devices.over_shards(block, arrays, (0,) * len(arrays), shards)

    jitted = jax.jit(program, static_argnums=(1, 2, 3))
    loop = None if closed_loop is None else (closed_loop[0].primitive.durations, closed_loop[1])
    return BatchRollout(jitted, devices, warp, loop)


@dataclasses.dataclass(frozen=True)
class BatchRollout:
    """``fn(tau (B, n, 2), pose_ref (B, n, 3), plan_ok (B,), models=None,
    model_fields=None) → BatchResult``.

    ``jitted(arrays, shards, model_tree, field_names)`` is the compiled program (for
    ``.lower`` ahead of time), fed by ``place(arrays) → (arrays, shards)`` with
    ``arrays = inputs(...)``.
    """

    jitted: Callable
    devices: int | None
    warp: bool = False
    loop: tuple | None = None  # closed loop: (nominal durations (S,), ClosedLoopOptions)

    def inputs(self, tau, pose_ref, plan_ok, models=None, model_fields=None):
        """(arrays, model_tree, field_names): the flat batched inputs of one call."""
        if model_fields and self.warp:
            raise ValueError(
                "per-world models (model_fields) need MJX's JAX implementation; the Warp "
                "implementation runs one model for every world"
            )
        if models is not None and not isinstance(models, PlanModel):
            raise TypeError(
                f"models must be a batch of PlanModel (plan_batch(...).model), got {type(models)}"
            )
        model_leaves, model_tree = ([], None) if models is None else jax.tree.flatten(models)
        names = tuple(sorted(model_fields or {}))
        fields = [np.asarray(model_fields[k]) for k in names]
        b = len(tau)
        counts = np.zeros((b, 3), np.int32)  # open loop: unused
        if self.loop is not None:
            nominal, cl = self.loop
            durations = (
                np.broadcast_to(nominal, (b, np.shape(nominal)[-1]))
                if models is None
                else np.asarray(models.primitive.durations)
            )
            counts = np.stack(loop_counts(durations, cl), axis=-1).astype(np.int32)
        arrays = (tau, pose_ref, plan_ok, counts, *model_leaves, *fields)
        for a in arrays[1:]:
            if np.shape(a)[:1] != (b,):
                raise ValueError(
                    f"every batched input needs the leading batch axis of tau ({b}), "
                    f"got shape {np.shape(a)}"
                )
        return arrays, model_tree, names

    def place(self, arrays) -> tuple[tuple, int]:
        return _devices.place(arrays, (0,) * len(arrays), len(arrays[0]), 1, self.devices)

    def __call__(self, tau, pose_ref, plan_ok, models=None, model_fields=None) -> BatchResult:
        arrays, tree, names = self.inputs(tau, pose_ref, plan_ok, models, model_fields)

        def call(arrs, shards):
            return self.jitted(arrs, shards, tree, names)

        return _devices.spread(call, arrays, (0,) * len(arrays), len(tau), 1, self.devices)


def plan_inputs(p: Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau (B, n, 2), pose_ref (B, n, 3), ok (B,)) of a batched plan (padding held).

    A plan is OK when every valid step is OK and its torques are finite; the padded
    tail repeats the last valid step (the object at rest at its goal).
    """
    tau = np.array(p.tau, dtype=float)
    pose = np.array(p.object_pose, dtype=float)
    status = np.asarray(p.status)
    valid = np.asarray(p.valid)
    if tau.ndim == 2:
        tau, pose, status, valid = tau[None], pose[None], status[None], valid[None]
    ok = np.all((status == StepStatus.OK) | ~valid, axis=1) & np.all(
        np.isfinite(np.where(valid[..., None], tau, 0.0)), axis=(1, 2)
    )
    for b in range(tau.shape[0]):
        last = int(np.flatnonzero(valid[b])[-1]) if valid[b].any() else 0
        tau[b, last + 1 :] = tau[b, last]
        pose[b, last + 1 :] = pose[b, last]
    return tau, pose, ok


def verdict_counts(verdict) -> dict[str, int]:
    """Number of plans with each verdict, by name."""
    v = np.asarray(verdict)
    return {x.name: int(np.sum(v == x)) for x in Verdict}
