"""Link clearance of a planar 2R finger: its links against the object and the ground.

The planner's LP knows nothing of link geometry, so a plan can be dynamically feasible
while a link passes through the object or a joint dips below the ground line. This is
the check, on the host, per step: links are segments base → joint 2 → tip
(q₁ absolute, q₂ relative), the object a box (Liang–Barsky clipping against the
rectangle) or a disk (segment–circle distance), shrunk by ``clearance`` on every side
because the tip touches it at the contact point.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np


class LinkClearance(NamedTuple):
    """Per step (…, n) bool: where the finger fails to clear the scene."""

    in_object: np.ndarray  # a link passes through the object
    below_ground: np.ndarray  # the base, joint 2 or the tip is below the ground line

    @property
    def collides(self) -> np.ndarray:
        """Either part."""
        return self.in_object | self.below_ground


def link_clearance(
    q,
    pose,
    lengths,
    size,
    ground: float,
    clearance: float = 5e-4,
    shape: Literal["box", "disk"] = "box",
) -> LinkClearance:
    """Links base → joint 2 → tip against the object and the ground line.

    Args:
      q: (…, n, 2) joint angles.
      pose: (…, n, 3) object COM x, y, θ (the box's centre; the disk's centre).
      lengths: (L₁, L₂).
      size: box (w, h); disk (r,).
      ground: the ground line's height y (the base is at the origin).
      clearance: the object is shrunk by this much, and the ground lowered by it [m].
      shape: "box" or "disk".

    A step with non-finite q or pose counts as failing both.
    """
    q, pose = np.asarray(q, float), np.asarray(pose, float)
    l1, l2 = lengths
    a1, a12 = q[..., 0], q[..., 0] + q[..., 1]
    j2 = np.stack([l1 * np.cos(a1), l1 * np.sin(a1)], -1)
    tip = j2 + np.stack([l2 * np.cos(a12), l2 * np.sin(a12)], -1)
    base = np.zeros_like(j2)
    if shape == "box":
        cuts = _box_cuts(pose, np.asarray(size, float) / 2 - clearance)
    elif shape == "disk":
        cuts = _disk_cuts(pose[..., :2], max(float(size[0]) - clearance, 0.0))
    else:
        raise ValueError(f"shape must be 'box' or 'disk', got {shape!r}")
    bad = ~(np.isfinite(q).all(-1) & np.isfinite(pose).all(-1))
    low = ground - clearance
    below = (j2[..., 1] < low) | (tip[..., 1] < low) | (0.0 < low)
    return LinkClearance(cuts(base, j2) | cuts(j2, tip) | bad, below | bad)


def _box_cuts(pose, half):
    c, s_ = np.cos(pose[..., 2]), np.sin(pose[..., 2])

    def to_box(p):
        d = p - pose[..., :2]
        return np.stack([c * d[..., 0] + s_ * d[..., 1], -s_ * d[..., 0] + c * d[..., 1]], -1)

    def cuts(p0, p1):
        p0, p1 = to_box(p0), to_box(p1)
        d = p1 - p0
        t0, t1 = np.zeros(d.shape[:-1]), np.ones(d.shape[:-1])
        inside = np.ones(d.shape[:-1], bool)
        for ax in (0, 1):
            for sign in (-1.0, 1.0):
                pk = sign * d[..., ax]
                qk = half[ax] - sign * p0[..., ax]
                par = pk == 0
                inside &= ~(par & (qk < 0))
                t = np.where(par, 0.0, qk / np.where(par, 1.0, pk))
                t0 = np.where(~par & (pk < 0), np.maximum(t0, t), t0)
                t1 = np.where(~par & (pk > 0), np.minimum(t1, t), t1)
        return inside & (t0 <= t1)

    return cuts


def _disk_cuts(centre, radius):
    def cuts(p0, p1):
        d = p1 - p0
        dd = np.sum(d * d, -1)
        t = np.clip(np.sum((centre - p0) * d, -1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        nearest = p0 + t[..., None] * d
        return np.sum((nearest - centre) ** 2, -1) < radius**2

    return cuts
