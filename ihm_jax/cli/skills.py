"""The ``skill`` and ``score`` subcommands (registered by :mod:`ihm_jax.cli`).

``skill`` composes a skill on a hand, simulates it in MuJoCo and writes the composed
plan, figures, an animation and the simulated outcome; ``score`` attempts the standard
skill set with one or more hands and writes the score table and plot. Configs are
validated before any work; every file is written atomically.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from ..skills.task import SKILLS


def cmd_skill(args: argparse.Namespace) -> int:
    from ..skills.config import load_skill_config, skill_preset
    from ..skills.report import run_skill

    if args.config:
        cfg, hc = load_skill_config(args.config)
        if cfg.skill.kind != args.kind:
            raise ValueError(
                f"{args.config}: [skill] kind = {cfg.skill.kind!r} but the command asks for "
                f"{args.kind!r}"
            )
    else:
        cfg, hc = skill_preset(args.kind)
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    summary = run_skill(
        cfg,
        hc,
        Path(args.out),
        simulate=not args.no_simulate,
        closed=not args.open_loop,
        figures=not args.no_figures,
        label=str(args.config) if args.config else f"preset:{args.kind}",
        say=say,
    )
    if not summary["feasible"]:
        print(f"{args.kind}: impossible: {summary['reason']}", file=sys.stderr)
        print(json.dumps({"feasible": False, "reason": summary["reason"]}, indent=2))
        return 1
    print(json.dumps(summary, indent=2))
    return 0 if summary.get("simulation", {}).get("completed", True) else 1


_COLUMNS = (
    "skill",
    "object",
    "success",
    "primitives",
    "time_s",
    "peak_torque_Nm",
    "c_min",
    "c_max",
    "max_support_force_N",
    "reason",
)


def score_markdown(scores) -> str:
    """Side-by-side table: one row per task, per hand success and time / peak torque."""
    head = "| skill | object | " + " | ".join(s.name for s in scores) + " |"
    lines = [head, "|---|---|" + "---|" * len(scores)]
    for i, r in enumerate(scores[0].rows):
        cells = []
        for s in scores:
            q = s.rows[i]
            cells.append(
                f"yes: {q['primitives']} prim., {q['time_s']:.2f} s, {q['peak_torque_Nm']:.3f} N m"
                if q["success"]
                else "no: " + q["reason"].split(";")[0]
            )
        w, h, d = (1e3 * x for x in r["size_m"])
        obj = f"{r['object']} ({w:.0f} × {h:.0f} × {d:.0f} mm, {1e3 * r['mass_kg']:.0f} g)"
        lines.append(f"| {r['skill']} | {obj} | " + " | ".join(cells) + " |")
    lines.append("| **score** | | " + " | ".join(f"**{s.score:.2f}**" for s in scores) + " |")
    lines.append("")
    lines.append(
        "A cell: primitives composed, total time [s] (regrasps included) and the "
        "manipulating finger's peak joint torque [N m]; or why the task failed. The score "
        "is the fraction of tasks done."
    )
    return "\n".join(lines) + "\n"


def cmd_score(args: argparse.Namespace) -> int:

    from ..config import ConfigError, read_toml
    from ..hand.config import parse_hand_config
    from ..io import jsonable, write_bytes, write_json
    from ..skills.config import load_hand, load_skill_config, parse_skill_config
    from ..skills.figures import score_figure
    from ..skills.score import score_hand

    base = load_skill_config(args.config)[0] if args.config else None
    hands = []
    for h in args.hands or [None]:
        if h is None:
            hands.append(
                ("default", load_hand(parse_skill_config({"skill": {"kind": "shift"}}).hand, None))
            )
        else:
            try:
                hands.append((Path(h).stem, parse_hand_config(read_toml(Path(h)))))
            except ConfigError as err:
                raise ConfigError(f"{h}: {err}") from None
    if args.names:
        if len(args.names) != len(hands):
            raise ValueError(f"--names needs {len(hands)} name(s), got {len(args.names)}")
        hands = [(n, hc) for n, (_, hc) in zip(args.names, hands)]
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    scores = [score_hand(hc, name, base, progress=say) for name, hc in hands]
    out = Path(args.out)
    write_json(out / "score.json", jsonable([s.table() for s in scores]))
    buf = io.StringIO()
    wr = csv.writer(buf)
    wr.writerow(["hand", *_COLUMNS])
    for s in scores:
        for r in s.rows:
            wr.writerow([s.name, *(r[c] for c in _COLUMNS)])
    write_bytes(out / "score.csv", buf.getvalue().encode())
    md = score_markdown(scores)
    write_bytes(out / "score.md", md.encode())
    score_figure(scores, out / "score.png")
    print(md)
    print(f"wrote {out}/score.json, score.csv, score.md, score.png", file=sys.stderr)
    return 0


def add_subcommands(sub) -> None:
    sk = sub.add_parser("skill", help="compose a skill from primitives, simulate it, write all")
    sk.add_argument("kind", choices=SKILLS)
    sk.add_argument("config", nargs="?", help="skill TOML (see configs/skills/); default built-in")
    sk.add_argument("--out", default="out/skill")
    sk.add_argument("--no-simulate", action="store_true", help="compose only")
    sk.add_argument("--open-loop", action="store_true", help="planned torques, no re-planning")
    sk.add_argument("--no-figures", action="store_true")
    sk.add_argument("--quiet", action="store_true")
    sk.set_defaults(func=cmd_skill)
    sc = sub.add_parser("score", help="a hand's score on the standard skill set")
    sc.add_argument("hands", nargs="*", help="hand TOML config(s); default: the built-in hand")
    sc.add_argument("--names", nargs="+", help="labels of the hands in the tables")
    sc.add_argument("--config", help="skill TOML whose friction and [search] grid the score uses")
    sc.add_argument("--out", default="out/score")
    sc.add_argument("--quiet", action="store_true")
    sc.set_defaults(func=cmd_score)
