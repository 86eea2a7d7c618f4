"""The thesis's three primitives (Tables 2.1–2.3) as ready-made scenes.

Choices the text leaves open (MODEL.md, "Gaps"): the object rests on the ground
(y = 0 through the finger base), so its COM is at half its height; the elbow is up;
the tipping pivot is the bottom corner nearest the base and the COM starts at
x = 0.08 m so that the contact stays reachable. The sliding table lists the object
inertia as 0; sliding has α3 = 0, so it does not enter, and m(w² + h²)/12 is used.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from .dynamics import FingerParams
from .dynamics.mechanism import Scene
from .planner import PlanOptions, Primitive

PRESETS = ("sliding", "rolling", "tipping")


def _scene(size, mass, inertia, start, contact, mu_ground, normal=(0.0, 1.0)) -> Scene:
    f = jnp.asarray
    return Scene(
        finger=FingerParams.thesis(), size=f(size, float), mass=f(mass, float),
        inertia=f(inertia, float), start=f(start, float), contact=f(contact, float),
        normal=f(normal, float), mu_finger=f(0.9), mu_ground=f(mu_ground, float),
        c_range=f([-jnp.inf, jnp.inf]), torque_limit=f([jnp.inf, jnp.inf]),
        force_limit=f(jnp.inf),
    )


def preset(name: str) -> tuple[Primitive, PlanOptions]:
    """``(primitive, options)`` for "sliding" (Table 2.1), "rolling" (2.2), "tipping" (2.3)."""
    if name == "sliding":
        w, h, m = 0.05, 0.03, 0.05
        scene = _scene((w, h), m, m * (w**2 + h**2) / 12, (0.05, h / 2), (0.0, 0.015), 0.1)
        prim = Primitive(scene, jnp.asarray([0.05, 0.08, 0.05, 0.08]),
                         jnp.asarray([0.5, 0.5, 0.5]))
        return prim, PlanOptions(kind="sliding")
    if name == "rolling":
        r = 0.02
        scene = _scene((2 * r, 2 * r), 0.05, 1e-5, (0.08, r), (0.0, 0.02), 0.1)
        prim = Primitive(scene, jnp.asarray([0.08, 0.075, 0.08]), jnp.asarray([0.5, 0.5]))
        return prim, PlanOptions(kind="rolling")
    if name == "tipping":
        w, h = 0.05, 0.03
        # Table 2.3's contact [-0.025, 0.03] is in a bottom-centre frame: top-left corner.
        scene = _scene((w, h), 0.05, 1.42e-5, (0.08, h / 2), (-0.025, 0.03 - h / 2), 0.5)
        prim = Primitive(scene, jnp.asarray([0.0, math.pi / 4, 0.0]), jnp.asarray([0.8, 0.8]))
        return prim, PlanOptions(kind="tipping")
    raise ValueError(f"unknown preset {name!r}; choose one of {PRESETS}")
