r"""Tipping: the box turns about its bottom corner nearest the base (thesis §2.3.3).

s is the tilt φ (counter-clockwise, towards the base), from 0 at rest on the ground.
The pivot ``start − (w/2, h/2)`` is fixed in the world, where static friction holds.
With ρ = (w/2, h/2) and R(φ) the rotation, the COM is pivot + R(φ)ρ, its velocity
φ̇ ⊥R(φ)ρ and its acceleration φ̈ ⊥R(φ)ρ − φ̇² R(φ)ρ.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..scene import ObjectMotion, Scene
from .law import Kind, Law

__all__ = ["LAW", "Tipping"]


class Tipping(Law):
    """Tipping about a fixed bottom corner."""

    kind = Kind.TIPPING
    coordinate = (2, "φ", "rad")
    start_on_path = False
    pivoted = True

    def object_motion(self, scene: Scene, s: Array, v: Array, a: Array) -> ObjectMotion:
        rho = 0.5 * scene.size  # COM relative to the pivot at φ = 0
        c, sn = jnp.cos(s), jnp.sin(s)
        rot = jnp.stack([c * rho[0] - sn * rho[1], sn * rho[0] + c * rho[1]])
        perp = jnp.stack([-rot[1], rot[0]])
        pivot = scene.start - rho
        com = pivot + rot
        vel = v * perp
        acc = a * perp - v**2 * rot
        return ObjectMotion(
            jnp.stack([com[0], com[1], s]),
            jnp.stack([vel[0], vel[1], v]),
            jnp.stack([acc[0], acc[1], a]),
        )

    def ground_contacts(self, scene: Scene, pose: Array) -> Array:
        pivot = scene.start - 0.5 * scene.size
        r = pivot - pose[:2]
        return jnp.stack([r, r])


LAW = Tipping()
