"""Figures of a support plan: thesis Figs 4.1–4.3, the cone margins, torques, a 3D view."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..io import save_figure
from ..status import SupportStatus

_AX = ("x", "y", "z")


def _np(tree) -> dict:
    return {k: np.asarray(v) for k, v in tree._asdict().items() if k != "placed"}


def _shade(ax, t, status) -> None:
    bad = status != SupportStatus.OK
    if bad.any():
        ax.fill_between(
            t,
            0,
            1,
            where=bad,
            color="red",
            alpha=0.12,
            step="mid",
            transform=ax.get_xaxis_transform(),
            label="step not OK",
        )


def _note(status) -> str:
    n = int((status != SupportStatus.OK).sum())
    return "all steps OK" if n == 0 else f"{n} of {status.size} steps not OK (shaded)"


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def contact_forces_figure(sp, names, manip_name, path) -> Path:
    """Fig 4.1: every finger's force on the object (world components and norm)."""
    d, P = _np(sp), _np(sp.placed)
    t, st = d["t"], d["status"]
    forces = {f"{manip_name} (manipulating)": P["manip_force"]}
    for j, n in enumerate(names):
        forces[n] = np.where((st == SupportStatus.OK)[:, None], d["f_world"][:, j], np.nan)
    fig, axs = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for k in range(3):
        for lab, f in forces.items():
            axs[k].plot(t, f[:, k], label=lab)
        axs[k].set_ylabel(f"F{_AX[k]} [N]")
    for lab, f in forces.items():
        axs[3].plot(t, np.linalg.norm(f, axis=1), label=lab)
    axs[3].set_ylabel("‖F‖ [N]")
    axs[3].set_xlabel("t [s]")
    for ax in axs:
        _shade(ax, t, st)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    fig.suptitle(f"Fig 4.1: contact forces on the object, hand frame — {_note(st)}")
    return _save(fig, Path(path))


def support_finger_figure(sp, j, name, mu, fig_no, path) -> Path:
    """Figs 4.2/4.3: one support finger's force in its contact frame (z: inward normal)."""
    d = _np(sp)
    t, st = d["t"], d["status"]
    f = np.where((st == SupportStatus.OK)[:, None], d["f_local"][:, j], np.nan)
    fig, axs = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    axs[0].plot(t, f[:, 2], label="f_z (normal)")
    axs[0].set_ylabel("normal [N]")
    axs[1].plot(t, f[:, 0], label="f_x (tangential, along depth)")
    axs[1].plot(t, f[:, 1], label="f_y (tangential, along width)")
    ft = np.hypot(f[:, 0], f[:, 1])
    axs[1].plot(t, ft, "k", lw=1, label="‖f_t‖")
    axs[1].plot(t, mu * f[:, 2], "k--", lw=1, label=f"μ f_z (μ = {mu:g})")
    axs[1].set_ylabel("tangential [N]")
    oop = np.where(st == SupportStatus.OK, d["out_of_plane"][:, j], np.nan)
    axs[2].plot(t, oop, label="f · n_B (out of the finger's plane: bearing load)")
    axs[2].set_ylabel("out of plane [N]")
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        _shade(ax, t, st)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Fig {fig_no}: support finger '{name}' contact force — {_note(st)}")
    return _save(fig, Path(path))


def friction_margin_figure(sp, names, plan_margin, path) -> Path:
    """Friction-cone margins μ f_z − ‖f_t‖ of every contact (≥ 0 inside the cone)."""
    d = _np(sp)
    t, st = d["t"], d["status"]
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, n in enumerate(names):
        ax.plot(t, np.where(st == SupportStatus.OK, d["cone_margin"][:, j], np.nan), label=n)
    ax.plot(t, plan_margin, "--", label="manipulating finger (planar cone)")
    ax.axhline(0, color="k", lw=0.8)
    _shade(ax, t, st)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("μ f_n − ‖f_t‖ [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Friction-cone margins — {_note(st)}")
    return _save(fig, Path(path))


