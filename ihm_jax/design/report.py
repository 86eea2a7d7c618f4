"""The design-study workflow behind ``ihm-jax design-study``: the transmission-range
requirements of a primitive library, the feasibility maps, the recommended range and
the best fixed c of a single-actuator finger.

:func:`design_study` computes (nothing written); :func:`write_design_study` writes the
arrays, the figures and ``summary.json``, each atomically. Float64 needs
``jax_enable_x64``.
"""

from __future__ import annotations

import dataclasses
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from ..io import write_json, write_npz
from .study import StudySpec, c_ranges, check_range, feasibility_map, narrowest_range
from .transmission import (
    best_fixed_c,
    exact_feasibility_map,
    most_robust_maximum,
    narrowest_exact_range,
    psi_grid,
    range_requirements,
)

__all__ = [
    "REPORTED_TARGETS",
    "StudyReport",
    "design_study",
    "load_study_spec",
    "write_design_study",
]

REPORTED_TARGETS = (0.5, 0.75, 0.8, 0.9, 0.95, 0.99)
"""Fractions of the library whose narrowest ranges the summary lists."""


def load_study_spec(path: str | Path | None) -> StudySpec:
    """A :class:`StudySpec` from a TOML file (its ``[study]`` table or the whole file;
    None: the defaults); unknown fields and bad TOML are ValueErrors naming the file."""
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


class StudyReport(NamedTuple):
    """What a design study found: the arrays of each ``.npz`` file (by file name), what
    the figures draw, and the summary."""

    spec: StudySpec
    files: dict[str, dict[str, np.ndarray]]
    maps: dict[str, Any]  # the grids, fractions and ranges the figures draw
    summary: dict[str, Any]


def design_study(
    spec: StudySpec | None = None, check: int = 0, say: Callable[[str], None] | None = None
) -> StudyReport:
    """Plan the spec's primitive library and find the c ranges it needs.

    - Free plans: each primitive's c range; the fraction of the library inside each
      range [c_min, c_max] of an asinh-spaced grid; the narrowest range for the target
      (a sufficient condition).
    - Exact: the range imposed on the planner (per-step arcs of admissible c), on the
      same grid and an 8× finer one; the narrowest range for the target (the
      recommended range).
    - Single-actuator fingers: the fixed c that realises the most of the library.

    ``spec`` None is ``StudySpec()``. ``check`` > 0 plans that many primitives per kind
    with the recommended ranges imposed, as a check of the maps. ``say`` receives
    progress lines (None: silent).
    """
    spec = StudySpec() if spec is None else spec
    say = say or (lambda _m: None)
    t0 = time.perf_counter()
    r, libs = c_ranges(spec, progress=say)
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
        if rec is not None and check > 0:
            k = min(check, int(s.sum()))
            sub = jax.tree.map(lambda x, k=k: x[:k], prims)
            idx = np.flatnonzero(s)[:k]
            realised = fin[idx] & (r.c_min[idx] >= rec[0]) & (r.c_max[idx] <= rec[1])
            checks[kind] = check_range(sub, opts, rec, realised)
            say(f"{kind}: checked the free-plan range on {k} primitives with the planner")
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
    if rec_exact is not None and check > 0:
        j = int(np.argmin(np.abs(fine - rec_exact[0])))
        offset = 0
        for kind, prims, opts in libs:
            k = min(check, prims.durations.shape[0])
            sub = jax.tree.map(lambda x, k=k: x[:k], prims)
            realised = need_fine[offset : offset + k, j] <= rec_exact[1]
            checks_exact[kind] = check_range(sub, opts, rec_exact, realised)
            offset += prims.durations.shape[0]
    say(f"recommended (exact) narrowest range for {spec.target:.0%}: {rec_exact}")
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
        say(f"{kind}: best fixed c {c_k:.4g} realises {cov_k:.1%}")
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
    files = {
        "c_ranges.npz": dict(
            kind=r.kind,
            c_min=r.c_min,
            c_max=r.c_max,
            feasible=r.feasible,
            status_counts=r.status_counts,
        ),
        "feasibility_map.npz": dict(c_min_grid=a, c_max_grid=b, fraction=frac),
        "fixed_c_coverage.npz": dict(
            psi=psis,
            c=np.tan(psis),
            fraction=curve_all,
            **{f"fraction_{k}": v for k, v in curves.items()},
        ),
        "feasibility_map_exact.npz": dict(c_min_grid=a, c_max_grid=b, fraction=frac_exact),
    }
    maps = dict(
        a=a, b=b, frac=frac, rec=rec, frac_exact=frac_exact, rec_exact=rec_exact,
        psis=psis, curve_all=curve_all, curves=curves, single=single,
    )  # fmt: skip
    return StudyReport(spec, files, maps, summary)


def write_design_study(r: StudyReport, out: str | Path) -> dict[str, Any]:
    """Write the report's ``.npz`` files, ``feasibility_map.png``,
    ``feasibility_map_exact.png``, ``fixed_c_coverage.png`` and ``summary.json`` under
    ``out``; returns the summary."""
    from .figures import feasibility_heatmap, fixed_c_figure

    out = Path(out)
    for name, arrays in r.files.items():
        write_npz(out / name, **arrays)
    m, spec = r.maps, r.spec
    feasibility_heatmap(m["a"], m["b"], m["frac"], m["rec"], spec, out / "feasibility_map.png")
    feasibility_heatmap(
        m["a"], m["b"], m["frac_exact"], m["rec_exact"], spec,
        out / "feasibility_map_exact.png", exact=True,
    )  # fmt: skip
    fixed_c_figure(
        m["psis"], m["curve_all"], m["curves"], m["single"], out / "fixed_c_coverage.png"
    )
    write_json(out / "summary.json", r.summary)
    return r.summary
