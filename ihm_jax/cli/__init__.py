"""The ``ihm-jax`` command. The only module that parses argv."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .options import positive_int

DESCRIPTION = (
    "Plan in-hand manipulation with underactuated fingers: joint torques and the "
    "transmission coefficient of a primitive (plan), its check in MuJoCo (simulate, "
    "validate), support fingers on a hand (support), gradient tuning and design studies "
    "(tune, design-study), sweeps (batch) and skills (skill, score)."
)


def _cmd_lp_demo(args: argparse.Namespace) -> int:
    """Solve a built-in batch of mechanism-sized LPs and check them against the planted optimum."""
    import jax
    import numpy as np

    from ..opt import LPStatus, solve_lp
    from ..opt.problems import random_feasible_lp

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


def _cmd_plan(args: argparse.Namespace) -> int:
    """Plan a built-in thesis primitive; write plan.npz, summary.json and figures."""
    import dataclasses

    from ..config import load_config
    from ..presets import preset_config
    from ..report import plan_report, write_plan_report

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    cfg = load_config(args.config) if args.config else preset_config(args.preset or "sliding")
    overrides = {
        k: getattr(args, k)
        for k in ("solver", "derivatives", "cone", "objective", "ground_model")
        if getattr(args, k) is not None
    }
    opts = dataclasses.replace(cfg.options(), **overrides)
    label = str(args.config) if args.config else f"preset:{args.preset or 'sliding'}"
    out = Path(args.out)
    summary = write_plan_report(plan_report(cfg, opts, label), out, figures=not args.no_figures)
    steps = summary["steps"]
    print(
        json.dumps(
            {
                k: summary[k]
                for k in ("config", "feasible", "steps", "torque_min", "torque_max", "c_range")
            }
            | {"link_clearance_ok": summary["link_clearance"]["ok"]},
            indent=2,
        )
    )
    print(
        f"wrote {out}/plan.npz, summary.json" + ("" if args.no_figures else " and figures"),
        file=sys.stderr,
    )
    clear = summary["link_clearance"]
    if not clear["ok"]:
        what = [
            f"{n} step(s) {msg}"
            for n, msg in (
                (clear["steps_link_in_object"], "with a link through the object"),
                (clear["steps_below_ground"], "with the finger below the ground line"),
            )
            if n
        ]
        print(
            f"warning: the links do not clear the scene: {' and '.join(what)} of "
            f"{steps} (first at t = {clear['first_at_s']:.3f} s). "
            "The LP has no link geometry; in a config, move the object or the contact "
            "point, or flip finger.elbow",
            file=sys.stderr,
        )
    if not summary["feasible"]:
        counts = ", ".join(
            f"{k} {v}" for k, v in summary["status_counts"].items() if v and k != "OK"
        )
        print(
            f"not feasible: {steps - summary['status_counts']['OK']} of {steps} steps are not "
            f"OK ({counts}); "
            "see status in plan.npz and the figures (exit status 1)",
            file=sys.stderr,
        )
    return 0 if summary["feasible"] else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ihm-jax", description=DESCRIPTION)
    p.add_argument(
        "--cpu-cores",
        type=int,
        default=None,
        metavar="N",
        help="CPU backend: one JAX device per core, N of them (default: every core this "
        "process may use), so batched solves run on all cores; 1: JAX's single device",
    )
    cache = p.add_mutually_exclusive_group()
    cache.add_argument(
        "--compile-cache",
        default=None,
        metavar="DIR",
        help="keep compiled XLA programs in DIR, so a later run loads them instead of "
        "compiling (default: $XDG_CACHE_HOME or ~/.cache, then ihm-jax/xla-<jaxlib "
        "version>; JAX_COMPILATION_CACHE_DIR wins)",
    )
    cache.add_argument(
        "--no-compile-cache", action="store_true", help="compile every program afresh"
    )
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("lp-demo", help="solve a built-in batch of random mechanism-sized LPs")
    d.add_argument("--batch", type=positive_int, default=1000)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_cmd_lp_demo)
    pl = sub.add_parser("plan", help="plan a thesis primitive and write its results")
    pl.add_argument("config", nargs="?", help="TOML config (see configs/thesis/)")
    pl.add_argument(
        "--preset",
        choices=("sliding", "rolling", "tipping"),
        default=None,
        help="a built-in thesis config (default: sliding)",
    )
    pl.add_argument("--out", default="out/plan")
    pl.add_argument("--solver", choices=("exact", "ipm"), default=None)
    pl.add_argument("--derivatives", choices=("analytic", "finite_difference"), default=None)
    pl.add_argument("--cone", choices=("world", "contact"), default=None)
    pl.add_argument(
        "--objective",
        choices=("sum", "max", "lightest", "margin"),
        default=None,
        help="the point of each step's feasible torques that is planned: least |T1|+|T2|, "
        "least max|Ti|, least finger force, or largest friction margin (needs a torque or "
        "force limit in the config)",
    )
    pl.add_argument("--ground-model", choices=("thesis", "edges"), default=None)
    pl.add_argument("--no-figures", action="store_true")
    pl.set_defaults(func=_cmd_plan)
    from .sim import add_subcommands

    add_subcommands(sub)  # simulate, validate
    from .design import add_subcommands as add_design

    add_design(sub)  # tune, design-study
    from .hand import add_subcommands as add_hand_subcommands

    add_hand_subcommands(sub)  # support
    from .sweep import add_subcommands as add_sweep

    add_sweep(sub)  # batch
    from .skills import add_subcommands as add_skills

    add_skills(sub)  # skill, score
    return p


def apply_compile_cache(args: argparse.Namespace) -> None:
    """``--compile-cache DIR`` / ``--no-compile-cache`` (default: the default folder)."""
    from .._devices import no_compile_cache, use_compile_cache

    if args.no_compile_cache:
        no_compile_cache()
    else:
        use_compile_cache(args.compile_cache)


def float64(args: argparse.Namespace) -> bool:
    """The command's precision: float64 (the reference) unless it asks for float32
    (``validate --float32``, ``batch --precision float32``)."""
    return (
        not getattr(args, "float32", False) and getattr(args, "precision", "float64") == "float64"
    )


def _check_out(out) -> None:
    """``--out`` must be a folder or a path that can become one: said before the work."""
    if out is None:
        return
    path = Path(out)
    for q in (path, *path.parents):
        if q.exists():
            if not q.is_dir():
                raise ValueError(f"--out {out}: {q} exists and is not a folder")
            return


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_out(getattr(args, "out", None))
        if args.cpu_cores is not None and args.cpu_cores < 1:
            raise ValueError(f"--cpu-cores must be ≥ 1, got {args.cpu_cores}")
        from .._devices import use_cpu_cores

        use_cpu_cores(args.cpu_cores, warn=False)  # before the first JAX computation
        apply_compile_cache(args)
        import jax

        jax.config.update("jax_enable_x64", float64(args))  # the one place
        return int(args.func(args))
    except (ValueError, OSError) as e:  # boundary errors: one line, non-zero exit
        print(f"ihm-jax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
