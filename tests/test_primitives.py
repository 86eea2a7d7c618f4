"""The per-kind laws (ihm_jax.dynamics.primitives): registry, kinematics, ground geometry."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.dynamics.primitives import KINDS, LAWS, Kind, law
from ihm_jax.planner import PlanOptions
from ihm_jax.presets import preset, preset_config

jax.config.update("jax_enable_x64", True)


def test_every_kind_and_ground_model_has_its_law_and_bad_ones_are_named():
    assert KINDS == ("sliding", "rolling", "tipping")
    for k in Kind:
        assert law(k).kind is k and law(k.value) is law(k)
    assert law("sliding", "edges").ground_model == "edges" and law("sliding", "edges").corners
    assert {lw.kind for lw in LAWS.values()} == set(Kind)
    with pytest.raises(ValueError, match="kind must be one of"):
        law("pushing")
    with pytest.raises(ValueError, match="ground_model must be one of"):
        law("sliding", "sand")
    # PlanOptions stores the enum; a string kind is accepted and compares equal.
    opts = PlanOptions(kind="tipping")
    assert opts.kind is Kind.TIPPING and opts.kind == "tipping" and opts.law is law("tipping")
    with pytest.raises(ValueError, match=r"PlanOptions\.kind"):
        PlanOptions(kind="pushing")


@pytest.mark.parametrize("name", KINDS)
def test_object_motion_is_the_derivative_of_its_pose(name):
    """The law's velocity and acceleration are d/dt and d²/dt² of its pose along a path
    s(t) (forward-mode autodiff, independent of the closed forms); the path coordinate
    is read back from the pose."""
    prim, opts = preset(name)
    lw, scene = opts.law, prim.scene
    s0 = 0.0 if name == "tipping" else float(prim.waypoints[0])

    def s_of(t):  # a smooth path with non-zero rate and acceleration
        return s0 + 0.02 * jnp.sin(3.0 * t) + 0.01 * t**2

    def pose(t):
        return lw.object_motion(scene, s_of(t), 0.0 * t, 0.0 * t).pose

    for t in (0.1, 0.4, 0.9):
        t = jnp.asarray(t)
        v = jax.jacfwd(s_of)(t)
        a = jax.jacfwd(jax.jacfwd(s_of))(t)
        m = lw.object_motion(scene, s_of(t), v, a)
        np.testing.assert_allclose(m.vel, jax.jacfwd(pose)(t), atol=1e-13)
        np.testing.assert_allclose(m.acc, jax.jacfwd(jax.jacfwd(pose))(t), atol=1e-12)
        s_back, v_back = lw.path_coordinate(m.pose, m.vel)
        np.testing.assert_allclose([s_back, v_back], [s_of(t), v], atol=1e-15)


@pytest.mark.parametrize(
    "case",
    [("sliding", "thesis"), ("sliding", "edges"), ("rolling", "thesis"), ("tipping", "thesis")],
)
def test_ground_contacts_touch_the_ground_on_the_object(case):
    """R34 from the COM ends on the ground line (y = start y − h/2) and on the object's
    outline, at every pose along the path (thesis sliding: the COM itself, by the
    thesis's model)."""
    name, gm = case
    prim, opts = preset(name)
    opts = dataclasses.replace(opts, ground_model=gm)
    lw, scene = opts.law, prim.scene
    w, h = np.asarray(scene.size)
    ground_y = float(scene.start[1]) - h / 2
    s_end = float(prim.waypoints[-1])
    for s in np.linspace(float(prim.waypoints[0]), s_end, 7):
        m = lw.object_motion(scene, jnp.asarray(s), jnp.asarray(0.0), jnp.asarray(0.0))
        R34 = np.asarray(lw.ground_contacts(scene, m.pose))
        if name == "sliding" and gm == "thesis":
            np.testing.assert_array_equal(R34, 0.0)
            continue
        com, th = np.asarray(m.pose[:2]), float(m.pose[2])
        rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])  # world → body
        for r in R34:
            np.testing.assert_allclose(com[1] + r[1], ground_y, atol=1e-15)
            body = rot @ r
            if lw.shape == "disk":
                np.testing.assert_allclose(np.hypot(*body), h / 2, atol=1e-15)
            else:  # a corner of the box
                np.testing.assert_allclose(np.abs(body), [w / 2, h / 2], atol=1e-15)


def test_the_config_asks_the_law():
    """Shape, start and ground-model checks come from the law, with the same messages."""
    from ihm_jax.config import ConfigError, parse_config

    base = preset_config("rolling").model_dump(exclude_defaults=True)
    bad = {**base, "object": {**base["object"], "shape": "box", "size": [0.04, 0.04]}}
    with pytest.raises((ConfigError, ValueError), match=r"needs object\.shape = 'disk'"):
        parse_config(bad)
    bad = {**base, "solver": {**base.get("solver", {}), "ground_model": "edges"}}
    with pytest.raises((ConfigError, ValueError), match="applies to sliding only"):
        parse_config(bad)
    tip = preset_config("tipping").model_dump(exclude_defaults=True)
    way = [0.1, *tip["primitive"]["waypoints"][1:]]
    bad = {**tip, "primitive": {**tip["primitive"], "waypoints": way}}
    with pytest.raises((ConfigError, ValueError), match="must be 0 for tipping"):
        parse_config(bad)
