"""Robustness of the re-planning loop: success over randomised primitives.

For each (observer gain, minimum horizon) pair, the closed loop (C engine) runs on
``--n`` random variants of a preset (``--kind``, default sliding;
:func:`ihm_jax.presets.randomized`). A run succeeds when it ends within the goal
tolerance (position; tipping: tilt) with every step planned. "kept contact" also asks
that the finger touched the object on at least 95 % of the recorded steps: a tipping box
pushed away flat ends at θ = 0, the goal, without ever tipping.

    python -m experiments.closed_loop_sweep --n 8 --out results/closed_loop_sweep
        [--ground-contact planar]
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from ihm_jax.io import write_json  # noqa: E402
from ihm_jax.planner import StepStatus, plan  # noqa: E402
from ihm_jax.presets import randomized  # noqa: E402
from ihm_jax.sim.control import ClosedLoopOptions  # noqa: E402
from ihm_jax.sim.model import SimOptions, build_model  # noqa: E402
from ihm_jax.sim.rollout import closed_loop, tracking_metrics  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=("sliding", "rolling", "tipping"), default="sliding")
    ap.add_argument("--n", type=int, default=8, help="random variants")
    ap.add_argument("--spread", type=float, default=0.2)
    ap.add_argument("--gains", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3])
    ap.add_argument("--horizons", type=float, nargs="+", default=[0.1, 0.15, 0.2])
    ap.add_argument("--velocity", choices=["instant", "mean"], default="instant")
    ap.add_argument("--no-midpoint", action="store_true", help="dynamics at the measured rate")
    ap.add_argument("--rest-velocity", type=float, default=0.0, help="dead band [m/s] (0: off)")
    ap.add_argument(
        "--rest-acceleration", type=float, default=0.0, help="dead band [m/s²] (0: off)"
    )
    ap.add_argument(
        "--hold",
        action="store_true",
        help="keep re-planning for the whole settling time after the goal is reached",
    )
    ap.add_argument(
        "--ground-contact",
        choices=("solid", "planar"),
        default="solid",
        help="object–ground contacts (SimOptions.ground_contact)",
    )
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="results/closed_loop_sweep")
    args = ap.parse_args(argv)
    prims, opts = randomized(args.kind, args.n, seed=args.seed, spread=args.spread)
    error = "final_angle_error_rad" if args.kind == "tipping" else "final_position_error_m"
    sopts = SimOptions(ground_contact=args.ground_contact)
    cases = []
    for i in range(args.n):
        prim = jax.tree.map(lambda a, i=i: a[i], prims)
        p = plan(prim, opts)
        if not bool(np.all(np.asarray(p.status)[np.asarray(p.valid)] == StepStatus.OK)):
            continue  # an infeasible plan is not simulated
        cases.append((prim, p, build_model(prim.scene, opts.kind, opts.elbow, sopts)))
    rows = []
    t0 = time.perf_counter()
    for k, (gain, horizon) in enumerate(itertools.product(args.gains, args.horizons)):
        cl = ClosedLoopOptions(
            period=opts.dt,
            observer_gain=gain,
            min_horizon=horizon,
            velocity=args.velocity,
            midpoint=not args.no_midpoint,
            rest_velocity=args.rest_velocity,
            rest_acceleration=args.rest_acceleration,
        )
        finals, ok, kept = [], 0, 0
        for prim, p, sm in cases:
            r = closed_loop(sm, prim, opts, cl, p, stop_at_goal=not args.hold)
            m = tracking_metrics(r, p, sm, scene=prim.scene)
            final = m[error] if m["finite"] else float("inf")
            finals.append(final)
            good = final <= cl.goal_tolerance and bool(np.all(np.asarray(r.status) == 0))
            ok += int(good)
            kept += int(good and m["contact_loss_fraction"] <= 0.05)
        rows.append(
            {
                "observer_gain": gain,
                "min_horizon": horizon,
                "success": ok,
                "success_kept_contact": kept,
                "runs": len(cases),
                "median_final_error": float(np.median(finals)),
            }
        )
        n_all = len(args.gains) * len(args.horizons)
        print(
            f"[sweep {k + 1}/{n_all}] k_d={gain} T_min={horizon}: {ok}/{len(cases)} reach the "
            f"goal, {kept} keeping contact ({time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    unit = "rad" if args.kind == "tipping" else "m"
    lines = [
        f"| k_d | T_min [s] | reach goal | and kept contact | median final error [{unit}] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['observer_gain']} | {r['min_horizon']} | {r['success']}/{r['runs']} | "
            f"{r['success_kept_contact']}/{r['runs']} | {r['median_final_error']:.2g} |"
        )
    print("\n".join(lines))
    write_json(
        os.path.join(args.out, "closed_loop_sweep.json"),
        {"kind": args.kind, "ground_contact": args.ground_contact, "rows": rows},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
