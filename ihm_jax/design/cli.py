"""The ``tune`` and ``design-study`` subcommands (registered by :mod:`ihm_jax.cli`).

Everything is computed and checked before the first file is written; each file is
written atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from .._argtypes import add_ground_contact_option


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def config_toml(data: dict, header: str = "") -> str:
    """A config dict (``Config.model_dump()``) as TOML text; None values are omitted."""
    lines = [f"# {h}" for h in header.splitlines()]
    for section, fields in data.items():
        lines.append(f"\n[{section}]")
        for k, v in fields.items():
            if v is not None:
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines).lstrip("\n") + "\n"


def _load(args):
    from ..config import load_config
    from ..presets import preset_config

    if args.config and args.preset:
        raise ValueError("give a CONFIG file or --preset, not both")
    if not args.config and not args.preset:
        raise ValueError("give a CONFIG file or --preset NAME")
    return load_config(args.config) if args.config else preset_config(args.preset)


# Coverage fractions whose narrowest ranges design-study reports (and the spec's own).
REPORTED_TARGETS = (0.5, 0.75, 0.8, 0.9, 0.95, 0.99)


def _figure(before, after, labels, path):
    """Torques, c(t) and friction margins before and after (one figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io import save_figure
    from ..plots import tidy_ylim

    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=False)
    for p, lab, ls in ((before, labels[0], "--"), (after, labels[1], "-")):
        v = np.asarray(p.valid)
        t = np.asarray(p.t)[v]
        tau = np.asarray(p.tau)[v]
        ax[0].plot(t, tau[:, 0], ls, color="C0", label=f"T1 {lab}")
        ax[0].plot(t, tau[:, 1], ls, color="C1", label=f"T2 {lab}")
        ax[1].plot(t, np.asarray(p.c)[v], ls, color="C2", label=f"c {lab}")
        ax[2].plot(t, np.asarray(p.finger_margin)[v], ls, color="C3", label=f"finger {lab}")
        ax[2].plot(t, np.asarray(p.ground_margin)[v], ls, color="C4", label=f"ground {lab}")
    tidy_ylim(ax[1], [line.get_ydata() for line in ax[1].get_lines()])
    for a, y in zip(ax, ("torque [N m]", "c = T1/T2", "friction margin [N]")):
        a.set_ylabel(y)
        a.set_xlabel("t [s]")
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def cmd_tune(args: argparse.Namespace) -> int:
    """Tune a primitive's segment durations; write the tuned config, history, figures."""
    for opt, val in (
        ("--min-horizon", args.min_horizon),
        ("--ground-contact", args.ground_contact),
    ):
        if val is not None and not args.simulate:
            raise ValueError(f"{opt} applies to --simulate only")
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ..config import parse_config
    from ..io import write_json, write_npz
    from ..planner import plan
    from .tune import TuneOptions, tune

    cfg = _load(args)
    topts = TuneOptions(
        objective=args.objective,
        iterations=args.iterations,
        learning_rate=args.learning_rate,
        temperature=args.temperature,
        torque_limit=args.torque_limit,
    )
    prim, opts = cfg.primitive_arrays(), cfg.options()
    prims = jax.tree.map(lambda a: a[None], prim)
    _log(f"tuning {opts.kind} durations {np.asarray(prim.durations).tolist()} for {args.objective}")
    t0 = time.perf_counter()
    r = tune(
        prims,
        opts,
        topts,
        progress=lambda it, loss: _log(f"iteration {it}/{topts.iterations}: loss {loss[0]:.6g}"),
    )
    seconds = time.perf_counter() - t0
    if not bool(r.after.feasible[0]):
        raise ValueError("the tuned plan is infeasible (a bug: only feasible iterates are kept)")
    T = [float(x) for x in r.durations[0]]
    data = cfg.model_dump()
    data["primitive"]["durations"] = T
    limit = float(r.torque_limit[0])
    lim = data["limits"]
    if math.isfinite(limit):
        lim["torque_limit"] = [min(limit, float(x)) for x in lim["torque_limit"]]
    for key in ("torque_limit", "force_limit"):  # inf is the default and not valid TOML input
        if not np.all(np.isfinite(lim[key])):
            lim.pop(key)
    text = config_toml(data, f"Tuned by `ihm-jax tune --objective {args.objective}`.")
    import tomllib

    tuned_cfg = parse_config(tomllib.loads(text))  # the written config must load
    n = r.n_steps
    p0 = plan(prim, dataclasses.replace(opts, n_steps=n))
    p1 = plan(tuned_cfg.primitive_arrays(), dataclasses.replace(tuned_cfg.options(), n_steps=n))

    def metrics(m):
        return {k: float(np.asarray(getattr(m, k))[0]) for k in m._fields}

    simulation = (
        _simulate(
            prim,
            tuned_cfg.primitive_arrays(),
            opts,
            p0,
            p1,
            args.min_horizon,
            args.ground_contact or "solid",
        )
        if args.simulate
        else None
    )
    summary = {
        "source": str(args.config) if args.config else f"preset:{args.preset}",
        "objective": args.objective,
        "durations_before": [float(x) for x in r.initial_durations[0]],
        "durations_after": T,
        "torque_limit_imposed": limit if math.isfinite(limit) else None,
        "objective_before": float(r.objective_before[0]),
        "objective_after": float(r.objective_after[0]),
        "before": metrics(r.before),
        "after": metrics(r.after),
        "iterations": topts.iterations,
        "rejected_iterations": int(r.rejected[0]),
        "seconds_including_compile": round(seconds, 2),
    }
    if simulation is not None:
        summary["simulation"] = simulation
    out = Path(args.out)
    (out / "tuned.toml").parent.mkdir(parents=True, exist_ok=True)
    from ..io import write_bytes

    write_bytes(out / "tuned.toml", text.encode())
    write_npz(out / "history.npz", loss=r.history[:, 0])
    write_json(out / "summary.json", summary)
    if not args.no_figures:
        _figure(p0, p1, ("before", "after"), out / "before_after.png")
    b, a = summary["before"], summary["after"]
    _log(
        f"peak torque {b['peak_torque']:.5g} → {a['peak_torque']:.5g} N m, c range "
        f"[{b['c_min']:.4g}, {b['c_max']:.4g}] → [{a['c_min']:.4g}, {a['c_max']:.4g}], "
        f"time {b['total_time']:.4g} → {a['total_time']:.4g} s"
    )
    print(json.dumps({k: summary[k] for k in ("objective", "durations_after")}, indent=2))
    _log(
        f"wrote {out}/tuned.toml, summary.json, history.npz"
        + ("" if args.no_figures else ", before_after.png")
    )
    return 0


