"""Benchmark: batches of randomised primitives planned in one call, against HiGHS.

Peers side by side on the same step-LPs, in one run: the exact line path and the
interior-point path (`solve_lp`) of `plan_batch`, and HiGHS in a per-step Python loop
on a subset (through `highspy` directly, the fastest HiGHS path from Python, and
through `scipy.optimize.linprog`), rate extrapolated. Primitives are
`ihm_jax.presets.randomized` variants of the thesis presets (masses, inertias, μ,
waypoints and durations varied by ±20 %). Reports step-LPs/second (valid steps only:
padding excluded), compile time, and the largest objective disagreement.

    python -m experiments.bench_plan --batch 1000 10000 [--kinds sliding rolling tipping]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
import types

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments.bench_lp import _highspy_loop, _scipy_loop  # noqa: E402
from ihm_jax.dynamics import mechanism as mech  # noqa: E402
from ihm_jax.io import write_json  # noqa: E402
from ihm_jax.planner import StepStatus, _ipm_data, plan_batch, step_lp  # noqa: E402
from ihm_jax.presets import randomized  # noqa: E402


def _time(f, repeats: int = 3):
    """(result, steady seconds (median), compile seconds ≈ first − steady)."""
    t0 = time.perf_counter()
    r = jax.block_until_ready(f())
    first = time.perf_counter() - t0
    reps = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        reps.append(time.perf_counter() - t0)
    steady = float(np.median(reps))
    return r, steady, max(first - steady, 0.0)


def step_lps(prims, opts, p, n_lps: int, sa: float = 1.0):
    """The first ``n_lps`` valid steps' LPs (branch ``sa``) as stacked numpy arrays."""
    st = np.asarray(p.status)
    idx = np.argwhere(st != StepStatus.PADDING)[:n_lps]

    @jax.jit
    def one(i, k):
        prim = jax.tree.map(lambda a: a[i], prims)
        motion = mech.ObjectMotion(p.object_pose[i, k], p.object_vel[i, k], p.object_acc[i, k])
        lp = step_lp(prim.scene, opts, p.q[i, k], p.qd[i, k], p.qdd[i, k], motion, sa)
        return _ipm_data(lp, opts.objective, opts.kind)

    d = jax.vmap(one)(jnp.asarray(idx[:, 0]), jnp.asarray(idx[:, 1]))
    lp = types.SimpleNamespace(**{k: np.asarray(v) for k, v in d.items()})
    return idx, lp


def highs_loop(make, lp, k: int):
    """(objectives (k,), seconds) of a bench_lp loop peer over k step-LPs."""
    solve = make(lp, k)
    for i in range(min(10, k)):
        solve(i)
    obj = np.empty(k)
    t0 = time.perf_counter()
    for i in range(k):
        obj[i] = solve(i)[0]
    return obj, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--kinds", nargs="+", default=["sliding", "rolling", "tipping"])
    ap.add_argument("--highs-lps", type=int, default=2000, help="step-LPs per HiGHS loop")
    ap.add_argument("--ipm-max", type=int, default=1000, help="largest batch for the IPM path")
    ap.add_argument("--seed", type=int, default=0)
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
    for kind in args.kinds:
        for B in args.batch:
            prims, opts = randomized(kind, B, seed=args.seed)
            p, t_exact, c_exact = _time(lambda: plan_batch(prims, opts))  # noqa: B023
            st = np.asarray(p.status)
            valid = st != StepStatus.PADDING
            steps = int(valid.sum())
            ok = st == StepStatus.OK
            row = {
                "kind": kind,
                "batch": B,
                "grid_steps": int(st.size),
                "step_lps": steps,
                "ok_fraction": float(ok[valid].mean()),
                "exact_step_lps_per_s": steps / t_exact,
                "exact_s": t_exact,
                "exact_compile_s": c_exact,
            }
            print(
                f"[bench_plan] {kind} B={B}: exact {steps / t_exact:.3g} step-LPs/s",
                file=sys.stderr,
                flush=True,
            )
            # The presets have no transmission range: the T2 ≥ 0 and T2 ≤ 0 branches are
            # the same LP, so HiGHS solves one per step (the exact path solves both).
            assert bool(jnp.all(~jnp.isfinite(prims.scene.c_range)))
            idx, lp = step_lps(prims, opts, p, args.highs_lps)
            ex = np.asarray(p.objective)[idx[:, 0], idx[:, 1]]
            exact_ok = st[idx[:, 0], idx[:, 1]] == StepStatus.OK
            for name, make in (("highspy", _highspy_loop), ("scipy", _scipy_loop)):
                try:
                    obj, secs = highs_loop(make, lp, len(idx))
                except ImportError:
                    continue
                agree = np.isfinite(obj) == exact_ok
                err = np.abs(ex - obj) / (1 + np.abs(obj))
                row[f"{name}_step_lps_per_s"] = len(idx) / secs
                row[f"{name}_lps_timed"] = len(idx)
                row[f"exact_over_{name}"] = (steps / t_exact) / (len(idx) / secs)
                row[f"exact_vs_{name}_max_rel_err"] = float(np.max(err[exact_ok], initial=0))
                row[f"{name}_status_agreement"] = float(agree.mean())
            if B <= args.ipm_max:
                o2 = dataclasses.replace(opts, solver="ipm")
                q, t_ipm, c_ipm = _time(lambda: plan_batch(prims, o2), repeats=1)  # noqa: B023
                both = ok & (np.asarray(q.status) == StepStatus.OK)
                row.update(
                    ipm_step_lps_per_s=steps / t_ipm,
                    ipm_compile_s=c_ipm,
                    ipm_status_agreement=float((np.asarray(q.status) == st)[valid].mean()),
                    ipm_vs_exact_max_abs_err=float(
                        np.max(
                            np.abs(np.asarray(q.objective) - np.asarray(p.objective))[both],
                            initial=0,
                        )
                    ),
                )
                print(
                    f"[bench_plan] {kind} B={B}: ipm {steps / t_ipm:.3g} step-LPs/s",
                    file=sys.stderr,
                    flush=True,
                )
            rows.append(row)
    nan = float("nan")
    lines = [
        "| kind | primitives | step-LPs | OK | exact step-LPs/s | IPM step-LPs/s "
        "| highspy loop | scipy loop | exact ÷ highspy | exact ÷ scipy "
        "| max rel err vs HiGHS | IPM−exact max abs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['kind']} | {r['batch']} | {r['step_lps']} | {r['ok_fraction']:.3f} | "
            f"{r['exact_step_lps_per_s']:.3g} | {r.get('ipm_step_lps_per_s', nan):.3g} | "
            f"{r.get('highspy_step_lps_per_s', nan):.3g} | "
            f"{r.get('scipy_step_lps_per_s', nan):.3g} | "
            f"{r.get('exact_over_highspy', nan):.0f}× | {r.get('exact_over_scipy', nan):.0f}× | "
            f"{max(r.get(f'exact_vs_{k}_max_rel_err', nan) for k in ('highspy', 'scipy')):.1e} | "
            f"{r.get('ipm_vs_exact_max_abs_err', nan):.1e} |"
        )
    md = "\n".join(lines)
    print(hw)
    print(md)
    write_json(os.path.join(args.out, "bench_plan.json"), {"hardware": hw, "rows": rows})
    with open(os.path.join(args.out, "bench_plan.md"), "w") as f:
        f.write(md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
