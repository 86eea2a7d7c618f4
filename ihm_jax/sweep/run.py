"""Execute a sweep: fixed-size chunks, spread over devices, split over processes.

A chunk is C consecutive variant indices, cut into micro-batches of M. Every
micro-batch is one call of the same jitted, vmapped planner on one device of the mesh
(micro-batch k of a chunk on device k mod D; calls are asynchronous, so the devices
work side by side): one compiled shape for the whole sweep, no recompiles.

Results depend only on M, never on C, D or the number of processes, bit for bit.
That is why the micro-batch, not ``shard_map``, is the unit of work: XLA compiles an
SPMD-partitioned program (``shard_map`` over a mesh of D ≥ 2 devices) or a
``lax.map`` loop differently from a plain vmapped call, and the fused arithmetic then
rounds differently in the last bit. One single-device executable per device gives the
same bits whatever the device count (tested on 1, 2 and 4 devices).

Across processes (``jax.distributed.initialize``, see :mod:`ihm_jax.cli.sweep`),
process p plans chunks j ≡ p (mod P) on its own devices and writes them to the shared
store; JAX's barrier (``sync_global_devices``) orders store creation and the final
report. The host keeps at most one chunk in flight while it writes the previous one,
so memory is bounded by two chunks whatever the sweep's size.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from .. import _devices
from ..planner import PlanOptions
from .expand import VariantSummary, plan_variant, sweep_options
from .spec import MAX_VARIANTS_X32, SpecError, SweepSpec
from .store import Layout, create_store, open_store

__all__ = ["RunOptions", "RunResult", "default_micro", "run_sweep", "store_path"]

# Variants per vmapped micro-batch: cache-sized on the CPU (planner.CPU_CHUNK), large
# on an accelerator, where throughput grows with the batch until the device is
# saturated (docs/benchmarks.md).
MICRO = {"cpu": 128}
MICRO_ACCELERATOR = 65_536
CPU_CHUNK_TARGET = 4096  # variants per chunk on the CPU (a Zarr chunk of 32 KiB per metric)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Execution choices; none changes the results except ``micro``.

    Attributes:
      chunk: variants per chunk (a multiple of micro; of micro × devices to use every
        device evenly); None: a default, or
        the store's when resuming.
      micro: variants per vmapped micro-batch; None: the backend's default, or the
        store's when resuming.
      devices: local devices to shard over (None: all).
      max_chunks: stop after planning this many chunks (a time-sliced run; the next
        invocation resumes).
      progress: print progress (rate, ETA) to stderr.
    """

    chunk: int | None = None
    micro: int | None = None
    devices: int | None = None
    max_chunks: int | None = None
    progress: bool = True

    def __post_init__(self):
        for name in ("chunk", "micro", "devices", "max_chunks"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer ≥ 1, got {v!r}")


class RunResult(NamedTuple):
    path: Path  # the Zarr store
    planned: int  # chunks planned by this process in this run
    skipped: int  # chunks of this process already written (resumed)
    complete: bool  # every chunk of the sweep written (as seen after the final barrier)
    seconds: float  # wall time of this process's planning loop
    variants_per_s: float  # this process, excluding the first (compiling) chunk


def store_path(out: Path) -> Path:
    return Path(out) / "results.zarr"


def default_micro(n_variants: int) -> int:
    m = MICRO.get(jax.default_backend(), MICRO_ACCELERATOR)
    return min(m, 8 * math.ceil(n_variants / 8))


class _Progress:
    """One line per update: chunks, variants, rate and ETA (carriage return on a tty)."""

    def __init__(self, total: int, per_chunk: int, label: str, enabled: bool, variants: int):
        self.total, self.per_chunk, self.label, self.enabled = total, per_chunk, label, enabled
        self.variants = variants  # this run's, for the count (the last chunk may be short)
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.t_first: float | None = None
        self.done = 0
        self.last = 0.0

    def step(self) -> None:
        self.done += 1
        now = time.perf_counter()
        if self.t_first is None:
            self.t_first = now
        if not self.enabled or (not self.tty and now - self.last < 5 and self.done < self.total):
            return
        self.last = now
        rate = self.rate()
        left = (self.total - self.done) * self.per_chunk / rate if rate > 0 else math.nan
        msg = (
            f"{self.label}chunk {self.done}/{self.total} · "
            f"{min(self.done * self.per_chunk, self.variants):,}/{self.variants:,} variants · "
            + (f"{rate:,.0f} variants/s · ETA {_duration(left)}" if rate > 0 else "compiled")
        )
        end = "\n" if not self.tty or self.done == self.total else ""
        print(("\r" if self.tty else "") + msg, end=end, file=sys.stderr, flush=True)

    def rate(self) -> float:
        if self.t_first is None or self.done < 2:
            return 0.0
        return (self.done - 1) * self.per_chunk / (time.perf_counter() - self.t_first)


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _barrier(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _planner(spec: SweepSpec, opts: PlanOptions, layout: Layout, devices) -> Callable:
    fn = _devices.TunedJit(jax.vmap(lambda i: plan_variant(spec, opts, i)))
    # jax's Config stub does not declare the flags read as attributes
    index_dtype = np.int64 if jax.config.jax_enable_x64 else np.int32  # type: ignore[attr-defined]
    per_chunk = layout.chunk // layout.micro
    warm = np.zeros(layout.micro, index_dtype)
    with ThreadPoolExecutor(len(devices)) as pool:  # compile for every device at once
        list(pool.map(lambda d: jax.block_until_ready(fn(jax.device_put(warm, d))), devices))

    def run(j: int) -> list[VariantSummary]:
        lo = j * layout.chunk
        idx = np.minimum(np.arange(lo, lo + layout.chunk), layout.n - 1).astype(index_dtype)
        idx = idx.reshape(per_chunk, layout.micro)
        live = min(per_chunk, math.ceil((layout.n - lo) / layout.micro))  # skip pure padding
        return [fn(jax.device_put(idx[k], devices[k % len(devices)])) for k in range(live)]

    return run


def _write(arrays: dict, pool: ThreadPoolExecutor, layout: Layout, j: int, res) -> None:
    """Chunk j of every array (written concurrently), then its done flag."""
    lo = j * layout.chunk
    rows = min(layout.chunk, layout.n - lo)

    def put(name: str) -> None:
        block = np.concatenate([np.asarray(getattr(r, name)) for r in res])
        arrays[name][lo : lo + rows] = block[:rows]

    list(pool.map(put, [k for k in arrays if k != "done"]))
    arrays["done"][j] = 1  # last: the chunk counts only once every array holds it


def _sizes(spec: SweepSpec, options: RunOptions, stored, n_devices: int) -> tuple[int, int]:
    """(micro, chunk): given, else the store's, else defaults fitted to the sweep."""
    micro = options.micro or (stored["micro"] if stored else default_micro(spec.n_variants))
    chunk = options.chunk or (stored["chunk"] if stored else None)
    if chunk is None:
        per_step = micro * n_devices
        target = CPU_CHUNK_TARGET if jax.default_backend() == "cpu" else per_step
        chunk = per_step * max(1, round(target / per_step))
        chunk = min(chunk, per_step * math.ceil(spec.n_variants / per_step))  # small sweeps
    if chunk % micro:
        raise SpecError(f"chunk = {chunk} must be a multiple of micro = {micro}")
    return micro, chunk


def run_sweep(spec: SweepSpec, out: str | Path, options: RunOptions = RunOptions()) -> RunResult:
    """Plan every variant of ``spec`` not yet in ``out``; resumable, multi-process aware.

    Raises:
      SpecError: ``out`` holds a different sweep, or chunk/micro/devices do not fit.
    """
    path = store_path(Path(out))
    devices = jax.local_devices()
    if options.devices is not None:
        if options.devices > len(devices):
            raise SpecError(f"--devices {options.devices}: only {len(devices)} local device(s)")
        devices = devices[: options.devices]
    # jax's Config stub does not declare the flags read as attributes
    x64 = bool(jax.config.jax_enable_x64)  # type: ignore[attr-defined]
    if not x64 and spec.n_variants > MAX_VARIANTS_X32:
        raise SpecError(
            f"{spec.n_variants:,} variants: float32 mode indexes at most {MAX_VARIANTS_X32:,}"
        )
    pid, nproc = jax.process_index(), jax.process_count()
    stored = None
    if (path / "zarr.json").is_file():
        stored = open_store(path, mode="r").attrs
    micro, chunk = _sizes(spec, options, stored, len(devices))
    dtype = "float64" if x64 else "float32"
    opts = sweep_options(spec)
    assert opts.n_steps is not None  # sweep_options sets the grid
    layout = Layout(spec, opts.n_steps, chunk, micro, dtype)
    if pid == 0 and stored is None:
        t = None
        if spec.outputs == "full":
            t = np.arange(layout.n_steps) * spec.base.primitive.dt
        create_store(path, layout, t)
    _barrier("ihm-jax-sweep-store")
    if pid != 0 and stored is None:  # process 0 chose the sizes: every process uses them
        a = open_store(path, mode="r").attrs
        layout = Layout(spec, layout.n_steps, a["chunk"], a["micro"], dtype)
    g = open_store(path, layout)
    done = np.asarray(g["done"][:])
    mine = [j for j in range(layout.n_chunks) if j % nproc == pid]
    todo = [j for j in mine if not done[j]]
    skipped = len(mine) - len(todo)
    if options.max_chunks is not None:
        todo = todo[: options.max_chunks]
    chunk = layout.chunk
    label = f"[process {pid}/{nproc}] " if nproc > 1 else ""
    rows = sum(min(chunk, layout.n - j * chunk) for j in todo)
    progress = _Progress(len(todo), chunk, label, options.progress, rows)
    if options.progress and skipped:
        print(f"{label}resuming: {skipped} chunk(s) already written", file=sys.stderr)
    run = _planner(spec, opts, layout, devices) if todo else None
    arrays = {name: g[name] for name in [*layout.arrays(), "done"]}  # metadata read once
    t0 = time.perf_counter()
    pending = None
    with ThreadPoolExecutor(8) as pool:
        for j in todo:
            assert run is not None  # built whenever todo is not empty
            res = run(j)  # dispatched asynchronously: plans while the previous one is written
            if pending is not None:
                _write(arrays, pool, layout, *pending)
                progress.step()
            pending = (j, res)
        if pending is not None:
            _write(arrays, pool, layout, *pending)
            progress.step()
    seconds = time.perf_counter() - t0
    _barrier("ihm-jax-sweep-done")
    complete = bool(np.all(np.asarray(g["done"][:])))
    return RunResult(path, len(todo), skipped, complete, seconds, progress.rate())
