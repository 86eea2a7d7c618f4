"""Summaries of a sweep store, read chunk by chunk (memory bounded by one chunk).

Statistics are over the feasible variants (status OK) and finite values: count,
mean, min and max are exact; the 5/50/95 % quantiles (inverse-CDF) come from a 4096-bin histogram
uniform in asinh(x) between min and max (c has heavy tails where T2 → 0): the error
is at most one bin, i.e. a relative error ≤ (asinh max − asinh min)/4096 for |x| ≳ 1
(about 0.6 % for c in ±10⁵) and that much absolutely near 0. The feasible fraction
against each varied field is binned by grid value, or in 20 equal bins of the range
(log-spaced for ``log_uniform``).
"""

from __future__ import annotations

import csv
import io
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..config import field_unit
from ..io import save_figure, write_bytes, write_json
from ..planner import StepStatus
from .spec import FieldRule
from .store import open_store

__all__ = ["METRICS", "summarize", "write_report"]

METRICS = (
    "peak_torque",
    "rms_torque",
    "c_min",
    "c_max",
    "c_width",
    "finger_margin",
    "ground_margin",
    "total_time",
    "ne_residual",
)
_BINS = 4096
_FIELD_BINS = 20


_SLAB = 1 << 16  # rows read at a time (whole store chunks): a few MiB per column


