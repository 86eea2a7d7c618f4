r"""A composed task run on the whole hand in 3-D (MuJoCo's C engine), primitive after
primitive, with the supports as bodies.

Each primitive of a :class:`~ihm_jax.skills.composer.Composition` runs on a
:class:`~ihm_jax.sim.hand3d.HandSimModel` of the composer's grasp (its manipulating
finger, its support fingers at their contacts on the bottom face) under the hand's
closed loop (:mod:`ihm_jax.sim.hand_control`): the manipulating finger re-plans its
step every period, the supports balance it by the SOCP and hold the rest of the pose.

Between primitives the task is closed as in the planar execution: primitive k + 1 is
re-planned from the object's simulated path coordinate at the end of primitive k (its
re-plan checked feasible, and its support plan reachable, before it runs). A switch is
simulated as the composer plans it: the supports hold the object alone for the
switch's duration while the manipulating finger lifts off
(:func:`~ihm_jax.sim.hand_rollout.hand_hold`); then the finger is placed on its next
contact on the object where the object actually is (a kinematic re-placement: the
approach is not simulated). The object and the support fingers carry their simulated
state through every phase.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from .. import params
from ..hand.config import HandConfig
from ..hand.model import Grasp
from ..hand.plan3d import support_plan
from ..planner import StepStatus, make_model, plan
from ..sim.control import ClosedLoopOptions
from ..sim.hand3d import build_hand_model, object_inertia
from ..sim.hand_control import HandLoopOptions, hand_plant
from ..sim.hand_rollout import (
    HandRollout,
    fingertip_ik,
    hand_closed_loop,
    hand_hold,
    hand_metrics,
    quat_rotation,
    rotation_angle,
)
from ..sim.model import SimOptions
from ..status import SupportStatus
from .composer import Composition
from .config import SkillConfig

__all__ = ["HandPhase", "HandTaskOutcome", "execute_hand"]


@dataclasses.dataclass(frozen=True)
class HandPhase:
    """One simulated phase of a task on the hand: a primitive or a switch's hold."""

    what: str  # "primitive" or "hold"
    index: int  # the primitive's index (a hold: the primitive it precedes)
    run: bool  # it was simulated (else its re-plan or support plan failed)
    reason: str  # why it was not run ("" if it was)
    metrics: dict  # hand_metrics (primitive) or the hold's drift
    rollout: HandRollout | None


@dataclasses.dataclass(frozen=True)
class HandTaskOutcome:
    """A composed task simulated end to end on the whole hand."""

    phases: list[HandPhase]
    final_pose: np.ndarray  # (4, 4) the object's simulated pose at the end (hand frame)
    final_position_error: float  # ‖p_end − p_goal‖ [m] (inf if not completed)
    final_orientation_error: float  # angle of R_end R_goalᵀ [rad]
    completed: bool  # every primitive planned and run, every state finite
    success: bool  # completed within the tolerances
    tolerances: tuple[float, float]  # (position [m], orientation [rad])
    seconds: float

    def summary(self) -> dict:
        """A JSON-ready dict (non-finite numbers as None)."""
        return {
            "model": "hand3d",
            "success": self.success,
            "completed": self.completed,
            "final_position_error_m": _json(self.final_position_error),
            "final_orientation_error_rad": _json(self.final_orientation_error),
            "tolerances": {
                "position_m": self.tolerances[0],
                "orientation_rad": self.tolerances[1],
            },
            "phases": [
                {
                    "what": ph.what,
                    "index": ph.index,
                    "run": ph.run,
                    "reason": ph.reason,
                    **_json(ph.metrics),
                }
                for ph in self.phases
            ],
            "seconds": round(self.seconds, 3),
        }


