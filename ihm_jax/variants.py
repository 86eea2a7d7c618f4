"""Random variants of one primitive, for sweeps, tests, validation and benchmarks."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .planner import Primitive

__all__ = ["randomize"]


def randomize(
    prim: Primitive,
    batch: int,
    *,
    seed: int = 0,
    spread: float = 0.2,
    vary_scene: bool = True,
    vary_size: bool = False,
    keep_total_duration: bool = False,
) -> Primitive:
    """``batch`` copies of ``prim`` (a leading axis on every leaf), randomly varied.

    Independent factors from U(1 − spread, 1 + spread) scale each waypoint's travel
    from the first waypoint (the start pose is kept, so the contact stays where it
    was) and each segment duration. With ``vary_scene`` they also scale the link and
    object masses (inertias with their masses) and both friction coefficients. With
    ``vary_size`` a factor k scales the object about its ground point: its size, the
    contact point (body frame), the COM height and, with k², its inertia; the object
    still rests on the ground and the contact stays on the same face, corner or rim.
    ``keep_total_duration`` renormalises the durations so every variant shares one
    time grid (batched simulation).

    Raises:
      ValueError: batch < 1 or spread outside [0, 1).
    """
    if not (isinstance(batch, (int, np.integer)) and batch >= 1):
        raise ValueError(f"batch must be an integer ≥ 1, got {batch!r}")
    if not (0.0 <= spread < 1.0):
        raise ValueError(f"spread must be in [0, 1), got {spread!r}")
    rng = np.random.default_rng(seed)

    def factor(shape=()):
        return jnp.asarray(rng.uniform(1.0 - spread, 1.0 + spread, (batch, *shape)))

    stack = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *jnp.shape(a))), prim)
    w = stack.waypoints
    waypoints = w[:, :1] + (w - w[:, :1]) * factor(w.shape[1:])
    durations = stack.durations * factor(stack.durations.shape[1:])
    if keep_total_duration:
        durations = durations * (stack.durations.sum(1) / durations.sum(1))[:, None]
    scene = stack.scene
    if vary_scene:
        f = scene.finger
        k1, k2, k3 = factor(), factor(), factor()
        finger = dataclasses.replace(f, m1=f.m1 * k1, i1=f.i1 * k1, m2=f.m2 * k2, i2=f.i2 * k2)
        scene = dataclasses.replace(
            scene,
            finger=finger,
            mass=scene.mass * k3,
            inertia=scene.inertia * k3,
            mu_finger=scene.mu_finger * factor(),
            mu_ground=scene.mu_ground * factor(),
        )
    if vary_size:
        k = factor()
        start = scene.start.at[:, 1].multiply(k)
        scene = dataclasses.replace(
            scene,
            size=scene.size * k[:, None],
            contact=scene.contact * k[:, None],
            start=start,
            inertia=scene.inertia * k**2,
        )
    return dataclasses.replace(stack, scene=scene, waypoints=waypoints, durations=durations)
