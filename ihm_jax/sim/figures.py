"""Figures of a simulated primitive (the kinds of thesis Figs 3.2–3.11) and its GIF.

=========================  ===========  ===============================================
file                       thesis       content
=========================  ===========  ===============================================
``sim_mechanism.gif``      3.2          finger and object drawn from simulated states
``sim_position.png``       3.3          object coordinate, plan vs simulation, and error
``sim_torques.png``        3.4, 3.5     applied T1, T2 and c = T1/T2 (masked |T2| ≈ 0)
``sim_contact_forces.png`` 3.6, 3.7     F23 (finger–object) and F34 (object–ground)
``sim_object_motion.png``  3.8, 3.9     object COM velocity and acceleration
``sim_angular.png``        3.10, 3.11   angular rates and accelerations of links and object
=========================  ===========  ===============================================

Accelerations are central differences of the recorded velocities (the engine's own
accelerations include the contact solver's impulsive transients).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from ..dynamics.primitives import law
from ..io import atomic_target, save_figure
from ..plots import tidy_ylim

__all__ = ["simulation_figures"]

_DPI = 90


def _plan_arrays(p) -> dict[str, np.ndarray]:
    valid = np.asarray(p.valid)
    return {k: np.asarray(v)[valid] for k, v in p.steps().items()}


def _fig(nrows, title, path, body):
    fig, axes = plt.subplots(nrows, 1, figsize=(7.5, 2.3 * nrows + 0.6), sharex=True, squeeze=False)
    body(axes[:, 0])
    axes[-1, 0].set_xlabel("t [s]")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI)
    plt.close(fig)
    return path


def _decimate(r, every: int):
    return {k: np.asarray(v)[::every] for k, v in r._asdict().items()}


def simulation_figures(r, p, out, label: str = "simulation") -> list[Path]:
    """Write the figure set of one rollout ``r`` against its plan ``p`` (a
    :class:`~ihm_jax.planner.Plan` with its model: the scene and the kind) into ``out``."""
    if p.model is None:
        raise ValueError("simulation_figures needs a Plan that carries its model (from plan())")
    scene, kind = p.model.primitive.scene, p.model.options.kind
    out = Path(out)
    pl = _plan_arrays(p)
    every = max(1, r.t.size // 2000)
    s = _decimate(r, every)
    t = s["t"]
    lw = law(kind)
    col, _, unit = lw.coordinate
    name = "θ" if lw.angular else "x"
    files = []

    def position(axes):
        axes[0].plot(pl["t"], pl["object_pose"][:, col], "k--", lw=1, label=f"plan {name}")
        axes[0].plot(t, s["object_pose"][:, col], lw=1.2, label=f"{label} {name}")
        if np.isfinite(s["reference"]).any():
            axes[0].plot(t, s["reference"], ":", color="0.5", lw=1, label="loop's reference")
        axes[0].set_ylabel(f"{name} [{unit}]")
        ref = np.interp(t, pl["t"], pl["object_pose"][:, col])
        axes[1].plot(t, s["object_pose"][:, col] - ref, color="tab:red", lw=1, label="sim − plan")
        axes[1].set_ylabel(f"error [{unit}]")

    files.append(
        _fig(2, f"Fig 3.3 ({kind}): object position and error", out / "sim_position.png", position)
    )

    def torques(axes):
        for j, c in ((0, "tab:blue"), (1, "tab:orange")):
            axes[0].plot(pl["t"], pl["tau"][:, j], "--", color=c, lw=1, label=f"plan T{j + 1}")
            axes[0].plot(t, s["tau"][:, j], color=c, lw=1, alpha=0.8, label=f"{label} T{j + 1}")
        axes[0].set_ylabel("torque [N m]")
        T1, T2 = s["tau"][:, 0], s["tau"][:, 1]
        ok = np.abs(T2) > 1e-9 + 1e-6 * np.abs(T1)
        ratio = np.where(ok, T1 / np.where(ok, T2, 1.0), np.nan)
        axes[1].plot(pl["t"], pl["c"], "k--", lw=1, label="plan c")
        axes[1].plot(t, ratio, lw=1, label=f"{label} c = T1/T2")
        axes[1].set_ylabel("c [-]")
        tidy_ylim(axes[1], [pl["c"], ratio])

    files.append(
        _fig(
            2,
            f"Figs 3.4–3.5 ({kind}): torques and transmission coefficient",
            out / "sim_torques.png",
            torques,
        )
    )

    def forces(axes):
        for ax, key, title in (
            (axes[0], "F23", "F23 (on finger)"),
            (axes[1], "F34", "F34 (ground)"),
        ):
            for j, c in ((0, "tab:blue"), (1, "tab:orange")):
                xy = "xy"[j]
                ax.plot(pl["t"], pl[key][:, j], "--", color=c, lw=1, label=f"plan {key}{xy}")
                ax.plot(t, s[key][:, j], color=c, lw=0.8, alpha=0.8, label=f"{label} {key}{xy}")
            ax.set_ylabel(f"{title} [N]")

    files.append(
        _fig(2, f"Figs 3.6–3.7 ({kind}): contact forces", out / "sim_contact_forces.png", forces)
    )

    acc = np.gradient(s["object_vel"], t, axis=0) if t.size > 2 else np.zeros_like(s["object_vel"])

    def versus(plan_rows, sim_rows, names, ylabels):
        """Panels of each channel j: the plan (dashed) against the simulation, rates
        above, accelerations below."""

        def draw(axes):
            for j, (rate, accel) in enumerate(names):
                c = f"C{j}"
                axes[0].plot(pl["t"], plan_rows[0][:, j], "--", color=c, lw=1, label=f"plan {rate}")
                axes[0].plot(t, sim_rows[0][:, j], color=c, lw=1, label=f"{label} {rate}")
                axes[1].plot(
                    pl["t"], plan_rows[1][:, j], "--", color=c, lw=1, label=f"plan {accel}"
                )
                kw = dict(color=c, lw=0.8, alpha=0.8, label=f"{label} {accel}")
                axes[1].plot(t, sim_rows[1][:, j], **kw)
            for ax, y in zip(axes, ylabels):
                ax.set_ylabel(y)

        return draw

    motion = versus(
        (pl["object_vel"], pl["object_acc"]),
        (s["object_vel"], acc),
        (("vx", "ax"), ("vy", "ay")),
        ("velocity [m/s]", "acceleration [m/s²]"),
    )
    title = f"Figs 3.8–3.9 ({kind}): object velocity and acceleration"
    files.append(_fig(2, title, out / "sim_object_motion.png", motion))
    qv = s["qvel"]
    rates = np.stack([qv[:, 0], qv[:, 0] + qv[:, 1], qv[:, 4]], 1)
    prates = np.stack([pl["qd"][:, 0], pl["qd"][:, 0] + pl["qd"][:, 1], pl["object_vel"][:, 2]], 1)
    palpha = np.stack(
        [pl["qdd"][:, 0], pl["qdd"][:, 0] + pl["qdd"][:, 1], pl["object_acc"][:, 2]], 1
    )
    alpha = np.gradient(rates, t, axis=0) if t.size > 2 else np.zeros_like(rates)
    angular = versus(
        (prates, palpha),
        (rates, alpha),
        (("ω1", "α1"), ("ω2", "α2"), ("ω3", "α3")),
        ("angular rate [rad/s]", "angular acc. [rad/s²]"),
    )
    title = f"Figs 3.10–3.11 ({kind}): links 1, 2 and object"
    files.append(_fig(2, title, out / "sim_angular.png", angular))
    files.append(mechanism_gif(r, scene, kind, out / "sim_mechanism.gif"))
    return files


def mechanism_gif(r, scene, kind: str, path, max_frames: int = 50) -> Path:
    """Fig 3.2 kind: the finger (from simulated joint angles) and object, animated."""
    path = Path(path)
    f = scene.finger
    l1, l2 = float(np.asarray(f.l1)), float(np.asarray(f.l2))
    w, h = (float(v) for v in np.asarray(scene.size))
    ground = float(np.asarray(scene.start)[1]) - 0.5 * h
    q = r.qpos[:, :2]
    j2 = l1 * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], 1)
    tip = j2 + l2 * np.stack([np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])], 1)
    pose = r.object_pose
    disk = law(kind).shape == "disk"
    frames = np.unique(np.linspace(0, r.t.size - 1, max_frames).round().astype(int))
    pts = np.concatenate([np.zeros((1, 2)), j2, tip, pose[:, :2]])
    fin = np.all(np.isfinite(pts), axis=1)
    pts = pts[fin] if fin.any() else np.zeros((1, 2))
    xlim = (min(pts[:, 0].min(), 0.0) - 0.03, pts[:, 0].max() + 0.04)
    ylim = (ground - 0.01, max(pts[:, 1].max(), ground + h) + 0.02)
    fig, ax = plt.subplots(figsize=(4.4, 3.4))

    def outline(k):
        x, y, th = pose[k]
        if disk:
            a = np.linspace(0, 2 * np.pi, 50)
            return np.stack([x + 0.5 * h * np.cos(a), y + 0.5 * h * np.sin(a)], 1)
        box = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        return box @ R.T + [x, y]

    def update(k):
        ax.cla()
        ax.axhline(ground, color="k", lw=1)
        ol = outline(k)
        ax.fill(ol[:, 0], ol[:, 1], color="tab:cyan", alpha=0.3)
        ax.plot(ol[:, 0], ol[:, 1], color="tab:blue", lw=1.2)
        if disk:
            x, y, th = pose[k]
            ax.plot([x, x + 0.5 * h * np.cos(th)], [y, y + 0.5 * h * np.sin(th)], color="tab:blue")
        ax.plot([0, j2[k, 0], tip[k, 0]], [0, j2[k, 1], tip[k, 1]], "-o", color="k", lw=3, ms=4)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_title(f"Fig 3.2 kind: simulated {kind}, t = {r.t[k]:.2f} s", fontsize=9)
        return []

    anim = animation.FuncAnimation(fig, update, frames=list(frames), blit=False)
    dt = float(r.t[frames[1]] - r.t[frames[0]]) if frames.size > 1 else 0.05
    with atomic_target(path) as tmp:
        anim.save(tmp, writer=animation.PillowWriter(fps=max(1, round(1 / dt))), dpi=70)
    plt.close(fig)
    return path
