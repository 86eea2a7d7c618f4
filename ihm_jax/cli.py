"""The ``ihm-jax`` command. The only module that parses argv."""

from __future__ import annotations

import argparse
import json
import sys
import time


def _cmd_lp_demo(args: argparse.Namespace) -> int:
    """Solve a built-in batch of mechanism-sized LPs and check them against the planted optimum."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from .opt import LPStatus, solve_lp
    from .opt.problems import random_feasible_lp

    lp = random_feasible_lp(args.batch, seed=args.seed)
    t0 = time.perf_counter()
    sol = solve_lp(**lp.kwargs())
    sol.x.block_until_ready()
    t1 = time.perf_counter()
    sol = solve_lp(**lp.kwargs())
    sol.x.block_until_ready()
    t2 = time.perf_counter()
    status = np.asarray(sol.status)
    rel = np.abs(np.asarray(sol.objective) - lp.objective) / (1 + np.abs(lp.objective))
    summary = {
        "batch": args.batch,
        "solved": int((status == LPStatus.SOLVED).sum()),
        "status_counts": {s.name: int((status == s).sum()) for s in LPStatus},
        "max_rel_objective_error_vs_planted": float(rel.max()),
        "compile_s": round((t1 - t0) - (t2 - t1), 3),
        "lps_per_second": round(args.batch / (t2 - t1)),
        "backend": jax.default_backend(),
    }
    print(json.dumps(summary, indent=2))
    return 0 if summary["solved"] == args.batch else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ihm-jax", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("lp-demo", help="solve a built-in batch of random mechanism-sized LPs")
    d.add_argument("--batch", type=int, default=1000)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_cmd_lp_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError) as e:  # boundary errors: one line, non-zero exit
        print(f"ihm-jax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
