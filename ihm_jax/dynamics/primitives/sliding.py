r"""Sliding: the box is pushed along the ground, its friction kinetic (thesis §2.3.1).

s is the COM x; the box does not turn. The ground's friction is the law
``F34x = −s μ_g N`` with s the sliding direction, not a cone.

- ``thesis`` ground model: the reaction acts at the COM and the moment row is replaced
  by that law, ``F34x + s μ_g F34y = 0`` (Eq 2.47 with the sign corrected); rows 2–3
  are ``N ≥ floor``.
- ``edges``: each bottom corner carries ``(−s μ_g N_k, N_k)``, the ground unknowns are
  ``(N_L, N_R)`` and both must stay ≥ floor (the box does not tip).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..scene import ObjectMotion, Scene, StepGeometry, cross
from .law import Kind, Law

__all__ = ["EDGES", "THESIS", "SlidingEdges", "SlidingThesis"]


class SlidingThesis(Law):
    """Sliding with the thesis's ground model (reaction at the COM)."""

    kind = Kind.SLIDING
    static_ground = False
    rotates = False
    friction_rows = (0, 1)
    ground_note = "F34 acts at the COM (thesis model), drawn from the ground below it"

    def object_motion(self, scene: Scene, s: Array, v: Array, a: Array) -> ObjectMotion:
        zero = jnp.zeros_like(s)
        y0 = scene.start[1]
        return ObjectMotion(
            jnp.stack([s, y0 + zero, zero]), jnp.stack([v, zero, zero]), jnp.stack([a, zero, zero])
        )

    def ground_contacts(self, scene: Scene, pose: Array) -> Array:
        r = jnp.zeros(2, pose.dtype)
        return jnp.stack([r, r])

    def moment_rhs(self, scene: Scene, motion: ObjectMotion) -> Array:
        return jnp.zeros((), motion.acc.dtype)

    def moment_row(self, scene: Scene, geo: StepGeometry, F23: Array, X: Array) -> Array:
        return X[0] + geo.slide_sign * scene.mu_ground * X[1]

    def ground_rows(self, X: Array, mu_g: Array, zero: Array) -> tuple[Array, Array, Array]:
        return -X[1], zero, zero

    def ground_rhs(self, floor: Array, zero: Array, inf: Array) -> tuple[Array, Array, Array]:
        return floor, inf, inf

    def ground_report(self, scene: Scene, x: Array, F34: Array) -> tuple[Array, Array]:
        return x[:, 7], jnp.stack([x[:, 7]] * 2, 1)


class SlidingEdges(SlidingThesis):
    """Sliding on the box's two bottom corners (no tipping)."""

    ground_model = "edges"
    corners = True
    ground_note = "F34, the two corners' total, drawn from the ground below the COM"

    def ground_contacts(self, scene: Scene, pose: Array) -> Array:
        w, h = scene.size[0], scene.size[1]
        return jnp.stack([jnp.stack([-0.5 * w, -0.5 * h]), jnp.stack([0.5 * w, -0.5 * h])])

    def ground_force(self, scene: Scene, geo: StepGeometry, X: Array) -> Array:
        N = X[0] + X[1]
        return jnp.stack([-geo.slide_sign * scene.mu_ground * N, N])

    def moment_rhs(self, scene: Scene, motion: ObjectMotion) -> Array:
        return scene.inertia * motion.acc[2]

    def moment_row(self, scene: Scene, geo: StepGeometry, F23: Array, X: Array) -> Array:
        s_mu = geo.slide_sign * scene.mu_ground
        ground_moment = sum(cross(geo.R34[k], jnp.stack([-s_mu * X[k], X[k]])) for k in range(2))
        return -cross(geo.R32, F23) + ground_moment

    def ground_rows(self, X: Array, mu_g: Array, zero: Array) -> tuple[Array, Array, Array]:
        return -X[0], -X[1], zero

    def ground_rhs(self, floor: Array, zero: Array, inf: Array) -> tuple[Array, Array, Array]:
        return floor, floor, inf

    def ground_report(self, scene: Scene, x: Array, F34: Array) -> tuple[Array, Array]:
        return jnp.minimum(x[:, 6], x[:, 7]), x[:, 6:8]


THESIS = SlidingThesis()
EDGES = SlidingEdges()
