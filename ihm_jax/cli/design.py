"""The ``tune`` and ``design-study`` subcommands (registered by :mod:`ihm_jax.cli`).

Everything is computed and checked before the first file is written; each file is
written atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from .options import add_ground_contact_option


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _load(args):
    from ..config import load_config
    from ..presets import preset_config

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    if not args.config and not args.preset:
        raise ValueError("give a CONFIG file or --preset NAME")
    return load_config(args.config) if args.config else preset_config(args.preset)


# Coverage fractions whose narrowest ranges design-study reports (and the spec's own).


def cmd_tune(args: argparse.Namespace) -> int:
    """Tune a primitive's segment durations; write the tuned config, history, figures."""
    for opt, val in (
        ("--min-horizon", args.min_horizon),
        ("--ground-contact", args.ground_contact),
    ):
        if val is not None and not args.simulate:
            raise ValueError(f"{opt} applies to --simulate only")
    import jax
    import numpy as np

    from ..config import config_toml, parse_config
    from ..design.tune import TuneOptions, tune
    from ..io import write_json, write_npz
    from ..planner import plan

    cfg = _load(args)
    topts = TuneOptions(
        objective=args.objective,
        iterations=args.iterations,
        learning_rate=args.learning_rate,
        temperature=args.temperature,
        torque_limit=args.torque_limit,
    )
    prim, opts = cfg.primitive_arrays(), cfg.options()
    prims = jax.tree.map(lambda a: a[None], prim)
    _log(f"tuning {opts.kind} durations {np.asarray(prim.durations).tolist()} for {args.objective}")
    t0 = time.perf_counter()
    r = tune(
        prims,
        opts,
        topts,
        progress=lambda it, loss: _log(f"iteration {it}/{topts.iterations}: loss {loss[0]:.6g}"),
    )
    seconds = time.perf_counter() - t0
    if not bool(r.after.feasible[0]):
        raise ValueError("the tuned plan is infeasible (a bug: only feasible iterates are kept)")
    T = [float(x) for x in r.durations[0]]
    data = cfg.model_dump()
    data["primitive"]["durations"] = T
    limit = float(r.torque_limit[0])
    lim = data["limits"]
    if math.isfinite(limit):
        lim["torque_limit"] = [min(limit, float(x)) for x in lim["torque_limit"]]
    for key in ("torque_limit", "force_limit"):  # inf is the default and not valid TOML input
        if not np.all(np.isfinite(lim[key])):
            lim.pop(key)
    text = config_toml(data, f"Tuned by `ihm-jax tune --objective {args.objective}`.")
    import tomllib

    tuned_cfg = parse_config(tomllib.loads(text))  # the written config must load
    n = r.n_steps
    p0 = plan(prim, dataclasses.replace(opts, n_steps=n))
    p1 = plan(tuned_cfg.primitive_arrays(), dataclasses.replace(tuned_cfg.options(), n_steps=n))

    def metrics(m):
        return {k: float(np.asarray(getattr(m, k))[0]) for k in m._fields}

    simulation = (
        _simulate(
            prim,
            tuned_cfg.primitive_arrays(),
            opts,
            p0,
            p1,
            args.min_horizon,
            args.ground_contact or "solid",
        )
        if args.simulate
        else None
    )
    summary = {
        "source": str(args.config) if args.config else f"preset:{args.preset}",
        "objective": args.objective,
        "durations_before": [float(x) for x in r.initial_durations[0]],
        "durations_after": T,
        "torque_limit_imposed": limit if math.isfinite(limit) else None,
        "objective_before": float(r.objective_before[0]),
        "objective_after": float(r.objective_after[0]),
        "before": metrics(r.before),
        "after": metrics(r.after),
        "iterations": topts.iterations,
        "rejected_iterations": int(r.rejected[0]),
        "seconds_including_compile": round(seconds, 2),
    }
    if simulation is not None:
        summary["simulation"] = simulation
    out = Path(args.out)
    (out / "tuned.toml").parent.mkdir(parents=True, exist_ok=True)
    from ..io import write_bytes

    write_bytes(out / "tuned.toml", text.encode())
    write_npz(out / "history.npz", loss=r.history[:, 0])
    write_json(out / "summary.json", summary)
    if not args.no_figures:
        from ..design.figures import before_after_figure

        before_after_figure(p0, p1, ("before", "after"), out / "before_after.png")
    b, a = summary["before"], summary["after"]
    _log(
        f"peak torque {b['peak_torque']:.5g} → {a['peak_torque']:.5g} N m, c range "
        f"[{b['c_min']:.4g}, {b['c_max']:.4g}] → [{a['c_min']:.4g}, {a['c_max']:.4g}], "
        f"time {b['total_time']:.4g} → {a['total_time']:.4g} s"
    )
    print(json.dumps({k: summary[k] for k in ("objective", "durations_after")}, indent=2))
    _log(
        f"wrote {out}/tuned.toml, summary.json, history.npz"
        + ("" if args.no_figures else ", before_after.png")
    )
    return 0


