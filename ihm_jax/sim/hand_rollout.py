r"""The whole hand's closed loop in MuJoCo's C engine, and its metrics in 3-D.

:func:`hand_closed_loop` runs a primitive on a :class:`~ihm_jax.sim.hand3d.HandSimModel`
with the controller of :mod:`ihm_jax.sim.hand_control`: every control period the
manipulating finger's step and the supports' nominal forces, every support period the
supports' torques with their pose feedback. Every physics step records the state and,
for each finger, its contact force on the object (world), the normal force, the slip
speed (the tangential speed of the fingertip's material point relative to the
object's at the contact, :math:`|(I - n n^T)(v_{tip} - v_{obj})|`) and the
penetration.

:func:`hand_metrics` scores a run against the primitive placed on the hand (the
:class:`~ihm_jax.hand.plan3d.SupportPlan`'s ``placed`` pose): the object's position and
orientation errors (max, final), each finger's contact losses and slip, and the
support fingers' simulated forces against the SOCP's, averaged over the motion.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from ..planner import Plan, PlanModel, StepStatus
from ..status import SupportStatus
from .control import (
    ClosedLoopOptions,
    at_goal,
    initial_control_state,
    loop_counts,
    physics_substeps,
)
from .hand3d import HandSimModel
from .hand_control import (
    HandLoopOptions,
    HandObservation,
    HandPlant,
    _in_plane,
    manipulator_period_jit,
    support_hold_jit,
    support_torques_jit,
)
from .rollout import _UNSTABLE, check_plan

__all__ = [
    "HandRollout",
    "fingertip_ik",
    "hand_closed_loop",
    "hand_hold",
    "hand_metrics",
    "hand_success",
    "quat_rotation",
    "rotation_angle",
]


class HandRollout(NamedTuple):
    """A simulated run of the whole hand, one row per recorded physics step (world axes;
    F fingers in the model's order, M supports).

    Attributes:
      t: (N,) time [s].
      qpos, qvel: (N, 2F + 7), (N, 2F + 6) MuJoCo state.
      com: (N, 3) object COM; R: (N, 3, 3) its orientation.
      ctrl: (N, 2F) joint torques applied.
      force: (N, F, 3) each fingertip's contact force on the object [N].
      normal: (N, F) its normal force [N] (0 without contact).
      slip: (N, F) tangential slip speed at each fingertip contact [m/s].
      depth: (N, F) penetration [m].
      status: (N,) StepStatus of the manipulating finger's step in force.
      support_status: (N,) SupportStatus of the supports' nominal SOCP in force.
      f_support: (N, M, 3) the world forces the supports aimed to apply.
    """

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    com: np.ndarray
    R: np.ndarray
    ctrl: np.ndarray
    force: np.ndarray
    normal: np.ndarray
    slip: np.ndarray
    depth: np.ndarray
    status: np.ndarray
    support_status: np.ndarray
    f_support: np.ndarray


def quat_rotation(quat: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) of a MuJoCo quaternion (w, x, y, z)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat)
    return R.reshape(3, 3)


class _Hand:
    """Index maps, observation and recording of one compiled hand model."""

    def __init__(self, hm: HandSimModel):
        m = hm.model
        self.hm = hm
        self.F = len(hm.names)
        self.io = 2 * self.F
        self.sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{n}_tip") for n in hm.names]
        self.tip_geoms = {
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{n}_tip"): i
            for i, n in enumerate(hm.names)
        }
        self.obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self.obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.link2 = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{n}_link2") for n in hm.names
        ]
        self.jac = np.zeros((3, m.nv))
        self.jac_b = np.zeros((3, m.nv))
        self.M = np.zeros((m.nv, m.nv))
        self.f6 = np.zeros(6)
        self.rows: list[tuple] = []
        self.diverged = False

    def observe(self, d: mujoco.MjData) -> HandObservation:
        m, io = self.hm.model, self.io
        R = quat_rotation(d.qpos[io + 3 : io + 7])
        mujoco.mj_fullM(m, d, self.M)
        jac, mass, bias = [], [], []
        for i, site in enumerate(self.sites):
            mujoco.mj_jacSite(m, d, self.jac, None, site)
            sl = slice(2 * i, 2 * i + 2)
            jac.append(self.jac[:, sl].copy())
            mass.append(self.M[sl, sl].copy())
            bias.append(d.qfrc_bias[sl].copy())
        return HandObservation(
            com=d.qpos[io : io + 3].copy(),
            vel=d.qvel[io : io + 3].copy(),
            R=R,
            omega=R @ d.qvel[io + 3 : io + 6],
            jac=np.stack(jac),
            mass=np.stack(mass),
            bias=np.stack(bias),
        )

    def record(self, d: mujoco.MjData, status: int, sup: int, f_sup: np.ndarray) -> None:
        m, F = self.hm.model, self.F
        if self.diverged:
            return
        if any(d.warning[w].number > 0 for w in _UNSTABLE):
            # MuJoCo reset the state after an instability: record NaN once, then stop.
            self.diverged = True
            t = (self.rows[-1][0] if self.rows else 0.0) + m.opt.timestep
            nan = math.nan
            self.rows.append(
                (
                    t,
                    np.full(m.nq, nan),
                    np.full(m.nv, nan),
                    np.full(m.nu, nan),
                    np.full((F, 3), nan),
                    np.full(F, nan),
                    np.full(F, nan),
                    np.full(F, nan),
                    status,
                    sup,
                    f_sup,
                )
            )
            return
        force = np.zeros((F, 3))
        normal = np.zeros(F)
        slip = np.zeros(F)
        depth = np.zeros(F)
        for k in range(d.ncon):
            c = d.contact[k]
            if c.efc_address < 0:  # not in the constraint solver: no force
                continue
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            tip = g1 if g1 in self.tip_geoms else g2
            if tip not in self.tip_geoms or self.obj_geom not in (g1, g2):
                continue
            i = self.tip_geoms[tip]
            mujoco.mj_contactForce(m, d, k, self.f6)
            frame = c.frame.reshape(3, 3)
            on_geom2 = frame.T @ self.f6[:3]
            force[i] += on_geom2 if g2 == self.obj_geom else -on_geom2
            normal[i] += float(self.f6[0])
            depth[i] = max(depth[i], -float(c.dist), 0.0)
            mujoco.mj_jac(m, d, self.jac, None, c.pos, self.link2[i])
            mujoco.mj_jac(m, d, self.jac_b, None, c.pos, self.obj_body)
            dv = (self.jac - self.jac_b) @ d.qvel
            n = frame[0]
            slip[i] = max(slip[i], float(np.linalg.norm(dv - (dv @ n) * n)))
        self.rows.append(
            (
                d.time,
                d.qpos.copy(),
                d.qvel.copy(),
                d.ctrl.copy(),
                force,
                normal,
                slip,
                depth,
                status,
                sup,
                f_sup,
            )
        )

    def result(self) -> HandRollout:
        cols = list(zip(*self.rows))
        qpos = np.array(cols[1])
        io = self.io
        R = np.full((qpos.shape[0], 3, 3), np.nan)
        for k, q in enumerate(qpos):
            if np.all(np.isfinite(q)):
                R[k] = quat_rotation(q[io + 3 : io + 7])
        return HandRollout(
            t=np.array(cols[0]),
            qpos=qpos,
            qvel=np.array(cols[2]),
            com=qpos[:, io : io + 3].copy(),
            R=R,
            ctrl=np.array(cols[3]),
            force=np.array(cols[4]),
            normal=np.array(cols[5]),
            slip=np.array(cols[6]),
            depth=np.array(cols[7]),
            status=np.array(cols[8], dtype=np.int32),
            support_status=np.array(cols[9], dtype=np.int32),
            f_support=np.array(cols[10]),
        )


def hand_closed_loop(
    hm: HandSimModel,
    model: PlanModel,
    plant: HandPlant,
    opts: HandLoopOptions | None = None,
    p: Plan | None = None,
    qpos0: np.ndarray | None = None,
    qvel0: np.ndarray | None = None,
    stop_at_goal: bool = True,
) -> HandRollout:
    """Run one primitive on the whole hand under the closed loop (module docstring).

    Runs until the object is at the last waypoint and at rest once the primitive's time
    is over (the planar loop's test, :func:`~ihm_jax.sim.control.at_goal`, on the
    measured path coordinate, and its turn over the last period within the same rate
    bound in rad), or for its duration plus the settling time.

    Args:
      hm: the compiled hand (:func:`~ihm_jax.sim.hand3d.build_hand_model`).
      model: the primitive's :class:`~ihm_jax.planner.PlanModel` (its path is tracked).
      plant: :func:`~ihm_jax.sim.hand_control.hand_plant` of the grasp.
      opts: :class:`~ihm_jax.sim.hand_control.HandLoopOptions`.
      p: the nominal plan, if given checked feasible first.
      qpos0, qvel0: the state to start from (default: the model's step-0 state, at
        rest).

    Returns:
      :class:`HandRollout`.
    """
    opts = HandLoopOptions() if opts is None else opts
    prim, popts = model.primitive, model.options
    cl = opts.loop if opts.loop is not None else _default_loop(model)
    if p is not None:
        check_plan(p)
    m = hm.model
    h = m.opt.timestep
    sub = physics_substeps(cl.period, h)
    inner = physics_substeps(opts.support_period, h)
    if sub % inner:
        raise ValueError(
            f"the support period {opts.support_period} s must divide the control period "
            f"{cl.period} s"
        )
    counts = loop_counts(prim.durations, cl)
    goal = float(np.asarray(prim.waypoints)[-1])
    d = _start(hm, qpos0, qvel0)
    hand = _Hand(hm)
    supports = tuple(hm.supports)
    state = initial_control_state()
    M = len(supports)
    hand.record(d, int(StepStatus.OK), int(SupportStatus.OK), np.zeros((M, 3)))
    ctrl = np.zeros(m.nu)
    mi = 2 * hm.manipulator
    integral = np.zeros(6)
    motion_end = float(np.sum(np.asarray(prim.durations)))
    for k in range(int(counts.periods)):
        obs = hand.observe(d)
        pose_before = _planar_pose(plant, obs)
        R_before = np.asarray(obs.R)
        tau_m, f_nom, status, sup, state = manipulator_period_jit(
            model, cl, plant, jnp.asarray(k * cl.period), obs, state, jnp.asarray(k == 0)
        )
        ctrl[mi : mi + 2] = np.asarray(tau_m)
        status, sup = int(status), int(sup)
        for i in range(sub):
            if i % inner == 0:
                if i:
                    obs = hand.observe(d)
                settling = k * cl.period + i * h >= motion_end
                tau_s, f_aim, integral = support_torques_jit(
                    model, opts, plant, supports, obs, f_nom, integral, settling
                )
                tau_s, f_aim = np.asarray(tau_s), np.asarray(f_aim)
                for j, fi in enumerate(supports):
                    ctrl[2 * fi : 2 * fi + 2] = tau_s[j]
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d)
            hand.record(d, status, sup, f_aim)
            if hand.diverged:
                break
        if hand.diverged:
            break
        if stop_at_goal and k + 1 >= counts.goal_from:
            obs = hand.observe(d)
            # At the goal and at rest, the turn over the last period included (the
            # planar test's rate bound, tolerance / 0.1 s, in rad).
            turned = float(rotation_angle(np.asarray(obs.R), R_before))
            if at_goal(popts.kind, cl, goal, pose_before, _planar_pose(plant, obs)) and (
                turned <= cl.goal_tolerance / 0.1 * cl.period
            ):
                break
    return hand.result()


def _start(hm: HandSimModel, qpos0, qvel0) -> mujoco.MjData:
    d = mujoco.MjData(hm.model)
    d.qpos[:] = hm.qpos0 if qpos0 is None else qpos0
    d.qvel[:] = 0.0 if qvel0 is None else qvel0
    mujoco.mj_forward(hm.model, d)
    return d


def hand_hold(
    hm: HandSimModel,
    plant: HandPlant,
    duration: float,
    com: np.ndarray,
    R: np.ndarray,
    opts: HandLoopOptions | None = None,
    qpos0: np.ndarray | None = None,
    qvel0: np.ndarray | None = None,
    lift: float = 3e-3,
    t0: float = 0.0,
) -> HandRollout:
    """The support fingers hold the object alone for ``duration`` [s] at (com, R) while
    the manipulating finger lifts off (a switch between primitives).

    The supports run :func:`~ihm_jax.sim.hand_control.support_hold` every support
    period. The manipulating finger moves its link end ``lift`` [m] along its contact's
    outward normal under joint-space PD in its own inertia (bandwidth 30 rad/s, critical
    damping, gravity compensated), and so leaves the object.

    Returns:
      :class:`HandRollout` (times from ``t0``; status OK, the SOCP's support status).
    """
    opts = HandLoopOptions() if opts is None else opts
    m = hm.model
    h = m.opt.timestep
    inner = physics_substeps(opts.support_period, h)
    d = _start(hm, qpos0, qvel0)
    d.time = t0
    hand = _Hand(hm)
    supports = tuple(hm.supports)
    M = len(supports)
    mi = 2 * hm.manipulator
    site = hand.sites[hm.manipulator]
    mujoco.mj_forward(m, d)
    tip = d.site_xpos[site].copy()
    # The outward normal at the contact: from the object's centre through the tip,
    # snapped to the face it lies on.
    body = np.asarray(R).T @ (tip - np.asarray(com))
    half = m.geom("object").size
    face = int(np.argmax(np.abs(body) / half))
    normal = np.asarray(R)[:, face] * np.sign(body[face])
    target = tip + lift * normal
    q_target = fingertip_ik(hm, d, hm.manipulator, target)
    hand.record(d, int(StepStatus.OK), int(SupportStatus.OK), np.zeros((M, 3)))
    ctrl = np.zeros(m.nu)
    n = round(duration / h)
    w = 30.0
    integral = np.zeros(6)
    for i in range(n):
        if i % inner == 0:
            obs = hand.observe(d)
            tau_s, f_aim, integral, sup = support_hold_jit(
                opts, plant, supports, obs, com, R, integral
            )
            tau_s, f_aim, sup = np.asarray(tau_s), np.asarray(f_aim), int(sup)
            for j, fi in enumerate(supports):
                ctrl[2 * fi : 2 * fi + 2] = tau_s[j]
        q, qd = d.qpos[mi : mi + 2], d.qvel[mi : mi + 2]
        Mm = np.asarray(obs.mass)[hm.manipulator]
        ctrl[mi : mi + 2] = d.qfrc_bias[mi : mi + 2] + Mm @ (w * w * (q_target - q) - 2.0 * w * qd)
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d)
        hand.record(d, int(StepStatus.OK), sup, f_aim)
        if hand.diverged:
            break
    return hand.result()


def fingertip_ik(hm: HandSimModel, d: mujoco.MjData, i: int, target: np.ndarray) -> np.ndarray:
    """Joint angles (2,) of finger i that put its link end at ``target`` (in its plane),
    by Gauss–Newton on MuJoCo's kinematics from the current angles."""
    m = hm.model
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{hm.names[i]}_tip")
    dd = mujoco.MjData(m)
    dd.qpos[:] = d.qpos
    J = np.zeros((3, m.nv))
    for _ in range(20):
        mujoco.mj_kinematics(m, dd)
        mujoco.mj_comPos(m, dd)
        err = target - dd.site_xpos[site]
        if np.linalg.norm(err) < 1e-12:
            break
        mujoco.mj_jacSite(m, dd, J, None, site)
        Ji = J[:, 2 * i : 2 * i + 2]
        dd.qpos[2 * i : 2 * i + 2] += np.linalg.lstsq(Ji, err, rcond=None)[0]
    return dd.qpos[2 * i : 2 * i + 2].copy()


def _default_loop(model: PlanModel) -> ClosedLoopOptions:
    return ClosedLoopOptions(period=float(model.options.dt))


def _planar_pose(plant: HandPlant, obs: HandObservation) -> np.ndarray:
    return np.asarray(_in_plane(plant, obs)[0])


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle (...,) of Ra Rbᵀ."""
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def hand_metrics(r: HandRollout, hm: HandSimModel, sp, p: Plan, lost_force: float = 1e-3) -> dict:
    """Errors and contact health of a hand run against the placed primitive.

    Args:
      r: the run; hm: its model; sp: the primitive's
        :class:`~ihm_jax.hand.plan3d.SupportPlan` (its ``placed`` pose and forces);
      p: the planar plan (its valid steps and times).
      lost_force: normal force [N] below which a finger counts as out of contact.

    Returns:
      dict with ``max_position_error_m``, ``final_position_error_m`` (object COM against
      the placed plan at its times, and at the end against the plan's last pose),
      ``max_orientation_error_rad``, ``final_orientation_error_rad``, ``finite``,
      ``diverged_at_s``, ``duration_s``, and ``fingers``: per finger its role, contact
      losses (steps and fraction), max and integrated slip, max penetration and, for a
      support, its mean simulated force over the motion against the SOCP's mean and
      their relative difference ``force_error``.
    """
    valid = np.asarray(p.valid)
    t_plan = np.asarray(p.t)[valid]
    com_plan = np.asarray(sp.placed.com)[valid]
    R_plan = np.asarray(sp.placed.R)[valid]
    idx = np.clip(np.searchsorted(r.t, t_plan + 1e-9, side="right") - 1, 0, r.t.size - 1)
    finite = np.all(np.isfinite(r.qpos), axis=1)
    bad = np.flatnonzero(~finite)
    pos_err = np.linalg.norm(r.com[idx] - com_plan, axis=1)
    ang_err = rotation_angle(r.R[idx], R_plan)

    def top(x):
        x = np.asarray(x)[np.isfinite(x)]
        return float(np.max(x)) if x.size else math.nan

    motion = (r.t > 0) & (r.t <= t_plan[-1] + 1e-9) & finite
    dt = hm.model.opt.timestep
    fingers = []
    f_plan = np.asarray(sp.f_world)[valid]
    for i, name in enumerate(hm.names):
        lost = r.normal[1:, i][finite[1:]] < lost_force
        role = "manipulator" if i == hm.manipulator else "support"
        entry = {
            "name": name,
            "role": role,
            "contact_loss_steps": int(np.sum(lost)),
            "contact_loss_fraction": float(np.mean(lost)) if lost.size else math.nan,
            "max_slip_m_s": top(r.slip[:, i]),
            "slip_distance_m": float(np.nansum(r.slip[1:, i]) * dt),
            "max_penetration_m": top(r.depth[:, i]),
        }
        if role == "support":
            j = hm.supports.index(i)
            sim = r.force[motion, i].mean(axis=0) if motion.any() else np.full(3, np.nan)
            planned = f_plan[:, j].mean(axis=0)
            entry["mean_force_simulated_n"] = sim.tolist()
            entry["mean_force_planned_n"] = planned.tolist()
            entry["force_error"] = float(np.linalg.norm(sim - planned) / np.linalg.norm(planned))
        fingers.append(entry)
    last = r.t.size - 1 if finite[-1] else None
    return {
        "max_position_error_m": top(pos_err),
        "final_position_error_m": (
            float(np.linalg.norm(r.com[last] - com_plan[-1])) if last is not None else math.nan
        ),
        "max_orientation_error_rad": top(ang_err),
        "final_orientation_error_rad": (
            float(rotation_angle(r.R[last], R_plan[-1])) if last is not None else math.nan
        ),
        "finite": bool(bad.size == 0),
        "diverged_at_s": float(r.t[bad[0]]) if bad.size else math.nan,
        "duration_s": float(r.t[-1]),
        "control_failure_steps": int(np.sum(r.status[1:] != StepStatus.OK)),
        "support_failure_steps": int(np.sum(r.support_status[1:] != SupportStatus.OK)),
        "fingers": fingers,
    }


def hand_success(metrics: dict, position_tol: float = 2e-3, orientation_tol: float = 0.02) -> bool:
    """A run executed: finite throughout, and the object's final position and
    orientation errors within ``position_tol`` [m] and ``orientation_tol`` [rad]."""
    return bool(
        metrics["finite"]
        and metrics["final_position_error_m"] <= position_tol
        and metrics["final_orientation_error_rad"] <= orientation_tol
    )
