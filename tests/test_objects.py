"""Objects: inertias against numerical integration, frames, body-point kinematics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.dynamics import (
    Box,
    Disk,
    body_point_kinematics,
    com_offset,
    rotation,
    to_com_frame,
)


def _box_inertia_by_quadrature(w, h, m, n=400):
    """∫ (x² + y²) dm over the rectangle, midpoint rule (exact up to O(1/n²))."""
    x = (np.arange(n) + 0.5) / n * w - w / 2
    y = (np.arange(n) + 0.5) / n * h - h / 2
    xx, yy = np.meshgrid(x, y)
    return m * np.mean(xx**2 + yy**2)


def _disk_inertia_by_quadrature(r, m, n=4000):
    """∫ ρ² dm over the disk in polar form: (m / πr²) ∫ 2π ρ³ dρ, midpoint rule."""
    rho = (np.arange(n) + 0.5) / n * r
    return m / (np.pi * r**2) * np.sum(2 * np.pi * rho**3) * (r / n)


@pytest.mark.parametrize(("w", "h", "m"), [(0.05, 0.03, 0.05), (0.2, 0.01, 1.3), (1.0, 1.0, 2.0)])
def test_box_inertia(w, h, m):
    box = Box.create(w, h, m)
    assert float(box.inertia) == pytest.approx(_box_inertia_by_quadrature(w, h, m), rel=1e-5)
    assert float(box.inertia) == pytest.approx(m * (w**2 + h**2) / 12, rel=1e-14)


@pytest.mark.parametrize(("r", "m"), [(0.02, 0.05), (0.3, 2.0)])
def test_disk_inertia(r, m):
    disk = Disk.create(r, m)
    assert float(disk.inertia) == pytest.approx(_disk_inertia_by_quadrature(r, m), rel=1e-6)


def test_thesis_table_values():
    # Table 2.3 (tipping box): 1.42e-5 kg m²; Table 2.2 (rolling disk): 1e-5 kg m².
    assert float(Box.create(0.05, 0.03, 0.05).inertia) == pytest.approx(1.42e-5, rel=3e-3)
    assert float(Disk.create(0.02, 0.05).inertia) == pytest.approx(1e-5, rel=1e-12)


def test_object_frames():
    # Table 2.1: contact [0, 0.015] in a COM frame is the top centre of the 0.03 m box.
    box = Box.create(0.05, 0.03, 0.05, frame="com")
    np.testing.assert_allclose(np.asarray(to_com_frame(box, [0.0, 0.015])), [0.0, 0.015])
    # Table 2.3: [-0.025, 0.03] in a bottom-centre frame is the top-left corner.
    box_b = Box.create(0.05, 0.03, 0.05, frame="bottom_center")
    np.testing.assert_allclose(np.asarray(com_offset(box_b)), [0.0, 0.015])
    np.testing.assert_allclose(np.asarray(to_com_frame(box_b, [-0.025, 0.03])), [-0.025, 0.015])
    np.testing.assert_allclose(np.asarray(to_com_frame(box_b, [0.0, 0.0])), [0.0, -0.015])
    # Table 2.2: [0, 0.02] is the top of the disk; from the lowest point it is [0, 0.04].
    disk = Disk.create(0.02, 0.05)
    disk_b = Disk.create(0.02, 0.05, frame="bottom_center")
    np.testing.assert_allclose(np.asarray(to_com_frame(disk, [0.0, 0.02])), [0.0, 0.02])
    np.testing.assert_allclose(np.asarray(to_com_frame(disk_b, [0.0, 0.04])), [0.0, 0.02])


def _pose(t):
    """A smooth planar motion and its exact first and second derivatives."""
    x = np.array([0.08 + 0.02 * np.sin(3 * t), 0.015 + 0.01 * np.cos(2 * t), 0.4 * np.sin(1.7 * t)])
    xd = np.array([0.06 * np.cos(3 * t), -0.02 * np.sin(2 * t), 0.68 * np.cos(1.7 * t)])
    xdd = np.array([-0.18 * np.sin(3 * t), -0.04 * np.cos(2 * t), -1.156 * np.sin(1.7 * t)])
    return x, xd, xdd


_point = jax.jit(body_point_kinematics)


def test_body_point_kinematics_match_finite_differences():
    r = np.array([-0.025, 0.015])
    for t in np.linspace(0.0, 3.0, 7):
        got = _point(*_pose(t), r)

        def position(s):
            return np.asarray(_point(*_pose(s), r).position)

        for h in (1e-3, 5e-4):
            v_fd = (position(t + h) - position(t - h)) / (2 * h)
            a_fd = (position(t + h) - 2 * position(t) + position(t - h)) / h**2
            np.testing.assert_allclose(np.asarray(got.velocity), v_fd, atol=2e-7 * (h / 1e-3) ** 2)
            np.testing.assert_allclose(
                np.asarray(got.acceleration), a_fd, atol=2e-7 * (h / 1e-3) ** 2
            )
        pose = _pose(t)[0]
        np.testing.assert_allclose(
            np.asarray(got.position),
            pose[:2]
            + np.array([[np.cos(pose[2]), -np.sin(pose[2])], [np.sin(pose[2]), np.cos(pose[2])]])
            @ r,
            atol=1e-15,
        )


def test_body_point_kinematics_match_autodiff():
    r = jnp.array([0.01, -0.02])

    def position(t):
        return body_point_kinematics(*_pose_jnp(t), r).position

    def _pose_jnp(t):
        x = jnp.stack(
            [0.08 + 0.02 * jnp.sin(3 * t), 0.015 + 0.01 * jnp.cos(2 * t), 0.4 * jnp.sin(1.7 * t)]
        )
        return x, jnp.zeros(3), jnp.zeros(3)

    @jax.jit
    def compare(t):
        v = jax.jacfwd(position)(t)
        a = jax.jacfwd(jax.jacfwd(position))(t)
        return v, a

    for t in (0.0, 0.7, 2.1):
        v, a = compare(t)
        got = _point(*_pose(t), r)
        np.testing.assert_allclose(np.asarray(got.velocity), np.asarray(v), atol=1e-14)
        np.testing.assert_allclose(np.asarray(got.acceleration), np.asarray(a), atol=1e-13)


def test_rolling_contact_point_is_at_rest():
    """Disk rolling to +x without slip (v = −r ω): its lowest point has zero velocity."""
    r = 0.02
    omega = -3.0
    pose, vel, acc = np.array([0.08, r, 0.3]), np.array([-r * omega, 0.0, omega]), np.zeros(3)
    # the body point currently at the bottom: R(θ) r_b = (0, −r)
    r_b = np.asarray(rotation(-0.3)) @ np.array([0.0, -r])
    k = body_point_kinematics(pose, vel, acc, r_b)
    np.testing.assert_allclose(np.asarray(k.position), [0.08, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.asarray(k.velocity), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(k.acceleration), [0.0, r * omega**2], atol=1e-14)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Box.create(0.0, 0.03, 0.05), r"Box.width must be a finite number > 0"),
        (lambda: Box.create(0.05, -0.03, 0.05), r"Box.height"),
        (lambda: Box.create(0.05, 0.03, float("nan")), r"Box.mass"),
        (lambda: Box.create(0.05, 0.03, 0.05, frame="corner"), r"Box.frame must be one of"),
        (lambda: Disk.create(float("inf"), 0.05), r"Disk.radius"),
        (lambda: Disk.create(0.02, 0.0), r"Disk.mass"),
        (lambda: Disk.create("big", 0.05), r"Disk.radius"),
        (lambda: Disk.create(0.02, 0.05, frame="top"), r"Disk.frame"),
    ],
)
def test_validation(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_objects_are_pytrees_with_a_static_frame():
    box = Box.create(0.05, 0.03, 0.05, frame="bottom_center")
    leaves = jax.tree_util.tree_leaves(box)
    assert len(leaves) == 3  # frame is metadata, not a leaf
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, 2 * x]), box)
    inertia = jax.jit(jax.vmap(lambda b: b.inertia))(batch)
    np.testing.assert_allclose(np.asarray(inertia), float(box.inertia) * np.array([1.0, 8.0]))
    offsets = jax.jit(jax.vmap(com_offset))(batch)
    np.testing.assert_allclose(np.asarray(offsets), [[0.0, 0.015], [0.0, 0.03]])
    grad = jax.grad(lambda b: b.inertia)(box)
    assert float(grad.width) == pytest.approx(float(box.mass * box.width / 6))
