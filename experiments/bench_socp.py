"""Benchmark: ``ihm_jax.opt.solve_socp`` against Clarabel on random grasp SOCPs.

Rows, per batch size, all on the same problems (``random_grasp_socp``, 1–4 contacts,
μ ∈ [0.05, 2], padded to 4 contact slots: n = 13, p = 6, cones 4 × Q³ + 4 × Q⁴):

* ihm_jax ``solve_socp`` (one call on the whole batch: its own jit, chunks and spread
  over the CPU cores, ``--cpu-devices``), float64 and float32;
* Clarabel through its own Python API and through cvxpy, Python loops over a subset
  (rate extrapolated to the batch); the Clarabel row also notes Clarabel's own solve
  time per SOCP, without the Python loop;
* a ceiling for any interior-point method in JAX on this machine ("IPM ceiling"): per
  SOCP, as many iterations as Clarabel took (its median) of the least linear algebra
  an iteration needs, forming GᵀDG + δI (n × n), its Cholesky factor and two
  triangular solves (``jnp.linalg``, chunks of 64), on one device, times the devices.

Objectives are compared with Clarabel direct on the first ``--subset`` problems. Peers
that are not installed get a row saying so.

    python -m experiments.bench_socp --batch 1000 10000 100000 1000000 --out results/bench_socp
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ihm_jax import use_cpu_cores  # noqa: E402
from ihm_jax.opt import SOCPStatus, solve_socp  # noqa: E402
from ihm_jax.opt.problems import RandomGrasp, random_grasp_socp  # noqa: E402

from ._bench_common import (  # noqa: E402
    fmt_num,
    host_info,
    jax_info,
    log,
    loop_rate,
    markdown_table,
    median,
    strict_json,
    time_calls,
    write_atomic,
)

DISTS = ("ihm-jax", "jax", "jaxlib", "numpy", "scipy", "clarabel", "cvxpy")
KEYS = ("c", "A_eq", "b_eq", "G", "h")


@dataclasses.dataclass
class Row:
    batch: int
    solver: str
    dtype: str = "float64"
    timed: int = 0
    socps_per_s: float | None = None
    ratio_vs_clarabel: float | None = None
    compile_s: float | None = None
    steady_s: float | None = None
    solved_frac: float | None = None
    n_compared: int = 0
    max_abs_obj_diff: float | None = None
    max_rel_err: float | None = None
    iters_median: float | None = None
    iters_max: int | None = None
    reference_rates: list[float] | None = None  # Clarabel's loop just before and after
    note: str = ""
    error: str | None = None


def _clarabel_direct(P: RandomGrasp, k: int):
    import clarabel
    import scipy.sparse as sp

    n = P.c.shape[1]
    cones = [clarabel.ZeroConeT(6)] + [clarabel.SecondOrderConeT(d) for d in P.q]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    zero = sp.csc_matrix((n, n))

    def solve(i):
        A = sp.csc_matrix(np.vstack([P.A_eq[i], P.G[i]]))
        b = np.concatenate([P.b_eq[i], P.h[i]])
        r = clarabel.DefaultSolver(zero, P.c[i], A, b, cones, settings).solve()
        ok = str(r.status) == "Solved"
        return (r.obj_val if ok else np.nan), ok, r.iterations, r.solve_time

    return solve


def _cvxpy_clarabel(P: RandomGrasp, k: int):
    import cvxpy as cp

    n = P.c.shape[1]
    x = cp.Variable(n)
    A, b = cp.Parameter((6, n)), cp.Parameter(6)
    G = cp.Parameter((P.G.shape[1], n))
    cons = [A @ x == b]
    r = 0
    for d in P.q:  # h = 0: h − Gx = −Gx ∈ Q
        u = -G[r : r + d] @ x
        cons.append(cp.SOC(u[0], u[1:]))
        r += d
    prob = cp.Problem(cp.Minimize(x[-1]), cons)

    def solve(i):
        A.value, b.value, G.value = P.A_eq[i], P.b_eq[i], P.G[i]
        prob.solve(solver=cp.CLARABEL)
        ok = prob.status == "optimal"
        # cvxpy's solve time is not Clarabel's alone: not reported.
        return (prob.value if ok else np.nan), ok, prob.solver_stats.num_iters or 0, np.nan

    return solve


def run_loop(row: Row, make, P: RandomGrasp, k: int):
    solve = make(P, k)
    solve(0)  # warm-up
    obj, ok, its, own = np.empty(k), np.empty(k, bool), np.empty(k, np.int64), np.empty(k)
    t0 = time.perf_counter()
    for i in range(k):
        obj[i], ok[i], its[i], own[i] = solve(i)
    dt = time.perf_counter() - t0
    row.timed, row.steady_s, row.socps_per_s = k, dt, k / dt
    row.solved_frac = float(ok.mean())
    row.iters_median, row.iters_max = float(np.median(its)), int(its.max())
    if k < row.batch:
        row.note += f"loop over {k} of {row.batch}, rate extrapolated; "
    if np.isfinite(own).all():
        row.note += f"Clarabel's own solve time {np.median(own) * 1e6:.0f} µs median; "
    return obj


def run_ceiling(row: Row, P: RandomGrasp, iters: float, chunk: int = 64):
    """SOCPs/s that ``iters`` iterations of factor + two solves allow (see module doc)."""
    B = -(-P.c.shape[0] // chunk) * chunk
    n, m = P.G.shape[2], P.G.shape[1]
    rng = np.random.default_rng(0)
    G = jnp.asarray(np.resize(P.G, (B, m, n)), row.dtype)
    d = jnp.asarray(rng.uniform(0.5, 2.0, (B, m)), row.dtype)
    r = jnp.asarray(rng.standard_normal((B, n)), row.dtype)

    def one(G, d, r):
        L = jnp.linalg.cholesky(G.T @ (d[:, None] * G) + 1e-8 * jnp.eye(n, dtype=G.dtype))
        y = jax.scipy.linalg.solve_triangular(L, r, lower=True)
        return jax.scipy.linalg.solve_triangular(L.T, y, lower=False)

    dev = jax.local_devices()[0]
    xs = tuple(jax.device_put(a.reshape(B // chunk, chunk, *a.shape[1:]), dev) for a in (G, d, r))
    fn = jax.jit(lambda xs: jax.lax.map(lambda t: jax.vmap(one)(*t), xs))
    _, _, steady = time_calls(lambda: jax.block_until_ready(fn(xs)), 5, 10.0)
    per_iter = min(steady) / B
    cores = jax.local_device_count()
    row.timed, row.steady_s = B, per_iter * iters * B / cores
    row.socps_per_s = cores / (per_iter * iters)
    row.iters_median = iters
    row.note += (
        f"{per_iter * 1e6:.2f} µs per SOCP per iteration on one device, × {iters:g} "
        f"iterations, ÷ {cores} devices; an upper bound, not a solver; "
    )


def ihm_fn(chunk: int, q):
    """``solve_socp`` on concrete arrays: it jits, chunks and spreads over devices itself."""

    def batched(c, A, b, G, h):
        s = solve_socp(c=c, A_eq=A, b_eq=b, G=G, h=h, q=q, chunk=chunk)
        return s.objective, s.status, s.iterations

    return batched


def run_ihm(row: Row, P: RandomGrasp, args, ref):
    B = P.c.shape[0]
    data = tuple(jnp.asarray(getattr(P, k), row.dtype) for k in KEYS)
    fn = ihm_fn(None if args.chunk == 0 else args.chunk, P.q)
    out, first, steady = time_calls(
        lambda: jax.block_until_ready(fn(*data)), args.repeats, args.budget
    )
    row.timed, row.steady_s = B, median(steady)
    row.compile_s = max(first - row.steady_s, 0.0)
    row.socps_per_s = B / row.steady_s
    obj, st, its = (np.asarray(o) for o in out)
    row.solved_frac = float((st == SOCPStatus.SOLVED).mean())
    row.iters_median, row.iters_max = float(np.median(its)), int(its.max())
    used = len(out[0].sharding.device_set)  # the devices solve_socp really spread over
    if used > 1:
        row.note += f"batch spread over {used} devices; "
    return obj.astype(np.float64)


def _compare(row: Row, obj, ref):
    if ref is None:
        return
    k = min(len(obj), len(ref))
    d = np.abs(obj[:k] - ref[:k])
    d = np.where(np.isfinite(d), d, np.inf)
    row.n_compared = k
    row.max_abs_obj_diff = float(d.max())
    row.max_rel_err = float((d / (1 + np.abs(ref[:k]))).max())


def _guard(row: Row, fn):
    try:
        return fn()
    except ModuleNotFoundError as e:
        row.error = f"skipped: not installed ({e.name})"
    except Exception as e:  # a peer failing must not stop the benchmark
        row.error = f"failed: {type(e).__name__}: {str(e)[:200]}"
        log(traceback.format_exc(limit=4))
    return None


HEADER = [
    "batch",
    "solver",
    "dtype",
    "timed",
    "SOCPs/s",
    "× Clarabel direct",
    "compile s",
    "steady s",
    "solved",
    "max |Δobj|",
    "max rel err",
    "iters med/max",
    "note",
]


def render(doc) -> str:
    hw = doc["hardware"]
    ver = ", ".join(f"{k} {v}" for k, v in hw["versions"].items() if v)
    lines = [
        "# bench_socp: ihm_jax.opt.solve_socp vs Clarabel on random grasp SOCPs",
        "",
        f"- machine: `{hw['processor'] or hw['machine']}`, {hw['cpu_count']} CPUs "
        f"({hw['cpu_affinity']} usable), load avg at start {hw['load_average_at_start']}; "
        f"jax backend `{hw.get('jax_backend')}`, device `{hw.get('device_kind')}`",
        f"- versions: {ver}",
        "- problems: `random_grasp_socp(batch, seed)` (1–4 contacts padded to 4 slots: "
        "n = 13, p = 6, 4 × Q³ + 4 × Q⁴); loop rows extrapolate from a subset; differences "
        f"are against Clarabel direct on the first {doc['config']['subset']} problems",
        "- × Clarabel of the ceiling and `solve_socp` rows: "
        + (
            "against Clarabel's loop timed again just before and after that row (the mean "
            "of the two rates, both in the row's note)"
            if doc["config"].get("bracket", True)
            else "against the reference row"
        ),
        "",
    ]
    rows = []
    for r in doc["rows"]:
        if r["error"]:
            rows.append([str(r["batch"]), r["solver"], r["dtype"]] + ["–"] * 9 + [r["error"]])
            continue
        its = "–" if r["iters_median"] is None else f"{r['iters_median']:g}"
        its += f"/{r['iters_max']}" if r["iters_max"] is not None else ""
        rows.append(
            [
                str(r["batch"]),
                r["solver"],
                r["dtype"],
                str(r["timed"]),
                fmt_num(r["socps_per_s"], "rate"),
                fmt_num(r["ratio_vs_clarabel"], "ratio"),
                fmt_num(r["compile_s"], "s"),
                fmt_num(r["steady_s"], "s"),
                fmt_num(r["solved_frac"], "frac"),
                fmt_num(r["max_abs_obj_diff"], "err"),
                fmt_num(r["max_rel_err"], "err"),
                its,
                r["note"].strip().rstrip(";"),
            ]
        )
    lines.append(markdown_table(HEADER, rows))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.bench_socp", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--batch", type=float, nargs="+", default=[1000, 10000])
    ap.add_argument("--subset", type=int, default=2000, help="Clarabel direct loop size")
    ap.add_argument("--cvxpy-subset", type=int, default=200, help="cvxpy loop size")
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument(
        "--chunk", type=int, default=-1, help="solve_socp chunk (-1: its default, 0: one vmap)"
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=0,
        help="CPU backend: JAX devices (ihm_jax.use_cpu_cores) that solve_socp spreads its "
        "batch over (0: one per usable CPU; 1: JAX's default single device)",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results/bench_socp"))
    ap.add_argument(
        "--bracket",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="time Clarabel's loop again just before and after the ceiling and each "
        "solve_socp row and give that row's ratio against the mean of the two",
    )
    args = ap.parse_args(argv)
    use_cpu_cores(args.cpu_devices or None)
    hw = host_info(DISTS)
    doc: dict[str, Any] = {
        "benchmark": "bench_socp",
        "hardware": hw,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "rows": [],
    }
    hw.update(jax_info())

    def emit(row: Row):
        doc["rows"].append(dataclasses.asdict(row))
        write_atomic(args.out / "bench_socp.json", json.dumps(strict_json(doc), indent=2) + "\n")
        write_atomic(args.out / "bench_socp.md", render(doc))
        log(f"{row.batch} {row.solver} {row.dtype}: {row.socps_per_s} /s {row.error or ''}")

    for B in (int(b) for b in args.batch):
        P = random_grasp_socp(B, seed=args.seed)
        k = min(B, args.subset)
        ref, ref_rate, ref_iters = None, None, None
        row = Row(batch=B, solver="clarabel direct")
        obj = _guard(row, lambda row=row, k=k, P=P: run_loop(row, _clarabel_direct, P, k))
        if obj is not None:
            ref, ref_rate, ref_iters = obj, row.socps_per_s, row.iters_median
            row.ratio_vs_clarabel = 1.0
            row.note += "reference; "
        emit(row)
        row = Row(batch=B, solver="cvxpy + Clarabel")
        kc = min(B, args.cvxpy_subset)
        obj = _guard(row, lambda row=row, kc=kc, P=P: run_loop(row, _cvxpy_clarabel, P, kc))
        if obj is not None:
            _compare(row, obj, ref)
            row.ratio_vs_clarabel = row.socps_per_s / ref_rate if ref_rate else None
        emit(row)

        def bracketed(row: Row, run: Callable[[], Any], P=P, k=k, ref_rate=ref_rate):
            """``_guard(row, run)`` with Clarabel's loop timed again just before and after
            it (``--bracket``): the row's ratio is against the mean of the two rates."""
            if args.bracket and ref_rate:
                before = loop_rate(_clarabel_direct(P, k), k)
                out = _guard(row, run)
                after = loop_rate(_clarabel_direct(P, k), k)
                ref_rate = 0.5 * (before + after)
                row.reference_rates = [before, after]
                row.note += (
                    "× Clarabel against its loop timed just before and after this row "
                    f"({before:,.0f} and {after:,.0f}/s); "
                )
            else:
                out = _guard(row, run)
            if row.socps_per_s and ref_rate:
                row.ratio_vs_clarabel = row.socps_per_s / ref_rate
            return out

        if ref is not None:
            row = Row(batch=B, solver="IPM ceiling (factor + 2 solves)")
            bracketed(row, lambda row=row, P=P, it=ref_iters: run_ceiling(row, P, it))
            emit(row)
        for dt in args.dtypes:
            row = Row(batch=B, solver="ihm_jax solve_socp", dtype=dt)
            obj = bracketed(row, lambda row=row, P=P: run_ihm(row, P, args, None))
            if obj is not None:
                _compare(row, obj, ref)
            emit(row)
    sys.stdout.write(render(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
