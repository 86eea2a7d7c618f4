"""The ``simulate`` and ``validate`` subcommands (registered by :mod:`ihm_jax.cli`).

Everything is computed and checked before the first file is written, and each file is
written atomically, so a bad input leaves the output folder as it was.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from .options import add_ground_contact_option, add_impl_option, positive_float, positive_int


def _load(args):
    from ..config import load_config
    from ..presets import preset_config

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    if not args.config and not args.preset:
        raise ValueError("give a CONFIG file or --preset NAME")
    cfg = load_config(args.config) if args.config else preset_config(args.preset)
    return cfg, cfg.primitive_arrays(), cfg.options()


def _round(d):
    return {k: (round(v, 9) if isinstance(v, float) else v) for k, v in d.items()}


def cmd_simulate(args: argparse.Namespace) -> int:
    """Plan a primitive, simulate it (open or closed loop), write npz, summary, figures, GIF."""
    if args.impl != "jax" and args.engine != "mjx":
        raise ValueError(f"--impl {args.impl} is an MJX implementation: add --engine mjx")

    import numpy as np

    from ..io import write_json, write_npz
    from ..planner import make_model, plan
    from ..sim.batch import Thresholds, Verdict, verdict_of_metrics
    from ..sim.control import ClosedLoopOptions, loop_periods, physics_substeps
    from ..sim.model import SimOptions, build_model
    from ..sim.rollout import check_plan, closed_loop, open_loop, tracking_metrics

    _cfg, prim, opts = _load(args)
    if args.closed_loop or args.engine == "mjx":  # whole physics steps per plan step
        sub = physics_substeps(opts.dt, args.timestep)
    model = make_model(prim, opts)  # the path's coefficients, once
    p = plan(model)
    check_plan(p)  # an infeasible plan is refused, never simulated as if valid
    sopts = SimOptions(timestep=args.timestep, ground_contact=args.ground_contact)
    sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
    cl = ClosedLoopOptions(period=opts.dt, law=args.law)
    out = Path(args.out)
    t0 = time.perf_counter()
    if args.engine == "mujoco":
        r = (
            closed_loop(sm, model, cl, p, stop_at_goal=not args.hold)
            if args.closed_loop
            else open_loop(sm, p)
        )
        metrics: dict[str, Any] = tracking_metrics(r, p, sm, scene=prim.scene)
        metrics["verdict"] = verdict_of_metrics(metrics, Thresholds.execution(opts.kind)).name
        arrays = {k: np.asarray(v) for k, v in r._asdict().items()}
    else:
        from ..sim.batch import make_batch_rollout, plan_inputs
        from ..sim.mjx import put_model

        tau, pose, ok = plan_inputs(p)
        loop = (model, cl, loop_periods(prim.durations, cl)) if args.closed_loop else None
        fn = make_batch_rollout(
            sm,
            put_model(sm.model, args.impl),
            sub,
            Thresholds.execution(opts.kind),  # as the C engine's verdict, either mode
            closed_loop=loop,
            stop_at_goal=not args.hold,
        )
        res = fn(tau, pose, ok)
        arrays = {k: np.asarray(v)[0] for k, v in res._asdict().items()}
        metrics = {
            k: float(arrays[k])
            for k in (
                "max_position_error",
                "rms_position_error",
                "final_position_error",
                "max_angle_error",
                "final_angle_error",
                "max_slip",
                "contact_loss_fraction",
                "max_finger_penetration",
                "max_abs_qvel",
            )
        }
        metrics["control_failure_steps"] = int(arrays["control_failure_steps"])
        metrics["verdict"] = Verdict(int(arrays["verdict"])).name
        metrics["finite"] = bool(arrays["finite"])
    elapsed = time.perf_counter() - t0
    summary = {
        "config": str(args.config) if args.config else f"preset:{args.preset}",
        "engine": args.engine if args.engine == "mujoco" else f"mjx ({args.impl})",
        "mode": "closed_loop" if args.closed_loop else "open_loop",
        "sim_options": {k: v for k, v in vars(sopts).items()},
        "loop_options": dataclasses.asdict(cl) if args.closed_loop else None,
        "metrics": _round(metrics),
        "execution": {
            "verdict": metrics["verdict"],
            "success": metrics["verdict"] == Verdict.VALIDATED.name,
            "criterion": dataclasses.asdict(Thresholds.execution(opts.kind)),
        },
        "seconds": round(elapsed, 3),
    }
    figures = []
    if args.engine == "mujoco" and not args.no_figures:
        from ..sim.figures import simulation_figures

        figures = simulation_figures(r, p, out)
    elif not args.no_figures:
        summary["figures_note"] = "figures are drawn from C-engine rollouts (--engine mujoco)"
    summary["figures"] = [f.name for f in figures]
    write_npz(out / "trajectory.npz", **arrays)
    write_json(out / "summary.json", summary)
    print(json.dumps(summary["metrics"], indent=2))
    print(f"wrote {out}/trajectory.npz, summary.json and {len(figures)} figure(s)", file=sys.stderr)
    return 0 if metrics.get("finite", True) else 1


def _progress(label: str, units: str):
    """A progress line on stderr; the rate (and ETA) from the first report on, so that
    compiling is not counted as running; repeated reports of several device blocks are
    shown once."""
    first: list = []
    last = [-1]

    def show(done, total):
        done, total = int(done), int(total)
        if done <= last[0]:
            return
        last[0] = done
        now = time.perf_counter()
        if not first:
            first.extend([now, done])
        t1, d1 = first
        eta = (now - t1) / (done - d1) * (total - done) if done > d1 else float("nan")
        eta_text = f", ETA {eta:.0f} s" if eta == eta else ""
        print(
            f"\r{label}: {done}/{total} {units}{eta_text}   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

    return show


def cmd_validate(args: argparse.Namespace) -> int:
    """A batch of variants of one primitive on MJX, open or closed loop: per-plan verdicts."""
    import jax
    import numpy as np

    from ..io import write_json, write_npz
    from ..planner import make_model, plan_batch
    from ..sim.batch import (
        Thresholds,
        Verdict,
        make_batch_rollout,
        plan_inputs,
        variant_models,
        verdict_counts,
    )
    from ..sim.control import ClosedLoopOptions, loop_periods, physics_substeps
    from ..sim.mjx import put_model
    from ..sim.model import SimOptions, build_model
    from ..variants import randomize

    closed = args.closed_loop
    if closed and args.tolerance is not None:
        raise ValueError(
            "--tolerance sets the open loop's final-error limit; the closed loop is judged "
            "by the execution criterion (docs/validation.md)"
        )
    if args.n < 1 or (args.chunk is not None and args.chunk < 1):
        raise ValueError(f"--n and --chunk must be ≥ 1, got {args.n} and {args.chunk}")
    if closed and args.impl == "warp" and args.vary_scene:
        raise ValueError(
            "--closed-loop --impl warp runs one model for every world: add --no-vary-scene "
            "(waypoints and durations vary), or use --impl jax for per-variant models"
        )
    _cfg, prim, opts = _load(args)
    sopts = SimOptions(
        timestep=args.timestep,
        cone=args.cone,
        iterations=args.iterations,
        ls_iterations=args.ls_iterations,
        ground_contact=args.ground_contact,
    )
    sub = physics_substeps(opts.dt, sopts.timestep)  # before any work
    sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
    vary_scene = closed and args.vary_scene
    spread = args.spread if args.spread is not None else (0.2 if closed else 0.3)
    prims = randomize(
        prim,
        args.n,
        seed=args.seed,
        spread=spread,
        vary_scene=vary_scene,
        keep_total_duration=not closed,
    )
    p = plan_batch(prims, opts)
    tau, pose, ok = plan_inputs(p)
    mx = put_model(sm.model, args.impl)
    t0 = time.perf_counter()
    extra: dict = {}
    if closed:
        fields = None
        if vary_scene:
            fields = variant_models(
                sm, prim.scene, prims.scene, progress=_progress("models", "variants")
            )
            print(file=sys.stderr)
        cl = ClosedLoopOptions(period=opts.dt)
        n_periods = loop_periods(prims.durations, cl)
        thresholds = Thresholds.execution(opts.kind)
        fn = make_batch_rollout(
            sm,
            mx,
            sub,
            thresholds,
            closed_loop=(make_model(prim, opts), cl, n_periods),
            progress=_progress("validate --closed-loop", "control periods"),
        )
        extra = dict(models=p.model, model_fields=fields)  # each world's, as planned
        chunk = args.chunk or args.n
    else:
        thresholds = Thresholds(final_error=2e-3 if args.tolerance is None else args.tolerance)
        fn = make_batch_rollout(sm, mx, sub, thresholds)
        chunk = args.chunk or 64
    parts = []
    for i in range(0, args.n, chunk):
        sl = slice(i, min(i + chunk, args.n))
        b = sl.stop - sl.start
        pad = chunk - b  # keep one compiled shape

        def cut(x, sl=sl, pad=pad):
            x = np.asarray(x)[sl]
            return np.concatenate([x, np.repeat(x[-1:], pad, 0)])

        kw = {}
        if closed:
            kw["models"] = jax.tree.map(cut, extra["models"])
            if extra["model_fields"] is not None:
                kw["model_fields"] = {k: cut(v) for k, v in extra["model_fields"].items()}
        res = fn(*(cut(x) for x in (tau, pose, ok)), **kw)
        parts.append({k: np.asarray(v)[:b] for k, v in res._asdict().items()})
        if not closed:
            print(
                f"\rvalidate: {sl.stop}/{args.n} plans, {time.perf_counter() - t0:.1f} s",
                end="",
                file=sys.stderr,
                flush=True,
            )
    print(file=sys.stderr)
    elapsed = time.perf_counter() - t0
    allres = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    counts = verdict_counts(allres["verdict"])
    bad = {
        name: np.flatnonzero(allres["verdict"] == v).tolist()[:50]
        for name, v in Verdict.__members__.items()
        if v != Verdict.VALIDATED and counts[name]
    }
    if closed:
        mode = (
            "closed loop: the feedback loop of docs/validation.md in every world; verdicts "
            "by its execution criterion"
        )
    else:
        mode = "open loop: the planned torques applied without feedback (docs/validation.md)"
    err = "final_angle_error" if thresholds.angle else "final_position_error"
    summary = {
        "config": str(args.config) if args.config else f"preset:{args.preset}",
        "n": args.n,
        "mode": mode,
        "seed": args.seed,
        "spread": spread,
        "varied": ["waypoints", "durations"] + (["masses", "inertias", "mu"] if vary_scene else []),
        "solver": {
            "cone": sopts.cone,
            "iterations": sopts.iterations,
            "ls_iterations": sopts.ls_iterations,
            "timestep": sopts.timestep,
            "ground_contact": sopts.ground_contact,
            "mjx_impl": args.impl,
        },
        "thresholds": dataclasses.asdict(thresholds),
        "verdicts": counts,
        "validated_fraction": counts["VALIDATED"] / args.n,
        "counts_add_up": sum(counts.values()) == args.n,
        "first_indices_by_verdict": bad,
        f"median_{err}": float(np.nanmedian(allres[err])),
        "seconds": round(elapsed, 3),
    }
    out = Path(args.out)
    arrays = dict(waypoints=np.asarray(prims.waypoints), durations=np.asarray(prims.durations))
    if vary_scene:
        s = prims.scene
        arrays |= dict(
            object_mass=np.asarray(s.mass),
            link_masses=np.stack([np.asarray(s.finger.m1), np.asarray(s.finger.m2)], 1),
            mu_finger=np.asarray(s.mu_finger),
            mu_ground=np.asarray(s.mu_ground),
        )
    write_npz(out / "verdicts.npz", **arrays, **allres)
    write_json(out / "summary.json", summary)
    print(
        json.dumps(
            {k: summary[k] for k in ("n", "mode", "verdicts", "validated_fraction")}, indent=2
        )
    )
    return 0


def add_subcommands(sub) -> None:
    """Register ``simulate`` and ``validate`` on an argparse subparsers object."""
    presets = ("sliding", "rolling", "tipping")
    s = sub.add_parser("simulate", help="simulate a planned primitive in MuJoCo or MJX")
    s.add_argument("config", nargs="?", help="TOML config (see configs/thesis/)")
    s.add_argument("--preset", choices=presets, default=None)
    s.add_argument("--out", default="out/simulate")
    s.add_argument(
        "--closed-loop",
        action="store_true",
        help="close the loop every control period (docs/validation.md)",
    )
    s.add_argument(
        "--law",
        choices=("track", "replan"),
        default="track",
        help="closed loop: track the nominal path (computed torque + observer) or re-plan "
        "a quintic to each segment's goal (the thesis's way)",
    )
    s.add_argument(
        "--hold",
        action="store_true",
        help="closed loop: keep re-planning for the whole settling time after the goal",
    )
    s.add_argument("--engine", choices=("mujoco", "mjx"), default="mujoco")
    add_impl_option(s)  # with --engine mjx
    s.add_argument("--timestep", type=float, default=5e-4)
    add_ground_contact_option(s)
    s.add_argument("--no-figures", action="store_true")
    s.set_defaults(func=cmd_simulate)
    v = sub.add_parser(
        "validate",
        help="simulate a batch of variants of a primitive on MJX, open or closed loop",
    )
    v.add_argument("config", nargs="?", help="TOML config of the base primitive")
    v.add_argument("--preset", choices=presets, default=None)
    v.add_argument("--out", default="out/validate")
    v.add_argument("--n", type=positive_int, default=64, help="number of plans")
    v.add_argument(
        "--chunk",
        type=positive_int,
        default=None,
        help="plans per jitted call (default: 64 open loop, all of them closed loop)",
    )
    v.add_argument(
        "--closed-loop",
        action="store_true",
        help="run the feedback loop in every world (docs/validation.md) and judge by the "
        "execution criterion; variants differ in masses, inertias and μ too",
    )
    v.add_argument(
        "--no-vary-scene",
        dest="vary_scene",
        action="store_false",
        help="closed loop: vary waypoints and durations only (one model for every world)",
    )
    v.add_argument("--seed", type=int, default=0)
    v.add_argument(
        "--spread",
        type=float,
        default=None,
        help="variants' factors × U(1 − s, 1 + s) (default: 0.3 open loop, 0.2 closed loop)",
    )
    v.add_argument(
        "--tolerance",
        type=positive_float,
        default=None,
        help="open loop: final error tolerance [m] (default 2e-3)",
    )
    v.add_argument("--timestep", type=float, default=5e-4)
    v.add_argument(
        "--cone",
        choices=("elliptic", "pyramidal"),
        default="elliptic",
        help="friction cone (pyramidal: ~3× faster on MJX, see docs/benchmarks.md)",
    )
    add_ground_contact_option(v)
    v.add_argument("--iterations", type=positive_int, default=50, help="Newton iterations")
    v.add_argument("--ls-iterations", type=positive_int, default=20, help="line-search iterations")
    v.add_argument("--float32", action="store_true")
    add_impl_option(v)
    v.set_defaults(func=cmd_validate)