def _simulate(
    prim0, prim1, opts, p0, p1, min_horizon: float | None, ground_contact: str = "solid"
) -> dict:
    """Both plans in MuJoCo's C engine, open loop and closed loop (tracking; the thesis's
    re-planning law with ``min_horizon``)."""
    from ..sim.control import ClosedLoopOptions
    from ..sim.model import SimOptions, build_model
    from ..sim.rollout import closed_loop, open_loop, tracking_metrics

    keys = (
        "final_position_error_m",
        "max_position_error_m",
        "final_angle_error_rad",
        "max_slip_m_s",
        "contact_loss_fraction",
        "finite",
    )
    cl = ClosedLoopOptions(period=opts.dt)
    if min_horizon is not None:
        cl = dataclasses.replace(cl, law="replan", min_horizon=min_horizon)
    out: dict[str, Any] = {
        "closed_loop_options": {
            "period": cl.period,
            "law": cl.law,
            "min_horizon": cl.min_horizon if cl.law == "replan" else None,
        },
        "ground_contact": ground_contact,
    }
    sopts = SimOptions(ground_contact=ground_contact)
    for label, prim, p in (("before", prim0, p0), ("after", prim1, p1)):
        sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
        runs = {
            "open_loop": open_loop(sm, p),
            "closed_loop": closed_loop(sm, prim, opts, cl, p),
        }
        out[label] = {}
        for mode, r in runs.items():
            m = tracking_metrics(r, p, sm, scene=prim.scene)
            out[label][mode] = {k: m[k] for k in keys}
            _log(f"simulated {label}, {mode}: final error {m['final_position_error_m']:.3g} m")
    return out


