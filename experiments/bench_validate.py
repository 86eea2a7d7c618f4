"""Batched MJX rollouts of N sliding plans vs the same rollouts looped in MuJoCo's C engine.

    python -m experiments.bench_validate --n 32768 --out results/bench_validate
    python -m experiments.bench_validate --quick --out /tmp/bv       # small, CPU
    python -m experiments.bench_validate --closed-loop --kind tipping --n 4096 --out DIR

``--closed-loop``: the feedback loop of docs/validation.md in every world, over variants
of ``--kind`` that differ in masses, inertias, μ, durations and travel (× U(0.8, 1.2)),
each world with its own model (:func:`ihm_jax.sim.batch.variant_models`; above
``--distinct`` variants the worlds repeat them, so that building the models on the
host stays short), for the whole motion plus the settling time. The C subset runs the
same loop on each variant's own model with the reference settings, and both are judged
by the execution criterion; the verdicts are compared world by world. The rate counts
every physics step the program computes, a world's after it reached its goal too (they
are computed and discarded, as a world stays frozen there).

Plans: ``ihm_jax.variants.randomize`` of the sliding preset (waypoint excursions ×U(0.7, 1.3)),
planned with ``plan_batch``, first ``--steps`` plan steps (dt = 10 ms, 20 physics steps
each). MJX runs them in one jitted, vmapped call (split over the CPU cores or GPUs,
``--cpu-devices``); the C engine runs a subset
(``--c-subset``) in a Python loop with the *same* solver settings and its rate is
extrapolated to N (said so in the output). The C loop uses the same model (same
``--cone``) with the reference solver settings (Newton, 50 iterations, tolerance 1e-10),
so agreement is measured against the reference engine, not against a C run as
truncated as MJX's.
Agreement: the largest object-position difference between MJX and C over the
subset, at every plan step.

MJX settings (chosen, not defaults): only the explicit contact pairs (fingertip–
object: 1 contact; object–ground: the box against the plane, 4 contacts, or with
``--ground-contact planar`` its two bottom edges in the finger's plane, 2 contacts;
the C loop uses the same model), ``--cone`` (elliptic, the reference, or
pyramidal: 3× faster in MJX, and at 8 iterations it matches the C engine's 50 on
the same cones to 0.1 mm over 10 plan steps, where elliptic cones at 8 do not
converge in every world; docs/benchmarks.md),
Newton with ``--iterations`` (default 8) and ``--ls-iterations`` (default 8), float32
on GPU. With 2 and 4 both engines diverged on this stiff-contact scene (the C engine
too, same settings), so the fewer-iteration settings are not used; the C loop records
once per plan step, as MJX.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _mjx_options(a):
    """The MJX run's SimOptions from the command line (solver and contact settings)."""
    from ihm_jax.sim.model import SimOptions

    return SimOptions(
        iterations=a.iterations,
        ls_iterations=a.ls_iterations,
        tolerance=a.tolerance,
        cone=a.cone,
        ground_contact=a.ground_contact,
    )


def _c_worker_setup():
    """A C-loop worker process: JAX (the loop's planner) on the CPU, float64."""
    import os

    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax

    jax.config.update("jax_enable_x64", True)


def _c_run(job):
    """Variant ``b`` of the closed-loop benchmark in the C engine, reference settings:
    (verdict, physics steps, seconds)."""
    import jax
    import numpy as np

    from ihm_jax.planner import make_model, plan
    from ihm_jax.presets import preset
    from ihm_jax.sim.batch import Thresholds, verdict_of_metrics
    from ihm_jax.sim.control import ClosedLoopOptions
    from ihm_jax.sim.model import SimOptions, build_model
    from ihm_jax.sim.rollout import closed_loop, tracking_metrics
    from ihm_jax.variants import randomize

    kind, k, b, cone, ground_contact = job
    t0 = time.perf_counter()
    prim, opts = preset(kind)
    pb = jax.tree.map(lambda x: np.asarray(x)[b], randomize(prim, k, seed=0, spread=0.2))
    pl = plan(pb, opts)
    smb = build_model(
        pb.scene, opts.kind, opts.elbow, SimOptions(cone=cone, ground_contact=ground_contact)
    )
    r = closed_loop(smb, make_model(pb, opts), ClosedLoopOptions(period=opts.dt), pl)
    v = verdict_of_metrics(tracking_metrics(r, pl, smb), Thresholds.execution(kind))
    return int(v), int(r.t.size - 1), time.perf_counter() - t0


