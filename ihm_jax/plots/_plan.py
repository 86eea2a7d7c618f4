r"""The thesis's figure set for one planned primitive (Figs 2.5–2.13, 2.15–2.23, 2.25–2.33).

One call, :func:`plan_figures`, writes every figure of one plan:

=========================  =========  =========  =========  ==================================
file                       sliding    rolling    tipping    content
=========================  =========  =========  =========  ==================================
``mechanism.png``          2.5        2.15       2.25       finger and object at six instants
``mechanism.gif``          2.5        2.15       2.25       the same, animated over the motion
``trajectory.png``         2.6        2.16       2.26       s, v, a, j: SVAJ (blue) and FD (orange)
``torques.png``            2.7        2.17       2.27       T1, T2
``transmission.png``       2.7        2.17       2.27       c = T1/T2 (Eq 2.32), masked where
                                                            undefined
``link1_forces.png``       2.8        2.18       2.28       F14, F12 (on link 1)
``contact_forces.png``     2.9        2.19       2.29       F23 (on the finger), F34 (on the object)
``friction.png``           2.10       2.20       2.30       |F23x| ≤ μ F23y, margins, in-cone flags
``link_linear.png``        2.11       2.21       2.31       link COM velocities and accelerations
``link_angular.png``       2.12       2.22       2.32       q, ω, α of both links
``object_kinematics.png``  2.13       2.23       2.33       object COM velocity and acceleration
=========================  =========  =========  =========  ==================================

Conventions are those of the plan (docs/model.md): world frame at joint 1, ``F_ij`` on body i
from body j, so ``F23y > 0`` is the finger pressing down on the object. Steps whose
status is not OK are shaded red in every time plot and counted in the titles.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from ..dynamics.primitives import Law
from ..dynamics.primitives import law as primitive_law
from ..io import atomic_target, save_figure
from ..status import StepStatus
from ._axes import tidy_ylim

__all__ = ["plan_figures", "svaj_curves"]

_FIG0 = {"sliding": 5, "rolling": 15, "tipping": 25}  # thesis number of the mechanism figure
_NAME = {"sliding": "Sliding", "rolling": "Rolling", "tipping": "Tipping"}
_C_T1, _C_T2 = "tab:blue", "tab:orange"
_DPI = 100


def _np(p) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in p.steps().items()}


def _g(x: float) -> str:
    """Three significant digits; rounding noise (|x| < 1e-12) prints as 0."""
    if not np.isfinite(x):
        return "–"
    return "0" if abs(x) < 1e-12 else f"{x:.3g}"


def _lo(y) -> float:
    y = np.asarray(y)
    return float(np.nanmin(y)) if np.isfinite(y).any() else float("nan")


def _hi(y) -> float:
    y = np.asarray(y)
    return float(np.nanmax(y)) if np.isfinite(y).any() else float("nan")


# Plan outputs that mean nothing where a step is not OK: not drawn there (NaN).
_SOLVED = (
    "tau",
    "F14",
    "F12",
    "F23",
    "F34",
    "ground_normals",
    "c",
    "finger_margin",
    "ground_margin",
    "objective",
    "ne_residual",
    "q",
    "qd",
    "qdd",
)


def _mask_bad(d: dict) -> dict:
    bad = d["status"] != StepStatus.OK
    if not bad.any():
        return d
    out = dict(d)
    for k in _SOLVED:
        v = d[k].astype(float).copy()
        v[bad] = np.nan
        out[k] = v
    out["c_defined"] = d["c_defined"] & ~bad
    return out


def _fig_no(law: Law, i: int) -> str:
    """'Fig 2.N' for the i-th figure of a primitive (0: mechanism … 8: object kinematics)."""
    return f"Fig 2.{_FIG0[law.kind] + i}"


# ---------------------------------------------------------------- what the plan holds


def svaj_curves(d: dict, law: Law | str):
    """Desired (analytic) and finite-difference s, v, a, j of the path coordinate.

    Returns ``(desired, fd, source)``: ``desired`` the plan's own SVAJ samples
    (``Plan.path``), ``fd`` the thesis's differences (``np.gradient`` of the sampled
    coordinate, then of v, then of a; central inside, one-sided at the ends), ``source``
    a short label. ``law``: the primitive's law, or its kind.
    """
    if isinstance(law, str):
        law = primitive_law(law)
    i = law.coordinate[0]
    t = d["t"]
    s = d["object_pose"][:, i]
    fd_v = np.gradient(s, t)
    fd_a = np.gradient(fd_v, t)
    fd = {"s": s, "v": fd_v, "a": fd_a, "j": np.gradient(fd_a, t)}
    desired = {k: d["path"][:, j] for j, k in enumerate("svaj")}
    return desired, fd, "SVAJ of the primitive"


# ------------------------------------------------------------------ shared decoration


def _status_note(status: np.ndarray) -> str:
    from ..planner import StepStatus

    bad = status != StepStatus.OK
    if not bad.any():
        return f"all {status.size} steps OK"
    counts = ", ".join(
        f"{s.name} ×{int((status == s).sum())}"
        for s in StepStatus
        if s != StepStatus.OK and (status == s).any()
    )
    return f"{int(bad.sum())}/{status.size} steps not OK ({counts})"


def _shade_bad(ax, t: np.ndarray, status: np.ndarray, label: bool = True) -> None:
    """Red bands over the steps whose status is not OK."""
    bad = status != StepStatus.OK
    if not bad.any():
        return
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(
            t[a] - dt / 2,
            t[b - 1] + dt / 2,
            color="red",
            alpha=0.18,
            lw=0,
            label="status ≠ OK" if (label and n == 0) else None,
        )


def _panels(d, law, i, title, panels, path: Path, ncols: int = 1, note: str = ""):
    """A column (or grid) of time plots sharing t; panels = [(ylabel, [(label, y, kw)])]."""
    t, status = d["t"], d["status"]
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(6.2 * ncols if ncols > 1 else 9.0, 2.2 * nrows + 0.9),
        sharex=True,
        squeeze=False,
    )
    for ax, (ylabel, series) in zip(axes.flat, panels):
        for label, y, kw in series:
            ax.plot(t, y, label=label, **kw)
        _shade_bad(ax, t, status)
        tidy_ylim(ax, [y for _, y, _ in series])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if ncols == 1:  # legends beside the axes, never over the curves
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        else:
            ax.legend(fontsize=7, loc="best")
    for ax, (ylabel, _) in zip(axes.flat, panels):
        if ylabel == "true / false":
            ax.set_ylim(-0.25, 1.25)
            ax.set_yticks([0, 1], ["false", "true"])
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    sub = _status_note(status) + (f"; {note}" if note else "")
    if (status != StepStatus.OK).any() and i not in (1, 8):
        sub += "\n(results of not-OK steps are not drawn)"
    fig.suptitle(f"{_fig_no(law, i)}: {_NAME[law.kind]} — {title}\n{sub}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------- mechanism


class _Geometry:
    """Everything needed to draw the mechanism at step k (numpy)."""

    def __init__(self, d, scene, law: Law):
        self.d, self.law = d, law
        self.l1 = float(np.asarray(scene.finger.l1))
        self.w, self.h = (float(v) for v in np.asarray(scene.size))
        self.start = np.asarray(scene.start, float)
        self.contact = np.asarray(scene.contact, float)  # body vector from the COM
        self.ground_y = self.start[1] - 0.5 * self.h
        self.pivot = self.start - 0.5 * np.array([self.w, self.h])
        q = d["q"]
        self.l2 = float(np.asarray(scene.finger.l2))
        self.joint2 = self.l1 * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], 1)
        th2 = q[:, 0] + q[:, 1]
        # The finger is drawn from its joint angles (forward kinematics); the contact point
        # (plan.tip, the object's contact) is marked on its own: apart only if unreachable.
        self.fingertip = self.joint2 + self.l2 * np.stack([np.cos(th2), np.sin(th2)], 1)
        self.tip = d["tip"]
        pose = d["object_pose"]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        r = self.contact
        # The object's own contact point (pose ∘ body vector): must coincide with the tip.
        self.body_contact = pose[:, :2] + np.stack([c * r[0] - s * r[1], s * r[0] + c * r[1]], 1)
        fmax = max(
            _hi(np.linalg.norm(d["F23"][d["status"] == StepStatus.OK], axis=1)),
            _hi(np.linalg.norm(d["F34"][d["status"] == StepStatus.OK], axis=1)),
            1e-12,
        )
        self.fscale = 0.022 / fmax  # m per N: the largest force is drawn 2.2 cm long
        pts = [np.zeros((1, 2)), self.joint2, self.tip, pose[:, :2]]
        pts += [self._outline(k) for k in (0, d["t"].size - 1, int(np.argmax(np.abs(pose[:, 2]))))]
        allp = np.concatenate(pts)
        pad = 0.012
        self.xlim = (min(allp[:, 0].min(), -0.01) - pad, allp[:, 0].max() + pad)
        self.ylim = (min(self.ground_y, allp[:, 1].min()) - 0.012, allp[:, 1].max() + pad)

    def _outline(self, k) -> np.ndarray:
        x, y, th = self.d["object_pose"][k]
        if self.law.shape == "disk":
            a = np.linspace(0, 2 * np.pi, 60)
            return np.stack([x + 0.5 * self.h * np.cos(a), y + 0.5 * self.h * np.sin(a)], 1)
        w, h = self.w, self.h
        box = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        return box @ R.T + [x, y]

    def ground_point(self, k) -> np.ndarray:
        """Where F34 is drawn from: the pivot, else the ground below the COM (for thesis
        sliding it acts at the COM)."""
        x = self.d["object_pose"][k, 0]
        if not self.law.pivoted:
            return np.array([x, self.ground_y])
        return self.pivot

    def draw(self, ax, k, color="k", alpha=1.0, forces=True, trace=True):
        d = self.d
        if trace:
            ax.plot(self.tip[:, 0], self.tip[:, 1], color="0.6", lw=0.8, ls=":", zorder=1)
        # ground and base
        ax.axhline(self.ground_y, color="k", lw=1.0, zorder=1)
        ax.fill_between(self.xlim, self.ground_y - 0.006, self.ground_y, color="0.85", zorder=0)
        ax.plot([0], [0], marker="^", ms=10, color="0.3", zorder=3)
        # object
        ol = self._outline(k)
        x, y, th = d["object_pose"][k]
        ax.fill(ol[:, 0], ol[:, 1], color="tab:cyan", alpha=0.25 * alpha, zorder=2)
        ax.plot(ol[:, 0], ol[:, 1], color="tab:blue", lw=1.4, alpha=alpha, zorder=2)
        ax.plot([x], [y], marker="+", color="tab:blue", ms=7, alpha=alpha, zorder=3)
        if self.law.shape == "disk":  # body-fixed spokes show the roll
            r = 0.5 * self.h
            for a0 in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
                a = th + a0
                ax.plot(
                    [x, x + r * np.cos(a)],
                    [y, y + r * np.sin(a)],
                    color="tab:blue",
                    lw=0.8,
                    alpha=0.6 * alpha,
                    zorder=2,
                )
        if self.law.pivoted:
            ax.plot(*self.pivot, marker="o", ms=5, mfc="w", mec="k", zorder=4)
        # finger
        j2, ft, tp = self.joint2[k], self.fingertip[k], self.tip[k]
        ax.plot(
            [0, j2[0], ft[0]],
            [0, j2[1], ft[1]],
            "-",
            color=color,
            lw=3.2,
            alpha=alpha,
            solid_capstyle="round",
            zorder=5,
        )
        ax.plot([0, j2[0]], [0, j2[1]], "o", ms=5, mfc="w", mec=color, alpha=alpha, zorder=6)
        ax.plot(*tp, marker="o", ms=5, color="red", zorder=7)
        if forces and d["status"][k] == StepStatus.OK:
            # The finger's force on the object at the contact; the ground's at its point.
            _arrow(ax, tp, -d["F23"][k] * self.fscale, "crimson")
            _arrow(ax, self.ground_point(k), d["F34"][k] * self.fscale, "darkgreen")
        ax.set_xlim(*self.xlim)
        ax.set_ylim(*self.ylim)
        ax.set_aspect("equal")


def _arrow(ax, at, f, color) -> None:
    """A force arrow ``f`` (already scaled to axis units) drawn from ``at``."""
    ax.annotate(
        "", xy=at + f, xytext=at, zorder=8, arrowprops=dict(arrowstyle="->", color=color, lw=1.6)
    )


def _legend_handles():
    from matplotlib.lines import Line2D

    return [
        Line2D([], [], color="k", lw=3, label="finger (links 1, 2)"),
        Line2D([], [], color="tab:blue", lw=1.4, label="object"),
        Line2D([], [], color="red", marker="o", ls="", label="contact point"),
        Line2D([], [], color="crimson", lw=1.6, label="−F23 (finger on object)"),
        Line2D([], [], color="darkgreen", lw=1.6, label="F34 (ground on object)"),
        Line2D([], [], color="0.6", ls=":", label="contact path"),
    ]


def _snapshot_steps(d, n: int = 6) -> np.ndarray:
    return np.unique(np.linspace(0, d["t"].size - 1, n).round().astype(int))


def _fig_mechanism(d, geo: _Geometry, law: Law, path: Path) -> Path:
    """Figs 2.5 / 2.15 / 2.25: the mechanism at six instants."""
    idx = _snapshot_steps(d)
    ncols = 3
    nrows = int(np.ceil(idx.size / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(11, 3.3 * nrows + 0.9), squeeze=False)
    for ax, k in zip(axes.flat, idx):
        geo.draw(ax, k)
        bad = d["status"][k] != StepStatus.OK
        ax.set_title(
            f"t = {d['t'][k]:.2f} s" + ("  (step not OK)" if bad else ""),
            fontsize=9,
            color="red" if bad else "k",
        )
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[idx.size :]:
        ax.set_visible(False)
    fscale_cm = 100 * geo.fscale
    fig.legend(handles=_legend_handles(), loc="lower center", ncols=6, fontsize=7.5, frameon=False)
    fig.suptitle(
        f"{_fig_no(law, 0)}: {_NAME[law.kind]} motion primitive — finger and object "
        f"(arrows: 1 N = {fscale_cm:.2f} cm)\n{_status_note(d['status'])}"
        + (f"; {law.ground_note}" if law.ground_note else ""),
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, path, dpi=_DPI)
    plt.close(fig)
    return path


def _fig_animation(d, geo: _Geometry, law: Law, path: Path, max_frames: int = 60) -> Path:
    """The mechanism over the whole motion, as an animated GIF (PillowWriter)."""
    n = d["t"].size
    stride = max(1, int(np.ceil(n / max_frames)))
    frames = list(range(0, n, stride))
    if frames[-1] != n - 1:
        frames.append(n - 1)
    dt = float(d["t"][1] - d["t"][0]) if n > 1 else 0.01
    fig, ax = plt.subplots(figsize=(4.6, 3.6))

    def update(k):
        ax.cla()
        geo.draw(ax, k)
        bad = d["status"][k] != StepStatus.OK
        ax.set_title(
            f"{_fig_no(law, 0)} {_NAME[law.kind]}: t = {d['t'][k]:.2f} s"
            + ("  NOT OK" if bad else ""),
            fontsize=9,
            color="red" if bad else "k",
        )
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        return []

    fig.tight_layout()
    anim = animation.FuncAnimation(fig, update, frames=frames, blit=False)
    fps = max(1, round(1.0 / (dt * stride)))
    with atomic_target(path) as tmp:
        anim.save(tmp, writer=animation.PillowWriter(fps=fps), dpi=85)
    plt.close(fig)
    return path


# --------------------------------------------------------------------- time plots


def _fig_trajectory(d, law, path: Path) -> Path:
    """Figs 2.6 / 2.16 / 2.26: the desired SVAJ of the path coordinate, with the FD curves."""
    desired, fd, source = svaj_curves(d, law)
    _, sym, unit = law.coordinate
    names = [
        ("s", f"{sym} [{unit}]"),
        ("v", f"v = d{sym}/dt [{unit}/s]"),
        ("a", f"a [{unit}/s²]"),
        ("j", f"j [{unit}/s³]"),
    ]
    panels = []
    for key, ylabel in names:
        series = []
        if desired is not None:
            series.append((f"desired ({source})", desired[key], dict(color="tab:blue", lw=1.8)))
        lab = "samples" if key == "s" else "finite difference of the samples"
        series.append((lab, fd[key], dict(color="tab:orange", lw=1.2, ls="--")))
        panels.append((ylabel, series))
    note = ""
    if desired is not None:
        inner = slice(2, -2)
        dv = np.max(np.abs(desired["v"][inner] - fd["v"][inner]))
        da = np.max(np.abs(desired["a"][inner] - fd["a"][inner]))
        note = f"interior max |Δv| = {dv:.2g}, |Δa| = {da:.2g}"
    return _panels(d, law, 1, "desired trajectory (SVAJ)", panels, path, note=note)


def _fig_torques(d, law, path: Path) -> Path:
    tau = d["tau"]
    panels = [
        (
            "torque [N m]",
            [
                ("T1 (joint 1)", tau[:, 0], dict(color=_C_T1)),
                ("T2 (joint 2)", tau[:, 1], dict(color=_C_T2)),
                ("|T1| + |T2|", np.abs(tau).sum(1), dict(color="0.5", ls=":", lw=1)),
            ],
        )
    ]
    note = (
        f"T1 ∈ [{_g(_lo(tau[:, 0]))}, {_g(_hi(tau[:, 0]))}], "
        f"T2 ∈ [{_g(_lo(tau[:, 1]))}, {_g(_hi(tau[:, 1]))}] N m"
    )
    return _panels(d, law, 2, "joint torques", panels, path, note=note)


def _fig_transmission(d, law, path: Path) -> Path:
    t, c, ok = d["t"], d["c"], d["c_defined"]
    cm = np.where(ok, c, np.nan)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(7, 4.6), sharex=True, gridspec_kw=dict(height_ratios=(3, 1))
    )
    ax.plot(t, cm, color="tab:purple", marker=".", ms=3, lw=1, label="c = T1/T2 (Eq 2.32)")
    _shade_bad(ax, t, d["status"])
    tidy_ylim(ax, [cm])
    ax.set_ylabel("c [–]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax2.step(t, ok.astype(int), where="mid", color="k", lw=1)
    ax2.set_yticks([0, 1], ["undefined\n(T2 ≈ 0)", "defined"], fontsize=7)
    ax2.set_ylim(-0.2, 1.2)
    ax2.set_xlabel("t [s]")
    ax2.grid(alpha=0.3)
    good = ok & (d["status"] == StepStatus.OK)
    rng = (
        f"c ∈ [{_g(np.nanmin(c[good]))}, {_g(np.nanmax(c[good]))}] on {good.sum()} steps"
        if good.any()
        else "c undefined everywhere"
    )
    fig.suptitle(
        f"{_fig_no(law, 2)}: {_NAME[law.kind]} — transmission coefficient "
        f"(c = T1/T2; the Fig 2.17 caption's T2/T1 is not used)\n{_status_note(d['status'])}; "
        f"{rng}",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI)
    plt.close(fig)
    return path


def _xy(name, F, c1="tab:blue", c2="tab:orange"):
    return [(f"{name}x", F[:, 0], dict(color=c1)), (f"{name}y", F[:, 1], dict(color=c2))]


def _fig_link1(d, law, path: Path) -> Path:
    panels = [
        ("force [N]", _xy("F14", d["F14"])),  # on link 1 from the base
        ("force [N]", _xy("F12", d["F12"])),  # on link 1 from link 2
    ]
    return _panels(d, law, 3, "link 1 forces (F14 from the base, F12 from link 2)", panels, path)


def _fig_contact(d, law, path: Path) -> Path:
    F34 = _xy("F34", d["F34"])
    gn = d["ground_normals"]
    if law.corners:
        F34 += [
            ("N_L (left corner)", gn[:, 0], dict(color="tab:green", ls="--")),
            ("N_R (right corner)", gn[:, 1], dict(color="tab:red", ls="--")),
        ]
    panels = [
        ("F23 [N]", _xy("F23", d["F23"])),
        ("F34 [N]", F34),
    ]
    note = f"min F23y = {_g(_lo(d['F23'][:, 1]))} N, min F34y = {_g(_lo(d['F34'][:, 1]))} N"
    return _panels(
        d,
        law,
        4,
        "contact forces: F23 on the fingertip from the object, F34 on the object from the ground",
        panels,
        path,
        note=note,
    )


def _fig_friction(d, scene, law, path: Path) -> Path:
    """Figs 2.10 / 2.20 / 2.30: the cones, the margins and the thesis's true/false check."""
    mu, mug = float(np.asarray(scene.mu_finger)), float(np.asarray(scene.mu_ground))
    F23, F34, th = d["F23"], d["F34"], d["object_pose"][:, 2]
    n = np.asarray(scene.normal, float)
    nw = np.stack([np.cos(th) * n[0] - np.sin(th) * n[1], np.sin(th) * n[0] + np.cos(th) * n[1]], 1)
    tw = np.stack([nw[:, 1], -nw[:, 0]], 1)
    contact_margin = mu * np.sum(nw * F23, 1) - np.abs(np.sum(tw * F23, 1))
    world_margin = mu * F23[:, 1] - np.abs(F23[:, 0])
    finger = [
        ("F23x", F23[:, 0], dict(color="tab:blue")),
        ("±μ F23y (world cone, Eq 2.36)", mu * F23[:, 1], dict(color="k", ls="--", lw=1)),
        ("", -mu * F23[:, 1], dict(color="k", ls="--", lw=1)),
    ]
    margins = [
        ("finger, planned cone: μN − |Ft|", d["finger_margin"], dict(color="tab:blue")),
        ("finger, world axes: μF23y − |F23x|", world_margin, dict(color="tab:cyan", ls="--")),
        (
            "finger, contact normal: μF23·n − |F23·t|",
            contact_margin,
            dict(color="tab:purple", ls=":"),
        ),
    ]
    if not law.static_ground:  # kinetic
        ground = [
            ("F34x (kinetic, −sign(v) μ_g F34y)", F34[:, 0], dict(color="tab:green")),
            ("±μ_g F34y", mug * F34[:, 1], dict(color="k", ls="--", lw=1)),
            ("", -mug * F34[:, 1], dict(color="k", ls="--", lw=1)),
        ]
        margins.append(
            (
                "ground: normal force ≥ 0 (min N_L, N_R for edges)",
                d["ground_margin"],
                dict(color="tab:green"),
            )
        )
    else:
        ground = [
            ("F34x (static)", F34[:, 0], dict(color="tab:green")),
            ("±μ_g F34y", mug * F34[:, 1], dict(color="k", ls="--", lw=1)),
            ("", -mug * F34[:, 1], dict(color="k", ls="--", lw=1)),
        ]
        margins.append(("ground: μ_g F34y − |F34x|", d["ground_margin"], dict(color="tab:green")))
    tol = 1e-9
    solved = np.where(d["status"] == StepStatus.OK, 0.0, np.nan)  # no flag where the step is not OK
    flags = [
        (
            "finger in cone",
            (d["finger_margin"] >= -tol) + 0.02 + solved,
            dict(color="tab:blue", drawstyle="steps-mid"),
        ),
        (
            "ground OK",
            (d["ground_margin"] >= -tol) - 0.02 + solved,
            dict(color="tab:green", drawstyle="steps-mid"),
        ),
    ]
    panels = [
        (f"finger contact [N]\nμ = {mu:g}", finger),
        (f"ground contact [N]\nμ_g = {mug:g}", ground),
        ("margin [N]", margins),
        ("true / false", flags),
    ]
    note = (
        f"min finger margin = {_g(_lo(d['finger_margin']))} N, "
        f"min ground margin = {_g(_lo(d['ground_margin']))} N"
    )
    path = _panels(d, law, 5, "friction-cone constraint", panels, path, ncols=1, note=note)
    return path


