"""Benchmark: batches of randomised sliding primitives planned in one call.

Peers side by side on the same step-LPs: the exact line path, the interior-point path
(`solve_lp`), and HiGHS (scipy) in a per-step loop on a subset. Reports step-LPs/second,
compile time, and the largest objective disagreement with HiGHS.

    python -m experiments.bench_plan --batch 1000 10000 [--out results/bench_plan]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ihm_jax.io import write_json  # noqa: E402
from ihm_jax.planner import StepStatus, plan_batch  # noqa: E402
from ihm_jax.presets import preset  # noqa: E402


def random_sliding(batch: int, seed: int = 0):
    """Sliding primitives around Table 2.1: masses, μ, waypoints and durations varied."""
    rng = np.random.default_rng(seed)
    prim, opts = preset("sliding")
    stack = jax.tree.map(lambda a: jnp.stack([a] * batch), prim)
    u = lambda lo, hi, shape=(batch,): jnp.asarray(rng.uniform(lo, hi, shape))  # noqa: E731
    scene = dataclasses.replace(
        stack.scene,
        mass=u(0.02, 0.1),
        mu_ground=u(0.05, 0.3),
        mu_finger=u(0.6, 1.2),
        finger=dataclasses.replace(stack.scene.finger, m1=u(0.3, 0.7), m2=u(0.2, 0.4)),
    )
    wp = jnp.asarray(np.sort(rng.uniform(0.045, 0.085, (batch, 4)), axis=1)[:, [0, 3, 1, 2]])
    prims = dataclasses.replace(stack, scene=scene, waypoints=wp, durations=u(0.4, 0.6, (batch, 3)))
    return prims, dataclasses.replace(opts, n_steps=151)


def _time(f):
    t0 = time.perf_counter()
    r = f()
    jax.block_until_ready(r)
    first = time.perf_counter() - t0
    reps = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        reps.append(time.perf_counter() - t0)
    return r, float(np.median(reps)), first - float(np.median(reps))


def highs_subset(prims, opts, p, n_prims: int):
    """Per-step HiGHS on the first n_prims primitives; returns (objectives, seconds)."""
    from scipy.optimize import linprog

    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _ipm_data, step_lp

    @jax.jit
    def step_lps(prim, q, qd, qdd, pose, vel, acc, sa):
        lp = step_lp(prim.scene, opts, q, qd, qdd, mech.ObjectMotion(pose, vel, acc), 1.0)
        return _ipm_data(lp, opts.objective)

    vstep = jax.vmap(step_lps, in_axes=(None, 0, 0, 0, 0, 0, 0, None))
    objs, secs = [], 0.0
    for i in range(n_prims):
        prim = jax.tree.map(lambda a, i=i: a[i], prims)
        d = {
            k: np.asarray(v)
            for k, v in vstep(
                prim,
                p.q[i],
                p.qd[i],
                p.qdd[i],
                p.object_pose[i],
                p.object_vel[i],
                p.object_acc[i],
                1.0,
            ).items()
        }
        t0 = time.perf_counter()
        for k in range(d["c"].shape[0]):
            keep = d["h"][k] < 1e20
            r = linprog(
                d["c"][k],
                A_eq=d["A_eq"][k],
                b_eq=d["b_eq"][k],
                A_ub=d["G"][k][keep],
                b_ub=d["h"][k][keep],
                bounds=list(
                    zip(
                        np.where(np.isfinite(d["lb"][k]), d["lb"][k], None),
                        np.where(np.isfinite(d["ub"][k]), d["ub"][k], None),
                    )
                ),
                method="highs",
            )
            objs.append(r.fun if r.status == 0 else np.nan)
        secs += time.perf_counter() - t0
    return np.asarray(objs).reshape(n_prims, -1), secs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--highs-prims", type=int, default=20)
    ap.add_argument("--ipm-max", type=int, default=2000, help="largest batch for the IPM path")
    ap.add_argument("--out", default="results/bench_plan")
    args = ap.parse_args(argv)
    dev = jax.devices()[0]
    hw = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "backend": jax.default_backend(),
        "device": getattr(dev, "device_kind", str(dev)),
        "jax": jax.__version__,
    }
    rows = []
    for B in args.batch:
        prims, opts = random_sliding(B)
        steps = B * opts.n_steps
        p, t_exact, c_exact = _time(lambda: plan_batch(prims, opts))  # noqa: B023
        ok = np.asarray(p.status) == StepStatus.OK
        print(f"[bench_plan] B={B} exact {steps / t_exact:.3g} step-LPs/s", file=sys.stderr)
        ref, t_h = highs_subset(prims, opts, p, min(args.highs_prims, B))
        n_h = ref.size
        ex = np.asarray(p.objective)[: ref.shape[0]]
        err = np.nanmax(np.abs(ex - ref) / (1 + np.abs(ref)))
        row = {
            "batch": B,
            "step_lps": steps,
            "exact_step_lps_per_s": steps / t_exact,
            "exact_compile_s": c_exact,
            "ok_fraction": float(ok.mean()),
            "highs_step_lps_per_s": n_h / t_h,
            "exact_vs_highs_max_rel_err": float(err),
            "ratio_exact_over_highs": (steps / t_exact) / (n_h / t_h),
        }
        if B <= args.ipm_max:
            o2 = dataclasses.replace(opts, solver="ipm")
            q, t_ipm, c_ipm = _time(lambda: plan_batch(prims, o2))  # noqa: B023
            row.update(
                ipm_step_lps_per_s=steps / t_ipm,
                ipm_compile_s=c_ipm,
                ipm_vs_exact_max_abs_err=float(
                    np.max(np.abs(np.asarray(q.objective) - np.asarray(p.objective)))
                ),
            )
            print(f"[bench_plan] B={B} ipm {steps / t_ipm:.3g} step-LPs/s", file=sys.stderr)
        rows.append(row)
    lines = [
        "| primitives | step-LPs | exact step-LPs/s | IPM step-LPs/s | HiGHS loop step-LPs/s"
        " | exact ÷ HiGHS | max rel err vs HiGHS | IPM−exact max abs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['batch']} | {r['step_lps']} | {r['exact_step_lps_per_s']:.3g} | "
            f"{r.get('ipm_step_lps_per_s', float('nan')):.3g} | "
            f"{r['highs_step_lps_per_s']:.3g} | {r['ratio_exact_over_highs']:.0f}× | "
            f"{r['exact_vs_highs_max_rel_err']:.1e} | "
            f"{r.get('ipm_vs_exact_max_abs_err', float('nan')):.1e} |"
        )
    md = "\n".join(lines)
    print(json.dumps(hw))
    print(md)
    write_json(os.path.join(args.out, "bench_plan.json"), {"hardware": hw, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
