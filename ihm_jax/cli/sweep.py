"""The ``batch`` subcommand (registered by :mod:`ihm_jax.cli`).

Several processes (one per host, or per GPU) run the same command with
``--coordinator HOST:PORT --num-processes P --process-id K`` (or the environment
variables ``IHM_JAX_COORDINATOR``, ``IHM_JAX_NUM_PROCESSES``, ``IHM_JAX_PROCESS_ID``);
JAX's distributed runtime connects them, each plans its share of the chunks into the
shared ``--out`` folder, and process 0 writes the report once all are done.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from importlib import resources
from pathlib import Path


def _distributed(args) -> None:
    env = os.environ
    coord = args.coordinator or env.get("IHM_JAX_COORDINATOR")
    nproc = args.num_processes or env.get("IHM_JAX_NUM_PROCESSES")
    pid = args.process_id if args.process_id is not None else env.get("IHM_JAX_PROCESS_ID")
    given = [x is not None for x in (coord, nproc, pid)]
    if not any(given):
        return
    if coord is None or nproc is None or pid is None:
        raise ValueError("multi-process runs need --coordinator, --num-processes and --process-id")
    nproc, pid = int(nproc), int(pid)
    if not (nproc >= 1 and 0 <= pid < nproc):
        raise ValueError(f"--process-id must be in [0, {nproc}), got {pid}")
    import jax

    jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid)


def cmd_batch(args: argparse.Namespace) -> int:
    """Validate the spec, plan every variant into OUT/results.zarr, write the report."""
    import jax

    _distributed(args)  # before anything touches a device (the spec builds arrays)
    from ..sweep.report import write_report
    from ..sweep.run import RunOptions, run_sweep
    from ..sweep.spec import load_spec, parse_spec

    if args.spec:
        spec = load_spec(args.spec)
    else:
        text = resources.files("ihm_jax").joinpath("data/sweeps/sliding.toml").read_text()
        spec = parse_spec(text)
    options = RunOptions(
        chunk=args.chunk,
        micro=args.micro,
        devices=args.devices,
        max_chunks=args.max_chunks,
        progress=not args.quiet,
    )
    out = Path(args.out)
    if jax.process_index() == 0 and not args.quiet:
        print(
            f"{spec.n_variants:,} {spec.kind} variants ({len(spec.fields)} fields) on "
            f"{jax.process_count()} process(es) × {jax.local_device_count()} "
            f"{jax.default_backend()} device(s) → {out}",
            file=sys.stderr,
        )
    r = run_sweep(spec, out, options)
    if jax.process_index() != 0:
        return 0
    head = {
        "store": str(r.path),
        "complete": r.complete,
        "chunks_planned": r.planned,
        "chunks_resumed": r.skipped,
        "seconds": round(r.seconds, 3),
        "variants_per_s": round(r.variants_per_s, 1),
    }
    if not r.complete:
        head["note"] = "not every chunk is written yet: run the same command again to resume"
        print(json.dumps(head, indent=2))
        return 0
    s = write_report(r.path, out)
    head |= {
        "n_variants": s["n_variants"],
        "feasible_fraction": s["feasible_fraction"],
        "failures": s["failures"],
        "c_range_p05_p95": [s["metrics"]["c_min"].get("p05"), s["metrics"]["c_max"].get("p95")],
        "report": ["summary.json", "summary.csv", *s["figures"]],
    }
    print(json.dumps(head, indent=2))
    return 0


def add_subcommands(sub) -> None:
    """Register ``batch`` on an argparse subparsers object."""
    b = sub.add_parser("batch", help="plan every variant of a sweep spec into a Zarr store")
    b.add_argument("spec", nargs="?", help="sweep spec TOML (default: a built-in sliding sweep)")
    b.add_argument("--out", default="out/batch")
    b.add_argument("--chunk", type=int, default=None, help="variants per chunk")
    b.add_argument("--micro", type=int, default=None, help="variants per vmapped micro-batch")
    b.add_argument("--devices", type=int, default=None, help="local devices to use")
    b.add_argument("--max-chunks", type=int, default=None, help="stop after this many chunks")
    b.add_argument("--precision", choices=("float64", "float32"), default="float64")
    b.add_argument("--coordinator", default=None, help="HOST:PORT of process 0")
    b.add_argument("--num-processes", type=int, default=None)
    b.add_argument("--process-id", type=int, default=None)
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_batch)