def _slabs(g):
    n, chunk = g.attrs["n_variants"], g.attrs["chunk"]
    step = chunk * max(1, _SLAB // chunk)
    names = ["status", "params", *(k for k in METRICS if k != "c_width")]
    arrays = {k: g[k] for k in names}  # metadata read once
    with ThreadPoolExecutor(8) as pool:
        for lo in range(0, n, step):
            hi = min(lo + step, n)
            rows = slice(lo, hi)
            cols = dict(zip(names, pool.map(lambda k, r=rows: np.asarray(arrays[k][r]), names)))
            cols["c_width"] = cols["c_max"] - cols["c_min"]
            yield cols


def _field_edges(r: FieldRule) -> tuple[np.ndarray, bool]:
    """Bin edges of a field's values, and whether they are grid points."""
    if r.is_grid:
        return np.asarray(sorted(set(r.grid()))), True
    span = r.uniform or r.log_uniform
    assert span is not None  # a random rule is uniform or log_uniform
    lo, hi = span
    if r.log_uniform is not None:
        return np.geomspace(lo, hi, _FIELD_BINS + 1), False
    return np.linspace(lo, hi, _FIELD_BINS + 1), False


def summarize(path: str | Path) -> dict:
    """Feasible fraction, failures by reason, metric statistics, feasibility per field."""
    g = open_store(Path(path), mode="r")
    a = g.attrs
    rules = {f: FieldRule.model_validate(r) for f, r in a["rules"].items()}
    n = a["n_variants"]
    counts = np.zeros(256, dtype=np.int64)
    acc = {k: [0, 0.0, math.inf, -math.inf] for k in METRICS}  # count, sum, min, max
    edges = {f: _field_edges(r) for f, r in rules.items()}
    per_field = {
        f: (np.zeros(len(e[0]) + 1, np.int64), np.zeros(len(e[0]) + 1, np.int64))
        for f, e in edges.items()
    }
    for s in _slabs(g):
        counts += np.bincount(s["status"], minlength=256)
        ok = s["status"] == StepStatus.OK
        for k in METRICS:
            v = s[k][ok & np.isfinite(s[k])].astype(np.float64)
            if v.size:
                c = acc[k]
                c[0] += v.size
                c[1] += float(v.sum())
                c[2] = min(c[2], float(v.min()))
                c[3] = max(c[3], float(v.max()))
        for fi, f in enumerate(rules):
            e, is_grid = edges[f]
            x = s["params"][:, fi]
            x = x.astype(np.float64)
            if is_grid:  # the nearest grid point (float32 stores round the values)
                b = np.searchsorted(0.5 * (e[:-1] + e[1:]), x)
            else:  # bins 1 … len(e) − 1; the range ends (and rounding past them) clip in
                b = np.clip(np.digitize(x, e), 1, len(e) - 1)
            tot, feas = per_field[f]
            np.add.at(tot, b, 1)
            np.add.at(feas, b, ok.astype(np.int64))
    hists = {k: np.zeros(_BINS, np.int64) for k in METRICS}
    for s in _slabs(g):  # second pass: quantiles
        ok = s["status"] == StepStatus.OK
        for k in METRICS:
            c = acc[k]
            if c[0] == 0 or c[3] <= c[2]:
                continue
            v = s[k][ok & np.isfinite(s[k])]
            rng = (math.asinh(c[2]), math.asinh(c[3]))
            # Clipped: numpy's asinh of the extremes may differ from math's by an ulp,
            # and np.histogram drops a value past the range (the max, miscounting N).
            y = np.clip(np.arcsinh(v.astype(np.float64)), *rng)
            hists[k] += np.histogram(y, bins=_BINS, range=rng)[0]
    stats = {}
    for k in METRICS:
        cnt, total, lo, hi = acc[k]
        row: dict = {"count": cnt}
        if cnt:
            row |= {"mean": total / cnt, "min": lo, "max": hi}
            for q in (5, 50, 95):
                row[f"p{q:02d}"] = _quantile(hists[k], lo, hi, q / 100)
        stats[k] = row
    unwritten = int(counts[255])
    failures = {
        StepStatus(i).name: int(counts[i]) for i in range(len(StepStatus)) if i and counts[i]
    }
    feasible = int(counts[StepStatus.OK])
    fields = {}
    for f, r in rules.items():
        e, is_grid = edges[f]
        tot, feas = per_field[f]
        if is_grid:
            centres, tot, feas = e, tot[: len(e)], feas[: len(e)]
        else:
            centres = np.sqrt(e[:-1] * e[1:]) if r.log_uniform else 0.5 * (e[:-1] + e[1:])
            tot, feas = tot[1 : len(e)], feas[1 : len(e)]
        frac = np.where(tot > 0, feas / np.maximum(tot, 1), np.nan)
        fields[f] = {
            "grid": is_grid,
            "values": centres.tolist(),
            "count": tot.tolist(),
            "feasible_fraction": [None if np.isnan(x) else float(x) for x in frac],
        }
    return {
        "kind": a["kind"],
        "n_variants": n,
        "complete": unwritten == 0,
        "unwritten": unwritten,
        "feasible": feasible,
        "feasible_fraction": feasible / n,
        "failures": failures,
        "metrics": stats,
        "fields": fields,
        "histograms": {
            k: {"lo": acc[k][2], "hi": acc[k][3], "counts": hists[k].tolist()}
            for k in ("c_min", "c_max", "c_width")
            if acc[k][0]
        },
    }


def _quantile(hist: np.ndarray, lo: float, hi: float, q: float) -> float:
    if hi <= lo:
        return lo
    cdf = np.cumsum(hist)
    target = q * cdf[-1]
    k = int(np.searchsorted(cdf, target, side="left"))
    below = cdf[k - 1] if k else 0
    frac = (target - below) / hist[k] if hist[k] else 0.0
    a, b = math.asinh(lo), math.asinh(hi)
    return min(max(math.sinh(a + (b - a) * (k + frac) / hist.size), lo), hi)


def _csv(summary: dict) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["count", "mean", "min", "p05", "p50", "p95", "max"]
    w.writerow(["quantity", *cols])
    w.writerow(["variants", summary["n_variants"], *[""] * 6])
    w.writerow(["feasible", summary["feasible"], summary["feasible_fraction"], *[""] * 5])
    for name, cnt in summary["failures"].items():
        w.writerow([f"failed:{name}", cnt, cnt / summary["n_variants"], *[""] * 5])
    for k, row in summary["metrics"].items():
        w.writerow([k, *[row.get(c, "") for c in cols]])
    return buf.getvalue().encode()


def _figures(summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    h = summary["histograms"]
    if h:
        fig, axes = plt.subplots(1, len(h), figsize=(4.2 * len(h), 3.4), squeeze=False)
        for ax, (k, d) in zip(axes[0], h.items()):
            counts = np.asarray(d["counts"])
            e = np.sinh(np.linspace(math.asinh(d["lo"]), math.asinh(d["hi"]), counts.size + 1))
            k_per = max(1, counts.size // 128)  # merge bins for a readable histogram
            m = counts[: counts.size // k_per * k_per].reshape(-1, k_per).sum(1)
            ax.stairs(m, e[::k_per][: m.size + 1], fill=True, alpha=0.7)
            ax.set_xscale("asinh")  # the bins are uniform in asinh(c)
            ax.set_yscale("log")
            ax.set_xlabel(k.replace("_", " "))
            ax.set_ylabel("feasible variants")
        title = f"required transmission coefficient c = T1/T2 ({summary['kind']})"
        paths.append(_save(fig, title, out / "c_range.png"))
    fields = summary["fields"]
    cols = min(3, len(fields))
    rows = math.ceil(len(fields) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (f, d) in zip(axes.flat, fields.items()):
        x = np.asarray(d["values"], dtype=float)
        y = np.asarray([np.nan if v is None else v for v in d["feasible_fraction"]])
        ax.plot(x, y, "o-" if d["grid"] else ".-")
        ax.set_ylim(-0.03, 1.03)
        unit = field_unit(f, summary["kind"])
        ax.set_xlabel(f"{f} [{unit}]" if unit else f)
        ax.set_ylabel("feasible fraction")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(fields) :]:
        ax.set_visible(False)
    title = f"feasibility against the swept fields ({summary['n_variants']:,} variants)"
    paths.append(_save(fig, title, out / "feasibility.png"))
    return paths


def _save(fig, title: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def write_report(store: str | Path, out: str | Path) -> dict:
    """Write ``summary.json``, ``summary.csv``, ``c_range.png`` and ``feasibility.png``."""
    out = Path(out)
    summary = summarize(store)
    write_json(out / "summary.json", summary)
    write_bytes(out / "summary.csv", _csv(summary))
    summary["figures"] = [p.name for p in _figures(summary, out)]
    return summary
