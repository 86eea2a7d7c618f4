"""Benchmark: support-finger forces of a whole primitive on the hand, batched, against Clarabel.

The default three-finger hand holding the thesis's sliding primitive (151 steps), with
``--grasps`` random grasps (support contacts moved ±5 mm along the motion, μ ∈
[0.6, 1.2]): every grasp × step support problem in one ``support_plan_batch`` call, in
float64 and (in a subprocess with x64 off) float32, with each of the support solvers:
"auto" (two supports in closed form, the SOCP where that leaves a problem undecided)
and "socp" (the SOCP for every problem). Peer in the same run: Clarabel through its own
Python API on the same SOCPs (``support_socp`` data), a Python loop over the first
``--peer`` of them, rate extrapolated. Reports problems/s (median of ``--repeats``
calls), the share the closed form decided, the ratio to Clarabel, and the agreement of
F^max with Clarabel (float64), between the solvers and of float32 with float64.

    python -m experiments.bench_hand [--grasps 64] [--peer 300] [--repeats 5] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

F32 = "--float32-child" in sys.argv
jax.config.update("jax_enable_x64", not F32)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._bench_common import host_info, jax_info, log, markdown_table  # noqa: E402
from ihm_jax.hand.config import hand_preset  # noqa: E402
from ihm_jax.hand.plan3d import _problem, support_plan_batch  # noqa: E402
from ihm_jax.hand.support import SOLVERS, SupportStatus, solve_support, support_socp  # noqa: E402
from ihm_jax.io import write_bytes, write_json  # noqa: E402
from ihm_jax.planner import plan  # noqa: E402


def _setup(n_grasps: int, seed: int = 0):
    cfg, pc = hand_preset()
    prim, popts = pc.primitive_arrays(), pc.options()
    hand, grasp, sopts = cfg.hand_arrays(), cfg.grasp_arrays(pc), cfg.options()
    p = plan(prim, popts)
    rng = np.random.default_rng(seed)
    M = grasp.contacts.shape[0]
    dy = rng.uniform(-0.005, 0.005, (n_grasps, M))
    contacts = np.broadcast_to(np.asarray(grasp.contacts), (n_grasps, M, 3)).copy()
    contacts[:, :, 1] += dy
    grasps = jax.tree.map(lambda a: jnp.broadcast_to(a, (n_grasps,) + a.shape), grasp)
    grasps = type(grasp)(
        contacts=jnp.asarray(contacts),
        normals=grasps.normals,
        mu=jnp.asarray(rng.uniform(0.6, 1.2, (n_grasps, M))),
        depth=grasps.depth,
        manipulator=grasp.manipulator,
        supports=grasp.supports,
    )
    return p, prim.scene, hand, grasps, sopts


def _ours(p, scene, hand, grasps, sopts, repeats):
    """The plan and the median time of ``repeats`` calls after the first (compiling) one."""
    sp = support_plan_batch(p, scene, hand, grasps, sopts)
    sp.max_force.block_until_ready()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sp = support_plan_batch(p, scene, hand, grasps, sopts)
        sp.max_force.block_until_ready()
        times.append(time.perf_counter() - t0)
    return sp, float(np.median(times))


def _closed_form_share(p, scene, hand, grasps, sopts) -> float:
    """Fraction of the support problems the closed form decided (0 SOCP iterations)."""
    _, _, pr = jax.vmap(lambda g: _problem(p, scene, hand, g, sopts))(grasps)
    sol = solve_support(pr, sopts.out_of_plane, solver=sopts.solver)
    return float(np.mean(np.asarray(sol.iterations) == 0))


def _clarabel(p, scene, hand, grasps, sopts, k):
    import clarabel
    import scipy.sparse as sps

    _, _, pr = jax.vmap(lambda g: _problem(p, scene, hand, g, sopts))(grasps)
    flat = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), pr)
    data = jax.vmap(lambda q: support_socp(q, sopts.out_of_plane))(flat)
    data = {key: np.asarray(v) for key, v in data.items()}
    M = grasps.contacts.shape[1]
    n = data["c"].shape[1]
    p_eq = data["A_eq"].shape[1]
    cones = [clarabel.ZeroConeT(p_eq)] + [clarabel.SecondOrderConeT(3)] * M
    cones += [clarabel.SecondOrderConeT(4)] * M
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    zero = sps.csc_matrix((n, n))
    objs, ok = np.full(k, np.nan), np.zeros(k, bool)
    t0 = time.perf_counter()
    for i in range(k):
        A = sps.csc_matrix(np.vstack([data["A_eq"][i], data["G"][i]]))
        b = np.concatenate([data["b_eq"][i], data["h"][i]])
        r = clarabel.DefaultSolver(zero, data["c"][i], A, b, cones, settings).solve()
        ok[i] = str(r.status) == "Solved"
        objs[i] = r.obj_val if ok[i] else np.nan
    return objs, ok, (time.perf_counter() - t0) / k


def _float32_run(args, solver: str) -> dict:
    """The float32 timings and results, from a subprocess with x64 off."""
    with tempfile.TemporaryDirectory() as tmp:
        f32 = Path(tmp) / "f32.npz"
        cmd = [sys.executable, "-m", "experiments.bench_hand", "--grasps", str(args.grasps)]
        cmd += ["--repeats", str(args.repeats), "--solver", solver, "--float32-child", str(f32)]
        subprocess.run(cmd, check=True)
        return dict(np.load(f32))


def _rel(a, b):
    return np.abs(a - b) / np.maximum(1.0, np.abs(b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=64)
    ap.add_argument("--peer", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per row (median)")
    ap.add_argument("--out", default="results/bench_hand")
    ap.add_argument("--solver", default=None, help=argparse.SUPPRESS)  # the float32 child's
    ap.add_argument("--float32-child", metavar="NPZ", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.grasps < 1 or args.peer < 1 or args.repeats < 1:
        ap.error("--grasps, --peer and --repeats must be ≥ 1")
    p, scene, hand, grasps, sopts = _setup(args.grasps)
    if args.float32_child:
        o = dataclasses.replace(sopts, solver=args.solver)
        sp, dt = _ours(p, scene, hand, grasps, o, args.repeats)
        np.savez(
            args.float32_child,
            max_force=np.asarray(sp.max_force),
            status=np.asarray(sp.status),
            seconds=dt,
            closed_form=_closed_form_share(p, scene, hand, grasps, o),
        )
        return 0
    ours = {}
    for solver in SOLVERS:  # "auto" (closed form first), "socp"
        o = dataclasses.replace(sopts, solver=solver)
        sp, dt = _ours(p, scene, hand, grasps, o, args.repeats)
        ours[solver] = (sp, dt, _closed_form_share(p, scene, hand, grasps, o))
        log(f"{solver}: {sp.max_force.size} support problems in {dt:.4f} s")
    f32 = {solver: _float32_run(args, solver) for solver in SOLVERS}
    sp = ours["auto"][0]
    n = sp.max_force.size
    st = np.asarray(sp.status).reshape(-1)
    mf = np.asarray(sp.max_force).reshape(-1)
    k = min(args.peer, n)
    objs, ok, per = _clarabel(p, scene, hand, grasps, sopts, k)
    # the last step is at rest, where the planar plan's kinetic-friction direction
    # sign(v) is decided by rounding: float32 and float64 plans can differ there
    inner = np.ones(sp.max_force.shape, bool)
    inner[:, -1] = False
    inner = inner.reshape(-1)
    rows, record = [], {}
    for solver in SOLVERS:
        sp_s, dt, share = ours[solver]
        st_s = np.asarray(sp_s.status).reshape(-1)
        mf_s = np.asarray(sp_s.max_force).reshape(-1)
        both = ok & (st_s[:k] == SupportStatus.OK)
        err = _rel(mf_s[:k][both], objs[both])
        same = (st_s == SupportStatus.OK) & (st == SupportStatus.OK)
        err_auto = _rel(mf_s[same], mf[same]).max() if same.any() else np.nan
        label = "closed form, SOCP where undecided" if solver == "auto" else "SOCP only"
        note = f"vs Clarabel: max rel {err.max():.1e} ({both.sum()} both solved)"
        if solver == "socp":
            note += f"; vs closed form: max rel {err_auto:.1e}"
        rows.append(
            [
                f"`support_plan_batch` float64, {label}",
                f"{dt:.4f}",
                f"{n / dt:,.0f}",
                f"{(st_s == 0).mean():.4f}",
                f"{share:.4f}",
                f"{per * n / dt:.1f}",
                note,
            ]
        )
        r32 = f32[solver]
        st32 = r32["status"].reshape(-1)
        m32 = r32["max_force"].reshape(-1)
        both32 = (st_s == SupportStatus.OK) & (st32 == SupportStatus.OK)
        e32 = _rel(m32[both32], mf_s[both32])
        e32_inner = _rel(m32[both32 & inner], mf_s[both32 & inner])
        t32 = float(r32["seconds"])
        rows.append(
            [
                f"`support_plan_batch` float32, {label}",
                f"{t32:.4f}",
                f"{n / t32:,.0f}",
                f"{(st32 == 0).mean():.4f}",
                f"{float(r32['closed_form']):.4f}",
                f"{per * n / t32:.1f}",
                f"vs float64: max rel {e32_inner.max():.1e} (median {np.median(e32):.1e}) "
                f"except the final rest step; {e32.max():.1e} there",
            ]
        )
        record[solver] = {
            "float64_s": dt,
            "float32_s": t32,
            "closed_form_share_f64": share,
            "closed_form_share_f32": float(r32["closed_form"]),
            "max_rel_err_vs_clarabel": float(err.max()),
            "max_rel_err_f32": float(e32.max()),
            "median_rel_err_f32": float(np.median(e32)),
            "max_rel_err_f32_except_last_step": float(e32_inner.max()),
            "solved_f64": float((st_s == 0).mean()),
            "solved_f32": float((st32 == 0).mean()),
        }
    rows.append(
        [
            f"Clarabel direct ({k} timed)",
            f"{per * n:.3f}",
            f"{1 / per:,.0f}",
            f"{ok.mean():.4f}",
            "—",
            "1.0",
            "—",
        ]
    )
    md = markdown_table(
        [
            "solver",
            "time for all [s]",
            "problems/s",
            "solved",
            "closed form",
            "× Clarabel",
            "agreement of F^max",
        ],
        rows,
    )
    out = Path(args.out)
    write_json(
        out / "bench_hand.json",
        {
            "host": host_info(["jax", "jaxlib", "clarabel"]),
            "jax": jax_info(),
            "problems": n,
            "repeats": args.repeats,
            "clarabel_s_per_socp": per,
            "solvers": record,
        },
    )
    write_bytes(out / "bench_hand.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
