r"""Rollouts in MuJoCo's C engine: open loop (planned torques) and re-planning closed loop.

Open loop: the plan's torques :math:`\tau_k` at :math:`t_k = k\,dt` are applied at every
physics step :math:`t`, either held (:math:`\tau(t) = \tau_k` for
:math:`t_k \le t < t_{k+1}`) or linearly interpolated between steps.

Every physics step records the state and the two contacts, in the planner's frame and
force convention (F23 on the finger from the object, F34 on the object from the
ground; docs/model.md):

- slip: the tangential speed of the fingertip's material point relative to the
  object's material point at the finger contact, :math:`|(I - n n^T)(v_2 - v_3)|`;
- penetration: :math:`\max(0, -\text{dist})` of each contact;
- contact loss: a finger normal force below ``lost_force`` [N].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from ..planner import Plan, PlanModel, StepStatus
from ..trajectory import whole_steps
from .control import (
    ClosedLoopOptions,
    ControlState,
    at_goal,
    control_step_jit,
    initial_control_state,
    loop_counts,
    physics_substeps,
)
from .model import SimModel, contact_point, object_pose

__all__ = [
    "Rollout",
    "check_plan",
    "closed_loop",
    "controls",
    "open_loop",
    "tracking_metrics",
]


class Rollout(NamedTuple):
    """A simulated trajectory, one row per recorded physics step (planner frame).

    Attributes:
      t: (N,) time [s].
      qpos, qvel: (N, 5) MuJoCo state ([q1, q2, Δx, Δy, θ]).
      object_pose, object_vel: (N, 3) object COM (x, y, θ) and its rate.
      tau: (N, 2) joint torques (T1, T2) applied.
      F23: (N, 2) contact force on the finger from the object [N].
      F34: (N, 2) total ground force on the object [N].
      finger_normal: (N,) finger contact normal force [N] (0 when no contact).
      slip: (N,) tangential slip speed at the finger contact [m/s].
      finger_depth, ground_depth: (N,) penetration [m].
      status: (N,) StepStatus of the control step that set the torques (open loop:
        the plan step's).
      reference: (N,) closed loop: the path coordinate tracked (law "track") or the goal
        waypoint driven to ("replan"); open loop: NaN.
    """

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    object_pose: np.ndarray
    object_vel: np.ndarray
    tau: np.ndarray
    F23: np.ndarray
    F34: np.ndarray
    finger_normal: np.ndarray
    slip: np.ndarray
    finger_depth: np.ndarray
    ground_depth: np.ndarray
    status: np.ndarray
    reference: np.ndarray


def check_plan(p: Plan) -> None:
    """Refuse a plan that is not OK at every valid step (one-line ValueError)."""
    status = np.asarray(p.status)
    valid = np.asarray(p.valid)
    bad = np.flatnonzero(valid & (status != StepStatus.OK))
    if bad.size:
        names = sorted({StepStatus(int(s)).name for s in status[bad]})
        raise ValueError(
            f"the plan is not feasible at {bad.size} of {int(valid.sum())} steps "
            f"({', '.join(names)}), first at t = {float(np.asarray(p.t)[bad[0]]):.3f} s; "
            "refusing to simulate it as if it were valid"
        )
    for name in ("tau", "object_pose"):
        a = np.asarray(getattr(p, name))[valid]
        if not np.all(np.isfinite(a)):
            raise ValueError(f"the plan's {name} is not finite; refusing to simulate it")


def controls(sm: SimModel, tau: np.ndarray) -> np.ndarray:
    """Actuator controls (..., nu) for joint torques (..., 2).

    Two motors: ctrl = (T1, T2). One motor on the tendon c q1 + q2: the least-squares
    u with (c, 1) u ≈ (T1, T2), u = (c T1 + T2)/(c² + 1) (exact when T1 = c T2).
    """
    tau = np.asarray(tau, float)
    if sm.options.actuation == "two":
        return tau
    c = sm.options.coupling
    return ((c * tau[..., 0] + tau[..., 1]) / (c * c + 1.0))[..., None]


def _applied_torques(sm: SimModel, ctrl: np.ndarray) -> np.ndarray:
    if sm.options.actuation == "two":
        return np.asarray(ctrl, float)
    c = sm.options.coupling
    return np.stack([c * ctrl[..., 0], ctrl[..., 0]], axis=-1)


# MuJoCo's instability warnings: after one it resets the state to the model's start.
_UNSTABLE = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)


class _Recorder:
    """Reads the contacts of one MjData into planner-frame quantities."""

    def __init__(self, sm: SimModel):
        m = sm.model
        self.sm = sm
        self.tip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "fingertip")
        self.obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self.ground_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self.link2 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "link2")
        self.obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        # The object's geoms: its own, and the planar ground-contact stand-ins.
        self.obj_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == self.obj_body}
        self.f6 = np.zeros(6)
        self.jac2 = np.zeros((3, m.nv))
        self.jac3 = np.zeros((3, m.nv))
        self.rows: list[tuple] = []
        self.diverged = False

    def record(self, d: mujoco.MjData, tau, status, reference) -> None:
        """Append the state now; after an instability, a non-finite row, once."""
        m = self.sm.model
        if self.diverged:
            return
        if any(d.warning[w].number > 0 for w in _UNSTABLE):
            # MuJoCo reset the state to the model's start after a bad qacc/qpos/qvel; a
            # reset is not a state of this run, so record the divergence as NaN.
            self.diverged = True
            t_prev = self.rows[-1][0] if self.rows else 0.0
            nan = np.full(m.nq, np.nan), np.full(m.nv, np.nan)
            z = np.full(2, np.nan)
            self.rows.append(
                (
                    t_prev + m.opt.timestep,
                    *nan,
                    np.asarray(tau, float).copy(),
                    z,
                    z,
                    math.nan,
                    math.nan,
                    math.nan,
                    math.nan,
                    int(status),
                    float(reference),
                )
            )
            return
        F23 = np.zeros(2)
        F34 = np.zeros(2)
        fn = 0.0
        slip = 0.0
        fdepth = 0.0
        gdepth = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            geoms = {int(c.geom[0]), int(c.geom[1])}
            mujoco.mj_contactForce(m, d, i, self.f6)
            frame = c.frame.reshape(3, 3)
            f_on_geom2 = frame.T @ self.f6[:3]
            sign = 1.0 if int(c.geom[1]) in self.obj_geoms else -1.0
            f_obj = sign * f_on_geom2  # force on the object
            depth = max(0.0, -float(c.dist))
            if geoms == {self.tip_geom, self.obj_geom}:
                F23 += -f_obj[[0, 2]]
                fn += float(self.f6[0])
                fdepth = max(fdepth, depth)
                mujoco.mj_jac(m, d, self.jac2, None, c.pos, self.link2)
                mujoco.mj_jac(m, d, self.jac3, None, c.pos, self.obj_body)
                dv = (self.jac2 - self.jac3) @ d.qvel
                n = frame[0]
                slip = max(slip, float(np.linalg.norm(dv - (dv @ n) * n)))
            elif self.ground_geom in geoms and geoms & self.obj_geoms:
                F34 += f_obj[[0, 2]]
                gdepth = max(gdepth, depth)
        self.rows.append(
            (
                d.time,
                d.qpos.copy(),
                d.qvel.copy(),
                np.asarray(tau, float).copy(),
                F23,
                F34,
                fn,
                slip,
                fdepth,
                gdepth,
                int(status),
                float(reference),
            )
        )

    def result(self) -> Rollout:
        cols = list(zip(*self.rows))
        qpos = np.array(cols[1])
        qvel = np.array(cols[2])
        return Rollout(
            t=np.array(cols[0]),
            qpos=qpos,
            qvel=qvel,
            object_pose=object_pose(self.sm, qpos),
            object_vel=qvel[:, 2:5].copy(),
            tau=np.array(cols[3]),
            F23=np.array(cols[4]),
            F34=np.array(cols[5]),
            finger_normal=np.array(cols[6]),
            slip=np.array(cols[7]),
            finger_depth=np.array(cols[8]),
            ground_depth=np.array(cols[9]),
            status=np.array(cols[10], dtype=np.int32),
            reference=np.array(cols[11]),
        )


def _reset(sm: SimModel) -> mujoco.MjData:
    d = mujoco.MjData(sm.model)
    d.qpos[:] = sm.qpos0
    d.qvel[:] = 0.0
    mujoco.mj_forward(sm.model, d)
    return d


def _step_with_torques(sm, d, tau):
    d.ctrl[:] = controls(sm, tau)
    mujoco.mj_step(sm.model, d)


def open_loop(sm: SimModel, p: Plan, interpolation: str = "linear", record_every: int = 1):
    """Apply a plan's torques open loop for its whole duration.

    Args:
      sm: the compiled model of the plan's scene.
      p: a feasible :class:`~ihm_jax.planner.Plan` (else ValueError: never simulated).
      interpolation: "linear" or "hold" (zero-order hold per plan step).
      record_every: record every k-th physics step.

    Returns:
      :class:`Rollout`.
    """
    if interpolation not in ("linear", "hold"):
        raise ValueError(f"interpolation must be 'linear' or 'hold', got {interpolation!r}")
    check_plan(p)
    valid = np.asarray(p.valid)
    t_plan = np.asarray(p.t)[valid]
    tau_plan = np.asarray(p.tau)[valid]
    h = sm.model.opt.timestep
    n = int(whole_steps(t_plan[-1], h))
    d = _reset(sm)
    rec = _Recorder(sm)
    ok = int(StepStatus.OK)
    rec.record(d, tau_plan[0], ok, math.nan)
    if interpolation == "hold":  # the plan step each physics step holds, all at once
        held = np.minimum(whole_steps(np.arange(n) * h, t_plan[1] - t_plan[0]), t_plan.size - 1)
    for i in range(n):
        t = i * h
        if interpolation == "linear":
            tau = np.array([np.interp(t, t_plan, tau_plan[:, j]) for j in range(2)])
        else:
            tau = tau_plan[held[i]]
        _step_with_torques(sm, d, tau)
        if (i + 1) % record_every == 0 or i == n - 1:
            rec.record(d, _applied_torques(sm, d.ctrl), ok, math.nan)
            if rec.diverged:
                break
    return rec.result()


def closed_loop(
    sm: SimModel,
    model: PlanModel,
    cl: ClosedLoopOptions | None = None,
    p: Plan | None = None,
    stop_at_goal: bool = True,
) -> Rollout:
    """Close the loop every control period from the simulated state (thesis Fig 3.1;
    :mod:`ihm_jax.sim.control`).

    Runs until the object is at the last waypoint within ``cl.goal_tolerance`` and at
    rest (its net displacement over the last period below tolerance / 0.1 s × the
    period), once the primitive's time is over, or until
    its duration plus ``cl.settle_time`` has passed. ``stop_at_goal=False`` keeps the
    loop running for the whole settling time, i.e. holding the object at the goal
    with the same re-planning law; on MuJoCo's soft contacts that is less robust
    (docs/validation.md).

    Args:
      sm: the compiled model; model: the primitive's :class:`~ihm_jax.planner.PlanModel`
        (the one it was planned from: its path is tracked, its options plan each step).
      cl: loop options; p: the nominal plan, if given checked feasible first.

    Returns:
      :class:`Rollout` (status: the StepStatus of each period's step LP).
    """
    prim, opts = model.primitive, model.options
    cl = ClosedLoopOptions(period=opts.dt) if cl is None else cl
    if p is not None:
        check_plan(p)
    import jax.numpy as jnp

    h = sm.model.opt.timestep
    sub = physics_substeps(cl.period, h)
    counts = loop_counts(prim.durations, cl)
    goal = float(np.asarray(prim.waypoints)[-1])
    d = _reset(sm)
    rec = _Recorder(sm)
    state: ControlState = initial_control_state()
    tau = np.zeros(2)
    rec.record(d, tau, int(StepStatus.OK), math.nan)
    prev_pose = object_pose(sm, d.qpos)
    for k in range(int(counts.periods)):
        pose = object_pose(sm, d.qpos)
        if cl.velocity == "mean" and k > 0:
            # Mean over the last period: averages the contact chatter out of the rate.
            vel = (pose - prev_pose) / cl.period
        else:
            vel = d.qvel[2:5].copy()
        prev_pose = pose
        tau_j, status, state, ref = control_step_jit(
            model,
            cl,
            jnp.asarray(k * cl.period),  # the period's start, as MJX counts it
            jnp.asarray(pose),
            jnp.asarray(vel),
            state,
            jnp.asarray(k == 0),
        )
        tau = np.asarray(tau_j, float)
        status, ref = int(status), float(ref)
        for _ in range(sub):
            _step_with_torques(sm, d, tau)
            rec.record(d, _applied_torques(sm, d.ctrl), status, ref)
        if rec.diverged:
            break
        if stop_at_goal and k + 1 >= counts.goal_from:
            if at_goal(opts.kind, cl, goal, pose, object_pose(sm, d.qpos)):
                break
    return rec.result()


def tracking_metrics(
    r: Rollout, p: Plan, sm: SimModel, lost_force: float = 1e-3, scene=None
) -> dict[str, float]:
    """Object error against the plan and the contact health of a rollout.

    Errors are at the plan's valid times t_k (the rollout sampled at the nearest
    recorded step at or before t_k); ``final_*`` compare the last recorded state with
    the plan's last pose. Position error is the COM distance [m], angle error [rad].

    Returns:
      dict with max/rms/final position and angle errors, max and RMS slip [m/s],
      contact-loss fraction and count, max finger/ground penetration [m], the
      largest |qvel| and object displacement from its start [m], the physics steps
      run under a control step that was not OK (closed loop), and whether every state
      is finite. After a divergence
      (``diverged_at_s`` not NaN) the max/RMS values are over the states before it
      and the final errors are NaN.
    """
    valid = np.asarray(p.valid)
    t_plan = np.asarray(p.t)[valid]
    pose_plan = np.asarray(p.object_pose)[valid]
    idx = np.clip(np.searchsorted(r.t, t_plan + 1e-9, side="right") - 1, 0, r.t.size - 1)
    sim = r.object_pose[idx]
    pos_err = np.linalg.norm(sim[:, :2] - pose_plan[:, :2], axis=1)
    ang_err = np.abs(sim[:, 2] - pose_plan[:, 2])
    final = r.object_pose[-1]
    finite_rows = np.all(np.isfinite(r.qpos), axis=1) & np.all(np.isfinite(r.qvel), axis=1)
    bad = np.flatnonzero(~finite_rows)
    fin = finite_rows[1:]
    lost = r.finger_normal[1:][fin] < lost_force

    def top(x):
        x = x[np.isfinite(x)]
        return float(np.max(x)) if x.size else math.nan

    def rms(x):
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean(x**2))) if x.size else math.nan

    out = {
        "max_position_error_m": top(pos_err),
        "rms_position_error_m": rms(pos_err),
        "final_position_error_m": float(np.linalg.norm(final[:2] - pose_plan[-1, :2])),
        "max_angle_error_rad": top(ang_err),
        "rms_angle_error_rad": rms(ang_err),
        "final_angle_error_rad": float(abs(final[2] - pose_plan[-1, 2])),
        "max_slip_m_s": top(r.slip),
        "rms_slip_m_s": rms(r.slip),
        "contact_loss_fraction": float(np.mean(lost)) if lost.size else math.nan,
        "contact_loss_steps": int(np.sum(lost)),
        "max_finger_penetration_m": top(r.finger_depth),
        "max_ground_penetration_m": top(r.ground_depth),
        "max_abs_qvel": top(np.abs(r.qvel).ravel()),
        "max_displacement_m": top(np.abs(r.object_pose[:, :2] - sm.start).ravel()),
        "control_failure_steps": int(np.sum(r.status[1:] != StepStatus.OK)),
        "finite": bool(bad.size == 0),
        "diverged_at_s": float(r.t[bad[0]]) if bad.size else math.nan,
        "duration_s": float(r.t[-1]),
    }
    if scene is not None:  # fingertip-to-contact-point distance at the end
        tipd = np.linalg.norm(contact_point(scene, final) - _tip(sm, r.qpos[-1]))
        out["final_tip_to_contact_m"] = float(tipd)
    return out


def _tip(sm: SimModel, qpos) -> np.ndarray:
    from .model import tip_position

    return tip_position(sm, qpos)