def _json(d):
    if isinstance(d, dict):
        return {k: _json(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_json(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d


def _grasp(comp: Composition, cfg: SkillConfig, hc: HandConfig, names) -> Grasp:
    role = comp.role
    assert role is not None
    mu_by_finger = {s.finger: s.mu for s in hc.grasp.supports}
    M = len(role.supports)
    mu = [mu_by_finger.get(n, 0.9) for n in role.supports]
    if cfg.contact.mu_support is not None:
        mu = [cfg.contact.mu_support] * M
    return Grasp(
        contacts=jnp.asarray(role.support_contacts),
        normals=jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (M, 3)),
        mu=jnp.asarray(mu),
        depth=jnp.asarray(cfg.object.depth),
        manipulator=names.index(role.manipulator),
        supports=tuple(names.index(n) for n in role.supports),
    )


def execute_hand(
    comp: Composition,
    cfg: SkillConfig,
    hc: HandConfig,
    sim_options: SimOptions | None = None,
    loop: HandLoopOptions | None = None,
    tolerances: tuple[float, float] = (2e-3, 0.02),
    without: tuple[str, ...] = (),
    progress=None,
) -> HandTaskOutcome:
    """Simulate a feasible composition on the whole hand (module docstring).

    Args:
      comp: a feasible :class:`Composition` (else ValueError).
      cfg: its skill config (``[simulation] settle_time``).
      hc: the hand it was composed on.
      sim_options: MuJoCo settings (the reference ones of docs/validation.md).
      loop: :class:`~ihm_jax.sim.hand_control.HandLoopOptions` (its ``loop``, if set,
        replaces each primitive's default period and settling time).
      tolerances: (position [m], orientation [rad]) of the object's final pose against
        the task's goal for a success.
      without: fingers that cannot touch the object (a planted failure).
      progress: optional callable taking one message string.
    """
    if not comp.feasible:
        raise ValueError(f"the composition is not feasible, nothing to simulate: {comp.reason}")
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    hand = hc.hand_arrays()
    grasp = _grasp(comp, cfg, hc, hand.names)
    sopts = hc.options()
    so = sim_options or SimOptions()
    base = loop or HandLoopOptions()
    phases: list[HandPhase] = []
    state = None  # (qpos, qvel, t) at the end of the last phase
    carried: float | None = None
    completed = True
    hm = plant = None
    for k, cp in enumerate(comp.primitives):
        model = cp.model
        prim, opts = model.primitive, model.options
        if carried is not None:  # task-level feedback: start from the simulated end
            prim = params.replace(prim, {"waypoints[0]": carried, "scene.start[0]": carried})
            model = make_model(prim, opts)
        p = plan(model)
        valid = np.asarray(p.valid)
        st = np.asarray(p.status)[valid]
        sp = support_plan(p, prim.scene, hand, grasp, sopts)
        sst = np.asarray(sp.status)[valid]
        why = ""
        if np.any(st != StepStatus.OK):
            why = "re-plan: " + ", ".join(
                sorted({StepStatus(int(v)).name for v in st[st != StepStatus.OK]})
            )
        elif np.any(sst != SupportStatus.OK):
            why = "support plan: " + ", ".join(
                sorted({SupportStatus(int(v)).name for v in sst[sst != SupportStatus.OK]})
            )
        if why:
            say(f"primitive {k}: not run ({why})")
            phases.append(HandPhase("primitive", k, False, why, {}, None))
            completed = False
            break
        if hm is not None and plant is not None and state is not None:
            sw = comp.switches[k - 1] if k - 1 < len(comp.switches) else None
            duration = sw.duration if sw is not None else 0.0
            if duration > 0:
                goal = cp.start if sw is None else sw.pose
                hr = hand_hold(
                    hm,
                    plant,
                    duration,
                    goal[:3, 3],
                    goal[:3, :3],
                    base,
                    qpos0=state[0],
                    qvel0=state[1],
                    t0=state[2],
                )
                drift = _pose_error(hm, hr, goal)
                ok = bool(np.all(np.isfinite(hr.qpos[-1])))
                phases.append(HandPhase("hold", k, True, "", drift, hr))
                say(
                    f"switch before primitive {k}: supports alone for {duration:.2f} s, the "
                    f"object {drift['final_position_error_m'] * 1e3:.3f} mm and "
                    f"{drift['final_orientation_error_rad']:.4f} rad from its rest pose"
                )
                state = (hr.qpos[-1], hr.qvel[-1], float(hr.t[-1]))
                if not ok:
                    completed = False
                    break
        hm = build_hand_model(sp, prim.scene, hand, grasp, so, without=without)
        plant = hand_plant(hand, grasp, prim.scene, object_inertia(prim.scene, grasp))
        qpos0, qvel0 = hm.qpos0, None
        if state is not None:
            qpos0, qvel0 = _continue(hm, state)
        cl = ClosedLoopOptions(period=float(opts.dt), settle_time=cfg.simulation.settle_time)
        lo = dataclasses.replace(base, loop=base.loop or cl)
        r = hand_closed_loop(hm, model, plant, lo, p, qpos0=qpos0, qvel0=qvel0)
        mt = hand_metrics(r, hm, sp, p, lo.lost_force)
        phases.append(HandPhase("primitive", k, True, "", mt, r))
        say(
            f"primitive {k}: the object {mt['final_position_error_m'] * 1e3:.3f} mm and "
            f"{mt['final_orientation_error_rad']:.4f} rad from its planned end"
        )
        if not mt["finite"]:
            completed = False
            break
        end = r.qpos[-1]
        state = (end, r.qvel[-1], float(r.t[-1]))
        pose = _planar_x(hm, plant, end)
        carried = pose
    final = np.eye(4)
    if state is not None and np.all(np.isfinite(state[0])):
        io = 2 * len(hm.names)  # type: ignore[union-attr]
        final[:3, 3] = state[0][io : io + 3]
        final[:3, :3] = quat_rotation(state[0][io + 3 : io + 7])
    else:
        completed = False
    completed = completed and len([ph for ph in phases if ph.what == "primitive"]) == len(
        comp.primitives
    )
    goal = comp.primitives[-1].goal
    pos_err = float(np.linalg.norm(final[:3, 3] - goal[:3, 3])) if completed else math.inf
    ang_err = float(rotation_angle(final[:3, :3], goal[:3, :3])) if completed else math.inf
    success = completed and pos_err <= tolerances[0] and ang_err <= tolerances[1]
    return HandTaskOutcome(
        phases, final, pos_err, ang_err, completed, success, tolerances, time.perf_counter() - t0
    )


def _pose_error(hm, r: HandRollout, goal: np.ndarray) -> dict:
    """Largest and final distance of the object from a rest pose (4, 4) over a run."""
    fin = np.all(np.isfinite(r.qpos), axis=1)
    pos = np.linalg.norm(r.com - goal[:3, 3], axis=1)
    ang = np.array([rotation_angle(R, goal[:3, :3]) if f else np.nan for R, f in zip(r.R, fin)])
    return {
        "max_position_error_m": float(np.nanmax(pos)) if fin.any() else math.nan,
        "final_position_error_m": float(pos[-1]) if fin[-1] else math.nan,
        "max_orientation_error_rad": float(np.nanmax(ang)) if fin.any() else math.nan,
        "final_orientation_error_rad": float(ang[-1]) if fin[-1] else math.nan,
        "finite": bool(fin.all()),
        "duration_s": float(r.t[-1] - r.t[0]),
    }


def _planar_x(hm, plant, qpos) -> float:
    io = 2 * len(hm.names)
    RB, pB = np.asarray(plant.base)[:3, :3], np.asarray(plant.base)[:3, 3]
    return float((RB.T @ (qpos[io : io + 3] - pB))[1])


def _continue(hm, state):
    """The new model's state from the last phase's end: the object and the supports as
    simulated, the manipulating finger on its planned contact where the object is."""
    import mujoco

    qpos_prev, qvel_prev, _ = state
    io = 2 * len(hm.names)
    qpos = np.array(qpos_prev, float)
    qvel = np.array(qvel_prev, float)
    i = hm.manipulator
    qpos[2 * i : 2 * i + 2] = hm.qpos0[2 * i : 2 * i + 2]
    qvel[2 * i : 2 * i + 2] = 0.0
    # The planned contact, carried from the planned object pose to the simulated one.
    com0, R0 = hm.qpos0[io : io + 3], quat_rotation(hm.qpos0[io + 3 : io + 7])
    com, R = qpos[io : io + 3], quat_rotation(qpos[io + 3 : io + 7])
    target = com + R @ (R0.T @ (hm.contacts0[i] - com0))
    d = mujoco.MjData(hm.model)
    d.qpos[:] = qpos
    qpos[2 * i : 2 * i + 2] = fingertip_ik(hm, d, i, target)
    return qpos, qvel
