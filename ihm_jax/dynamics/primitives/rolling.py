r"""Rolling: the disk rolls on the ground without slipping (thesis §2.3.2).

s is the centre x and θ = −(s − s₀)/r (clockwise for +x). The ground touches the disk
at its lowest point, where static friction holds (a cone).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..scene import ObjectMotion, Scene
from .law import Kind, Law

__all__ = ["LAW", "Rolling"]


class Rolling(Law):
    """Rolling without slip on the ground."""

    kind = Kind.ROLLING
    shape = "disk"

    def object_motion(self, scene: Scene, s: Array, v: Array, a: Array) -> ObjectMotion:
        zero = jnp.zeros_like(s)
        x0, y0 = scene.start[0], scene.start[1]
        r = 0.5 * scene.size[1]
        return ObjectMotion(
            jnp.stack([s, y0 + zero, -(s - x0) / r]),
            jnp.stack([v, zero, -v / r]),
            jnp.stack([a, zero, -a / r]),
        )

    def ground_contacts(self, scene: Scene, pose: Array) -> Array:
        h = scene.size[1]
        r = jnp.stack([jnp.zeros_like(h), -0.5 * h])  # lowest point
        return jnp.stack([r, r])


LAW = Rolling()
