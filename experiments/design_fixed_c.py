"""Single-actuator finger design: a fixed c, and link lengths, by gradient
(ihm_jax.design.transmission).

For each kind: a library of random variants (``presets.randomized``); the best fixed c
for the thesis finger (exact, on a grid of ψ = arctan c); then c and the link lengths
optimised together; the exact fraction realised before and after, on the library and
on a held-out library (another seed). Every verdict is checked against the planner
with c imposed (``c_range = c ± 1e-6 (1 + |c|)``, ``study.check_range``).

    python -m experiments.design_fixed_c --kinds tipping rolling
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._bench_common import host_info, log  # noqa: E402
from ihm_jax.design.links import scale_links  # noqa: E402
from ihm_jax.design.study import check_range  # noqa: E402
from ihm_jax.design.transmission import FixedCDesign, design_fixed_c, fixed_c_margins  # noqa: E402
from ihm_jax.io import write_json  # noqa: E402
from ihm_jax.presets import randomized  # noqa: E402


def planner_count(prims, opts, c: float, realised: np.ndarray) -> dict:
    """The planner with T1 = c T2 imposed (``study.check_range``) against ``realised``."""
    eps = 1e-6 * (1 + abs(c))
    return check_range(prims, opts, (c - eps, c + eps), realised)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["tipping", "rolling"])
    ap.add_argument("--library", type=int, default=128)
    ap.add_argument("--held-out", type=int, default=256)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--out", default="results/design_fixed_c")
    args = ap.parse_args()
    rows = []
    for kind in args.kinds:
        prims, opts = randomized(kind, args.library, seed=0, spread=0.3)
        t0 = time.perf_counter()
        r = design_fixed_c(
            prims,
            opts,
            FixedCDesign(iterations=args.iterations),
            progress=lambda i, s, h, c, k=kind: log(
                f"{k} {i}: smooth {s:.3f}, exact {h:.3f}, c {c:.3f}"
            ),
        )
        seconds = time.perf_counter() - t0
        z = jnp.log(jnp.asarray(r.scale))
        held, _ = randomized(kind, args.held_out, seed=99, spread=0.3)
        designed, held_designed = scale_links(prims, z), scale_links(held, z)
        cases = {
            "library_before": (prims, r.c_before),
            "library_after": (designed, r.c),
            "held_out_before": (held, r.c_before),
            "held_out_after": (held_designed, r.c),
        }
        realised = {k: fixed_c_margins(p_, opts, c_) >= 0 for k, (p_, c_) in cases.items()}
        h0 = float(np.mean(realised["held_out_before"]))
        h1 = float(np.mean(realised["held_out_after"]))
        check = {k: planner_count(p_, opts, c_, realised[k]) for k, (p_, c_) in cases.items()}
        rows.append(
            {
                "kind": kind,
                "c_before": r.c_before,
                "c_after": r.c,
                "scale": r.scale.tolist(),
                "lengths_m": r.lengths.tolist(),
                "library": args.library,
                "coverage_before": r.coverage_before,
                "coverage_after": r.coverage,
                "held_out": args.held_out,
                "held_out_before": h0,
                "held_out_after": h1,
                "planner_recount": check,
                "iterations": args.iterations,
                "seconds": seconds,
            }
        )
        log(
            f"{kind}: c {r.c_before:.3f} → {r.c:.3f}, L = {r.lengths.round(4).tolist()} m "
            f"(×{r.scale.round(3).tolist()}), realised {r.coverage_before:.3f} → "
            f"{r.coverage:.3f}, held-out {h0:.3f} → {h1:.3f}; planner recount {check}"
        )
    write_json(f"{args.out}/design_fixed_c.json", {"hardware": host_info(["jax"]), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
