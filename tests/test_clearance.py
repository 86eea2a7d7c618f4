"""Link clearance of a 2R finger against the object and the ground, checked against
dense sampling of the links."""

from __future__ import annotations

import numpy as np
import pytest

from ihm_jax.dynamics.clearance import link_clearance


def _links(q, lengths, samples=4001):
    """(2S, n, 2) points densely along both links."""
    s = np.linspace(0, 1, samples)[:, None, None]
    j2 = lengths[0] * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], -1)
    a = q[:, 0] + q[:, 1]
    tip = j2 + lengths[1] * np.stack([np.cos(a), np.sin(a)], -1)
    return np.concatenate([s * j2, j2 + s * (tip - j2)])


def _random_scene(seed, n=400):
    """(q (n, 2), pose (n, 3)): random joint angles and object poses near the finger."""
    rng = np.random.default_rng(seed)
    q = rng.uniform([-0.5, -3.0], [3.5, 0.5], (n, 2))
    pose = np.column_stack(
        [rng.uniform(-0.05, 0.12, n), rng.uniform(-0.02, 0.08, n), rng.uniform(-1, 1, n)]
    )
    return q, pose


def collides(*args, **kw):
    return link_clearance(*args, **kw).collides


def test_box_collisions_against_a_sampled_reference():
    """Liang–Barsky clipping agrees with dense sampling of the links (random poses)."""
    q, pose = _random_scene(3)
    n = q.shape[0]
    lengths, size, ground = (0.08, 0.05), (0.05, 0.03), -1.0  # ground far below
    got = collides(q, pose, lengths, size, ground, clearance=0.0)
    # the support plane: a joint below y = 0 is a collision whatever the box
    far = np.tile([10.0, 10.0, 0.0], (n, 1))
    low = collides(q, far, lengths, size, 0.0, clearance=0.0)
    j2y = lengths[0] * np.sin(q[:, 0])
    tipy = j2y + lengths[1] * np.sin(q[:, 0] + q[:, 1])
    assert np.array_equal(low, (j2y < 0) | (tipy < 0)) and low.any() and (~low).any()
    d = _links(q, lengths) - pose[:, :2]
    c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    bx, by = c * d[..., 0] + sn * d[..., 1], -sn * d[..., 0] + c * d[..., 1]
    ref = np.any((np.abs(bx) < size[0] / 2) & (np.abs(by) < size[1] / 2), axis=0)
    assert got.sum() > 50 and (~got).sum() > 50
    assert np.mean(got == ref) > 0.99  # differences only for grazing links
    assert np.all(got[ref])  # a sampled hit is always found


def test_disk_collisions_against_a_sampled_reference():
    q, pose = _random_scene(4)
    lengths, r = (0.08, 0.05), 0.025
    got = collides(q, pose, lengths, (r,), -1.0, clearance=0.0, shape="disk")
    d = _links(q, lengths) - pose[:, :2]
    ref = np.any(np.hypot(d[..., 0], d[..., 1]) < r, axis=0)
    assert got.sum() > 50 and (~got).sum() > 50
    assert np.mean(got == ref) > 0.99  # differences only for grazing links
    assert np.all(got[ref])
    # the clearance shrinks the disk: fewer hits, never more
    shrunk = collides(q, pose, lengths, (r,), -1.0, clearance=0.005, shape="disk")
    assert np.all(got[shrunk]) and shrunk.sum() < got.sum()


def test_unknown_shape_is_refused():
    with pytest.raises(ValueError, match="shape"):
        link_clearance(np.zeros((1, 2)), np.zeros((1, 3)), (1, 1), (1,), 0.0, shape="cone")


def test_non_finite_steps_fail_both_checks_and_a_tiny_disk_stays_empty():
    q = np.array([[np.nan, 0.0], [0.5, -1.0]])
    pose = np.array([[0.05, 0.02, 0.0], [0.05, 0.02, 0.0]])
    for shape, size in (("box", (0.05, 0.03)), ("disk", (0.02,))):
        lc = link_clearance(q, pose, (0.08, 0.05), size, -1.0, shape=shape)
        assert lc.in_object[0] and lc.below_ground[0], shape
    # a disk smaller than the clearance is no obstacle (not a negative radius squared)
    through = np.array([[0.0, 0.0]])  # the first link along x, through the centre
    lc = link_clearance(
        through, np.array([[0.04, 0.0, 0.0]]), (0.08, 0.05), (1e-4,), -1.0, shape="disk"
    )
    assert not lc.in_object.any()
    # the base itself below the ground line: every step
    lc = link_clearance(q[1:], pose[1:], (0.08, 0.05), (0.05, 0.03), 0.01)
    assert lc.below_ground.all()