def _fig_link_linear(d, scene, law, path: Path) -> Path:
    import jax

    from ..dynamics.finger import link_kinematics

    lk = jax.vmap(lambda q, qd, qdd: link_kinematics(scene.finger, q, qd, qdd))(
        d["q"], d["qd"], d["qdd"]
    )
    v1, v2, a1, a2 = (np.asarray(x) for x in (lk.vel1, lk.vel2, lk.acc1, lk.acc2))
    panels = [
        ("link 1 COM v [m/s]", _xy("v1", v1)),
        ("link 2 COM v [m/s]", _xy("v2", v2)),
        ("link 1 COM a [m/s²]", _xy("a1", a1)),
        ("link 2 COM a [m/s²]", _xy("a2", a2)),
    ]
    return _panels(
        d, law, 6, "links 1 and 2: COM linear velocity and acceleration", panels, path, ncols=2
    )


def _fig_link_angular(d, law, path: Path) -> Path:
    q, qd, qdd = d["q"], d["qd"], d["qdd"]
    panels = [
        (
            "angle [rad]",
            [
                ("q1 (link 1, absolute)", q[:, 0], dict(color=_C_T1)),
                ("q2 (elbow, relative)", q[:, 1], dict(color=_C_T2)),
                ("θ2 = q1 + q2 (link 2, absolute)", q.sum(1), dict(color="tab:green", ls="--")),
            ],
        ),
        (
            "ω [rad/s]",
            [
                ("ω1 = q̇1", qd[:, 0], dict(color=_C_T1)),
                ("ω2 = q̇1 + q̇2", qd.sum(1), dict(color="tab:green", ls="--")),
            ],
        ),
        (
            "α [rad/s²]",
            [
                ("α1 = q̈1", qdd[:, 0], dict(color=_C_T1)),
                ("α2 = q̈1 + q̈2", qdd.sum(1), dict(color="tab:green", ls="--")),
            ],
        ),
    ]
    return _panels(
        d, law, 7, "links 1 and 2: angles, angular velocity and acceleration", panels, path
    )


