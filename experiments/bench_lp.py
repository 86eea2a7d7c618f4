"""Benchmark: ``ihm_jax.opt.solve_lp`` against LP peers on the same random mechanism LPs.

Rows, per batch size, all on the same problems (``random_feasible_lp``, planted optimum):

* ihm_jax ``solve_lp`` (jit + batch) per ``kkt`` option, float64 and float32, with its
  exact line path (the default: these LPs have one free direction, n − p = 1) and with
  the interior-point method alone (``exact_line=False``, "IPM only"), with the data on
  the default device or already split over the devices (``--placement``);
* HiGHS through ``highspy`` and through ``scipy.optimize.linprog``, Python loops over a
  subset (rate extrapolated);
* jaxopt ``BoxOSQP``, ``qpax.solve_qp`` and MPAX ``r2HPDHG``/``raPDHG``, vmapped.

Objectives are compared with highspy's (scipy's HiGHS where highspy is missing) on the
first ``--subset`` LPs of each batch. Peers that are missing or fail get a row saying why.

Each JAX row runs in a child process (``--isolate``): with jaxlib 0.10 on a small CPU host,
batched LAPACK calls (getrf, gesdd, trsm) can deadlock XLA's thread pool, so an idle child
is killed, rerun, and finally run pinned to one CPU; the row says so. ihm_jax's CPU
programs call no LAPACK (``kkt="lu"`` included); the peers that factorise with it do.

    python -m experiments.bench_lp --batch 1000 10000 [--out results/bench_lp]
    python -m experiments.bench_lp --quick
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import json
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ihm_jax import split_batch, use_cpu_cores  # noqa: E402
from ihm_jax.opt import LPStatus, solve_lp  # noqa: E402
from ihm_jax.opt.problems import RandomLP, random_feasible_lp  # noqa: E402

from ._bench_common import (  # noqa: E402
    fmt_num,
    host_info,
    jax_info,
    log,
    loop_rate,
    markdown_table,
    median,
    quiet_stdout,
    run_watched,
    strict_json,
    time_calls,
    write_atomic,
)

DISTS = ("ihm-jax", "jax", "jaxlib", "numpy", "scipy", "highspy", "jaxopt", "qpax", "mpax")
PEERS = ("highspy", "scipy", "ihm_jax", "jaxopt", "qpax", "mpax-r2HPDHG", "mpax-raPDHG")


@dataclasses.dataclass
class Row:
    """One solver at one batch size (JSON-serialisable)."""

    batch: int
    solver: str
    dtype: str = "float64"
    family: str = "jax"  # "jax": jit + batch on device; "loop": Python loop over a subset
    timed_lps: int = 0
    lps_per_s: float | None = None
    ratio_vs_ref: float | None = None
    compile_s: float | None = None
    first_call_s: float | None = None
    steady_s: float | None = None
    steady_all_s: list[float] = dataclasses.field(default_factory=list)
    solved_frac: float | None = None
    solved_nonfinite: int | None = None  # flagged solved but objective not finite
    status_counts: dict[str, int] = dataclasses.field(default_factory=dict)
    n_compared: int = 0
    max_rel_err_solved: float | None = None
    max_rel_err_all: float | None = None
    median_rel_err: float | None = None
    max_rel_err_vs_planted: float | None = None
    iters_median: float | None = None
    iters_max: int | None = None
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    note: str = ""
    error: str | None = None


def rel_err(f: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """|f − ref| / (1 + |ref|), inf where f is not finite."""
    f = np.asarray(f, np.float64)
    e = np.abs(f - ref) / (1.0 + np.abs(ref))
    return np.where(np.isfinite(f), e, np.inf)


def _fill_accuracy(row: Row, obj, code, iters, solved_codes, names, ref, planted) -> None:
    """Solved fraction, status histogram and errors against the reference on the subset."""
    obj = np.asarray(obj, np.float64)
    code = np.asarray(code).astype(np.int64)
    solved = np.isin(code, list(solved_codes))
    row.solved_frac = float(solved.mean())
    row.solved_nonfinite = int((solved & ~np.isfinite(obj)).sum())
    vals, counts = np.unique(code, return_counts=True)
    row.status_counts = {names.get(int(v), str(int(v))): int(c) for v, c in zip(vals, counts)}
    k = min(len(obj), len(ref))
    e = rel_err(obj[:k], ref[:k])
    row.n_compared = k
    row.max_rel_err_all = float(e.max())
    row.median_rel_err = float(np.median(e))
    row.max_rel_err_solved = float(e[solved[:k]].max()) if solved[:k].any() else None
    row.max_rel_err_vs_planted = float(rel_err(obj[:k], planted[:k]).max())
    it = np.asarray(iters)
    row.iters_median = float(np.median(it))
    row.iters_max = int(it.max())
    if row.solved_nonfinite:
        row.note += f"{row.solved_nonfinite} flagged solved with non-finite objective; "


# ----------------------------------------------------------------------------
# Loop peers (HiGHS): a Python loop over the first k LPs, rate extrapolated.


def _highspy_loop(P: RandomLP, k: int):
    """highspy, one reused ``Highs`` object, ``passModel(HighsLp)`` per LP."""
    import highspy

    with quiet_stdout():  # the banner is printed on first construction
        hs = highspy.Highs()
    hs.setOptionValue("output_flag", False)
    _, p, n = P.A_eq.shape
    m = P.G.shape[1]
    inf = highspy.kHighsInf
    # Column-wise dense [A; G], prepared for the whole subset outside the timed loop.
    vals = np.ascontiguousarray(
        np.concatenate([P.A_eq[:k], P.G[:k]], axis=1).transpose(0, 2, 1).reshape(k, -1)
    )
    start = np.arange(n + 1, dtype=np.int32) * (p + m)
    index = np.tile(np.arange(p + m, dtype=np.int32), n)
    rlo = np.concatenate([P.b_eq[:k], np.full((k, m), -inf)], axis=1)
    rup = np.concatenate([P.b_eq[:k], P.h[:k]], axis=1)
    c, lb, ub = P.c[:k], np.maximum(P.lb[:k], -inf), np.minimum(P.ub[:k], inf)
    optimal = highspy.HighsModelStatus.kOptimal

    def solve(i):
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = n, p + m
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = c[i], lb[i], ub[i]
        lp.row_lower_, lp.row_upper_ = rlo[i], rup[i]
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = start, index, vals[i]
        hs.passModel(lp)
        hs.run()
        info = hs.getInfo()
        ok = hs.getModelStatus() == optimal
        obj = info.objective_function_value if ok else np.nan
        return obj, int(ok), info.simplex_iteration_count

    return solve


def _scipy_loop(P: RandomLP, k: int):
    """``scipy.optimize.linprog(method="highs")`` per LP."""
    from scipy.optimize import linprog

    bounds = np.stack([P.lb[:k], P.ub[:k]], axis=-1)

    def solve(i):
        r = linprog(
            P.c[i],
            A_ub=P.G[i],
            b_ub=P.h[i],
            A_eq=P.A_eq[i],
            b_eq=P.b_eq[i],
            bounds=bounds[i],
            method="highs",
        )
        ok = r.status == 0
        return (r.fun if ok else np.nan), int(ok), int(r.nit)

    return solve


def run_loop_peer(row: Row, make: Callable, P: RandomLP, k: int, warmup: int):
    """Time ``make(P, k)`` over the first k LPs; returns (objectives, codes, iterations)."""
    solve = make(P, k)
    for i in range(min(warmup, k)):
        solve(i)
    obj, code, iters = np.empty(k), np.empty(k, np.int64), np.empty(k, np.int64)
    t0 = time.perf_counter()
    for i in range(k):
        obj[i], code[i], iters[i] = solve(i)
    dt = time.perf_counter() - t0
    row.family, row.timed_lps = "loop", k
    row.steady_s, row.steady_all_s = dt, [dt]
    row.lps_per_s = k / dt
    row.note += (
        f"loop over {k} of {row.batch} LPs, rate extrapolated; "
        if k < row.batch
        else f"loop over all {k} LPs; "
    )
    row.solved_frac = float(code.mean())
    return obj, code, iters


# ----------------------------------------------------------------------------
# JAX solvers: each provides a batched function (c, A, b, G, h, lb, ub) -> (obj, code, iters).


def chunked(batched: Callable, B: int, chunk: int) -> Callable:
    """jit of ``batched``; above ``chunk`` LPs, ``lax.map`` over padded chunks of it."""
    if chunk <= 0 or B <= chunk:
        return jax.jit(batched)
    nc = -(-B // chunk)
    pad = nc * chunk - B

    def run(*xs):
        if pad:
            xs = tuple(jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) for x in xs)
        xs = tuple(x.reshape((nc, chunk, *x.shape[1:])) for x in xs)
        out = jax.lax.map(lambda t: batched(*t), xs)
        return jax.tree.map(lambda o: o.reshape((nc * chunk, *o.shape[2:]))[:B], out)

    return jax.jit(run)


def ihm_solver(kkt: str, opts: dict):
    def batched(c, A, b, G, h, lb, ub):
        s = solve_lp(c=c, A_eq=A, b_eq=b, G=G, h=h, lb=lb, ub=ub, kkt=kkt, **opts)
        return s.objective, s.status, s.iterations

    # Called on concrete arrays: solve_lp jits, chunks and spreads over the devices itself.
    batched.eager = True

    names = {int(s): s.name for s in LPStatus}
    return batched, {int(LPStatus.SOLVED)}, names, {"kkt": kkt, **opts}


def osqp_solver(args):
    from jaxopt import BoxOSQP

    settings = {
        "tol": args.osqp_tol,
        "maxiter": args.osqp_maxiter,
        "eq_qp_solve": args.osqp_eq_solve,
        "check_primal_dual_infeasability": False,
    }
    solver = BoxOSQP(jit=True, **settings)

    def one(c, A, b, G, h, lb, ub):
        n = c.shape[0]
        C = jnp.concatenate([A, G, jnp.eye(n, dtype=c.dtype)])
        lo = jnp.concatenate([b, jnp.full_like(h, -jnp.inf), lb])
        up = jnp.concatenate([b, h, ub])
        sol, st = solver.run(
            params_obj=(jnp.zeros((n, n), c.dtype), c), params_eq=C, params_ineq=(lo, up)
        )
        return c @ sol.primal[0], st.status, st.iter_num

    names = {0: "UNSOLVED", 1: "SOLVED", 2: "DUAL_INFEASIBLE", 3: "PRIMAL_INFEASIBLE"}
    return jax.vmap(one), {BoxOSQP.SOLVED}, names, {**settings, "Q": "0", "form": "l≤Cx≤u"}


def qpax_solver(args):
    import qpax

    ls = qpax.LinearSolver.QR
    settings = {
        "solver_tol": args.qpax_tol,
        "max_iter": args.qpax_max_iter,
        "linear_solver": "QR",
        "Q": "0",
    }

    def one(c, A, b, G, h, lb, ub):
        n = c.shape[0]
        eye = jnp.eye(n, dtype=c.dtype)
        GG = jnp.concatenate([G, -eye, eye])
        hh = jnp.concatenate([h, -lb, ub])  # inf rows are masked by qpax
        x, _, _, _, conv, it = qpax.solve_qp(
            jnp.zeros((n, n), c.dtype),
            c,
            A,
            b,
            GG,
            hh,
            solver_tol=args.qpax_tol,
            max_iter=args.qpax_max_iter,
            linear_solver=ls,
        )
        return c @ x, conv, it

    return jax.vmap(one), {1}, {0: "not_converged", 1: "converged"}, settings


def mpax_solver(args, variant: str):
    import mpax
    from mpax.utils import TerminationStatus

    cls = getattr(mpax, variant)
    settings = {
        "eps_abs": args.pdhg_eps,
        "eps_rel": args.pdhg_eps,
        "iteration_limit": args.pdhg_max_iter,
    }
    solver = cls(verbose=False, **settings)

    def one(c, A, b, G, h, lb, ub):
        lp = mpax.create_lp(c, A, b, -G, -h, lb, ub, use_sparse_matrix=False)  # G x ≥ h form
        r = solver.optimize(lp)
        return c @ r.primal_solution, r.termination_status, r.iteration_count

    names = {int(s): s.name for s in TerminationStatus}
    return (jax.vmap(one), {int(TerminationStatus.OPTIMAL)}, names, {**settings, "dense": True})


def run_jax_peer(row: Row, spec, data: tuple, args, ref, planted) -> None:
    batched, solved_codes, names, settings = spec
    B = data[0].shape[0]
    row.settings.update(settings)
    row.timed_lps = B
    eager = getattr(batched, "eager", False)
    if eager:
        fn = batched
    else:
        fn = chunked(batched, B, args.chunk)
        if 0 < args.chunk < B:
            row.settings["chunk"] = args.chunk

    def call():
        return jax.block_until_ready(fn(*data))

    out, first, steady = time_calls(call, args.repeats, args.budget)
    row.first_call_s, row.steady_all_s = first, steady
    row.steady_s = median(steady)
    row.compile_s = max(first - row.steady_s, 0.0)
    if first < row.steady_s:
        row.note += "compile time below the timing noise; "
    row.lps_per_s = B / row.steady_s
    if eager:
        used = len(out[0].sharding.device_set)  # the devices solve_lp really spread over
        row.settings["devices"] = used
        if used > 1:
            row.note += f"batch spread over {used} devices; "
    obj, code, iters = (np.asarray(o) for o in out)
    _fill_accuracy(row, obj, code, iters, solved_codes, names, ref, planted)


# ----------------------------------------------------------------------------
# Driver

ARRAYS = ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")
JAX_PEERS = {
    "jaxopt": "jaxopt BoxOSQP",
    "qpax": "qpax",
    "mpax-r2HPDHG": "mpax r2HPDHG",
    "mpax-raPDHG": "mpax raPDHG",
}


def _guard(row: Row, fn: Callable[[], Any]) -> Any:
    """Run fn; on failure record the reason in the row instead of raising."""
    try:
        return fn()
    except ModuleNotFoundError as e:
        row.error = f"skipped: not installed ({e.name})"
    except ImportError as e:
        row.error = f"skipped: import failed ({e})"
    except Exception as e:  # a peer failing must not stop the benchmark
        msg = str(e).splitlines()[0][:200] if str(e) else ""
        row.error = f"failed: {type(e).__name__}: {msg}"
        log(traceback.format_exc(limit=4))
    return None


def jax_specs(args) -> list[dict[str, str]]:
    """The JAX rows of one batch, in table order."""
    specs = []
    if "ihm_jax" in args.peers:
        specs += [
            {"key": "ihm_jax", "dtype": d, "kkt": k, "line": ln, "placement": pl}
            for d in args.dtypes
            for k in args.kkt
            for ln in args.exact_line
            for pl in args.placement
        ]
    specs += [{"key": k, "dtype": "float64"} for k in JAX_PEERS if k in args.peers]
    return specs


def _label(spec: dict[str, str]) -> str:
    if spec["key"] != "ihm_jax":
        return JAX_PEERS[spec["key"]]
    line = "" if spec.get("line", "on") == "on" else ", IPM only"
    split = ", data split" if spec.get("placement") == "split" else ""
    return f"ihm_jax ({spec['kkt']}{line}{split})"


def run_jax_spec(spec: dict[str, str], P: RandomLP, args, ref: np.ndarray, cache: dict) -> Row:
    """One JAX row in this process; ``cache`` keeps device copies of the data."""
    B = P.c.shape[0]
    row = Row(batch=B, solver=_label(spec), dtype=spec["dtype"])
    n_lp = B
    if spec["key"] != "ihm_jax" and args.peer_max_batch > 0:
        n_lp = min(B, args.peer_max_batch)
        if n_lp < B:
            row.note += f"timed on the first {n_lp} of {B} LPs (--peer-max-batch); "
    log(f"batch {B}: {row.solver} {row.dtype} on {n_lp} LPs")

    def go():
        if spec["key"] == "ihm_jax":
            opts = {
                k: v
                for k, v in (
                    ("max_iter", args.max_iter),
                    ("refine", args.refine),
                    ("ruiz_iters", args.ruiz_iters),
                )
                if v is not None
            }
            opts["exact_line"] = spec.get("line", "on") == "on"
            solver = ihm_solver(spec["kkt"], opts)
        elif spec["key"] == "jaxopt":
            solver = osqp_solver(args)
        elif spec["key"] == "qpax":
            solver = qpax_solver(args)
        else:
            solver = mpax_solver(args, spec["key"].split("-", 1)[1])
        split = spec.get("placement") == "split"
        key = (spec["dtype"], n_lp, split)
        if key not in cache:
            cache.clear()  # one copy on the devices at a time
            data = tuple(jnp.asarray(getattr(P, a)[:n_lp], spec["dtype"]) for a in ARRAYS)
            cache[key] = split_over_devices(data, row) if split else data
        run_jax_peer(row, solver, cache[key], args, ref, P.objective)

    _guard(row, go)
    return row


def split_over_devices(data: tuple, row: Row) -> tuple:
    """The batch split over all local devices, one block each, where it divides evenly."""
    k, B = jax.local_device_count(), data[0].shape[0]
    if k == 1 or B % k:
        row.note += "data not split (one device, or the batch does not divide); "
        return data
    row.note += f"data split over {k} devices before the timing; "
    return jax.block_until_ready(split_batch(data))


def pin_cpus(n: int) -> int | None:
    """Restrict this process to its first n CPUs (before the JAX backend starts)."""
    if n <= 0 or not hasattr(os, "sched_setaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))[:n]
    os.sched_setaffinity(0, cpus)
    return len(cpus)


def run_jax_isolated(spec: dict[str, str], B: int, args, workdir: Path, state: dict) -> Row:
    """One JAX row in a child process; a hung child is killed and rerun (``--stall``).

    After ``--retries`` hung reruns, ``--hang-fallback`` tries once more pinned to 1 CPU:
    a one-thread XLA pool cannot deadlock.
    """
    job = workdir / "job.json"
    hello, out = workdir / "hello.json", workdir / "row.json"
    cfg = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    cmd = [sys.executable, "-m", "experiments.bench_lp", "--child", str(job)]
    hangs: list[str] = []

    def on_cpu() -> bool:
        if "jax" not in state and hello.exists():
            with contextlib.suppress(ValueError, OSError):
                state["jax"] = json.loads(hello.read_text())
        return state.get("jax", {}).get("jax_backend") == "cpu"

    pins = [args.cpu_affinity] * (args.retries + 1)
    if args.hang_fallback and args.cpu_affinity != 1:
        pins.append(1)
    row = None
    for pin in pins:
        if hangs and pin == 1 and on_cpu() is False:
            break  # the fallback is for the CPU backend only
        job.write_text(
            json.dumps(
                {
                    "args": cfg,
                    "spec": spec,
                    "dir": str(workdir),
                    "hello": str(hello),
                    "out": str(out),
                    "pin": pin,
                }
            )
        )
        out.unlink(missing_ok=True)
        outcome, rc = run_watched(
            cmd, timeout_s=args.row_timeout, stall_s=args.stall, watch_stall=on_cpu
        )
        if outcome == "ok" and out.exists():
            row = Row(**json.loads(out.read_text()))
            break
        if outcome in ("stalled", "timeout"):
            hangs.append(outcome)
            log(f"  {_label(spec)} {spec['dtype']}: child {outcome}, killed")
            continue
        row = Row(
            batch=B,
            solver=_label(spec),
            dtype=spec["dtype"],
            error=f"failed: child process exited with {rc} (traceback on stderr)",
        )
        break
    if row is None:
        row = Row(
            batch=B,
            solver=_label(spec),
            dtype=spec["dtype"],
            error=f"hung: {len(hangs)} attempts {'/'.join(hangs)} (idle > {args.stall} s "
            f"or over {args.row_timeout} s)",
        )
    elif hangs and not row.error:
        pinned = row.settings.get("cpu_affinity")
        row.note += f"{len(hangs)} attempt(s) hung ({'/'.join(hangs)}), killed; this run " + (
            f"pinned to {pinned} CPU; " if pinned else "rerun; "
        )
    row.settings["hung_attempts"] = len(hangs)
    return row


def child_main(job_path: str) -> int:
    """Entry of a child process: run one JAX row on the problems saved by the parent."""
    job = json.loads(Path(job_path).read_text())
    args = argparse.Namespace(**job["args"])
    pinned = pin_cpus(job["pin"])
    use_cpu_cores(args.cpu_devices or None)
    write_atomic(Path(job["hello"]), json.dumps(jax_info()))
    d = Path(job["dir"])
    arrays = {a: np.load(d / f"{a}.npy", mmap_mode="r") for a in (*ARRAYS, "objective")}
    P = RandomLP(**arrays, x_star=None)
    row = run_jax_spec(job["spec"], P, args, np.load(d / "ref.npy"), {})
    if pinned:
        row.settings["cpu_affinity"] = pinned
    write_atomic(Path(job["out"]), json.dumps(dataclasses.asdict(row)))
    return 0


def run_batch(B: int, args, emit: Callable[[Row], None], state: dict) -> None:
    t0 = time.perf_counter()
    P = random_feasible_lp(B, n=args.n, p=args.p, m=args.m, seed=args.seed)
    log(f"batch {B}: generated in {time.perf_counter() - t0:.1f} s")
    k = min(B, args.subset)
    planted = P.objective

    # Reference: highspy, else scipy's HiGHS, else the planted optimum.
    ref, ref_name, ref_rate, ref_make = None, "planted", None, None
    loop_rows = []
    for name, make in (("highspy", _highspy_loop), ("scipy-highs", _scipy_loop)):
        if name.split("-")[0] not in args.peers and ref is not None:
            continue
        row = Row(batch=B, solver=name)
        log(f"batch {B}: {name} loop over {k} LPs")
        res = _guard(row, lambda make=make, row=row: run_loop_peer(row, make, P, k, args.warmup))
        if res is not None and ref is None:
            ref, ref_name, ref_rate, ref_make = res[0], name, row.lps_per_s, make
            row.note += "reference; "
        loop_rows.append((row, res))
    if ref is None:
        ref = planted[:k]
        log("no HiGHS available: errors are against the planted optimum")
    for row, res in loop_rows:
        if res is not None:
            obj, code, iters = res
            _fill_accuracy(
                row, obj, code, iters, {1}, {0: "not_optimal", 1: "optimal"}, ref, planted
            )
            if row.solver == ref_name:
                row.note += f"max err vs planted optimum {row.max_rel_err_vs_planted:.1e}; "
        row.settings["reference"] = ref_name
        _finish(row, ref_rate)
        emit(row)
    state["reference"] = ref_name

    def bracketed(run_row: Callable[[], Row]) -> None:
        """``run_row()``, with the reference loop timed again just before and after it
        (``--bracket``): the row's ratio is against the mean of those two rates, so a
        machine whose speed drifts during the run moves both sides of the ratio."""
        if not (args.bracket and ref_make is not None):
            row = run_row()
            _finish(row, ref_rate)
            emit(row)
            return
        before = loop_rate(ref_make(P, k), k, args.warmup)
        row = run_row()
        after = loop_rate(ref_make(P, k), k, args.warmup)
        row.settings["reference_rates"] = [before, after]
        row.note += (
            f"× {ref_name} against its loop timed just before and after this row "
            f"({before:,.0f} and {after:,.0f} LPs/s); "
        )
        _finish(row, 0.5 * (before + after))
        emit(row)

    specs = jax_specs(args)
    if not args.isolate:
        cache: dict = {}
        for spec in specs:
            bracketed(lambda spec=spec: run_jax_spec(spec, P, args, ref, cache))
        return
    with tempfile.TemporaryDirectory(prefix="bench_lp.") as tmp:
        workdir = Path(tmp)
        for a in (*ARRAYS, "objective"):
            np.save(workdir / f"{a}.npy", getattr(P, a))
        np.save(workdir / "ref.npy", ref)
        for spec in specs:
            bracketed(lambda spec=spec: run_jax_isolated(spec, B, args, workdir, state))


def _finish(row: Row, ref_rate: float | None) -> None:
    if row.lps_per_s is not None and ref_rate:
        row.ratio_vs_ref = row.lps_per_s / ref_rate
    if row.error:
        log(f"  {row.solver}: {row.error}")
    elif row.lps_per_s is not None:
        comp = f", compile {row.compile_s:.1f} s" if row.compile_s is not None else ""
        log(
            f"  {row.solver} {row.dtype}: {row.lps_per_s:,.0f} LPs/s{comp}, "
            f"solved {row.solved_frac:.3f}, max err {row.max_rel_err_all:.1e}"
        )


HEADER = [
    "batch",
    "solver",
    "dtype",
    "timed LPs",
    "LPs/s",
    "× {ref}",
    "compile s",
    "steady s",
    "solved",
    "max err (solved)",
    "max err (all)",
    "iters med/max",
    "note",
]


def render_markdown(doc: dict) -> str:
    hw, cfg = doc["hardware"], doc["config"]
    ver = ", ".join(f"{k} {v}" for k, v in hw["versions"].items() if v) or "–"
    missing = ", ".join(k for k, v in hw["versions"].items() if not v) or "none"
    ref = doc.get("reference", "highspy")
    lines = [
        "# bench_lp: ihm_jax.opt.solve_lp vs LP peers",
        "",
        f"- machine: `{hw['processor'] or hw['machine']}`, {hw['cpu_count']} CPUs "
        f"({hw['cpu_affinity']} usable), load avg at start {hw['load_average_at_start']}; "
        f"jax backend `{hw['jax_backend']}`, device `{hw['device_kind']}` "
        f"×{hw['device_count']}",
        f"- versions: {ver}; not installed: {missing}; commit {hw['git_commit']}",
        f"- problems: `random_feasible_lp(batch, n={cfg['n']}, p={cfg['p']}, m={cfg['m']}, "
        f"seed={cfg['seed']})` (planted optimum); one problem set per batch size, shared by "
        f"all rows",
        f"- reference objective: {ref} on the first min(batch, {cfg['subset']}) LPs; "
        "error = max |f − f_ref| / (1 + |f_ref|) over those LPs (inf where f is not finite); "
        "'solved' = the solver's own flag over the timed LPs",
        "- loop rows (HiGHS) solve the subset one by one in Python and extrapolate LPs/s; "
        "JAX rows time the whole batch with data already on the device (peers capped at "
        f"--peer-max-batch {cfg['peer_max_batch']}), steady s = median of up to "
        f"{cfg['repeats']} calls, compile s = first call − steady"
        + ("; each JAX row runs in a fresh child process" if cfg.get("isolate") else "")
        + (f"; JAX rows pinned to {cfg['cpu_affinity']} CPU(s)" if cfg.get("cpu_affinity") else ""),
        "- × ref of a JAX row: "
        + (
            "against the reference loop timed again just before and after that row "
            "(the mean of the two rates, both in the row's note)"
            if cfg.get("bracket", True)
            else "against the reference row"
        ),
        "",
    ]
    table = []
    for r in doc["rows"]:
        if r["error"]:
            table.append(
                [
                    str(r["batch"]),
                    r["solver"],
                    r["dtype"],
                    "–",
                    "–",
                    "–",
                    "–",
                    "–",
                    "–",
                    "–",
                    "–",
                    "–",
                    (r["note"] + r["error"]).replace("|", "/"),
                ]
            )
            continue
        its = f"{r['iters_median']:g}/{r['iters_max']}" if r["iters_median"] is not None else "–"
        table.append(
            [
                str(r["batch"]),
                r["solver"],
                r["dtype"],
                str(r["timed_lps"]),
                fmt_num(r["lps_per_s"], "rate"),
                fmt_num(r["ratio_vs_ref"], "ratio"),
                fmt_num(r["compile_s"], "s"),
                fmt_num(r["steady_s"], "s"),
                fmt_num(r["solved_frac"], "frac"),
                fmt_num(r["max_rel_err_solved"], "err"),
                fmt_num(r["max_rel_err_all"], "err"),
                its,
                r["note"].strip().rstrip(";").replace("|", "/"),
            ]
        )
    header = [h.format(ref=ref) for h in HEADER]
    lines.append(markdown_table(header, table))
    if not doc["complete"]:
        lines += ["", "_partial: the run has not finished_"]
    return "\n".join(lines) + "\n"


def parse_args(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m experiments.bench_lp",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--batch", type=float, nargs="+", default=[1000, 10000], help="batch sizes (1e6 accepted)"
    )
    ap.add_argument(
        "--subset",
        type=int,
        default=2000,
        help="LPs solved by the loop peers and compared against the reference",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="smoke test: batch 256, subset 100, BoxOSQP maxiter ≤ 1000, "
        "no raPDHG, in-process on 1 CPU",
    )
    ap.add_argument("--out", type=Path, default=Path("results/bench_lp"))
    ap.add_argument(
        "--bracket",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="time the reference loop again just before and after each JAX row and "
        "give that row's ratio against the mean of the two",
    )
    ap.add_argument(
        "--peers",
        nargs="+",
        default=list(PEERS),
        choices=PEERS,
        help="rows to run (a HiGHS reference always runs)",
    )
    ap.add_argument(
        "--dtypes",
        nargs="+",
        default=["float64", "float32"],
        choices=["float64", "float32"],
        help="dtypes of the ihm_jax rows",
    )
    ap.add_argument("--kkt", nargs="+", default=["nullspace", "lu"], help="solve_lp kkt options")
    ap.add_argument(
        "--exact-line",
        nargs="+",
        default=["on", "off"],
        choices=["on", "off"],
        help="solve_lp exact_line settings (off: the interior-point method alone)",
    )
    ap.add_argument(
        "--placement",
        nargs="+",
        default=["device"],
        choices=["device", "split"],
        help="where an ihm_jax row's data lie before the timing: on the default device, "
        "from where solve_lp pads and spreads them over the devices (device), or already "
        "split over all local devices, one block each (split: solve_lp runs them as they "
        "lie; the same as device where one device is used or the batch does not divide)",
    )
    ap.add_argument(
        "--chunk",
        type=int,
        default=100_000,
        help="JAX peers: batches above this run as lax.map over chunks (0: never); "
        "solve_lp chunks and spreads its batch itself",
    )
    ap.add_argument(
        "--peer-max-batch",
        type=int,
        default=10_000,
        help="JAX peers (not ihm_jax) solve at most this many LPs (0: all)",
    )
    ap.add_argument("--repeats", type=int, default=3, help="steady-state calls per JAX row")
    ap.add_argument(
        "--budget",
        type=float,
        default=20.0,
        help="stop the repeats of a row once they took this many seconds",
    )
    ap.add_argument("--warmup", type=int, default=10, help="untimed LPs before a loop")
    ap.add_argument(
        "--isolate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run each JAX row in a child process, killed and rerun if it hangs "
        "(jaxlib 0.10 CPU LAPACK kernels can deadlock the XLA thread pool)",
    )
    ap.add_argument(
        "--stall",
        type=float,
        default=60.0,
        help="CPU backend, isolated: a child idle (<1%% CPU) this long is hung (0: off)",
    )
    ap.add_argument("--retries", type=int, default=1, help="reruns of a hung child")
    ap.add_argument(
        "--hang-fallback",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="CPU: after the reruns hang too, one last run pinned to 1 CPU",
    )
    ap.add_argument(
        "--cpu-affinity", type=int, default=0, help="pin the JAX rows to this many CPUs (0: all)"
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=0,
        help="CPU backend: JAX devices (ihm_jax.use_cpu_cores) that solve_lp spreads its "
        "batch over (0: one per CPU the row may use; 1: JAX's default single device)",
    )
    ap.add_argument(
        "--row-timeout",
        type=float,
        default=1800.0,
        help="wall-clock limit of one JAX row (isolated: the child is killed; "
        "in-process: abort with a traceback, partial outputs kept; 0: off)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--p", type=int, default=9)
    ap.add_argument("--m", type=int, default=10)
    g = ap.add_argument_group("solver settings")
    g.add_argument("--max-iter", type=int, default=None, help="solve_lp max_iter")
    g.add_argument("--refine", type=int, default=None, help="solve_lp refine")
    g.add_argument("--ruiz-iters", type=int, default=None, help="solve_lp ruiz_iters")
    g.add_argument("--osqp-tol", type=float, default=1e-5)
    g.add_argument("--osqp-maxiter", type=int, default=4000)
    g.add_argument("--osqp-eq-solve", default="cg", choices=["cg", "cg+jacobi", "lu"])
    g.add_argument(
        "--qpax-tol",
        type=float,
        default=1e-6,
        help="absolute KKT tolerance (≳1e-7: qpax floors s, z at √eps)",
    )
    g.add_argument("--qpax-max-iter", type=int, default=50)
    g.add_argument("--pdhg-eps", type=float, default=1e-6, help="MPAX eps_abs = eps_rel")
    g.add_argument("--pdhg-max-iter", type=int, default=20_000)
    args = ap.parse_args(argv)
    if args.quick:  # < 60 s on 2 CPU cores; ihm_jax compiles dominate
        args.batch, args.subset = [256], 100
        # One CPU cannot deadlock (see --isolate) and needs no child processes.
        args.cpu_affinity, args.isolate = args.cpu_affinity or 1, False
        args.osqp_maxiter = min(args.osqp_maxiter, 1000)
        args.peers = [p for p in args.peers if p != "mpax-raPDHG"]
    args.batch = [int(b) for b in args.batch]
    if any(b < 1 for b in args.batch):
        ap.error("batch sizes must be ≥ 1")
    return args


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--child"]:
        return child_main(argv[1])
    args = parse_args(argv)
    t_start = time.perf_counter()
    hw = host_info(DISTS)
    if not hw["versions"]["ihm-jax"]:  # run from a source checkout
        import ihm_jax

        hw["versions"]["ihm-jax"] = f"{ihm_jax.__version__} (source)"
    hw.update(jax_backend=None, device_kind=None, device_count=None, x64=True)
    state: dict[str, Any] = {}
    if not args.isolate:
        pin_cpus(args.cpu_affinity)
        use_cpu_cores(args.cpu_devices or None)
        state["jax"] = jax_info()
    doc: dict[str, Any] = {
        "benchmark": "bench_lp",
        "hardware": hw,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "reference": "highspy"
        if hw["versions"]["highspy"]
        else ("scipy-highs" if hw["versions"]["scipy"] else "planted"),
        "rows": [],
        "complete": False,
    }
    log(
        f"jax {hw['versions']['jax']}, {hw['cpu_count']} CPUs; batches {args.batch}; "
        f"JAX rows {'in child processes' if args.isolate else 'in this process'}; "
        f"writing {args.out}"
    )
    out_json, out_md = args.out / "bench_lp.json", args.out / "bench_lp.md"

    def save() -> None:
        doc["elapsed_s"] = time.perf_counter() - t_start
        hw.update(state.get("jax", {}))
        doc["reference"] = state.get("reference", doc["reference"])
        write_atomic(out_json, json.dumps(strict_json(doc), indent=2) + "\n")
        write_atomic(out_md, render_markdown(doc))

    def emit(row: Row) -> None:
        doc["rows"].append(dataclasses.asdict(row))
        save()
        if watchdog:
            faulthandler.dump_traceback_later(args.row_timeout, exit=True)

    watchdog = args.row_timeout > 0 and not args.isolate  # children have their own limit
    if watchdog:
        faulthandler.dump_traceback_later(args.row_timeout, exit=True)
    try:
        for B in args.batch:
            run_batch(B, args, emit, state)
    finally:
        faulthandler.cancel_dump_traceback_later()
    if "jax" not in state:
        state["jax"] = jax_info()
    doc["complete"] = True
    save()
    sys.stdout.write(render_markdown(doc))
    log(f"done in {time.perf_counter() - t_start:.0f} s: {out_json}, {out_md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
