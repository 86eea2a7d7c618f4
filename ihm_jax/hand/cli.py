"""The ``support`` subcommand (registered by :mod:`ihm_jax.cli`).

Plans the primitive, places it on the hand, solves the support forces of every step
and writes ``support.npz``, ``summary.json`` and the figures. The config is validated
before anything is computed or written, and each file is written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def run_support(cfg, prim_cfg, out: Path, *, figures: bool = True, label: str = "") -> dict:
    """Compute and write everything for a validated hand config; returns the summary."""
    import dataclasses

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ..io import write_json, write_npz
    from ..planner import StepStatus, plan
    from .plan3d import support_plan
    from .support import SupportStatus

    prim, popts = prim_cfg.primitive_arrays(), prim_cfg.options()
    hand, grasp, opts = cfg.hand_arrays(), cfg.grasp_arrays(prim_cfg), cfg.options()
    t0 = time.perf_counter()
    p = plan(prim, popts)
    print(
        f"planned {p.t.shape[0]} steps of '{popts.kind}'; solving the support forces…",
        file=sys.stderr,
    )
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
        print(
            f"warning: the manipulating finger's transmission cannot produce this plan: "
            f"c ∈ {transmission['c_range_plan']} against c_range {[c_lo, c_hi]}"
            + (
                ""
                if t_in
                else f", |T| up to {transmission['max_abs_torque_plan']} N m "
                f"against torque_limit {transmission['torque_limit']}"
            ),
            file=sys.stderr,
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
    write_npz(out / "support.npz", **arrays)
    if figures:
        from .figures import support_figures

        files = support_figures(
            sp,
            hand,
            grasp,
            np.asarray(grasp.mu),
            (float(grasp.depth), *prim_cfg.object.extent),
            np.asarray(p.finger_margin),
            out,
        )
        summary["figures"] = [f.name for f in files]
    write_json(out / "summary.json", summary)
    return summary


def cmd_support(args: argparse.Namespace) -> int:
    from .config import hand_preset, load_hand_config

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    if args.config:
        cfg, prim_cfg = load_hand_config(args.config)
    else:
        cfg, prim_cfg = hand_preset(args.preset or "sliding")
    over = {k: getattr(args, k) for k in ("wrench", "out_of_plane") if getattr(args, k)}
    if over:
        cfg = cfg.model_copy(update={"support": cfg.support.model_copy(update=over)})
    label = str(args.config) if args.config else f"preset:{args.preset or 'sliding'}"
    out = Path(args.out)
    s = run_support(cfg, prim_cfg, out, figures=not args.no_figures, label=label)
    print(
        json.dumps(
            {
                k: s[k]
                for k in (
                    "config",
                    "feasible",
                    "steps",
                    "status_counts",
                    "max_force_range",
                    "max_wrench_residual",
                )
            },
            indent=2,
        )
    )
    print(
        f"wrote {out}/support.npz, summary.json" + ("" if args.no_figures else " and figures"),
        file=sys.stderr,
    )
    return 0 if s["feasible"] else 1


def add_subcommands(sub) -> None:
    sp = sub.add_parser(
        "support", help="support-finger forces and torques of a primitive on a hand"
    )
    sp.add_argument("config", nargs="?", help="hand TOML config (see configs/hands/)")
    sp.add_argument(
        "--preset",
        choices=("sliding",),
        default=None,
        help="the default three-finger hand holding a thesis primitive",
    )
    sp.add_argument("--out", default="out/support")
    sp.add_argument("--wrench", choices=("newton_euler", "static"), default=None)
    sp.add_argument("--out-of-plane", choices=("load", "zero"), default=None)
    sp.add_argument("--no-figures", action="store_true")
    sp.set_defaults(func=cmd_support)
