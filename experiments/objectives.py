"""T1, T2 and c = T1/T2 of the three thesis primitives under each step objective.

Each preset is planned with ``sum``, ``max``, ``lightest`` and ``margin`` (the last with
a torque limit on both joints of twice the ``sum`` plan's largest |Ti|, which it needs
to be bounded), and
with ``sum`` and ``lightest`` once more under friction safety factors (1.5 on the finger,
1.25 on a static ground contact) and a 0.2 N normal-force floor. The figure shows c(t)
per objective; the table the ranges of T1, T2, c and the smallest friction margins
(true μ).

    python -m experiments.objectives --out results/objectives --figures docs/figures/robust
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--figures", default=None, help="also write the figure here")
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ihm_jax.io import write_bytes, write_json
    from ihm_jax.planner import StepStatus, plan
    from ihm_jax.presets import preset

    kinds = ("sliding", "rolling", "tipping")
    rows = [
        "| primitive | objective | T1 [N m] | T2 [N m] | c = T1/T2 | finger margin min [N] "
        "| ground margin min [N] |",
        "|---|---|---|---|---|---|---|",
    ]
    data: dict = {}
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=False)
    for ax, kind in zip(axes, kinds):
        prim, opts = preset(kind)
        base = plan(prim, opts)
        peak = float(np.max(np.abs(np.asarray(base.tau))))
        limited = dataclasses.replace(
            prim, scene=dataclasses.replace(prim.scene, torque_limit=jnp.full(2, 2 * peak))
        )
        s_ground = 1.0 if kind == "sliding" else 1.25
        robust = dataclasses.replace(
            prim,
            scene=dataclasses.replace(
                prim.scene,
                friction_safety=jnp.asarray([1.5, s_ground]),
                normal_floor=jnp.asarray(0.2),
            ),
        )
        cases = [
            ("sum", prim, "sum"),
            ("max", prim, "max"),
            ("lightest", prim, "lightest"),
            (f"margin, |Ti| ≤ {2 * peak:.3g} N m", limited, "margin"),
            (f"sum, μ/(1.5, {s_ground:g}), N ≥ 0.2 N", robust, "sum"),
            (f"lightest, μ/(1.5, {s_ground:g}), N ≥ 0.2 N", robust, "lightest"),
        ]
        data[kind] = {}
        for label, pr, objective in cases:
            p = plan(pr, dataclasses.replace(opts, objective=objective))
            st = np.asarray(p.status)
            ok = st == StepStatus.OK
            t, tau, c = np.asarray(p.t), np.asarray(p.tau), np.asarray(p.c)
            fm, gm = np.asarray(p.finger_margin), np.asarray(p.ground_margin)

            def rng(x):
                x = x[np.isfinite(x)]
                return [float(x.min()), float(x.max())] if x.size else [None, None]

            entry = {
                "steps_ok": int(ok.sum()),
                "steps": int(st.size),
                "T1": rng(tau[ok, 0]),
                "T2": rng(tau[ok, 1]),
                "c": rng(c[ok]),
                "finger_margin_min": float(fm[ok].min()),
                "ground_margin_min": float(gm[ok].min()),
            }
            data[kind][label] = entry

            def f(r):
                return "—" if r[0] is None else f"{r[0]:.3g} … {r[1]:.3g}"

            rows.append(
                f"| {kind} | {label} | {f(entry['T1'])} | {f(entry['T2'])} | {f(entry['c'])} "
                f"| {entry['finger_margin_min']:.3g} | {entry['ground_margin_min']:.3g} |"
            )
            ax.plot(t[ok], np.where(ok, c, np.nan)[ok], lw=1.2, label=label)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(f"{kind}: transmission coefficient c = T1/T2 per step objective")
        ax.set_ylabel("c")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    out = Path(a.out)
    write_json(out / "objectives.json", data)
    write_bytes(out / "objectives.md", ("\n".join(rows) + "\n").encode())
    for folder in [out] + ([Path(a.figures)] if a.figures else []):
        folder.mkdir(parents=True, exist_ok=True)
        fig.savefig(folder / "c_by_objective.png", dpi=110)
    print("\n".join(rows))
    print(json.dumps({k: list(v) for k, v in data.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