def _fig_object(d, law, path: Path) -> Path:
    v, a = d["object_vel"], d["object_acc"]
    panels = [
        ("object COM v [m/s]", _xy("v3", v[:, :2])),
        ("object COM a [m/s²]", _xy("a3", a[:, :2])),
    ]
    if law.rotates:
        panels += [
            ("ω3 [rad/s]", [("ω3", v[:, 2], dict(color="tab:green"))]),
            ("α3 [rad/s²]", [("α3", a[:, 2], dict(color="tab:green"))]),
        ]
    return _panels(
        d,
        law,
        8,
        "object: COM linear (and angular) velocity and acceleration",
        panels,
        path,
        ncols=2 if law.rotates else 1,
    )


# ------------------------------------------------------------------------------- API


def plan_figures(plan, out: str | Path, *, animate: bool = True) -> list[Path]:
    """Write the thesis's figure set of one plan into ``out``; returns the written paths.

    Args:
      plan: a single (unbatched) :class:`ihm_jax.planner.Plan`; its model gives the
        scene and the primitive's law.
      out: folder (created if missing).
      animate: also write ``mechanism.gif``.
    """
    if plan.model is None:
        raise ValueError("plan_figures needs a Plan that carries its model (from plan())")
    scene, law = plan.model.primitive.scene, plan.model.law
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = _np(plan)
    if d["t"].ndim != 1:
        raise ValueError(f"plan_figures takes one plan, got time axis of shape {d['t'].shape}")
    if "valid" in d and not d["valid"].all():  # drop padding
        keep = d["valid"]
        d = {k: (v[keep] if v.ndim and v.shape[0] == keep.shape[0] else v) for k, v in d.items()}
    geo = _Geometry(d, scene, law)  # the drawing keeps q: a clipped finger shows why
    d = _mask_bad(d)
    paths = [
        _fig_mechanism(d, geo, law, out / "mechanism.png"),
        _fig_trajectory(d, law, out / "trajectory.png"),
        _fig_torques(d, law, out / "torques.png"),
        _fig_transmission(d, law, out / "transmission.png"),
        _fig_link1(d, law, out / "link1_forces.png"),
        _fig_contact(d, law, out / "contact_forces.png"),
        _fig_friction(d, scene, law, out / "friction.png"),
        _fig_link_linear(d, scene, law, out / "link_linear.png"),
        _fig_link_angular(d, law, out / "link_angular.png"),
        _fig_object(d, law, out / "object_kinematics.png"),
    ]
    if animate:
        paths.append(_fig_animation(d, geo, law, out / "mechanism.gif"))
    return paths