def _simulate(
    prim0, prim1, opts, p0, p1, min_horizon: float | None, ground_contact: str = "solid"
) -> dict:
    """Both plans in MuJoCo's C engine, open loop and closed loop (tracking; the thesis's
    re-planning law with ``min_horizon``)."""
    from ..planner import make_model
    from ..sim.control import ClosedLoopOptions
    from ..sim.model import SimOptions, build_model
    from ..sim.rollout import closed_loop, open_loop, tracking_metrics

    keys = (
        "final_position_error_m",
        "max_position_error_m",
        "final_angle_error_rad",
        "max_slip_m_s",
        "contact_loss_fraction",
        "finite",
    )
    cl = ClosedLoopOptions(period=opts.dt)
    if min_horizon is not None:
        cl = dataclasses.replace(cl, law="replan", min_horizon=min_horizon)
    out: dict[str, Any] = {
        "closed_loop_options": {
            "period": cl.period,
            "law": cl.law,
            "min_horizon": cl.min_horizon if cl.law == "replan" else None,
        },
        "ground_contact": ground_contact,
    }
    sopts = SimOptions(ground_contact=ground_contact)
    for label, prim, p in (("before", prim0, p0), ("after", prim1, p1)):
        sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
        runs = {
            "open_loop": open_loop(sm, p),
            "closed_loop": closed_loop(sm, make_model(prim, opts), cl, p),
        }
        out[label] = {}
        for mode, r in runs.items():
            m = tracking_metrics(r, p, sm, scene=prim.scene)
            out[label][mode] = {k: m[k] for k in keys}
            _log(f"simulated {label}, {mode}: final error {m['final_position_error_m']:.3g} m")
    return out


def cmd_design_study(args: argparse.Namespace) -> int:
    """c ranges of a primitive library, the feasibility map and the recommended range."""
    from ..design.report import design_study, load_study_spec, write_design_study

    spec = load_study_spec(args.spec)
    if args.per_kind is not None:
        spec = dataclasses.replace(spec, per_kind=args.per_kind)
    out = Path(args.out)
    summary = write_design_study(design_study(spec, check=args.check, say=_log), out)
    print(
        json.dumps(
            {
                **{k: summary[k] for k in ("primitives", "target", "recommended_c_range")},
                "free_plan_inside_range": summary["free_plan_inside"]["narrowest_range"],
            }
        )
    )
    _log(
        f"wrote {out}/summary.json, c_ranges.npz, feasibility_map.npz/.png, "
        "fixed_c_coverage.npz/.png"
    )
    return 0


def add_subcommands(sub) -> None:
    """Register ``tune`` and ``design-study`` on an argparse subparsers object."""
    t = sub.add_parser("tune", help="optimise a primitive's segment durations (optax)")
    t.add_argument("config", nargs="?", help="TOML config (see configs/thesis/)")
    t.add_argument("--preset", choices=("sliding", "rolling", "tipping"), default=None)
    t.add_argument("--objective", choices=("peak-torque", "c-range", "time"), required=True)
    t.add_argument("--out", default="out/tune")
    t.add_argument("--iterations", type=int, default=150)
    t.add_argument("--learning-rate", type=float, default=0.05)
    t.add_argument("--temperature", type=float, default=0.01)
    t.add_argument("--torque-limit", type=float, default=None, help="time objective [N m]")
    t.add_argument("--no-figures", action="store_true")
    t.add_argument(
        "--simulate",
        action="store_true",
        help="roll out both plans in MuJoCo (open and closed loop) and report the errors",
    )
    t.add_argument(
        "--min-horizon",
        type=float,
        default=None,
        help="--simulate: close the loop by the thesis's re-planning law with this shortest "
        "horizon T_min [s] instead of tracking the plan (fast tuned segments need a short "
        "one, docs/design.md)",
    )
    add_ground_contact_option(t, default=None)
    t.set_defaults(func=cmd_tune)
    d = sub.add_parser("design-study", help="transmission-range study over a primitive library")
    d.add_argument("spec", nargs="?", help="TOML with a [study] table (StudySpec fields)")
    d.add_argument("--out", default="out/design-study")
    d.add_argument("--per-kind", type=int, default=None)
    d.add_argument("--check", type=int, default=128, help="primitives per kind re-planned")
    d.set_defaults(func=cmd_design_study)
