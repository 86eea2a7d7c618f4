"""Figures of the design workflows: a tuned plan against the original, the
transmission-range feasibility maps and the fixed-c coverage (matplotlib, Agg)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..io import save_figure
from ..plots import tidy_ylim

__all__ = ["before_after_figure", "feasibility_heatmap", "fixed_c_figure"]


def before_after_figure(before, after, labels, path) -> None:
    """Torques, c(t) and friction margins before and after (one figure)."""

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


def fixed_c_figure(psis, curve, curves, single, path) -> None:
    """The fraction of the library each fixed c realises, per kind and in all, with the
    best c marked."""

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


def feasibility_heatmap(a, b, frac, rec, spec, path, exact=False) -> None:
    """The fraction of the library each range [c_min, c_max] realises, with the
    recommended range marked (``exact``: the range imposed; else the free plan inside)."""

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
