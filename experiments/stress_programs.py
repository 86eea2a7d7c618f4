"""Stress: one process compiles many distinct solver programs (issue 37, point 7).

Each compiled ``solve_lp`` / ``solve_socp`` program holds some 2,000–2,900 memory maps
of its code on XLA:CPU, and Linux stops a process at ``vm.max_map_count`` (65,530 by
default), where XLA's compiler aborts. ihm-jax keeps a bounded number of its programs
alive (``ihm_jax.set_max_programs``). This script compiles ``--programs`` distinct
ones (LPs and SOCPs of different shapes, each solved and checked), and records after
each the process's memory maps and live programs, so that a run past the old failure
point (about 30 programs) shows the bound holding.

    python -m experiments.stress_programs --programs 40 --out results/stress_programs

Writes ``programs.json`` (one row per program) and ``maps.png`` (maps against programs
compiled, with the kernel's limit).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

from ._bench_common import host_info, jax_info, log, write_atomic


def shapes():
    """Distinct solver programs: LP shapes (n, p, m) and grasp SOCP slot counts, in turn."""
    lps = ((n, p, m) for n in range(4, 40) for p in (n - 1, n - 2) for m in (n, n + 3))
    socps = iter(range(2, 40))
    for k in itertools.count():
        if k % 4 == 3:
            yield ("socp", next(socps))
        else:
            yield ("lp", next(lps))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--programs", type=int, default=40, help="distinct programs to compile")
    ap.add_argument("--batch", type=int, default=8, help="problems per call")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    args = ap.parse_args(argv)
    if args.programs < 1 or args.batch < 1:
        ap.error("--programs and --batch must be ≥ 1")
    args.out.mkdir(parents=True, exist_ok=True)

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ihm_jax import _devices
    from ihm_jax.opt import solve_lp, solve_socp
    from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

    limit = _devices._MAX_MAPS
    rows, t0 = [], time.perf_counter()
    for k, (kind, shape) in zip(range(args.programs), shapes()):
        t = time.perf_counter()
        if kind == "lp":
            n, p, m = shape
            sol = solve_lp(**random_feasible_lp(args.batch, n, p, m, seed=k).kwargs())
        else:
            g = random_grasp_socp(args.batch, seed=k, kind="feasible", slots=shape)
            sol = solve_socp(g.c, g.A_eq, g.b_eq, g.G, g.h, q=g.q)
        solved = float((np.asarray(sol.status) == 0).mean())
        row = {
            "program": k + 1,
            "kind": kind,
            "shape": shape,
            "seconds": time.perf_counter() - t,
            "solved": solved,
            "memory_maps": _devices.memory_maps(),
            "live_programs": _devices.live_programs(),
        }
        rows.append(row)
        log(
            f"{k + 1}/{args.programs} {kind} {shape}: {row['seconds']:.1f} s, "
            f"maps {row['memory_maps']}, live {row['live_programs']}, solved {solved:.2f}"
        )
        out = {
            "host": host_info(["jax", "jaxlib"]),
            "jax": jax_info(),
            "max_map_count": limit,
            "max_programs": _devices._limits["programs"],
            "total_s": time.perf_counter() - t0,
            "rows": rows,
        }
        write_atomic(args.out / "programs.json", json.dumps(out, indent=1, default=str))
    _plot(rows, limit, args.out / "maps.png")
    peak = max(r["memory_maps"] or 0 for r in rows)
    log(f"{len(rows)} programs compiled; peak {peak} maps (limit {limit}); {args.out}")


def _budget_share() -> float:
    from ihm_jax import _devices

    return _devices.MAP_BUDGET


def _plot(rows, limit, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    k = [r["program"] for r in rows]
    ax.plot(k, [r["memory_maps"] for r in rows], marker="o", ms=3, label="process memory maps")
    if limit:
        ax.axhline(limit, color="C3", ls="--", label="vm.max_map_count")
        budget = _budget_share() * limit
        ax.axhline(budget, color="C2", ls=":", label="eviction threshold")
    ax.set_xlabel("distinct solver programs compiled")
    ax.set_ylabel("memory maps")
    ax.set_ylim(0, 1.1 * (limit or ax.get_ylim()[1]))
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
