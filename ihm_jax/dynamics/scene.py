"""The data of one primitive's mechanism: its scene, the object's motion and one step's
geometry (shared by :mod:`ihm_jax.dynamics.mechanism` and the per-kind laws of
:mod:`ihm_jax.dynamics.primitives`)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .finger import FingerParams

__all__ = ["ObjectMotion", "Scene", "StepGeometry", "cross", "planning_mu", "rotate"]


@dataclasses.dataclass(frozen=True)
class Scene:
    """Continuous parameters of one primitive (a pytree: every field an array).

    Attributes:
      finger: the 2R finger.
      size: (2,) object width and height [m] (a disk: (2r, 2r)).
      mass, inertia: object mass [kg] and planar inertia about its COM [kg m²].
      start: (2,) object COM at the start of the motion, world frame [m].
      contact: (2,) finger contact point, body vector from the object COM [m].
      normal: (2,) outward contact normal in body axes (unit) for contact-frame cones.
      mu_finger, mu_ground: friction coefficients (finger–object, object–ground).
      c_range: (2,) [c_min, c_max] of the transmission coefficient c = T1/T2 (±inf: none).
      torque_limit: (2,) |T1|, |T2| limits [N m] (inf: none).
      force_limit: () limit on the contact normal force [N] (inf: none).
      friction_safety: (2,) safety factors s ≥ 1 (checked by the config) on the finger
        and ground friction: the
        plan's cones use μ/s (the ground's only where its friction is static: rolling,
        tipping; sliding's kinetic friction is a law, not a bound).
      normal_floor: () the least normal force every contact must carry [N] (0: none).
    """

    finger: FingerParams
    size: Array
    mass: Array
    inertia: Array
    start: Array
    contact: Array
    normal: Array
    mu_finger: Array
    mu_ground: Array
    c_range: Array
    torque_limit: Array
    force_limit: Array
    friction_safety: Array
    normal_floor: Array


jax.tree_util.register_dataclass(
    Scene,
    data_fields=[f.name for f in dataclasses.fields(Scene)],
    meta_fields=[],
)


class ObjectMotion(NamedTuple):
    """World pose (x, y, θ) of the object COM and its derivatives, each (3,)."""

    pose: Array
    vel: Array
    acc: Array


class StepGeometry(NamedTuple):
    """One step's LP in compact form: lever arms and right-hand sides, no matrices.

    The rows themselves are the linear maps :func:`equality_lhs` (A x) and
    :func:`inequality_lhs` (G x); :func:`assemble` turns them into dense matrices.
    """

    R14: Array  # (2,) link-1 COM → base joint
    R12: Array  # (2,) link-1 COM → joint 2
    R21: Array  # (2,) link-2 COM → joint 2
    R23: Array  # (2,) link-2 COM → contact
    R32: Array  # (2,) object COM → contact
    R34: Array  # (2, 2) object COM → ground contact(s) (see ground_contacts)
    b: Array  # (9,) Newton–Euler right-hand sides
    normal: Array  # (2,) world contact normal used by the finger cone
    slide_sign: Array  # () s in the kinetic friction law (0 when static)


def cross(r: Array, f: Array) -> Array:
    """Planar cross product r × f = r_x f_y − r_y f_x."""
    return r[0] * f[1] - r[1] * f[0]


def rotate(theta: Array, r: Array) -> Array:
    """The planar vector r (2,) rotated by θ."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * r[0] - s * r[1], s * r[0] + c * r[1]])


def planning_mu(scene: Scene) -> tuple[Array, Array]:
    """(μ_finger / s_finger, μ_ground / s_ground): the friction coefficients of the plan's
    cones (:attr:`Scene.friction_safety`)."""
    return (
        scene.mu_finger / scene.friction_safety[0],
        scene.mu_ground / scene.friction_safety[1],
    )
