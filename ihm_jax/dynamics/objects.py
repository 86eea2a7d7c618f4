r"""Manipulated objects: planar rigid bodies, their inertias, frames and body-fixed points.

A planar pose is :math:`(x, y, \theta)`: the **centre of mass** :math:`c = (x, y)` in
the world frame and the rotation :math:`\theta` of the body axes (counter-clockwise
from world x). A point fixed in the body at :math:`r` (body axes, relative to the COM)
is at

.. math::

    p = c + R(\theta) r, \qquad
    v = \dot c + \dot\theta R'(\theta) r, \qquad
    a = \ddot c + \ddot\theta R'(\theta) r - \dot\theta^2 R(\theta) r,

with :math:`R'(\theta) = dR/d\theta = R(\theta + \pi/2)`.

Points of an object (the finger contact, a corner) are given in the **object frame**,
whose origin is set by ``frame`` (a static choice; docs/model.md "Gaps"):

- ``"com"``: the origin at the COM (Tables 2.1 and 2.2: contact [0, 0.015] is the top
  centre of a 0.03 m high box, [0, 0.02] the top of a 0.02 m disk);
- ``"bottom_center"``: the origin at the bottom centre (the lowest point of a disk),
  axes parallel to the body axes (Table 2.3: [−0.025, 0.03] is the top-left corner of a
  0.05 × 0.03 box).

:func:`to_com_frame` converts such a point to the COM-relative body vector ``r`` used
above.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "Box",
    "Disk",
    "ObjectFrame",
    "PointKinematics",
    "body_point_kinematics",
    "com_offset",
    "rotation",
    "to_com_frame",
]

ObjectFrame = Literal["com", "bottom_center"]
_FRAMES = ("com", "bottom_center")


def _positive(owner: str, name: str, x: object) -> float:
    try:
        value = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {x!r}") from err
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {x!r}")
    return value


def _check_frame(owner: str, frame: str) -> None:
    if frame not in _FRAMES:
        raise ValueError(f"{owner}.frame must be one of {_FRAMES}, got {frame!r}")


@dataclasses.dataclass(frozen=True)
class Box:
    """A rectangular block (a pytree: array fields, ``frame`` static).

    Attributes:
      width: extent along the body x axis [m] (the thesis's "object length").
      height: extent along the body y axis [m].
      mass: [kg].
      frame: origin of the object frame, ``"com"`` or ``"bottom_center"``.
    """

    width: Array
    height: Array
    mass: Array
    frame: str = "com"

    @classmethod
    def create(cls, width: float, height: float, mass: float, frame: ObjectFrame = "com") -> Box:
        """Validated box: width, height and mass finite and > 0, a known frame."""
        w = _positive("Box", "width", width)
        h = _positive("Box", "height", height)
        m = _positive("Box", "mass", mass)
        _check_frame("Box", frame)
        return cls(
            width=jnp.asarray(w, dtype=float),
            height=jnp.asarray(h, dtype=float),
            mass=jnp.asarray(m, dtype=float),
            frame=frame,
        )

    @property
    def inertia(self) -> Array:
        r"""Planar inertia about the COM, :math:`m(w^2 + h^2)/12` (Eq 2.69)."""
        return self.mass * (self.width**2 + self.height**2) / 12.0


@dataclasses.dataclass(frozen=True)
class Disk:
    """A disk, or a cylinder rolling on its side (a pytree: array fields, ``frame`` static).

    Attributes:
      radius: [m].
      mass: [kg].
      frame: origin of the object frame, ``"com"`` (the centre) or ``"bottom_center"``
        (the lowest point of the disk at θ = 0).
    """

    radius: Array
    mass: Array
    frame: str = "com"

    @classmethod
    def create(cls, radius: float, mass: float, frame: ObjectFrame = "com") -> Disk:
        """Validated disk: radius and mass finite and > 0, a known frame."""
        r = _positive("Disk", "radius", radius)
        m = _positive("Disk", "mass", mass)
        _check_frame("Disk", frame)
        return cls(
            radius=jnp.asarray(r, dtype=float), mass=jnp.asarray(m, dtype=float), frame=frame
        )

    @property
    def inertia(self) -> Array:
        r"""Planar inertia about the centre, :math:`m r^2 / 2` (Eq 2.55)."""
        return 0.5 * self.mass * self.radius**2


for _cls, _data in ((Box, ["width", "height", "mass"]), (Disk, ["radius", "mass"])):
    jax.tree_util.register_dataclass(_cls, data_fields=_data, meta_fields=["frame"])


class PointKinematics(NamedTuple):
    """World position, velocity and acceleration of a point, each ``(2,)``."""

    position: Array
    velocity: Array
    acceleration: Array


def com_offset(obj: Box | Disk) -> Array:
    """Position ``(2,)`` of the COM in the object frame (body axes).

    ``(0, 0)`` for ``frame="com"``; ``(0, height/2)`` for a box and ``(0, radius)`` for a
    disk with ``frame="bottom_center"``.
    """
    if obj.frame == "com":
        half = jnp.zeros_like(obj.mass)
    elif obj.frame == "bottom_center":
        half = 0.5 * obj.height if isinstance(obj, Box) else obj.radius
    else:
        raise ValueError(f"frame must be one of {_FRAMES}, got {obj.frame!r}")
    return jnp.stack([jnp.zeros_like(half), half])


def to_com_frame(obj: Box | Disk, point: ArrayLike) -> Array:
    """A point ``(2,)`` given in the object frame, as the body vector from the COM ``(2,)``."""
    return jnp.asarray(point) - com_offset(obj)


def rotation(theta: ArrayLike) -> Array:
    r"""Planar rotation :math:`R(\theta) = [[\cos, -\sin], [\sin, \cos]]`, ``(2, 2)``."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def body_point_kinematics(
    pose: ArrayLike, pose_vel: ArrayLike, pose_acc: ArrayLike, r: ArrayLike
) -> PointKinematics:
    r"""World position, velocity, acceleration of a body-fixed point.

    .. math::

        p = c + R r, \quad v = \dot c + \dot\theta R' r, \quad
        a = \ddot c + \ddot\theta R' r - \dot\theta^2 R r

    Args:
      pose: ``(3,)`` COM pose ``(x, y, θ)``.
      pose_vel: ``(3,)`` its time derivative ``(ẋ, ẏ, θ̇)``.
      pose_acc: ``(3,)`` its second derivative ``(ẍ, ÿ, θ̈)``.
      r: ``(2,)`` the point in body axes relative to the COM (see :func:`to_com_frame`).

    Returns:
      :class:`PointKinematics`.
    """
    pose, pose_vel, pose_acc = jnp.asarray(pose), jnp.asarray(pose_vel), jnp.asarray(pose_acc)
    r = jnp.asarray(r)
    rot = rotation(pose[2])
    world_r = rot @ r  # R r
    perp = jnp.stack([-world_r[1], world_r[0]])  # R' r = R(θ + π/2) r
    w, alpha = pose_vel[2], pose_acc[2]
    return PointKinematics(
        position=pose[:2] + world_r,
        velocity=pose_vel[:2] + w * perp,
        acceleration=pose_acc[:2] + alpha * perp - w**2 * world_r,
    )
