"""The thesis's figure set for one planned primitive."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io import save_figure  # noqa: E402


def _np(p):
    return {k: np.asarray(v) for k, v in p._asdict().items()}


def _fig_mechanism(d, scene, out: Path) -> None:
    """The finger and object at several instants (Figs 2.5/2.15/2.25)."""
    fig, ax = plt.subplots(figsize=(5, 4))
    n = d["t"].shape[0]
    idx = np.linspace(0, n - 1, 5).astype(int)
    l1 = float(scene.finger.l1)
    w, h = (float(v) for v in np.asarray(scene.size))
    for k, col in zip(idx, plt.cm.viridis(np.linspace(0, 1, len(idx)))):
        q = d["q"][k]
        j2 = l1 * np.array([np.cos(q[0]), np.sin(q[0])])
        tip = d["tip"][k]
        ax.plot([0, j2[0], tip[0]], [0, j2[1], tip[1]], "-o", color=col, lw=2, ms=3,
                label=f"t = {d['t'][k]:.2f} s")
        x, y, th = d["object_pose"][k]
        corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2],
                            [-w / 2, -h / 2]])
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        c = corners @ R.T + [x, y]
        ax.plot(c[:, 0], c[:, 1], color=col, lw=1)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    ax.set_title("mechanism")
    save_figure(fig, out / "mechanism.png", dpi=120)
    plt.close(fig)


def _fig_series(t, series, ylabel, title, path: Path, ok=None) -> None:
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for label, y in series:
        ax.plot(t, y, label=label)
    if ok is not None and (~ok).any():
        ax.scatter(t[~ok], np.zeros((~ok).sum()), color="r", marker="x", label="not OK")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plan_figures(plan, scene, out: str | Path) -> list[Path]:
    """Write the figure set of one plan into ``out``; returns the paths."""
    out = Path(out)
    d = _np(plan)
    t = d["t"]
    ok = d["status"] == 0
    _fig_mechanism(d, scene, out)
    _fig_series(t, [("T1", d["tau"][:, 0]), ("T2", d["tau"][:, 1])], "torque [N m]",
                "joint torques (Fig 2.7)", out / "torques.png", ok)
    _fig_series(t, [("c = T1/T2", d["c"])], "c", "transmission coefficient (Eq 2.32)",
                out / "transmission.png")
    _fig_series(t, [("F14x", d["F14"][:, 0]), ("F14y", d["F14"][:, 1]),
                    ("F12x", d["F12"][:, 0]), ("F12y", d["F12"][:, 1])], "force [N]",
                "link 1 forces (Fig 2.8)", out / "link1_forces.png")
    _fig_series(t, [("F23x", d["F23"][:, 0]), ("F23y", d["F23"][:, 1]),
                    ("F34x", d["F34"][:, 0]), ("F34y", d["F34"][:, 1])], "force [N]",
                "contact forces (Fig 2.9)", out / "contact_forces.png")
    _fig_series(t, [("finger: μN − |Ft|", d["finger_margin"]),
                     ("ground", d["ground_margin"])], "margin [N]",
                "friction-cone check (Fig 2.10)", out / "friction.png")
    _fig_series(t, [("q1", d["q"][:, 0]), ("q2", d["q"][:, 1]), ("q̇1", d["qd"][:, 0]),
                    ("q̇2", d["qd"][:, 1])], "rad, rad/s", "joint kinematics (Fig 2.11)",
                out / "joint_kinematics.png")
    _fig_series(t, [("x", d["object_pose"][:, 0]), ("y", d["object_pose"][:, 1]),
                    ("θ", d["object_pose"][:, 2])], "m, rad", "object pose (Fig 2.13)",
                out / "object_pose.png")
    return sorted(out.glob("*.png"))
