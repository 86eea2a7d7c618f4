"""The three thesis presets simulated open loop and closed loop in MuJoCo's C engine.

    python -m experiments.validate_presets --out results/validate_presets [--figures DIR]
        [--ground-contact solid|planar]

Writes validate_presets.json (one metrics dict per preset and mode) and a markdown
table; with --figures, the closed-loop sliding position/error figure and the three
open- vs closed-loop position figures as PNG (the numbers in docs/validation.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--figures", default=None)
    ap.add_argument(
        "--ground-contact",
        choices=("solid", "planar"),
        default="solid",
        help="object–ground contacts (SimOptions.ground_contact; solid: the reference)",
    )
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from ihm_jax.io import write_bytes, write_json
    from ihm_jax.planner import make_model, plan
    from ihm_jax.presets import PRESETS, preset
    from ihm_jax.sim.batch import Thresholds, verdict_of_metrics
    from ihm_jax.sim.control import ClosedLoopOptions
    from ihm_jax.sim.model import SimOptions, build_model
    from ihm_jax.sim.rollout import closed_loop, open_loop, tracking_metrics

    results = {}
    rows = [
        "| preset | mode | verdict | final error | max error | RMS error | max tilt error [rad] | "
        "max slip [m/s] | contact lost | max penetration finger/ground [m] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in PRESETS:
        prim, opts = preset(name)
        p = plan(prim, opts)
        sopts = SimOptions(ground_contact=a.ground_contact)
        sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
        for mode in ("open_loop", "closed_loop"):
            if mode == "open_loop":
                r = open_loop(sm, p)
            else:
                r = closed_loop(sm, make_model(prim, opts), ClosedLoopOptions(period=opts.dt), p)
            m = tracking_metrics(r, p, sm, scene=prim.scene)
            m["verdict"] = verdict_of_metrics(m, Thresholds.execution(name)).name
            results[f"{name}/{mode}"] = m
            unit = "rad" if name == "tipping" else "m"
            if name == "tipping":
                fe, me, re_ = (
                    m["final_angle_error_rad"],
                    m["max_angle_error_rad"],
                    m["rms_angle_error_rad"],
                )
            else:
                fe, me, re_ = (
                    m["final_position_error_m"],
                    m["max_position_error_m"],
                    m["rms_position_error_m"],
                )
            final = f"{fe:.2e} {unit}" if m["finite"] else f"diverged at {m['diverged_at_s']:.2f} s"
            rows.append(
                f"| {name} | {mode.replace('_', ' ')} | {m['verdict']} | {final} | "
                f"{me:.2e} {unit} | "
                f"{re_:.2e} {unit} | {m['max_angle_error_rad']:.2e} | {m['max_slip_m_s']:.2e} | "
                f"{100 * m['contact_loss_fraction']:.1f} % | {m['max_finger_penetration_m']:.1e} / "
                f"{m['max_ground_penetration_m']:.1e} |"
            )
            if a.figures and (mode == "closed_loop" or name != "sliding"):
                import matplotlib

                matplotlib.use("Agg")
                from ihm_jax.sim.figures import simulation_figures

                tmp = Path(a.out) / "figs" / f"{name}_{mode}"
                simulation_figures(r, p, tmp, label=mode.replace("_", " "))
                tag = "_planar" if a.ground_contact == "planar" else ""
                dest = Path(a.figures) / f"{name}_{mode}{tag}_position.png"
                write_bytes(dest, (tmp / "sim_position.png").read_bytes())
    out = Path(a.out)
    write_json(out / "validate_presets.json", results)
    write_bytes(out / "validate_presets.md", ("\n".join(rows) + "\n").encode())
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
