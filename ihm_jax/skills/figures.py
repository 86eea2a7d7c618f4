"""Figures of composed skills: the plan over task time, its simulation, an animation, scores."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from ..io import atomic_target, save_figure
from ..plots import tidy_ylim

__all__ = [
    "animation_frames",
    "composition_figure",
    "execution_figure",
    "score_figure",
    "task_animation",
]

_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _shade(ax, comp):
    for k, p in enumerate(comp.primitives):
        ax.axvspan(p.t_start, p.t_start + p.duration, color=_COLORS[k % 10], alpha=0.08, lw=0)
    for s in comp.switches:
        ax.axvspan(s.t, s.t + s.duration, color="0.5", alpha=0.25, lw=0)


def composition_figure(comp, path) -> Path:
    """Object position along the motion, torques, c and support forces over task time."""
    fig, axs = plt.subplots(4, 1, figsize=(7.0, 8.0), sharex=True)
    for k, p in enumerate(comp.primitives):
        t = p.t_start + p.plan["t"]
        col = _COLORS[k % 10]
        axs[0].plot(t, p.plan["object_pose"][:, 0], color=col, label=f"primitive {k} ({p.kind})")
        axs[1].plot(t, p.plan["tau"][:, 0], color=col, ls="-", label="T1" if k == 0 else None)
        axs[1].plot(t, p.plan["tau"][:, 1], color=col, ls="--", label="T2" if k == 0 else None)
        axs[2].plot(t, p.plan["c"], color=col)
        axs[3].plot(t, p.support["max_force"], color=col)
    for ax in axs:
        _shade(ax, comp)
        ax.grid(alpha=0.3)
    r = comp.role
    axs[0].set_ylabel("COM along motion\n(planar x) [m]")
    axs[0].legend(fontsize=7, loc="best")
    axs[0].set_title(
        f"{comp.task.name}: {len(comp.primitives)} primitive(s), {r.manipulator} manipulates, "
        f"{', '.join(r.supports)} support\n(grey: switches between primitives)",
        fontsize=9,
    )
    axs[1].set_ylabel("torque [N m]")
    axs[1].legend(fontsize=7)
    axs[2].set_ylabel("c = T1/T2")
    tidy_ylim(axs[2], [p.plan["c"] for p in comp.primitives])
    axs[3].set_ylabel("support F_max [N]")
    axs[3].set_xlabel("task time [s]")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def _sim_series(comp, outcome):
    """Per simulated primitive: task time, simulated x, planned x (its re-plan)."""
    out = []
    for o in outcome.primitives:
        if o.rollout is None:
            continue
        t0 = comp.primitives[o.index].t_start
        out.append(
            (
                o,
                t0 + o.rollout.t,
                o.rollout.object_pose[:, 0],
                t0 + o.plan["t"],
                o.plan["object_pose"][:, 0],
            )
        )
    return out


def execution_figure(comp, outcome, path) -> Path:
    """Planned and simulated object position over the task, and the tracking error."""
    fig, axs = plt.subplots(2, 1, figsize=(7.0, 5.2), sharex=True)
    for o, ts, xs, tp, xp in _sim_series(comp, outcome):
        col = _COLORS[o.index % 10]
        axs[0].plot(tp, xp, color=col, ls="--", lw=1.2, label="planned" if o.index == 0 else None)
        axs[0].plot(ts, xs, color=col, lw=1.0, label="simulated" if o.index == 0 else None)
        err = np.interp(ts, tp, xp) - xs
        axs[1].plot(ts, 1e3 * np.abs(err), color=col, lw=1.0)
        axs[1].plot(ts[-1], 1e3 * o.final_error, "o", color=col, ms=4)
    for ax in axs:
        _shade(ax, comp)
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("COM along motion [m]")
    axs[0].legend(fontsize=8)
    axs[0].set_title(
        f"{comp.task.name} in MuJoCo ({outcome.mode.replace('_', ' ')}): final error "
        f"{outcome.final_position_error * 1e3:.3f} mm",
        fontsize=9,
    )
    axs[1].set_ylabel("|planned − simulated| [mm]\n(dot: end vs goal)")
    axs[1].set_xlabel("task time [s]")
    axs[1].set_yscale("symlog", linthresh=1e-2)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def _frames(comp, outcome, n: int):
    """(primitive outcome, rollout row, task time) of n frames spread over the task."""
    items = []
    for o in outcome.primitives:
        if o.rollout is None:
            continue
        t0 = comp.primitives[o.index].t_start
        items += [(o, i, t0 + float(o.rollout.t[i])) for i in range(o.rollout.t.size)]
    if not items:
        return []
    pick = np.unique(np.linspace(0, len(items) - 1, n).round().astype(int))
    return [items[i] for i in pick]


def _draw(ax, comp, o, i, t, limits):
    cp = comp.primitives[o.index]
    f = cp.config.finger
    l1, l2 = f.link_lengths
    w, h = cp.config.object.size
    q = o.rollout.qpos[i, :2]
    j2 = l1 * np.array([np.cos(q[0]), np.sin(q[0])])
    tip = j2 + l2 * np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
    x, y, th = o.rollout.object_pose[i]
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    box = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2 @ R.T + [x, y]
    ground = cp.config.object.position[1] - h / 2
    ax.axhline(ground, color="k", lw=0.8)
    ax.fill(box[:, 0], box[:, 1], color="tab:cyan", alpha=0.3)
    ax.plot(box[:, 0], box[:, 1], color="tab:blue", lw=1.2)
    sup = comp.role.support_contacts[:, 1:]  # body (y, z) = planar (x, y) offsets
    sp = sup @ R.T + [x, y]
    ax.plot(sp[:, 0], sp[:, 1], "^", color="tab:green", ms=7, label="supports")
    ax.plot([0, j2[0], tip[0]], [0, j2[1], tip[1]], "-o", color="k", lw=3, ms=4)
    ax.plot(cp.config.primitive.waypoints[-1], ground, "x", color="tab:red")
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal")
    ax.set_title(f"t = {t:.2f} s, primitive {o.index}", fontsize=8)
    ax.tick_params(labelsize=6)


def _limits(comp, outcome):
    xs = np.concatenate(
        [o.rollout.object_pose[:, 0] for o in outcome.primitives if o.rollout is not None]
    )
    cfg = comp.primitives[0].config
    w, h = cfg.object.size
    reach = sum(cfg.finger.link_lengths)
    ground = cfg.object.position[1] - h / 2
    return (min(xs.min() - w, -0.02), max(xs.max() + w, 0.02)), (
        ground - 0.015,
        min(ground + reach, ground + h + 0.1),
    )


def animation_frames(comp, outcome, path, n: int = 6) -> Path:
    """A strip of n simulated frames across the task (PNG)."""
    frames = _frames(comp, outcome, n)
    lim = _limits(comp, outcome)
    fig, axs = plt.subplots(1, len(frames), figsize=(2.3 * len(frames), 2.6))
    for ax, (o, i, t) in zip(np.atleast_1d(axs), frames):
        _draw(ax, comp, o, i, t, lim)
    fig.suptitle(f"{comp.task.name}: simulated (green: support contacts, x: goal)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return Path(path)


def task_animation(comp, outcome, path, max_frames: int = 60) -> Path:
    """The simulated task as a GIF (finger from simulated joint angles, box, supports)."""
    frames = _frames(comp, outcome, max_frames)
    lim = _limits(comp, outcome)
    fig, ax = plt.subplots(figsize=(4.6, 3.4))

    def update(k):
        ax.cla()
        o, i, t = frames[k]
        _draw(ax, comp, o, i, t, lim)
        return []

    anim = animation.FuncAnimation(fig, update, frames=len(frames), blit=False)
    with atomic_target(path) as tmp:
        anim.save(tmp, writer=animation.PillowWriter(fps=10), dpi=70)
    plt.close(fig)
    return Path(path)


def score_figure(scores, path) -> Path:
    """Per hand, a skills × object sizes grid: green succeeded (time, peak torque), red not."""
    fig, axs = plt.subplots(1, len(scores), figsize=(4.2 * len(scores), 3.3), squeeze=False)
    for ax, sc in zip(axs[0], scores):
        skills = list(dict.fromkeys(r["skill"] for r in sc.rows))
        sizes = list(dict.fromkeys(r["object"] for r in sc.rows))
        grid = np.zeros((len(skills), len(sizes)))
        for r in sc.rows:
            i, j = skills.index(r["skill"]), sizes.index(r["object"])
            grid[i, j] = 1.0 if r["success"] else 0.0
            txt = (
                f"{r['time_s']:.2f} s\n{r['peak_torque_Nm']:.3f} N m\n{r['primitives']} prim."
                if r["success"]
                else "impossible"
            )
            ax.text(j, i, txt, ha="center", va="center", fontsize=7)
        ax.imshow(grid, cmap="RdYlGn", vmin=-0.3, vmax=1.3, aspect="auto")
        ax.set_xticks(range(len(sizes)), sizes, fontsize=8)
        ax.set_yticks(range(len(skills)), skills, fontsize=8)
        ax.set_title(f"{sc.name}: score {sc.score:.2f}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)
