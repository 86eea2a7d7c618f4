"""The support workflow behind ``ihm-jax support``: a primitive planned, placed on a
hand, its support fingers' forces and torques solved, summarised and written.

:func:`support_report` computes (nothing written); :func:`write_support_report` writes
``support.npz``, the figures and ``summary.json``, each atomically.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..config import Config
from ..io import write_json, write_npz
from ..planner import Plan, plan
from ..status import StepStatus, SupportStatus
from .config import HandConfig
from .model import Grasp, Hand
from .plan3d import SupportPlan, support_plan

__all__ = ["SupportReport", "support_report", "write_support_report"]


class SupportReport(NamedTuple):
    """A support plan with what ``support.npz`` and ``summary.json`` hold."""

    plan: Plan  # the planar primitive's plan
    support: SupportPlan
    hand: Hand
    grasp: Grasp
    extent: tuple[float, ...]  # the object's (depth, width, height) for the figures
    arrays: dict[str, np.ndarray]
    summary: dict[str, Any]


def support_report(
    cfg: HandConfig, prim_cfg: Config, label: str = "", say: Callable[[str], None] | None = None
) -> SupportReport:
    """Plan ``prim_cfg``'s primitive, place it on ``cfg``'s hand and solve the support
    forces and torques of every step (one jitted call); summarise them.

    The summary holds per-status step counts, each support finger's force, cone-margin,
    out-of-plane and torque ranges over OK steps, the wrench residual, and whether the
    manipulating finger's transmission ([transmission]) can produce the plan's c and
    torques. ``say`` receives progress lines and that warning (None: silent). Float64
    needs ``jax_enable_x64``.
    """
    say = say or (lambda _m: None)
    prim, popts = prim_cfg.primitive_arrays(), prim_cfg.options()
    hand, grasp, opts = cfg.hand_arrays(), cfg.grasp_arrays(prim_cfg), cfg.options()
    t0 = time.perf_counter()
    p = plan(prim, popts)
    say(f"planned {p.t.shape[0]} steps of '{popts.kind}'; solving the support forces…")
    sp = support_plan(p, prim.scene, hand, grasp, opts)
    sp.f_local.block_until_ready()
    elapsed = time.perf_counter() - t0
    d = {k: np.asarray(v) for k, v in sp._asdict().items() if k != "placed"}
    P = {k: np.asarray(v) for k, v in sp.placed._asdict().items()}
    st = d["status"]
    ok = st == SupportStatus.OK
    names = [hand.names[i] for i in grasp.supports]
    arrays = dict(
        t=d["t"],
        status=st,
        socp_status=d["socp_status"],
        max_force=d["max_force"],
        wrench=P["wrench"],
        wrench_residual=d["wrench_residual"],
        object_com=P["com"],
        object_R=P["R"],
        ground_force_planar=P["ground_force"],
    )
    manip = hand.names[grasp.manipulator]
    arrays |= {
        f"{manip}_force_world": P["manip_force"],
        f"{manip}_contact": P["manip_contact"],
        f"{manip}_tau": d["manip_tau"],
        f"{manip}_q": d["manip_q"],
    }
    for j, n in enumerate(names):
        arrays |= {
            f"{n}_force_local": d["f_local"][:, j],
            f"{n}_force_world": d["f_world"][:, j],
            f"{n}_contact": P["support_points"][:, j],
            f"{n}_tau": d["tau"][:, j],
            f"{n}_tau_dynamic": d["tau_dynamic"][:, j],
            f"{n}_q": d["q"][:, j],
            f"{n}_cone_margin": d["cone_margin"][:, j],
            f"{n}_out_of_plane": d["out_of_plane"][:, j],
            f"{n}_bearing_moment": d["bearing_moment"][:, j],
        }
    fingers = {}
    for j, n in enumerate(names):
        f = d["f_local"][ok, j]
        fingers[n] = {
            "normal_force_range": [float(f[:, 2].min()), float(f[:, 2].max())]
            if ok.any()
            else None,
            "max_tangential_force": float(np.hypot(f[:, 0], f[:, 1]).max()) if ok.any() else None,
            "min_cone_margin": float(d["cone_margin"][ok, j].min()) if ok.any() else None,
            "max_abs_out_of_plane": float(np.abs(d["out_of_plane"][ok, j]).max())
            if ok.any()
            else None,
            "max_bearing_moment": float(d["bearing_moment"][ok, j].max()) if ok.any() else None,
            "tau_min": d["tau"][ok, j].min(axis=0).tolist() if ok.any() else None,
            "tau_max": d["tau"][ok, j].max(axis=0).tolist() if ok.any() else None,
            "reachable_all_steps": bool(d["reachable"][:, j].all()),
        }
    # The manipulating finger's transmission ([transmission] of the hand config): can it
    # produce the plan's c = T1/T2 and torques? Reported; the forces do not depend on it.
    tr = cfg.transmission
    pok = np.asarray(p.status) == StepStatus.OK
    cdef = np.asarray(p.c)[pok & np.asarray(p.c_defined)]
    tau_m = np.abs(np.asarray(p.tau)[pok])
    c_lo, c_hi = (float(v) for v in tr.c_range)
    c_in = bool(((cdef >= c_lo) & (cdef <= c_hi)).all())
    t_in = tr.torque_limit is None or bool((tau_m <= np.asarray(tr.torque_limit)).all())
    transmission = {
        "c_range_config": [c_lo, c_hi],
        "c_range_plan": [float(cdef.min()), float(cdef.max())] if cdef.size else None,
        "c_within_range": c_in,
        "torque_limit": None if tr.torque_limit is None else list(tr.torque_limit),
        "max_abs_torque_plan": tau_m.max(axis=0).tolist() if tau_m.size else None,
        "torques_within_limit": t_in,
    }
    if not (c_in and t_in):
        say(
            f"warning: the manipulating finger's transmission cannot produce this plan: "
            f"c ∈ {transmission['c_range_plan']} against c_range {[c_lo, c_hi]}"
            + (
                ""
                if t_in
                else f", |T| up to {transmission['max_abs_torque_plan']} N m "
                f"against torque_limit {transmission['torque_limit']}"
            )
        )
    summary = {
        "config": label,
        "primitive": popts.kind,
        "manipulator_transmission": transmission,
        "options": dataclasses.asdict(opts),
        "steps": int(st.size),
        "feasible": bool(ok.all()),
        "status_counts": {s.name: int((st == s).sum()) for s in SupportStatus},
        "primitive_ok_steps": int((np.asarray(p.status) == StepStatus.OK).sum()),
        "max_force_range": [float(d["max_force"][ok].min()), float(d["max_force"][ok].max())]
        if ok.any()
        else None,
        "max_wrench_residual": float(d["wrench_residual"][ok].max()) if ok.any() else None,
        "all_inside_cones": bool((d["cone_margin"][ok] >= -1e-9).all()),
        "support_fingers": fingers,
        "seconds_including_compile": round(elapsed, 3),
    }
    extent = (float(grasp.depth), *prim_cfg.object.extent)
    return SupportReport(p, sp, hand, grasp, extent, arrays, summary)


def write_support_report(r: SupportReport, out: str | Path, figures: bool = True) -> dict:
    """Write ``out/support.npz`` (``r.arrays``), the figures (``figures``; their names go
    into the summary) and ``out/summary.json``; returns the summary."""
    out = Path(out)
    write_npz(out / "support.npz", **r.arrays)
    summary = dict(r.summary)
    if figures:
        from .figures import support_figures  # matplotlib only when drawing

        files = support_figures(
            r.support,
            r.hand,
            r.grasp,
            np.asarray(r.grasp.mu),
            r.extent,
            np.asarray(r.plan.finger_margin),
            out,
        )
        summary["figures"] = [f.name for f in files]
    write_json(out / "summary.json", summary)
    return summary