def main(argv=None) -> int:
    from ihm_jax.cli.options import add_impl_option

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--quick", action="store_true", help="n = 32, 10 plan steps, subset 8")
    ap.add_argument("--steps", type=int, default=50, help="plan steps per rollout")
    ap.add_argument("--c-subset", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--ls-iterations", type=int, default=8)
    ap.add_argument("--tolerance", type=float, default=1e-8, help="MJX solver tolerance")
    ap.add_argument("--cone", choices=("elliptic", "pyramidal"), default="elliptic")
    ap.add_argument(
        "--ground-contact",
        choices=("solid", "planar"),
        default="solid",
        help="object–ground contacts (SimOptions.ground_contact): the box's geom, 4 "
        "contacts, or its two bottom edges in the finger's plane, 2",
    )
    add_impl_option(ap)
    ap.add_argument("--float64", action="store_true", help="default: float32 (GPU practice)")
    ap.add_argument(
        "--matmul-precision",
        choices=("default", "highest"),
        default="default",
        help="matrix products inside MJX: the platform's default (TF32 for float32 on "
        "recent NVIDIA cards) or full precision",
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=0,
        help="CPU backend: JAX devices the worlds are split over (0: one per usable CPU; "
        "1: JAX's single device). The C loop is one core either way.",
    )
    ap.add_argument("--closed-loop", action="store_true", help="the feedback loop, variants")
    ap.add_argument("--kind", choices=("sliding", "rolling", "tipping"), default="sliding")
    ap.add_argument(
        "--distinct", type=int, default=4096, help="closed loop: distinct variant models"
    )
    ap.add_argument(
        "--no-warmup",
        dest="warmup",
        action="store_false",
        help="closed loop: time the first run of the compiled program (no second run)",
    )
    ap.add_argument(
        "--c-workers",
        type=int,
        default=1,
        help="closed loop: processes for the C subset (its rate is one core's either way)",
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.closed_loop:
        return _closed_loop(a)
    if a.impl == "warp" and a.float64:
        ap.error("--impl warp runs in float32 only (MuJoCo Warp is single precision)")
    if a.quick:
        a.n, a.steps, a.c_subset = 32, 10, 8
    import jax

    from ihm_jax import use_cpu_cores

    use_cpu_cores(a.cpu_devices or None)
    jax.config.update("jax_enable_x64", True)  # plans in float64; MJX cast below
    import numpy as np

    from ihm_jax.io import write_json
    from ihm_jax.planner import plan_batch
    from ihm_jax.presets import preset
    from ihm_jax.sim.batch import (
        contacts_per_world,
        make_batch_rollout,
        plan_inputs,
        verdict_counts,
    )
    from ihm_jax.sim.control import physics_substeps
    from ihm_jax.sim.mjx import put_model
    from ihm_jax.sim.model import SimOptions, build_model
    from ihm_jax.sim.rollout import open_loop
    from ihm_jax.variants import randomize

    prim, opts = preset("sliding")
    sopts = _mjx_options(a)
    sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
    # C reference: the same model (same cone), the reference solver settings.
    sm_ref = build_model(
        prim.scene, opts.kind, opts.elbow, SimOptions(cone=a.cone, ground_contact=a.ground_contact)
    )
    sub = physics_substeps(opts.dt, sopts.timestep)
    t0 = time.perf_counter()
    p = plan_batch(
        randomize(prim, a.n, seed=0, spread=0.3, vary_scene=False, keep_total_duration=True), opts
    )
    tau, pose, ok = plan_inputs(p)
    tau, pose = tau[:, : a.steps + 1], pose[:, : a.steps + 1]
    t_plan = time.perf_counter() - t0
    dtype = np.float64 if a.float64 else np.float32
    if not a.float64:
        jax.config.update("jax_enable_x64", False)
    mx = put_model(sm.model, a.impl)
    fn = make_batch_rollout(sm, mx, sub)
    arrays, tree, names = fn.inputs(tau.astype(dtype), pose.astype(dtype), ok)
    args, shards = fn.place(arrays)
    t0 = time.perf_counter()
    with jax.default_matmul_precision(None if a.matmul_precision == "default" else "highest"):
        fn = fn.jitted.lower(args, shards, tree, names).compile()  # the compile alone
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(fn(args))  # warm-up
    t0 = time.perf_counter()
    res = jax.block_until_ready(fn(args))
    t_mjx = time.perf_counter() - t0
    res = jax.tree.map(lambda x: x[: a.n], res)  # padding to whole shards, if any
    phys = a.n * a.steps * sub
    # C engine, same settings, a subset, then extrapolated.
    k = min(a.c_subset, a.n)
    host = {f: np.asarray(a)[:k] for f, a in p.steps().items()}  # off the devices, untimed
    t0 = time.perf_counter()
    diffs = []
    for b in range(k):
        pb = p._replace(**{f: v[b, : a.steps + 1] for f, v in host.items()})
        r = open_loop(sm_ref, pb, record_every=sub)  # record per plan step, as MJX
        idx = np.searchsorted(r.t, np.asarray(pb.t) + 1e-9, side="right") - 1
        diffs.append(np.abs(np.asarray(res.object_pose[b], float) - r.object_pose[idx]).max(0))
    t_c = time.perf_counter() - t0
    diffs = np.array(diffs)
    mjx_rate = phys / t_mjx
    c_rate = k * a.steps * sub / t_c
    summary = {
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "devices": shards,
        "n_plans": a.n,
        "plan_steps": a.steps,
        "physics_steps_per_plan": a.steps * sub,
        "dtype": np.dtype(dtype).name,
        "solver": {
            "type": sopts.solver,
            "iterations": a.iterations,
            "ls_iterations": a.ls_iterations,
            "cone": a.cone,
            "matmul_precision": a.matmul_precision,
            "ground_contact": a.ground_contact,
            "contact_pairs": sm.model.npair,
            "impl": a.impl,
            "contacts": contacts_per_world(sm)[0],  # contact slots per world
            "timestep": sopts.timestep,
        },
        "plan_seconds": round(t_plan, 3),
        "mjx_compile_seconds": round(t_compile, 3),
        "mjx_seconds": round(t_mjx, 4),
        "mjx_physics_steps_per_s": mjx_rate,
        "c_plans_looped": k,
        "c_seconds_subset": round(t_c, 3),
        "c_physics_steps_per_s": c_rate,
        "c_seconds_extrapolated_to_n": round(t_c * a.n / k, 3),
        "ratio_mjx_over_c": mjx_rate / c_rate,
        "agreement_max_position_diff_m": float(diffs[:, :2].max()),
        "agreement_median_position_diff_m": float(np.median(diffs[:, :2].max(1))),
        "agreement_max_angle_diff_rad": float(diffs[:, 2].max()),
        "verdicts": verdict_counts(res.verdict),
    }
    rows = [
        "| engine | plans | physics steps/s | seconds | note |",
        "|---|---|---|---|---|",
        f"| MJX {a.impl} ({summary['backend']}, {summary['dtype']}) | {a.n} | {mjx_rate:.3g} | "
        f"{t_mjx:.3g} | compile {t_compile:.1f} s; {shards} device(s); "
        f"{a.ground_contact} ground contact, {summary['solver']['contacts']} contacts |",
        f"| MuJoCo C loop | {k} of {a.n} | {c_rate:.3g} | {t_c:.3g} | rate extrapolated |",
        "",
        f"ratio MJX/C = {mjx_rate / c_rate:.3g}; agreement over the C subset: max position "
        f"diff {summary['agreement_max_position_diff_m']:.2e} m (median "
        f"{summary['agreement_median_position_diff_m']:.2e}), max tilt diff "
        f"{summary['agreement_max_angle_diff_rad']:.2e} rad",
    ]
    out = Path(a.out)
    write_json(out / "bench_validate.json", summary)
    from ihm_jax.io import write_bytes

    write_bytes(out / "bench_validate.md", ("\n".join(rows) + "\n").encode())
    print("\n".join(rows))
    print(json.dumps(summary["verdicts"]))
    return 0


def _closed_loop(a) -> int:
    """The closed-loop benchmark (module docstring)."""
    if a.impl == "warp":
        raise SystemExit("--closed-loop runs per-variant models: MJX's JAX implementation only")
    if a.quick:
        a.n, a.c_subset = 32, 8
    import jax

    from ihm_jax import use_cpu_cores

    use_cpu_cores(a.cpu_devices or None)
    jax.config.update("jax_enable_x64", True)  # plans in float64
    import numpy as np

    from ihm_jax.io import write_json
    from ihm_jax.planner import make_model, plan_batch
    from ihm_jax.presets import preset
    from ihm_jax.sim.batch import (
        Thresholds,
        Verdict,
        make_batch_rollout,
        plan_inputs,
        variant_models,
        verdict_counts,
    )
    from ihm_jax.sim.control import ClosedLoopOptions, loop_periods, physics_substeps
    from ihm_jax.sim.mjx import put_model
    from ihm_jax.sim.model import build_model
    from ihm_jax.variants import randomize

    prim, opts = preset(a.kind)
    fast = _mjx_options(a)
    sm = build_model(prim.scene, opts.kind, opts.elbow, fast)
    k = min(a.distinct, a.n)
    t0 = time.perf_counter()
    prims = randomize(prim, k, seed=0, spread=0.2)
    p = plan_batch(prims, opts)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    fields = variant_models(sm, prim.scene, prims.scene)
    t_models = time.perf_counter() - t0
    reps = -(-a.n // k)
    tile = lambda x: np.concatenate([np.asarray(x)] * reps)[: a.n]  # noqa: E731
    tau, pose, ok = (tile(x) for x in plan_inputs(p))
    world_models = jax.tree.map(tile, p.model)  # each world's, as planned
    model = make_model(prim, opts)
    world_fields = {f: tile(v) for f, v in fields.items()}
    cl = ClosedLoopOptions(period=opts.dt)
    n_periods = loop_periods(prims.durations, cl)
    sub = physics_substeps(opts.dt, fast.timestep)
    dtype = np.float64 if a.float64 else np.float32
    if not a.float64:
        jax.config.update("jax_enable_x64", False)
        world_models = jax.tree.map(lambda x: np.asarray(x, np.float32), world_models)
        world_fields = {f: np.asarray(v, np.float32) for f, v in world_fields.items()}
        tau, pose = tau.astype(np.float32), pose.astype(np.float32)
        model = jax.tree.map(lambda x: np.asarray(x, np.float32), model)
    mx = put_model(sm.model)
    th = Thresholds.execution(a.kind)
    roll = make_batch_rollout(sm, mx, sub, th, closed_loop=(model, cl, n_periods))
    arrays, tree, names = roll.inputs(tau, pose, ok, world_models, world_fields)
    args, shards = roll.place(arrays)
    t0 = time.perf_counter()
    with jax.default_matmul_precision(None if a.matmul_precision == "default" else "highest"):
        fn = roll.jitted.lower(args, shards, tree, names).compile()
    t_compile = time.perf_counter() - t0
    if a.warmup:
        jax.block_until_ready(fn(args))
    t0 = time.perf_counter()
    res = jax.block_until_ready(fn(args))
    t_mjx = time.perf_counter() - t0
    res = jax.tree.map(lambda x: np.asarray(x)[: a.n], res)
    phys = a.n * n_periods * sub
    jax.config.update("jax_enable_x64", True)
    # C engine: the same loop on each variant's own model, reference settings.
    c = min(a.c_subset, k)
    t0 = time.perf_counter()
    jobs = [(a.kind, k, b, a.cone, a.ground_contact) for b in range(c)]
    if a.c_workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            a.c_workers, mp.get_context("spawn"), initializer=_c_worker_setup
        ) as ex:
            c_runs = list(ex.map(_c_run, jobs))
    else:
        c_runs = [_c_run(j) for j in jobs]
    t_c = time.perf_counter() - t0
    c_verdicts = [Verdict(v) for v, _, _ in c_runs]
    steps = sum(s for _, s, _ in c_runs)
    c_core_seconds = sum(t for _, _, t in c_runs)
    mjx_v = [Verdict(int(v)) for v in res.verdict[:c]]
    same = sum(x == y for x, y in zip(mjx_v, c_verdicts))
    c_ok = sum(v == Verdict.VALIDATED for v in c_verdicts)
    mjx_rate = phys / t_mjx
    c_rate = steps / c_core_seconds  # one core's rate, whatever the workers
    counts = verdict_counts(res.verdict)
    summary = {
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "devices": shards,
        "kind": a.kind,
        "n_worlds": a.n,
        "distinct_variants": k,
        "control_periods": n_periods,
        "physics_steps_per_world": n_periods * sub,
        "dtype": np.dtype(dtype).name,
        "solver": {
            "iterations": a.iterations,
            "ls_iterations": a.ls_iterations,
            "tolerance": a.tolerance,
            "cone": a.cone,
            "ground_contact": a.ground_contact,
            "matmul_precision": a.matmul_precision,
            "timestep": fast.timestep,
        },
        "plan_seconds": round(t_plan, 3),
        "model_seconds": round(t_models, 3),
        "mjx_compile_seconds": round(t_compile, 3),
        "mjx_seconds": round(t_mjx, 4),
        "mjx_warmed_up": a.warmup,
        "mjx_physics_steps_per_s": mjx_rate,
        "verdicts": counts,
        "validated_fraction": counts["VALIDATED"] / a.n,
        "c_subset": c,
        "c_validated_fraction": c_ok / max(c, 1),
        "mjx_validated_fraction_on_subset": sum(v == Verdict.VALIDATED for v in mjx_v) / max(c, 1),
        "verdicts_equal_on_subset": same,
        "c_physics_steps_per_s": c_rate,
        "c_workers": a.c_workers,
        "c_wall_seconds": round(t_c, 3),
        "ratio_mjx_over_c": mjx_rate / c_rate,
    }
    rows = [
        "| engine | worlds | physics steps/s | VALIDATED | note |",
        "|---|---|---|---|---|",
        f"| MJX closed loop ({summary['backend']}, {summary['dtype']}) | {a.n} | "
        f"{mjx_rate:.3g} | {100 * summary['validated_fraction']:.1f} % | compile "
        f"{t_compile:.1f} s; {a.cone} {a.iterations}/{a.ls_iterations}; {k} distinct |",
        f"| MuJoCo C loop, reference settings | {c} | {c_rate:.3g} | "
        f"{100 * summary['c_validated_fraction']:.1f} % | the first {c} variants |",
        "",
        f"verdicts equal world by world on the subset: {same}/{c}",
    ]
    out = Path(a.out)
    write_json(out / "bench_validate.json", summary)
    from ihm_jax.io import write_bytes

    write_bytes(out / "bench_validate.md", ("\n".join(rows) + "\n").encode())
    print("\n".join(rows))
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
