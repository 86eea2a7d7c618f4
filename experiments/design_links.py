"""Gradient design of finger link lengths for a transmission range (ihm_jax.design.links).

For each kind: a library of random variants (``presets.randomized``), link lengths
optimised to maximise the fraction a mechanism with c ∈ [a, b] realises, and the exact
fraction before and after on the library and on a held-out library (another seed).

    python -m experiments.design_links --kinds tipping rolling --c-range -1 1
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from experiments._bench_common import host_info, log  # noqa: E402
from ihm_jax.design.links import LinkDesign, coverage, design_links  # noqa: E402
from ihm_jax.design.metrics import design_steps  # noqa: E402
from ihm_jax.io import write_json  # noqa: E402
from ihm_jax.presets import randomized  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["tipping", "rolling"])
    ap.add_argument("--c-range", nargs=2, type=float, default=[-1.0, 1.0])
    ap.add_argument("--library", type=int, default=128)
    ap.add_argument("--held-out", type=int, default=256)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--out", default="results/design_links")
    args = ap.parse_args()
    c_range = tuple(args.c_range)
    rows = []
    for kind in args.kinds:
        prims, opts = randomized(kind, args.library, seed=0, spread=0.3)
        t0 = time.perf_counter()
        r = design_links(
            prims,
            opts,
            LinkDesign(c_range=c_range, iterations=args.iterations),
            progress=lambda i, s, h, k=kind: log(f"{k} {i}: smooth {s:.3f}, exact {h:.3f}"),
        )
        seconds = time.perf_counter() - t0
        held, _ = randomized(kind, args.held_out, seed=99, spread=0.3)
        n = design_steps(float(held.durations.sum(1).max()), opts.dt)
        z = jnp.log(jnp.asarray(r.scale))
        h0 = float(coverage(held, opts, n, jnp.zeros(2), c_range, None)[1])
        h1 = float(coverage(held, opts, n, z, c_range, None)[1])
        rows.append(
            {
                "kind": kind,
                "c_range": c_range,
                "scale": r.scale.tolist(),
                "lengths_m": r.lengths.tolist(),
                "library": args.library,
                "coverage_before": r.coverage_before,
                "coverage_after": r.coverage_after,
                "held_out": args.held_out,
                "held_out_before": h0,
                "held_out_after": h1,
                "iterations": args.iterations,
                "seconds": seconds,
            }
        )
        log(
            f"{kind}: L = {r.lengths.round(4).tolist()} m (×{r.scale.round(3).tolist()}), "
            f"realised {r.coverage_before:.3f} → {r.coverage_after:.3f}, "
            f"held-out {h0:.3f} → {h1:.3f}"
        )
    write_json(f"{args.out}/design_links.json", {"hardware": host_info(["jax"]), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
