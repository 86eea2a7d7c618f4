"""The skill workflow behind ``ihm-jax skill``: compose a skill on a hand, simulate it
in MuJoCo, and write the composed plan, the figures, an animation and the outcome.

:func:`run_skill` writes as it goes (each file atomically): ``composition.json`` first,
so an impossible task still says why, then ``plan.npz`` and the figures, then the
simulation's files. Float64 needs ``jax_enable_x64``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..hand.config import HandConfig
from ..io import jsonable, write_json, write_npz
from .composer import Composition, compose_skill
from .config import SkillConfig

__all__ = ["SKILL_OUTPUTS", "composition_dict", "plan_arrays", "run_skill"]


def composition_dict(comp: Composition) -> dict:
    """The composed plan as JSON-ready data (primitives, roles, timings, switches)."""
    role = comp.role
    manipulator, supports = (None, []) if role is None else (role.manipulator, list(role.supports))
    return jsonable(
        {
            "task": comp.task.name,
            "task_poses": comp.task.poses,
            "feasible": comp.feasible,
            "reason": comp.reason,
            "role": None
            if role is None
            else {
                "manipulator": role.manipulator,
                "supports": list(role.supports),
                "support_contacts_body_m": role.support_contacts,
                "support_spread": role.spread,
            },
            "total_time_s": comp.total_time,
            "cost": comp.cost,
            "primitives": [
                {
                    "index": k,
                    "kind": p.kind,
                    "leg": p.leg,
                    "manipulator": manipulator,
                    "supports": supports,
                    "t_start_s": p.t_start,
                    "duration_s": p.duration,
                    "start_pose": p.start,
                    "goal_pose": p.goal,
                    "contact_com_frame_m": p.contact,
                    "mean_speed_m_s": p.speed,
                    "peak_torque_Nm": p.peak_torque,
                    "c_range": list(p.c_range),
                    "max_support_force_N": p.max_support_force,
                    "cost": p.cost,
                }
                for k, p in enumerate(comp.primitives)
            ],
            "switches": [
                {
                    "t_s": s.t,
                    "duration_s": s.duration,
                    "pose": s.pose,
                    "what": s.what,
                    "hold_status": s.hold_status,
                    "hold_max_force_N": s.hold_max_force,
                }
                for s in comp.switches
            ],
            "search": comp.stats,
        }
    )


def plan_arrays(comp: Composition) -> dict[str, np.ndarray]:
    """The composed plan's arrays as ``plan.npz`` holds them: ``p{k}_{field}`` per
    primitive ``k`` (its plan, its support plan, and its task time ``p{k}_t_task``)."""
    out = {}
    for k, p in enumerate(comp.primitives):
        for f in ("t", "object_pose", "object_vel", "tip", "q", "tau", "c", "F23", "F34", "status"):
            out[f"p{k}_{f}"] = p.plan[f]
        for f in ("max_force", "f_world", "tau", "q", "status"):
            out[f"p{k}_support_{f}"] = p.support[f]
        out[f"p{k}_t_task"] = p.t_start + p.plan["t"]
    return out


SKILL_OUTPUTS = (
    "composition.json",
    "plan.npz",
    "composition.png",
    "simulation.json",
    "trajectory.npz",
    "simulation.png",
    "frames.png",
    "animation.gif",
    "summary.json",
)


def run_skill(
    cfg: SkillConfig,
    hc: HandConfig,
    out: str | Path,
    *,
    simulate: bool = True,
    closed: bool = True,
    figures: bool = True,
    label: str = "",
    say: Callable[[str], None] | None = None,
) -> dict:
    """Compose ``cfg``'s skill on the hand ``hc``; with ``simulate``, execute it in
    MuJoCo (``closed``: with re-planning feedback); write everything under ``out``.

    An earlier run's files of :data:`SKILL_OUTPUTS` in ``out`` are removed first, so a
    folder never mixes two runs. Returns the summary (``summary.json``'s content;
    ``feasible`` False with ``reason`` when the task is impossible, and then only
    ``composition.json`` is written). ``say`` receives progress lines (None: silent).
    """
    say = say or (lambda _m: None)
    out = Path(out)
    for name in SKILL_OUTPUTS:
        (out / name).unlink(missing_ok=True)
    comp = compose_skill(cfg, hc, progress=say)
    cd = composition_dict(comp)
    cd["config"] = label
    write_json(out / "composition.json", cd)
    if not comp.feasible:
        return {"skill": cfg.skill.kind, "feasible": False, "reason": comp.reason}
    write_npz(out / "plan.npz", **plan_arrays(comp))
    assert comp.role is not None  # feasible
    files = []
    if figures:
        from .figures import composition_figure

        files.append(composition_figure(comp, out / "composition.png"))
    summary = {
        "skill": cfg.skill.kind,
        "feasible": True,
        "primitives": len(comp.primitives),
        "switches": len(comp.switches),
        "total_time_s": comp.total_time,
        "manipulator": comp.role.manipulator,
        "supports": list(comp.role.supports),
        "search": comp.stats,
    }
    if simulate:
        from .execution import execute

        outcome = execute(comp, cfg, closed=closed, progress=say)
        sim = jsonable(outcome.summary())
        write_json(out / "simulation.json", sim)
        traj = {}
        for o in outcome.primitives:
            if o.rollout is not None:
                for f in ("t", "qpos", "qvel", "object_pose", "tau", "F23", "finger_normal"):
                    traj[f"p{o.index}_{f}"] = np.asarray(getattr(o.rollout, f))
        write_npz(out / "trajectory.npz", **traj)
        if figures:
            from .figures import animation_frames, execution_figure, task_animation

            files.append(execution_figure(comp, outcome, out / "simulation.png"))
            files.append(animation_frames(comp, outcome, out / "frames.png"))
            files.append(task_animation(comp, outcome, out / "animation.gif"))
        summary["simulation"] = {
            k: sim[k] for k in ("mode", "completed", "final_position_error_m")
        } | {"primitive_final_errors_m": [p["final_error_m"] for p in sim["primitives"]]}
    summary["files"] = sorted(
        ["composition.json", "plan.npz"]
        + (["simulation.json", "trajectory.npz"] if simulate else [])
        + [f.name for f in files]
    )
    summary = jsonable(summary)
    write_json(out / "summary.json", summary)
    return summary
