r"""A composed task run in MuJoCo, primitive after primitive, with re-planning feedback.

Each primitive of a :class:`~ihm_jax.skills.composer.Composition` is simulated in the
C engine on the manipulating finger's plane (:mod:`ihm_jax.sim`): the finger, the box
and the surface it rests on, with the re-planning loop of thesis Fig 3.1
(:func:`~ihm_jax.sim.rollout.closed_loop`) or the planned torques open loop. The task
is closed at its level too: primitive k + 1 is re-planned from the object's *simulated*
end of primitive k (its start waypoint is the measured COM x), so an error left by one
primitive is corrected by the next, and the re-plan's LPs are checked feasible before
it runs (its support forces and link clearance are the composer's, not re-checked).

What the simulation does not model (docs/skills.md): the support fingers are the
surface the box rests on (their forces are the composer's SOCPs, not simulated), and
a switch (the finger lifting off and re-establishing contact) is a re-placement of the
finger at the next contact with the box where the last primitive left it along the
motion; its sub-millimetre rocking (height, tilt) is not carried over.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from .. import params
from ..hand.rigid import rot_x
from ..planner import StepStatus, make_model, plan
from ..sim.control import ClosedLoopOptions
from ..sim.model import SimOptions, build_model
from ..sim.rollout import Rollout, closed_loop, open_loop, tracking_metrics
from .composer import Composition
from .config import SkillConfig

__all__ = ["PrimitiveOutcome", "TaskOutcome", "execute"]


@dataclasses.dataclass(frozen=True)
class PrimitiveOutcome:
    """One simulated primitive of a task (planar frame of the manipulating finger)."""

    index: int
    start_x: float  # measured COM x it was re-planned from [m]
    goal_x: float  # its goal [m]
    final_pose: np.ndarray  # (3,) simulated x, y, θ at its end
    final_error: float  # |x_end − goal| [m]
    metrics: dict  # tracking_metrics against its (re-)plan
    planned: bool  # its re-plan was feasible at every step (else it was not run)
    rollout: Rollout | None
    plan: dict | None  # the re-plan's fields (valid steps)


@dataclasses.dataclass(frozen=True)
class TaskOutcome:
    """A composed task simulated end to end."""

    primitives: list[PrimitiveOutcome]
    mode: str  # "closed_loop" or "open_loop"
    final_pose: np.ndarray  # (4, 4) object pose in the hand frame at the end
    final_position_error: float  # ‖p_end − p_goal‖ [m]
    final_angle_error: float  # tilt left at the end [rad]
    completed: bool  # every primitive was planned and run
    seconds: float

    def summary(self) -> dict:
        return {
            "mode": self.mode,
            "completed": self.completed,
            "final_position_error_m": self.final_position_error,
            "final_angle_error_rad": self.final_angle_error,
            "primitives": [
                {
                    "index": o.index,
                    "planned": o.planned,
                    "start_x_m": o.start_x,
                    "goal_x_m": o.goal_x,
                    "final_x_m": float(o.final_pose[0]),
                    "final_error_m": o.final_error,
                    **{k: o.metrics[k] for k in _KEYS if k in o.metrics},
                }
                for o in self.primitives
            ],
            "seconds": round(self.seconds, 3),
        }


_KEYS = (
    "max_position_error_m",
    "rms_position_error_m",
    "max_angle_error_rad",
    "max_slip_m_s",
    "contact_loss_fraction",
    "max_finger_penetration_m",
    "max_ground_penetration_m",
)


def execute(
    comp: Composition,
    cfg: SkillConfig,
    closed: bool | None = None,
    sim_options: SimOptions | None = None,
    progress=None,
) -> TaskOutcome:
    """Simulate every primitive of a feasible composition, re-planned from the last end.

    Args:
      comp: a feasible :class:`Composition` (else ValueError).
      cfg: its skill config (``[simulation]``: closed loop, settle time).
      closed: override ``cfg.simulation.closed_loop``.
      sim_options: MuJoCo settings (the reference ones of docs/validation.md).
      progress: optional callable taking one message string.
    """
    if not comp.feasible:
        raise ValueError(f"the composition is not feasible, nothing to simulate: {comp.reason}")
    say = progress or (lambda msg: None)
    closed = cfg.simulation.closed_loop if closed is None else closed
    t0 = time.perf_counter()
    outcomes: list[PrimitiveOutcome] = []
    carried: float | None = None
    for k, cp in enumerate(comp.primitives):
        model = cp.model
        prim, opts = model.primitive, model.options
        x0, goal = float(prim.waypoints[0]), float(prim.waypoints[-1])
        if carried is not None:  # task-level feedback: start from the simulated end
            x0 = carried
            prim = params.replace(prim, {"waypoints[0]": x0, "scene.start[0]": x0})
            model = make_model(prim, opts)
        p = plan(model)
        valid = np.asarray(p.valid)
        st = np.asarray(p.status)[valid]
        if np.any(st != StepStatus.OK):
            names = sorted({StepStatus(int(v)).name for v in st[st != StepStatus.OK]})
            say(f"primitive {k}: the re-plan from x = {x0:.4f} m is not feasible ({names})")
            outcomes.append(
                PrimitiveOutcome(
                    k,
                    x0,
                    goal,
                    np.array([x0, math.nan, math.nan]),
                    math.inf,
                    {"replan_status": names},
                    False,
                    None,
                    None,
                )
            )
            break
        sm = build_model(prim.scene, opts.kind, opts.elbow, sim_options or SimOptions())
        if closed:
            cl = ClosedLoopOptions(period=opts.dt, settle_time=cfg.simulation.settle_time)
            r = closed_loop(sm, model, cl, p, stop_at_goal=True)
        else:
            r = open_loop(sm, p)
        m = tracking_metrics(r, p, sm, scene=prim.scene)
        end = r.object_pose[-1]
        err = abs(float(end[0]) - goal)
        say(
            f"primitive {k}: {x0:.4f} → {goal:.4f} m, simulated end {end[0]:.4f} m "
            f"(error {err * 1e3:.3f} mm)"
        )
        plan_np = {f: np.asarray(a)[valid] for f, a in p.steps().items()}
        outcomes.append(PrimitiveOutcome(k, x0, goal, end, err, m, True, r, plan_np))
        carried = float(end[0]) if np.isfinite(end[0]) else math.nan
        if not np.isfinite(carried):
            break
    completed = (
        len(outcomes) == len(comp.primitives)
        and all(o.planned for o in outcomes)
        and bool(np.all(np.isfinite(outcomes[-1].final_pose)))
    )
    goal_pose = comp.primitives[-1].goal
    end = outcomes[-1].final_pose
    assert comp.role is not None  # a feasible composition has its roles
    base = comp.role.base  # the planar end pose back in the hand frame (Eq 4.1)
    final = np.eye(4)
    final[:3, :3] = base[:3, :3] @ np.asarray(rot_x(end[2] if np.isfinite(end[2]) else 0.0))
    final[:3, 3] = base[:3, 3] + base[:3, :3] @ np.array([0.0, end[0], end[1]])
    pos_err = float(np.linalg.norm(final[:3, 3] - goal_pose[:3, 3])) if completed else math.inf
    ang_err = float(abs(end[2])) if completed else math.inf
    return TaskOutcome(
        primitives=outcomes,
        mode="closed_loop" if closed else "open_loop",
        final_pose=final,
        final_position_error=pos_err,
        final_angle_error=ang_err,
        completed=completed,
        seconds=time.perf_counter() - t0,
    )
