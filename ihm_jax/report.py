"""The plan workflow behind ``ihm-jax plan``: plan a configured primitive, check what the
LP does not know, summarise, and write the files.

:func:`plan_report` computes (nothing written); :func:`write_plan_report` writes
``plan.npz``, the figures and ``summary.json``, each atomically. Float64 needs
``jax_enable_x64`` (the command line sets it).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .config import Config
from .dynamics.clearance import link_clearance
from .io import write_json, write_npz
from .planner import Plan, PlanOptions, Primitive, plan
from .status import StepStatus

__all__ = ["PLAN_ARRAYS", "PlanReport", "plan_report", "write_plan_report"]

PLAN_ARRAYS = (
    "t", "tau", "c", "c_defined", "F14", "F12", "F23", "F34", "q", "qd", "qdd",
    "object_pose", "status", "finger_margin", "ground_margin", "ne_residual",
)  # fmt: skip
"""The Plan fields ``plan.npz`` holds."""


class PlanReport(NamedTuple):
    """A plan with its primitive and what ``summary.json`` says of it."""

    primitive: Primitive
    options: PlanOptions
    plan: Plan
    summary: dict[str, Any]


def plan_report(cfg: Config, opts: PlanOptions | None = None, label: str = "") -> PlanReport:
    """Plan ``cfg``'s primitive (with ``opts``, default ``cfg.options()``) and summarise it.

    The summary holds the options, feasibility and per-status step counts, the torque
    and c ranges over OK steps, the friction margins, the Newton–Euler residual, the
    links' clearance of the object and the ground line (the LP has no link geometry:
    :func:`ihm_jax.dynamics.clearance.link_clearance` on the valid steps) and the time
    the plan took, compile included.

    Raises:
      ValueError: an objective the config cannot use, or a contact that leaves the
        finger's workspace (naming the positions, the number of steps and the first
        time).
    """
    opts = cfg.options() if opts is None else opts
    cfg.check_objective(opts.objective)
    prim = cfg.primitive_arrays()
    t0 = time.perf_counter()
    p = plan(prim, opts)
    p.tau.block_until_ready()
    elapsed = time.perf_counter() - t0
    d = {k: np.asarray(v) for k, v in p.steps().items()}
    status = d["status"]
    ok = status == StepStatus.OK
    bad = np.flatnonzero(status == StepStatus.UNREACHABLE)
    if bad.size:
        raise ValueError(
            f"object.position {list(cfg.object.position)} / contact.position "
            f"{list(cfg.contact.position)}: the contact leaves the finger's workspace "
            f"(|L1 − L2| ≤ r ≤ L1 + L2) at {bad.size} of {status.size} steps, first at "
            f"t = {d['t'][bad[0]]:.3f} s; move the object"
        )
    cd = d["c"][d["c_defined"] & ok]
    o = cfg.object
    ground = o.position[1] - o.extent[1] / 2  # the object rests on the ground
    lc = link_clearance(
        d["q"], d["object_pose"], cfg.finger.link_lengths, o.size, ground, shape=o.shape
    )
    lc = type(lc)(*(x & d["valid"] for x in lc))
    hits = lc.collides
    summary = {
        "config": label,
        "options": dataclasses.asdict(opts),
        "feasible": bool(ok.all()),
        "steps": int(status.size),
        "status_counts": {s.name: int((status == s).sum()) for s in StepStatus},
        "torque_min": d["tau"].min(axis=0).tolist(),
        "torque_max": d["tau"].max(axis=0).tolist(),
        "c_range": [float(cd.min()), float(cd.max())] if cd.size else None,
        "friction_ok": bool(
            (d["finger_margin"][ok] >= -1e-9).all() and (d["ground_margin"][ok] >= -1e-9).all()
        ),
        "max_newton_euler_residual": float(d["ne_residual"].max()),
        # The links as segments against the object (shrunk by 0.5 mm) and the ground.
        "link_clearance": {
            "ok": not hits.any(),
            "steps_link_in_object": int(lc.in_object.sum()),
            "steps_below_ground": int(lc.below_ground.sum()),
            "first_at_s": float(d["t"][np.argmax(hits)]) if hits.any() else None,
        },
        "plan_seconds_including_compile": round(elapsed, 3),
    }
    return PlanReport(prim, opts, p, summary)


def write_plan_report(r: PlanReport, out: str | Path, figures: bool = True) -> dict[str, Any]:
    """Write ``out/plan.npz`` (:data:`PLAN_ARRAYS`), the plan's figures (``figures``;
    their names go into the summary) and ``out/summary.json``; returns the summary."""
    out = Path(out)
    write_npz(out / "plan.npz", **{k: np.asarray(getattr(r.plan, k)) for k in PLAN_ARRAYS})
    summary = dict(r.summary)
    if figures:
        from .plots import plan_figures

        files = plan_figures(r.plan, out)
        summary["figures"] = [f.name for f in files]
    write_json(out / "summary.json", summary)
    return summary
