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
import math
import sys
from pathlib import Path

from .task import SKILLS


def _jsonable(x):
    import numpy as np

    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def composition_dict(comp) -> dict:
    """The composed plan as JSON-ready data (primitives, roles, timings, switches)."""
    role = comp.role
    return _jsonable(
        {
            "task": comp.task.name,
            "task_poses": comp.task.poses,
            "feasible": comp.feasible,
            "reason": comp.reason,
            "role": None
            if role is None
            else {
                "manipulator": role.manipulator,
                "supports": list(role.supports),
                "support_contacts_body_m": role.support_contacts,
                "support_spread": role.spread,
            },
            "total_time_s": comp.total_time,
            "cost": comp.cost,
            "primitives": [
                {
                    "index": k,
                    "kind": p.kind,
                    "leg": p.leg,
                    "manipulator": role.manipulator,
                    "supports": list(role.supports),
                    "t_start_s": p.t_start,
                    "duration_s": p.duration,
                    "start_pose": p.start,
                    "goal_pose": p.goal,
                    "contact_com_frame_m": p.contact,
                    "mean_speed_m_s": p.speed,
                    "peak_torque_Nm": p.peak_torque,
                    "c_range": list(p.c_range),
                    "max_support_force_N": p.max_support_force,
                    "cost": p.cost,
                }
                for k, p in enumerate(comp.primitives)
            ],
            "switches": [
                {
                    "t_s": s.t,
                    "duration_s": s.duration,
                    "pose": s.pose,
                    "what": s.what,
                    "hold_status": s.hold_status,
                    "hold_max_force_N": s.hold_max_force,
                }
                for s in comp.switches
            ],
            "search": comp.stats,
        }
    )


def _plan_arrays(comp) -> dict:
    out = {}
    for k, p in enumerate(comp.primitives):
        for f in ("t", "object_pose", "object_vel", "tip", "q", "tau", "c", "F23", "F34", "status"):
            out[f"p{k}_{f}"] = p.plan[f]
        for f in ("max_force", "f_world", "tau", "q", "status"):
            out[f"p{k}_support_{f}"] = p.support[f]
        out[f"p{k}_t_task"] = p.t_start + p.plan["t"]
    return out


_SKILL_OUTPUTS = (
    "composition.json",
    "plan.npz",
    "composition.png",
    "simulation.json",
    "trajectory.npz",
    "simulation.png",
    "frames.png",
    "animation.gif",
    "summary.json",
)


def cmd_skill(args: argparse.Namespace) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ..io import write_json, write_npz
    from .composer import compose_skill
    from .config import load_skill_config, skill_preset

    if args.config:
        cfg, hc = load_skill_config(args.config)
        if cfg.skill.kind != args.kind:
            raise ValueError(
                f"{args.config}: [skill] kind = {cfg.skill.kind!r} but the command asks for "
                f"{args.kind!r}"
            )
    else:
        cfg, hc = skill_preset(args.kind)
    out = Path(args.out)
    for name in _SKILL_OUTPUTS:  # a re-run never leaves an older run's files beside its own
        (out / name).unlink(missing_ok=True)
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    comp = compose_skill(cfg, hc, progress=say)
    cd = composition_dict(comp)
    cd["config"] = str(args.config) if args.config else f"preset:{args.kind}"
    write_json(out / "composition.json", cd)
    if not comp.feasible:
        print(f"{args.kind}: impossible: {comp.reason}", file=sys.stderr)
        print(json.dumps({"feasible": False, "reason": comp.reason}, indent=2))
        return 1
    write_npz(out / "plan.npz", **_plan_arrays(comp))
    assert comp.role is not None  # feasible
    figures = []
    if not args.no_figures:
        from .figures import composition_figure

        figures.append(composition_figure(comp, out / "composition.png"))
    summary = {
        "skill": args.kind,
        "feasible": True,
        "primitives": len(comp.primitives),
        "switches": len(comp.switches),
        "total_time_s": comp.total_time,
        "manipulator": comp.role.manipulator,
        "supports": list(comp.role.supports),
        "search": comp.stats,
    }
    rc = 0
    if not args.no_simulate:
        from .execution import execute

        outcome = execute(comp, cfg, closed=not args.open_loop, progress=say)
        sim = _jsonable(outcome.summary())
        write_json(out / "simulation.json", sim)
        traj = {}
        for o in outcome.primitives:
            if o.rollout is not None:
                for f in ("t", "qpos", "qvel", "object_pose", "tau", "F23", "finger_normal"):
                    traj[f"p{o.index}_{f}"] = np.asarray(getattr(o.rollout, f))
        write_npz(out / "trajectory.npz", **traj)
        if not args.no_figures:
            from .figures import animation_frames, execution_figure, task_animation

            figures.append(execution_figure(comp, outcome, out / "simulation.png"))
            figures.append(animation_frames(comp, outcome, out / "frames.png"))
            figures.append(task_animation(comp, outcome, out / "animation.gif"))
        summary["simulation"] = {
            k: sim[k] for k in ("mode", "completed", "final_position_error_m")
        } | {"primitive_final_errors_m": [p["final_error_m"] for p in sim["primitives"]]}
        rc = 0 if outcome.completed else 1
    summary["files"] = sorted(
        ["composition.json", "plan.npz"]
        + ([] if args.no_simulate else ["simulation.json", "trajectory.npz"])
        + [f.name for f in figures]
    )
    write_json(out / "summary.json", _jsonable(summary))
    print(json.dumps(_jsonable(summary), indent=2))
    return rc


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
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..config import ConfigError, read_toml
    from ..hand.config import parse_hand_config
    from ..io import write_bytes, write_json
    from .config import load_hand, load_skill_config, parse_skill_config
    from .figures import score_figure
    from .score import score_hand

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
    write_json(out / "score.json", _jsonable([s.table() for s in scores]))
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
