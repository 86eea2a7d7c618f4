"""Execution over random variants: the closed loop in MuJoCo's C engine, judged by the
execution criterion (docs/validation.md).

For each primitive, ``--n`` variants of the thesis preset (:func:`ihm_jax.presets.randomized`:
masses, inertias, μ, durations and waypoint travel each × U(1 − s, 1 + s), s =
``--spread``, seed ``--seed``) are planned and run closed loop, every variant in its
own compiled model. A run succeeds when its verdict is VALIDATED
(:meth:`ihm_jax.sim.batch.Thresholds.execution`: finite, finger contact on ≥ 95 % of
physics steps, every control step OK, COM within 5 mm all along and 1 mm at the end,
or the tilt within 0.05 / 0.01 rad).

``--mismatch``: the plan and the loop use the preset's nominal parameters while physics
runs each variant's (a model wrong by up to ± spread), the case the robust plan options
(``--friction-safety``, ``--normal-floor``, ``--objective``) are for.

    python -m experiments.closed_loop_sweep --n 48 --seed 11 --out results/closed_loop_sweep
    python -m experiments.closed_loop_sweep --n 48 --seed 11 --impratio 10 --out DIR
    python -m experiments.closed_loop_sweep --n 48 --seed 11 --mismatch \
        --friction-safety 1.3 1.3 --out DIR

Variants run in ``--workers`` processes (one core each).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from ihm_jax.sim.control import ClosedLoopOptions as ClosedLoopDefaults

KEYS = (
    "max_position_error_m",
    "final_position_error_m",
    "max_angle_error_rad",
    "final_angle_error_rad",
    "contact_loss_fraction",
    "control_failure_steps",
    "diverged_at_s",
    "duration_s",
)


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)


def _options(a, kind):
    import jax.numpy as jnp

    from ihm_jax.sim.control import ClosedLoopOptions
    from ihm_jax.sim.model import SimOptions

    sim = SimOptions(
        impratio=a.impratio,
        timestep=a.timestep,
        solref=(a.solref, 1.0),
        cone=a.cone,
        ground_contact=a.ground_contact,
    )
    cl = dict(
        law=a.law,
        bandwidth=a.bandwidth,
        observer_gain=a.observer_gain,
        min_horizon=a.min_horizon,
        friction_safety=tuple(a.loop_safety),
    )
    safety = list(a.friction_safety)
    if kind == "sliding":
        safety[1] = 1.0  # kinetic ground friction: the factor does not apply
    robust = dict(friction_safety=jnp.asarray(safety), normal_floor=jnp.asarray(a.normal_floor))
    return sim, cl, robust, ClosedLoopOptions


def _run(job):
    """One variant: (kind, index, verdict name, metrics)."""
    _setup()
    import jax
    import numpy as np

    from ihm_jax.planner import StepStatus, make_model, plan
    from ihm_jax.presets import preset, randomized
    from ihm_jax.sim.batch import Thresholds, verdict_of_metrics
    from ihm_jax.sim.model import build_model
    from ihm_jax.sim.rollout import closed_loop, tracking_metrics

    a, kind, i = job
    sim, cl_kw, robust, ClosedLoopOptions = _options(a, kind)
    prim0, opts = preset(kind)
    opts = dataclasses.replace(opts, objective=a.objective)
    prims, _ = randomized(kind, a.n, seed=a.seed, spread=a.spread)
    variant = jax.tree.map(lambda x: x[i], prims)
    if a.mismatch:  # the nominal model plans and controls; physics is the variant's
        prim = dataclasses.replace(prim0, waypoints=variant.waypoints, durations=variant.durations)
        physics = variant.scene
    else:
        prim, physics = variant, variant.scene
    limits = {} if a.torque_limit is None else {"torque_limit": np.asarray(a.torque_limit)}
    prim = dataclasses.replace(prim, scene=dataclasses.replace(prim.scene, **robust, **limits))
    p = plan(prim, opts)
    if not bool(np.all(np.asarray(p.status) == StepStatus.OK)):
        names = sorted({StepStatus(int(s)).name for s in np.asarray(p.status)})
        return kind, i, "PLAN_INFEASIBLE", {"plan_status": names}
    sm = build_model(physics, kind, opts.elbow, sim)
    cl = ClosedLoopOptions(period=opts.dt, **cl_kw)
    r = closed_loop(sm, make_model(prim, opts), cl, p)
    m = tracking_metrics(r, p, sm)
    v = verdict_of_metrics(m, Thresholds.execution(kind))
    return kind, i, v.name, {k: m[k] for k in KEYS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=["sliding", "rolling", "tipping"])
    ap.add_argument("--n", type=int, default=48)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--spread", type=float, default=0.2)
    ap.add_argument("--mismatch", action="store_true", help="plan nominal, simulate variants")
    ap.add_argument("--objective", default="sum", choices=("sum", "max", "lightest", "margin"))
    ap.add_argument("--friction-safety", type=float, nargs=2, default=[1.0, 1.0])
    ap.add_argument("--normal-floor", type=float, default=0.0)
    ap.add_argument("--torque-limit", type=float, nargs=2, default=None)
    ap.add_argument("--law", default="track", choices=("track", "replan"))
    ap.add_argument(
        "--loop-safety",
        type=float,
        nargs=2,
        default=list(ClosedLoopDefaults.friction_safety),
        help="the loop's own friction safety factors (finger, ground)",
    )
    ap.add_argument("--bandwidth", type=float, default=20.0)
    ap.add_argument("--observer-gain", type=float, default=0.3)
    ap.add_argument("--min-horizon", type=float, default=0.15)
    ap.add_argument("--impratio", type=float, default=1.0)
    ap.add_argument("--timestep", type=float, default=5e-4)
    ap.add_argument("--solref", type=float, default=0.002, help="contact time constant [s]")
    ap.add_argument("--cone", default="elliptic", choices=("elliptic", "pyramidal"))
    ap.add_argument("--ground-contact", default="solid", choices=("solid", "planar"))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    jobs = [(a, kind, i) for kind in a.kinds for i in range(a.n)]
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        for k, res in enumerate(pool.map(_run, jobs)):
            results.append(res)
            print(f"\r{k + 1}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", end="",
                  file=sys.stderr, flush=True)  # fmt: skip
    print(file=sys.stderr)
    settings = {k: v for k, v in vars(a).items() if k not in ("out", "workers", "kinds")}
    rows = [
        "| primitive | executed | failures (variant: verdict, what) |",
        "|---|---|---|",
    ]
    table = {}
    for kind in a.kinds:
        mine = [r for r in results if r[0] == kind]
        ok = sum(r[2] == "VALIDATED" for r in mine)
        fails = []
        for _, i, v, m in mine:
            if v == "VALIDATED":
                continue
            if v == "PLAN_INFEASIBLE":
                fails.append(f"{i}: {v} ({', '.join(m['plan_status'])})")
                continue
            ang = kind == "tipping"
            top = m["max_angle_error_rad"] if ang else m["max_position_error_m"]
            fin = m["final_angle_error_rad"] if ang else m["final_position_error_m"]
            unit = "rad" if ang else "m"
            fails.append(
                f"{i}: {v} (max {top:.3g} {unit}, final {fin:.3g} {unit}, contact lost "
                f"{100 * m['contact_loss_fraction']:.1f} %)"
            )
        table[kind] = {"n": len(mine), "executed": ok, "failures": fails}
        if len(fails) > 6:  # many: counted by verdict
            by = {}
            for _, _, v, _ in mine:
                if v != "VALIDATED":
                    by[v] = by.get(v, 0) + 1
            text = ", ".join(f"{v} × {c}" for v, c in sorted(by.items(), key=lambda x: -x[1]))
        else:
            text = "; ".join(fails) or "—"
        rows.append(f"| {kind} | {ok}/{len(mine)} | {text} |")
    out = Path(a.out)
    from ihm_jax.io import write_bytes, write_json

    write_json(
        out / "closed_loop_sweep.json",
        {"settings": settings, "table": table, "runs": [list(r) for r in results]},
    )
    write_bytes(out / "closed_loop_sweep.md", ("\n".join(rows) + "\n").encode())
    print("\n".join(rows))
    print(json.dumps(settings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
