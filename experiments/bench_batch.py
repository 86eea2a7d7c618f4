"""Benchmark: a sweep of sliding variants end to end (expansion, planning, Zarr writes).

Peers side by side in one run, on the same variants:

- ``ihm-jax batch`` (:func:`ihm_jax.sweep.run_sweep`): values generated on the device
  from the variant index, planned in micro-batches, written chunk by chunk to Zarr,
  then the report (two streaming passes over the store).
- the script a user would write today: one validated ``Config`` per variant (Python
  objects; ``parse_config`` with the fields substituted), its arrays stacked, planned
  with ``plan_batch`` in chunks of the same size, metrics reduced on the host. Run on
  the first ``--peer`` variants, rate extrapolated; its results are checked against the
  store (status equal, metrics to rounding).

Reports variants/s (end to end and planning loop), step-LPs/s, peak host memory (max
RSS) and, on an accelerator, peak device memory; writes JSON and Markdown.

    python -m experiments.bench_batch --variants 1000000 [--devices N] [--out DIR]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", "--float32" not in sys.argv)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._bench_common import fmt_num, host_info, jax_info, log, markdown_table  # noqa: E402
from ihm_jax.config import parse_config  # noqa: E402
from ihm_jax.design.metrics import metrics_of_plan  # noqa: E402
from ihm_jax.io import write_bytes, write_json  # noqa: E402
from ihm_jax.planner import StepStatus, plan_batch  # noqa: E402
from ihm_jax.sweep import RunOptions, parse_spec, run_sweep  # noqa: E402
from ihm_jax.sweep.expand import sweep_options  # noqa: E402
from ihm_jax.sweep.report import write_report  # noqa: E402
from ihm_jax.sweep.spec import assign_field  # noqa: E402


def _spec(n: int):
    """The built-in sliding sweep (10 grid points) with samples = n / 10."""
    text = resources.files("ihm_jax").joinpath("data/sweeps/sliding.toml").read_text()
    grid = 10
    samples = max(1, n // grid)
    text = text.replace("samples = 1000", f"samples = {samples}")
    return parse_spec(text), text


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB → GiB


def _device_peak_gib() -> float | None:
    try:
        stats = jax.local_devices()[0].memory_stats() or {}
    except Exception:  # the CPU client has no memory stats
        return None
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**30


def _peer(spec, params: np.ndarray, chunk: int):
    """Config-per-variant script: Python objects, stacked, plan_batch, host metrics."""
    opts = sweep_options(spec)
    full = spec.base.model_dump()
    data = spec.base.model_dump(exclude_defaults=True)
    out = []
    t_build = 0.0
    t0 = time.perf_counter()
    for lo in range(0, params.shape[0], chunk):
        tb = time.perf_counter()
        prims = []
        for row in params[lo : lo + chunk]:
            d = {k: dict(v) for k, v in data.items()}
            for f, v in zip(spec.fields, row):
                assign_field(d, full, f, float(v))
            prims.append(parse_config(d).primitive_arrays())
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *prims)
        t_build += time.perf_counter() - tb
        p = plan_batch(stacked, opts)
        m = jax.vmap(lambda q, T: metrics_of_plan(q, T, opts.dt))(p, stacked.durations.sum(1))
        st = np.asarray(p.status)
        bad = np.asarray(p.valid) & (st != StepStatus.OK)
        first = np.where(bad.any(1), st[np.arange(st.shape[0]), bad.argmax(1)], 0)
        out.append((first, np.asarray(m.peak_torque), np.asarray(m.rms_torque)))
    seconds = time.perf_counter() - t0
    return [np.concatenate(x) for x in zip(*out)], seconds, t_build


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", type=int, default=1_000_000)
    ap.add_argument("--peer", type=int, default=2048, help="variants for the per-config script")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--micro", type=int, default=None)
    ap.add_argument("--devices", type=int, default=None)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--store", default=None, help="where to write the store (default: a temp dir)")
    ap.add_argument("--keep", action="store_true", help="keep the store")
    ap.add_argument("--out", default="results/bench_batch")
    args = ap.parse_args()
    hw = host_info(["jax", "jaxlib", "zarr", "numpy"]) | jax_info()
    spec, _ = _spec(args.variants)
    n = spec.n_variants
    opts = sweep_options(spec)
    work = Path(args.store or tempfile.mkdtemp(prefix="bench_batch."))
    shutil.rmtree(work / "results.zarr", ignore_errors=True)
    log(f"{n:,} sliding variants, {opts.n_steps} steps each → {work}")
    t0 = time.perf_counter()
    r = run_sweep(spec, work, RunOptions(chunk=args.chunk, micro=args.micro, devices=args.devices))
    t_plan = time.perf_counter() - t0
    summary = write_report(r.path, work)
    t_total = time.perf_counter() - t0
    import zarr

    g = zarr.open_group(r.path, mode="r")
    valid_steps = np.floor(np.asarray(g["total_time"][:]) / opts.dt + 1e-9).astype(np.int64) + 1
    step_lps = int(valid_steps.sum())
    k = min(args.peer, n)
    micro = g.attrs["micro"]
    pc = min(micro, k)  # the peer's chunk: the sweep's micro-batch, or all its variants
    log(f"peer: {k:,} variants as Config objects, plan_batch in chunks of {pc}")
    _peer(spec, np.asarray(g["params"][:pc]), pc)  # compile plan_batch (untimed)
    (st, pk, rms), t_peer, t_build = _peer(spec, np.asarray(g["params"][:k]), pc)
    st_ref = np.asarray(g["status"][:k])
    ok = st_ref == StepStatus.OK
    peak_err = float(np.max(np.abs(pk[ok] - np.asarray(g["peak_torque"][:k])[ok]), initial=0))
    rms_err = float(np.max(np.abs(rms[ok] - np.asarray(g["rms_torque"][:k])[ok]), initial=0))
    store_bytes = sum(f.stat().st_size for f in r.path.rglob("*") if f.is_file())
    row = {
        "variants": n,
        "steps_per_variant": opts.n_steps,
        "valid_step_lps": step_lps,
        "devices": args.devices or jax.local_device_count(),
        "chunk": g.attrs["chunk"],
        "micro": micro,
        "dtype": g.attrs["dtype"],
        "end_to_end_s": t_total,
        "run_s": t_plan,
        "loop_s": r.seconds,
        "report_s": t_total - t_plan,
        "variants_per_s_end_to_end": n / t_total,
        "variants_per_s_loop": n / r.seconds,
        "step_lps_per_s_loop": step_lps / r.seconds,
        "peak_host_rss_gib": _peak_rss_gib(),
        "peak_device_gib": _device_peak_gib(),
        "store_mib": store_bytes / 2**20,
        "feasible_fraction": summary["feasible_fraction"],
        "peer_variants": k,
        "peer_chunk": pc,
        "peer_s": t_peer,
        "peer_build_s": t_build,
        "peer_variants_per_s": k / t_peer,
        "ratio_vs_peer": (n / t_total) / (k / t_peer),
        "peer_status_agree": bool(np.array_equal(st, st_ref)),
        "peer_max_abs_peak_torque_diff": peak_err,
        "peer_max_abs_rms_torque_diff": rms_err,
    }
    log(
        f"{row['variants_per_s_end_to_end']:,.0f} variants/s end to end "
        f"({row['step_lps_per_s_loop']:.3g} step-LPs/s in the loop), peer "
        f"{row['peer_variants_per_s']:,.0f}/s → {row['ratio_vs_peer']:.0f}×; peak RSS "
        f"{row['peak_host_rss_gib']:.2f} GiB"
    )
    out = Path(args.out)
    tag = f"{hw['jax_backend']}_{n}"
    write_json(out / f"bench_batch_{tag}.json", {"hardware": hw, "row": row})
    table = markdown_table(
        [
            "variants",
            "device",
            "end-to-end s",
            "variants/s",
            "step-LPs/s (loop)",
            "peak RSS GiB",
            "peak device GiB",
            "store MiB",
            "peer variants/s",
            "ratio",
            "agree (status, |Δτ|)",
        ],
        [
            [
                f"{n:,}",
                f"{hw['device_kind']} ×{row['devices']}",
                fmt_num(t_total, "s"),
                fmt_num(row["variants_per_s_end_to_end"], "rate"),
                f"{row['step_lps_per_s_loop']:.3g}",
                f"{row['peak_host_rss_gib']:.2f}",
                "–" if row["peak_device_gib"] is None else f"{row['peak_device_gib']:.2f}",
                f"{row['store_mib']:.1f}",
                fmt_num(row["peer_variants_per_s"], "rate"),
                f"{row['ratio_vs_peer']:.0f}×",
                f"{row['peer_status_agree']}, {peak_err:.1e}",
            ]
        ],
    )
    write_bytes(out / f"bench_batch_{tag}.md", (table + "\n").encode())
    print(table)
    if not args.keep and args.store is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if row["peer_status_agree"] else 1


if __name__ == "__main__":
    sys.exit(main())
