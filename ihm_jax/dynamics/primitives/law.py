r"""What a primitive's kind decides: the :class:`Kind` enum and the :class:`Law` interface.

A law is the part of the mechanism that differs between sliding, rolling and tipping:
how the path coordinate s moves the object, where the ground touches it, how the ground
unknowns ``X = x[6:8]`` make the ground force F34, the object's moment row, and the two
ground rows and the ground floor row of the inequalities. Everything else (the finger,
the link rows, the finger cone, the transmission and limit rows) is shared by
:mod:`ihm_jax.dynamics.mechanism`. Laws are stateless, hashable singletons; per-step
methods take one step's arrays (no batch axes; vmap for many).
"""

from __future__ import annotations

import enum
from typing import ClassVar

import jax.numpy as jnp
from jax import Array

from ..scene import ObjectMotion, Scene, StepGeometry, cross

__all__ = ["GROUND_MODELS", "Kind", "Law"]

GROUND_MODELS = ("thesis", "edges")


class Kind(enum.StrEnum):
    """The primitive's kind (a ``str``: ``Kind.SLIDING == "sliding"``)."""

    SLIDING = "sliding"
    ROLLING = "rolling"
    TIPPING = "tipping"


class Law:
    """The kind-specific rows and kinematics of one primitive (module docstring).

    The defaults are a static ground contact: a friction cone at one point R34, the
    object's full moment row, and rows 2–3 of the inequalities the ground's cone
    ``|F34x| ≤ μ_g F34y`` (row 13 its normal-force floor). Class attributes:

      kind: the :class:`Kind`; ground_model: "thesis" or "edges" (sliding's two models).
      coordinate: (pose index, symbol, unit) of the path coordinate s in (x, y, θ).
      shape: the object's shape the kind needs, "box" or "disk".
      start_on_path: s is the COM x (the first waypoint is ``object.position[0]``);
        else s is a tilt that starts at 0.
      static_ground: the ground's friction is a cone the plan must stay inside (its
        safety factor applies); False for sliding's kinetic friction law.
      rotates: the object turns (θ moves).
      pivoted: the object turns about a ground point fixed in the world.
      corners: the ground unknowns are the normal forces of the two bottom corners.
      friction_rows: the rows of the inequalities that are friction cones (their slack is
        the margin μN − |F_t|).
      ground_note: where the ground force acts, where a drawing from the ground
        below the COM would mislead ("" otherwise).
    """

    kind: ClassVar[Kind]
    ground_model: ClassVar[str] = "thesis"
    coordinate: ClassVar[tuple[int, str, str]] = (0, "x", "m")
    shape: ClassVar[str] = "box"
    start_on_path: ClassVar[bool] = True
    static_ground: ClassVar[bool] = True
    rotates: ClassVar[bool] = True
    pivoted: ClassVar[bool] = False
    corners: ClassVar[bool] = False
    friction_rows: ClassVar[tuple[int, ...]] = (0, 1, 2, 3)
    ground_note: ClassVar[str] = ""

    @property
    def angular(self) -> bool:
        """The path coordinate is an angle (its unit is rad)."""
        return self.coordinate[2] == "rad"

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def object_motion(self, scene: Scene, s: Array, v: Array, a: Array) -> ObjectMotion:
        """The object's pose (x, y, θ) and its rates from s, ṡ, s̈ (any matching shapes)."""
        raise NotImplementedError

    def path_coordinate(self, pose: Array, vel: Array) -> tuple[Array, Array]:
        """(s, ṡ) from the object pose and velocity (3,) each (NumPy or JAX)."""
        i = self.coordinate[0]
        return pose[i], vel[i]

    def ground_contacts(self, scene: Scene, pose: Array) -> Array:
        """World vectors R34 (2, 2) from the object COM to its ground contact(s): row 0
        the contact (the left corner for ``corners``), row 1 the right corner (else row 0)."""
        raise NotImplementedError

    def ground_force(self, scene: Scene, geo: StepGeometry, X: Array) -> Array:
        """The total ground force F34 (2,) on the object from the ground unknowns X (2,)."""
        return X

    def moment_rhs(self, scene: Scene, motion: ObjectMotion) -> Array:
        """The right-hand side of the object's moment row: I3 α3."""
        return scene.inertia * motion.acc[2]

    def moment_row(self, scene: Scene, geo: StepGeometry, F23: Array, X: Array) -> Array:
        """The object's moment row −R32×F23 + R34×F34 (or what replaces it)."""
        return -cross(geo.R32, F23) + cross(geo.R34[0], self.ground_force(scene, geo, X))

    def ground_rows(self, X: Array, mu_g: Array, zero: Array) -> tuple[Array, Array, Array]:
        """Rows 2, 3 and 13 of G x: the ground's static cone and its normal-force floor."""
        return X[0] - mu_g * X[1], -X[0] - mu_g * X[1], -X[1]

    def ground_rhs(self, floor: Array, zero: Array, inf: Array) -> tuple[Array, Array, Array]:
        """h of rows 2, 3 and 13 (``floor`` is −normal_floor)."""
        return zero, zero, floor

    def ground_report(self, scene: Scene, x: Array, F34: Array) -> tuple[Array, Array]:
        """Plan.ground_margin (n,) and Plan.ground_normals (n, 2) from the solved x (n, 10)
        and F34 (n, 2): the static cone's margin μ_g N − |F_t| and N at both columns."""
        margin = scene.mu_ground * F34[:, 1] - jnp.abs(F34[:, 0])
        return margin, jnp.stack([F34[:, 1]] * 2, 1)
