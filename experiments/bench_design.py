"""Benchmark: value-and-grad of a batched plan metric, against finite differences
through a HiGHS per-step loop, in the same run.

Metric: the RMS torque of a plan (``ihm_jax.design.metrics``), of random variants of a
thesis primitive. Peers:

- ``jax forward``: value and gradient w.r.t. the S segment durations, forward mode
  (S tangents), the whole batch in one jitted, vmapped call (what the tuner uses);
- ``jax reverse``: value and gradient w.r.t. every array leaf of the primitive
  (durations, waypoints, the whole scene), reverse mode, batched;
- ``HiGHS FD``: central differences w.r.t. the durations, each of the 2S + 1 plans
  solved step by step with HiGHS (highspy, both actuation branches, the better kept);
  the kinematics and LP matrices come from ihm-jax, batched, and are timed too.

Reported: evaluations (one metric value and its gradient) per second, the ratio, and
the largest relative difference between the FD-HiGHS and JAX duration gradients.
Peers whose packages are missing are skipped. Usage:

    python experiments/bench_design.py --kind tipping --batch 1024 --fd-primitives 4
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments._bench_common import host_info, jax_info, log, median, quiet_stdout


def _highs_solver():
    import highspy

    with quiet_stdout():
        hs = highspy.Highs()
    hs.setOptionValue("output_flag", False)
    inf = highspy.kHighsInf

    def solve(c, A, b, G, h, lb, ub):
        lp = highspy.HighsLp()
        n = c.size
        M = np.concatenate([A, G])
        lp.num_col_, lp.num_row_ = n, M.shape[0]
        lp.col_cost_ = c
        lp.col_lower_ = np.maximum(lb, -inf)
        lp.col_upper_ = np.minimum(ub, inf)
        lp.row_lower_ = np.concatenate([b, np.full(G.shape[0], -inf)])
        lp.row_upper_ = np.concatenate([b, np.minimum(h, inf)])
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.arange(n + 1, dtype=np.int32) * M.shape[0]
        lp.a_matrix_.index_ = np.tile(np.arange(M.shape[0], dtype=np.int32), n)
        lp.a_matrix_.value_ = np.ascontiguousarray(M.T).ravel()
        hs.passModel(lp)
        hs.run()
        if hs.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None, np.inf
        return np.asarray(hs.getSolution().col_value), hs.getInfo().objective_function_value

    return solve


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="tipping", choices=("sliding", "rolling", "tipping"))
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--fd-primitives", type=int, default=2, help="primitives for HiGHS FD")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="write the JSON result here too")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from ihm_jax.design import design_steps, metrics_of_plan, plan_metrics
    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _ipm_data, plan, step_lp
    from ihm_jax.presets import randomized

    prims, opts = randomized(args.kind, args.batch, seed=7, spread=0.2)
    n = design_steps(float(np.asarray(prims.durations.sum(1)).max()) * 1.01, opts.dt)
    o = dataclasses.replace(opts, n_steps=n)
    result = {"host": host_info(["jax", "jaxlib", "highspy"]), "jax": jax_info()}
    result.update(kind=args.kind, batch=args.batch, n_steps=n)

    def rms_of(p, T):
        return plan_metrics(dataclasses.replace(p, durations=T), opts, n).rms_torque

    def fwd_one(p):
        S = p.durations.shape[0]
        vals, tans = jax.vmap(lambda v: jax.jvp(lambda T: rms_of(p, T), (p.durations,), (v,)))(
            jnp.eye(S)
        )
        return vals[0], tans

    peers = {
        "jax_forward_durations": jax.jit(jax.vmap(fwd_one)),
        "jax_reverse_all_inputs": jax.jit(
            jax.vmap(jax.value_and_grad(lambda p: plan_metrics(p, opts, n).rms_torque))
        ),
    }
    grads = {}
    for name, fn in peers.items():
        log(f"{name}: compiling")
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(prims))
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out = jax.block_until_ready(fn(prims))
            times.append(time.perf_counter() - t0)
        g = out[1] if name.endswith("durations") else out[1].durations
        grads[name] = np.asarray(g)
        result[name] = {
            "first_call_s": round(first, 3),
            "steady_s": median(times),
            "evals_per_s": args.batch / median(times),
        }
        log(f"{name}: {result[name]['evals_per_s']:.3g} value-and-grads/s")
    result["forward_vs_reverse_max_rel_diff"] = float(
        np.max(np.abs(grads["jax_forward_durations"] - grads["jax_reverse_all_inputs"]))
        / np.max(np.abs(grads["jax_reverse_all_inputs"]))
    )
    try:
        solve = _highs_solver()
    except ImportError:
        log("highspy missing: HiGHS FD peer skipped")
        solve = None
    if solve is not None:
        lp_of = jax.jit(
            jax.vmap(
                lambda scene, q, qd, qdd, pose, vel, acc, sa: _ipm_data(
                    step_lp(scene, o, q, qd, qdd, mech.ObjectMotion(pose, vel, acc), sa),
                    opts.objective,
                    opts.kind,
                ),
                in_axes=(None, 0, 0, 0, 0, 0, 0, None),
            ),
            static_argnums=7,
        )
        plan_jit = jax.jit(lambda p: plan(p, o))
        metric = jax.jit(lambda p, T: metrics_of_plan(p, jnp.sum(T), opts.dt).rms_torque)

        def highs_rms(prim):
            p = plan_jit(prim)
            args_ = (prim.scene, p.q, p.qd, p.qdd, p.object_pose, p.object_vel, p.object_acc)
            data = [{k: np.asarray(v) for k, v in lp_of(*args_, sa).items()} for sa in (1.0, -1.0)]
            tau = np.zeros((n, 2))
            ok = np.ones(n, bool)
            for k in range(n):
                best, xb = np.inf, None
                for d in data:
                    x, obj = solve(*(d[f][k] for f in ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")))
                    if obj < best:
                        best, xb = obj, x
                if xb is None:
                    ok[k] = False
                else:
                    tau[k] = xb[8:10]
            status = np.where(ok, 0, 1) * np.asarray(p.valid) + 5 * ~np.asarray(p.valid)
            q = p._replace(tau=jnp.asarray(tau), status=jnp.asarray(status, jnp.int32))
            return float(metric(q, prim.durations))

        k = min(args.fd_primitives, args.batch)
        S = prims.durations.shape[1]
        rel = []
        one = jax.tree.map(lambda a: a[0], prims)
        highs_rms(one)  # compile the JAX parts outside the timing
        t0 = time.perf_counter()
        for i in range(k):
            prim = jax.tree.map(lambda a, i=i: a[i], prims)
            T = np.asarray(prim.durations)
            highs_rms(prim)  # the value
            g = np.empty(S)
            for s in range(S):
                h = 1e-6 * T[s]
                vals = []
                for sgn in (1.0, -1.0):
                    Tp = T.copy()
                    Tp[s] += sgn * h
                    vals.append(highs_rms(dataclasses.replace(prim, durations=jnp.asarray(Tp))))
                g[s] = (vals[0] - vals[1]) / (2 * h)
            ref = grads["jax_forward_durations"][i]
            rel.append(float(np.max(np.abs(g - ref)) / np.max(np.abs(ref))))
        secs = time.perf_counter() - t0
        result["highs_fd_durations"] = {"primitives": k, "seconds": secs, "evals_per_s": k / secs}
        result["highs_fd_vs_jax_max_rel_diff"] = max(rel)
        for name in peers:
            result[f"{name}_over_highs_fd"] = result[name]["evals_per_s"] / (k / secs)
        log(f"HiGHS FD: {k / secs:.3g} value-and-grads/s, max rel diff {max(rel):.1e}")
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from experiments._bench_common import write_atomic

        write_atomic(Path(args.out), text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
