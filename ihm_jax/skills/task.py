r"""Tasks and skills: sequences of object poses in SE(3), relative to the hand (Eq 2.1).

A task :math:`T = (g_0, g_1, \dots, g_K)` lists desired object poses
:math:`g_k = (R_k, p_k)` (COM and orientation of the object body frame in the hand
frame W); consecutive poses are the task's *legs*. The three Exner skills this project
composes are translations of the object along the hand, rest to rest:

- **shift**: a small linear adjustment at the finger pads (default 8 mm);
- **palm-to-finger translation**: from the palm side towards the finger pads;
- **finger-to-palm translation**: the reverse.

In the default hand (``ihm_jax/data/hands/three_finger.toml``) the fingers' bases sit
on the palm side (small hand y) and their pads reach out along +y, so "towards the
pads" is +y. A skill's parameters are the distance, the object's size and its start
pose; the direction is the skill's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["SKILLS", "SKILL_DEFAULTS", "Task", "pose", "skill_task", "translation_task"]

SKILLS = ("shift", "palm-to-finger", "finger-to-palm")

# (signed distance along the hand's +y [m], start COM y [m]) of each skill's built-in task.
SKILL_DEFAULTS = {
    "shift": (0.008, 0.05),
    "palm-to-finger": (0.06, 0.03),
    "finger-to-palm": (-0.06, 0.09),
}


def pose(position, rotation=None) -> np.ndarray:
    """A homogeneous transform (4, 4) from a position (3,) and a rotation (3, 3)."""
    g = np.eye(4)
    g[:3, :3] = np.eye(3) if rotation is None else np.asarray(rotation, float)
    g[:3, 3] = np.asarray(position, float)
    return g


@dataclasses.dataclass(frozen=True)
class Task:
    """Desired object poses g_0 … g_K (K + 1, 4, 4) in the hand frame, rest at each.

    Attributes:
      poses: (K + 1, 4, 4) object COM pose in W; K ≥ 1 legs.
      name: a label ("shift", …, or "task").
    """

    poses: np.ndarray
    name: str = "task"

    def __post_init__(self):
        g = np.asarray(self.poses, float)
        if g.ndim != 3 or g.shape[1:] != (4, 4) or g.shape[0] < 2:
            raise ValueError(f"Task.poses must have shape (K + 1 ≥ 2, 4, 4), got {g.shape}")
        if not np.all(np.isfinite(g)):
            bad = np.argwhere(~np.isfinite(g))[0]
            raise ValueError(f"Task.poses[{bad[0]}] is not finite")
        for k, gk in enumerate(g):
            R = gk[:3, :3]
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
                raise ValueError(f"Task.poses[{k}] has a rotation that is not in SO(3)")
            if np.abs(gk[3] - [0, 0, 0, 1]).max() > 0:
                raise ValueError(f"Task.poses[{k}] last row must be [0, 0, 0, 1]")
        object.__setattr__(self, "poses", g)

    @property
    def n_legs(self) -> int:
        return self.poses.shape[0] - 1


def translation_task(start, displacements, name: str = "task") -> Task:
    """Rest-to-rest translations: g_0 at ``start`` (3,), then g_k = g_{k-1} + d_k (K, 3)."""
    d = np.atleast_2d(np.asarray(displacements, float))
    p = np.asarray(start, float) + np.concatenate([np.zeros((1, 3)), np.cumsum(d, axis=0)])
    return Task(np.stack([pose(x) for x in p]), name)


def skill_task(skill: str, distance: float | None = None, start=None, height: float = 0.03):
    """The task of an Exner skill on a box or disk of ``height`` resting on the support
    plane z = 0 of the hand.

    Args:
      skill: one of :data:`SKILLS`.
      distance: travel [m] (> 0); default from :data:`SKILL_DEFAULTS`. The sign is the
        skill's: + y (towards the pads) for shift and palm-to-finger, − y for
        finger-to-palm.
      start: COM at the start (3,) in the hand frame; default (0, y₀, height / 2).
      height: the object's height [m] (its COM rests at height / 2).
    """
    if skill not in SKILLS:
        raise ValueError(f"unknown skill {skill!r}; choose one of {SKILLS}")
    d0, y0 = SKILL_DEFAULTS[skill]
    dist = abs(d0) if distance is None else float(distance)
    if not (np.isfinite(dist) and dist > 0):
        raise ValueError(f"skill distance must be finite and > 0, got {distance!r}")
    sign = np.sign(d0)
    p0 = np.array([0.0, y0, height / 2]) if start is None else np.asarray(start, float)
    return translation_task(p0, [[0.0, sign * dist, 0.0]], name=skill)
