"""Random variants of one primitive, for sweeps, tests, validation and benchmarks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import params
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
    out = params.replace(stack, {"waypoints": waypoints, "durations": durations})
    if vary_scene:
        k1, k2, k3, k_mu, k_mug = (factor() for _ in range(5))
        by = {"finger.m1": k1, "finger.i1": k1, "finger.m2": k2, "finger.i2": k2}
        by |= {"mass": k3, "inertia": k3, "mu_finger": k_mu, "mu_ground": k_mug}
        out = params.replace(out, {f"scene.{a}": (lambda v, k=k: v * k) for a, k in by.items()})
    if vary_size:
        k = factor()
        by = {"size": k[:, None], "contact": k[:, None], "start[1]": k, "inertia": k**2}
        out = params.replace(out, {f"scene.{a}": (lambda v, k=k: v * k) for a, k in by.items()})
    return out
