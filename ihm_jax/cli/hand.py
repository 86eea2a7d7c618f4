"""The ``support`` subcommand (registered by :mod:`ihm_jax.cli`).

Plans the primitive, places it on the hand, solves the support forces of every step
and writes ``support.npz``, ``summary.json`` and the figures. The config is validated
before anything is computed or written, and each file is written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_support(args: argparse.Namespace) -> int:
    from ..hand.config import hand_preset, load_hand_config
    from ..hand.report import support_report, write_support_report

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    if args.config:
        cfg, prim_cfg = load_hand_config(args.config)
    else:
        cfg, prim_cfg = hand_preset(args.preset or "sliding")
    over = {k: getattr(args, k) for k in ("wrench", "out_of_plane") if getattr(args, k)}
    if over:
        cfg = cfg.model_copy(update={"support": cfg.support.model_copy(update=over)})
    label = str(args.config) if args.config else f"preset:{args.preset or 'sliding'}"
    out = Path(args.out)
    r = support_report(cfg, prim_cfg, label, say=lambda m: print(m, file=sys.stderr))
    s = write_support_report(r, out, figures=not args.no_figures)
    print(
        json.dumps(
            {
                k: s[k]
                for k in (
                    "config",
                    "feasible",
                    "steps",
                    "status_counts",
                    "max_force_range",
                    "max_wrench_residual",
                )
            },
            indent=2,
        )
    )
    print(
        f"wrote {out}/support.npz, summary.json" + ("" if args.no_figures else " and figures"),
        file=sys.stderr,
    )
    return 0 if s["feasible"] else 1


def add_subcommands(sub) -> None:
    sp = sub.add_parser(
        "support", help="support-finger forces and torques of a primitive on a hand"
    )
    sp.add_argument("config", nargs="?", help="hand TOML config (see configs/hands/)")
    sp.add_argument(
        "--preset",
        choices=("sliding",),
        default=None,
        help="the default three-finger hand holding a thesis primitive",
    )
    sp.add_argument("--out", default="out/support")
    sp.add_argument("--wrench", choices=("newton_euler", "static"), default=None)
    sp.add_argument("--out-of-plane", choices=("load", "zero"), default=None)
    sp.add_argument("--no-figures", action="store_true")
    sp.set_defaults(func=cmd_support)