def torques_figure(sp, names, path) -> Path:
    """Support joint torques τ = Jᵀ f (Eq 4.18) and with the finger's own dynamics."""
    d = _np(sp)
    t, st = d["t"], d["status"]
    fig, axs = plt.subplots(len(names), 1, figsize=(8, 3 * len(names)), sharex=True, squeeze=False)
    for j, n in enumerate(names):
        ax = axs[j, 0]
        for k in range(2):
            ax.plot(
                t,
                np.where(st == SupportStatus.OK, d["tau"][:, j, k], np.nan),
                f"C{k}",
                label=f"T{k + 1} = (Jᵀf)_{k + 1}",
            )
            ax.plot(
                t,
                np.where(st == SupportStatus.OK, d["tau_dynamic"][:, j, k], np.nan),
                f"C{k}--",
                lw=1,
                label=f"T{k + 1} with M q̈ + C q̇ + g",
            )
        ax.set_ylabel(f"{n} [N m]")
        _shade(ax, t, st)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Support finger joint torques (Eq 4.18)")
    return _save(fig, Path(path))


def _finger_points(base, l1, l2, q):
    E = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    e1 = np.array([np.cos(q[0]), np.sin(q[0])])
    e12 = np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
    pts2 = [np.zeros(2), l1 * e1, l1 * e1 + l2 * e12]
    return np.array([base[:3, 3] + base[:3, :3] @ (E @ p) for p in pts2])


def _box_edges(c, R, ext):
    half = np.asarray(ext) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    pts = c + (corners * half) @ R.T
    edges = [
        (a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(corners[a] != corners[b]) == 1
    ]
    return pts, edges


def hand_3d_figure(sp, hand, grasp, extent, path, instants=4, scale=0.01) -> Path:
    """The hand, the box and every contact force (arrows, ``scale`` m per N) at a few instants."""
    d, P = _np(sp), _np(sp.placed)
    bases = np.asarray(hand.bases)
    L1, L2 = np.asarray(hand.fingers.l1), np.asarray(hand.fingers.l2)
    n = d["t"].size
    ks = np.linspace(0, n - 1, instants).round().astype(int)
    fig = plt.figure(figsize=(4.2 * instants, 4.6))
    for a, k in enumerate(ks):
        ax = fig.add_subplot(1, instants, a + 1, projection="3d")
        pts, edges = _box_edges(P["com"][k], P["R"][k], extent)
        for i, j in edges:
            ax.plot(*np.stack([pts[i], pts[j]]).T, color="0.4", lw=1)
        qs = {grasp.manipulator: d["manip_q"][k]}
        for j, i in enumerate(grasp.supports):
            qs[i] = d["q"][k, j]
        for i, q in qs.items():
            fp = _finger_points(bases[i], L1[i], L2[i], q)
            ax.plot(*fp.T, "-o", color=f"C{i}", lw=3, ms=3, label=hand.names[i])
        arrows = [(P["manip_contact"][k], P["manip_force"][k], grasp.manipulator)]
        for j, i in enumerate(grasp.supports):
            arrows.append((P["support_points"][k, j], d["f_world"][k, j], i))
        for p, f, i in arrows:
            ax.quiver(*p, *(f * scale), color=f"C{i}", arrow_length_ratio=0.2)
        ok = d["status"][k] == SupportStatus.OK
        ax.set_title(f"t = {d['t'][k]:.2f} s" + ("" if ok else " (not OK)"))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        lo = np.array([-0.07, -0.02, -0.10])
        ax.set_xlim(lo[0], lo[0] + 0.14)
        ax.set_ylim(lo[1], lo[1] + 0.14)
        ax.set_zlim(lo[2], lo[2] + 0.14)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=18, azim=-35)
        if a == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Hand, object and contact forces ({scale * 1000:g} mm per N)")
    return _save(fig, Path(path))


def support_figures(sp, hand, grasp, mu, extent, plan_margin, out) -> list[Path]:
    """Write the whole set into ``out``; returns the paths."""
    out = Path(out)
    names = [hand.names[i] for i in grasp.supports]
    manip = hand.names[grasp.manipulator]
    files = [contact_forces_figure(sp, names, manip, out / "contact_forces.png")]
    for j, n in enumerate(names):
        files.append(
            support_finger_figure(sp, j, n, float(mu[j]), f"4.{j + 2}", out / f"support_{n}.png")
        )
    files.append(friction_margin_figure(sp, names, plan_margin, out / "friction_margin.png"))
    files.append(torques_figure(sp, names, out / "torques.png"))
    files.append(hand_3d_figure(sp, hand, grasp, extent, out / "hand_3d.png"))
    return files