def _study_spec(path: str | None):
    import tomllib

    from .study import StudySpec

    if path is None:
        return StudySpec()
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"study spec not found: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    sec = data.get("study", data)
    fields = {f.name for f in dataclasses.fields(StudySpec)}
    unknown = sorted(set(sec) - fields)
    if unknown:
        raise ValueError(f"{path}: unknown study field(s) {unknown}; allowed: {sorted(fields)}")
    if "kinds" in sec:
        sec = {**sec, "kinds": tuple(sec["kinds"])}
    return StudySpec(**sec)


def cmd_design_study(args: argparse.Namespace) -> int:
    """c ranges of a primitive library, the feasibility map and the recommended range."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ..io import write_json, write_npz
    from .study import c_ranges, check_range, feasibility_map, narrowest_range
    from .transmission import (
        best_fixed_c,
        exact_feasibility_map,
        most_robust_maximum,
        narrowest_exact_range,
        psi_grid,
        range_requirements,
    )

    spec = _study_spec(args.spec)
    if args.per_kind is not None:
        spec = dataclasses.replace(spec, per_kind=args.per_kind)
    t0 = time.perf_counter()
    r, libs = c_ranges(spec, progress=_log)
    fin = r.feasible & np.isfinite(r.c_min) & np.isfinite(r.c_max)
    lo_all, hi_all = r.c_min[fin], r.c_max[fin]
    a_lo = spec.c_lo if spec.c_lo is not None else float(min(np.quantile(lo_all, 0.01), 0.0))
    b_hi = spec.c_hi if spec.c_hi is not None else float(max(np.quantile(hi_all, 0.99), 0.0))
    # asinh spacing: fine near c = 0, where most primitives sit, coarse in the tails.
    a = np.sinh(np.linspace(np.arcsinh(a_lo), np.arcsinh(b_hi), spec.grid))
    b = a.copy()
    frac = feasibility_map(r, a, b)
    rec = narrowest_range(r, spec.target)
    targets = {}
    for p in sorted({*REPORTED_TARGETS, spec.target}):
        nr = narrowest_range(r, p)
        targets[str(p)] = list(nr) if nr else None
    per_kind = {}
    checks = {}
    for ki, (kind, prims, opts) in enumerate(libs):
        s = r.kind == ki
        per_kind[kind] = {
            "primitives": int(s.sum()),
            "feasible_free_plan": int(r.feasible[s].sum()),
            "finite_c_range": int(fin[s].sum()),
            "c_min_quantiles_1_50_99": np.quantile(r.c_min[s & fin], [0.01, 0.5, 0.99]).tolist()
            if (s & fin).any()
            else None,
            "c_max_quantiles_1_50_99": np.quantile(r.c_max[s & fin], [0.01, 0.5, 0.99]).tolist()
            if (s & fin).any()
            else None,
        }
        if rec is not None and args.check > 0:
            k = min(args.check, int(s.sum()))
            sub = jax.tree.map(lambda x, k=k: x[:k], prims)
            idx = np.flatnonzero(s)[:k]
            realised = fin[idx] & (r.c_min[idx] >= rec[0]) & (r.c_max[idx] <= rec[1])
            checks[kind] = check_range(sub, opts, rec, realised)
            _log(f"{kind}: checked the free-plan range on {k} primitives with the planner")
    # Exact: every range imposed on the planner (per-step arcs of admissible c).
    fine = np.sinh(np.linspace(np.arcsinh(a_lo), np.arcsinh(b_hi), 8 * spec.grid))
    need = np.concatenate(
        [range_requirements(p_, o_, np.concatenate([a, fine])) for _k, p_, o_ in libs]
    )
    need_map, need_fine = need[:, : a.size], need[:, a.size :]
    frac_exact = exact_feasibility_map(need_map, a, b)
    rec_exact = narrowest_exact_range(need_fine, fine, spec.target)
    targets_exact = {}
    for p in sorted({*REPORTED_TARGETS, spec.target}):
        nr = narrowest_exact_range(need_fine, fine, p)
        targets_exact[str(p)] = list(nr) if nr else None
    checks_exact = {}
    if rec_exact is not None and args.check > 0:
        j = int(np.argmin(np.abs(fine - rec_exact[0])))
        offset = 0
        for kind, prims, opts in libs:
            k = min(args.check, prims.durations.shape[0])
            sub = jax.tree.map(lambda x, k=k: x[:k], prims)
            realised = need_fine[offset : offset + k, j] <= rec_exact[1]
            checks_exact[kind] = check_range(sub, opts, rec_exact, realised)
            offset += prims.durations.shape[0]
    _log(f"recommended (exact) narrowest range for {spec.target:.0%}: {rec_exact}")
    # Single-actuator fingers: the one fixed c realising the most of the library.
    grid = 1024
    psis = psi_grid(grid)
    counts = np.zeros(grid)
    single, curves = {}, {}
    for kind, prims, opts in libs:
        c_k, cov_k, curve = best_fixed_c(prims, opts, grid)
        counts += curve * prims.durations.shape[0]
        curves[kind] = curve
        single[kind] = {"best_c": c_k, "coverage": cov_k}
        _log(f"{kind}: best fixed c {c_k:.4g} realises {cov_k:.1%}")
    curve_all = counts / r.feasible.size
    k_best = most_robust_maximum(curve_all)
    single["all_kinds"] = {
        "best_c": float(np.tan(psis[k_best])),
        "coverage": float(curve_all[k_best]),
    }
    max_frac = float(fin.mean())
    summary = {
        "spec": dataclasses.asdict(spec),
        "primitives": int(r.feasible.size),
        "feasible_free_plans": int(r.feasible.sum()),
        "target": spec.target,
        # The range to build: the narrowest with which the planner, the range imposed,
        # realises the target fraction (exact). The free-plan one below is only a
        # sufficient condition, and much wider.
        "recommended_c_range": list(rec_exact) if rec_exact else None,
        "exact": {
            "narrowest_range": list(rec_exact) if rec_exact else None,
            "narrowest_range_by_target": targets_exact,
            "planner_check_of_recommended_range": checks_exact,
            "max_fraction": float(np.nanmax(frac_exact)),
        },
        "free_plan_inside": {
            "narrowest_range": list(rec) if rec else None,
            "narrowest_range_by_target": targets,
            "planner_check_of_narrowest_range": checks,
            "max_coverable_fraction": max_frac,
        },
        "per_kind": per_kind,
        "single_actuator_fixed_c": single,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    out = Path(args.out)
    write_npz(
        out / "c_ranges.npz",
        kind=r.kind,
        c_min=r.c_min,
        c_max=r.c_max,
        feasible=r.feasible,
        status_counts=r.status_counts,
    )
    write_npz(out / "feasibility_map.npz", c_min_grid=a, c_max_grid=b, fraction=frac)
    write_npz(
        out / "fixed_c_coverage.npz",
        psi=psis,
        c=np.tan(psis),
        fraction=curve_all,
        **{f"fraction_{k}": v for k, v in curves.items()},
    )
    write_npz(out / "feasibility_map_exact.npz", c_min_grid=a, c_max_grid=b, fraction=frac_exact)
    _heatmap(a, b, frac, rec, spec, out / "feasibility_map.png")
    _heatmap(a, b, frac_exact, rec_exact, spec, out / "feasibility_map_exact.png", exact=True)
    _fixed_c_figure(psis, curve_all, curves, single, out / "fixed_c_coverage.png")
    write_json(out / "summary.json", summary)
    print(
        json.dumps(
            {
                **{k: summary[k] for k in ("primitives", "target", "recommended_c_range")},
                "free_plan_inside_range": summary["free_plan_inside"]["narrowest_range"],
            }
        )
    )
    _log(
        f"wrote {out}/summary.json, c_ranges.npz, feasibility_map.npz/.png, "
        "fixed_c_coverage.npz/.png"
    )
    return 0


def _fixed_c_figure(psis, curve, curves, single, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io import save_figure

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for kind, cv in curves.items():
        ax.plot(psis, cv, lw=0.9, alpha=0.8, label=kind)
    ax.plot(psis, curve, "k-", lw=1.6, label="whole library")
    best = single["all_kinds"]
    ax.plot(
        [np.arctan(best["best_c"])],
        [best["coverage"]],
        "r*",
        ms=11,
        label=f"best c = {best['best_c']:.3g}: {best['coverage']:.1%}",
    )
    ticks = [-30, -3, -1, -0.3, 0, 0.3, 1, 3, 30]
    ax.set_xticks(np.arctan(ticks), [str(t) for t in ticks], fontsize=7)
    ax.set_xlabel("fixed transmission coefficient c = T1/T2 (axis: arctan c)")
    ax.set_ylabel("fraction realised")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _heatmap(a, b, frac, rec, spec, path, exact=False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import save_figure

    fig, ax = plt.subplots(figsize=(6, 5))
    im = ax.pcolormesh(a, b, frac.T, shading="nearest", vmin=0, vmax=1, cmap="viridis")
    fig.colorbar(im, ax=ax, label="fraction of the library realised")
    if rec is not None:
        what = "recommended: narrowest" if exact else "narrowest (free plan)"
        ax.plot([rec[0]], [rec[1]], "r*", ms=12, label=f"{what} for {spec.target:.0%}")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("mechanism c_min")
    ax.set_ylabel("mechanism c_max")
    how = "range imposed (exact)" if exact else "free plan inside the range (sufficient)"
    ax.set_title(
        f"{frac.shape[0]}×{frac.shape[1]} ranges, kinds {', '.join(spec.kinds)}: {how}",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def add_subcommands(sub) -> None:
    """Register ``tune`` and ``design-study`` on an argparse subparsers object."""
    t = sub.add_parser("tune", help="optimise a primitive's segment durations (optax)")
    t.add_argument("config", nargs="?", help="TOML config (see configs/thesis/)")
    t.add_argument("--preset", choices=("sliding", "rolling", "tipping"), default=None)
    t.add_argument("--objective", choices=("peak-torque", "c-range", "time"), required=True)
    t.add_argument("--out", default="out/tune")
    t.add_argument("--iterations", type=int, default=150)
    t.add_argument("--learning-rate", type=float, default=0.05)
    t.add_argument("--temperature", type=float, default=0.01)
    t.add_argument("--torque-limit", type=float, default=None, help="time objective [N m]")
    t.add_argument("--no-figures", action="store_true")
    t.add_argument(
        "--simulate",
        action="store_true",
        help="roll out both plans in MuJoCo (open and closed loop) and report the errors",
    )
    t.add_argument(
        "--min-horizon",
        type=float,
        default=None,
        help="--simulate: close the loop by the thesis's re-planning law with this shortest "
        "horizon T_min [s] instead of tracking the plan (fast tuned segments need a short "
        "one, docs/design.md)",
    )
    add_ground_contact_option(t, default=None)
    t.set_defaults(func=cmd_tune)
    d = sub.add_parser("design-study", help="transmission-range study over a primitive library")
    d.add_argument("spec", nargs="?", help="TOML with a [study] table (StudySpec fields)")
    d.add_argument("--out", default="out/design-study")
    d.add_argument("--per-kind", type=int, default=None)
    d.add_argument("--check", type=int, default=128, help="primitives per kind re-planned")
    d.set_defaults(func=cmd_design_study)
