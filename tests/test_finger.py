"""2R finger against autodiff, finite differences, the Lagrangian and the Newton–Euler rows
of docs/model.md."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.dynamics import (
    FingerParams,
    coriolis,
    coriolis_matrix,
    fingertip,
    forward_kinematics,
    gravity_torque,
    inverse_dynamics,
    inverse_kinematics,
    joint_motion,
    joint_rates,
    link_kinematics,
    mass_matrix,
    tip_jacobian,
    tip_jacobian_dot,
)

THESIS = FingerParams.thesis()
# Asymmetric COMs and inertias that are not the rod value, so no term hides behind another.
ODD = FingerParams.create(
    l1=0.07,
    l2=0.09,
    m1=0.4,
    m2=0.25,
    i1=3e-4,
    i2=1e-4,
    lc1=0.03,
    lc2=0.055,
    gravity=(1.3, -9.80665),
)
PARAMS = pytest.mark.parametrize("params", [THESIS, ODD], ids=["thesis", "odd"])

N = 64  # batch size used everywhere: one compilation per function
_ik = {
    e: jax.jit(jax.vmap(lambda p, x, e=e: inverse_kinematics(p, x, e), (None, 0)))
    for e in ("up", "down")
}
_fk = jax.jit(jax.vmap(forward_kinematics, (None, 0)))
_tip = jax.jit(jax.vmap(fingertip, (None, 0)))
_ik_jacobian = {
    e: jax.jit(
        jax.vmap(jax.jacfwd(lambda p, x, e=e: inverse_kinematics(p, x, e)[0], argnums=1), (None, 0))
    )
    for e in ("up", "down")
}
_jacobian = jax.jit(jax.vmap(tip_jacobian, (None, 0)))
_motion = {
    e: jax.jit(jax.vmap(lambda p, x, v, a, e=e: joint_motion(p, x, v, a, e), (None, 0, 0, 0)))
    for e in ("up", "down")
}


def _annulus_targets(params, rng, n=N, margin=1e-3):
    l1, l2 = float(params.l1), float(params.l2)
    r = rng.uniform(abs(l1 - l2) + margin, l1 + l2 - margin, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def _random_states(rng, n=N):
    q = np.stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(0.2, 2.9, n) * rng.choice([-1, 1], n)], axis=1
    )
    return q, rng.normal(size=(n, 2)) * 3.0, rng.normal(size=(n, 2)) * 20.0


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


# ---------------------------------------------------------------- kinematics


@PARAMS
def test_fk_of_ik_is_identity_on_both_branches(params):
    targets = _annulus_targets(params, np.random.default_rng(0))
    for elbow in ("up", "down"):
        q, ok = _ik[elbow](params, targets)
        assert bool(np.all(ok))
        err = np.linalg.norm(np.asarray(_tip(params, q)) - targets, axis=1)
        assert err.max() <= 1e-9 * float(params.l1 + params.l2), err.max()


@PARAMS
def test_elbow_up_puts_joint_2_counter_clockwise_of_the_base_tip_line(params):
    targets = _annulus_targets(params, np.random.default_rng(1))
    for elbow, sign in (("up", 1.0), ("down", -1.0)):
        q, _ = _ik[elbow](params, targets)
        pts = _fk(params, q)
        side = _cross(np.asarray(pts.tip), np.asarray(pts.joint2))
        assert np.all(sign * side > 0), elbow
        assert np.all(sign * np.asarray(q)[:, 1] < 0), elbow  # up: q2 ≤ 0
    # the thesis picture: target on +x beside the base, joint 2 above the base→tip line
    q, _ = _ik["up"](THESIS, np.array([[0.08, 0.03]]))
    j2 = np.asarray(_fk(THESIS, q).joint2)[0]
    assert j2[1] > 0.03 / 0.08 * j2[0]


def test_workspace_boundary_is_reachable_and_exact():
    l1, l2 = float(THESIS.l1), float(THESIS.l2)
    phi = np.linspace(-3, 3, N)
    for r in (l1 + l2, l1 - l2):
        targets = r * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        for elbow in ("up", "down"):
            q, ok = _ik[elbow](THESIS, targets)
            assert bool(np.all(ok))
            err = np.linalg.norm(np.asarray(_tip(THESIS, q)) - targets, axis=1)
            assert err.max() <= 1e-9
            jac = _ik_jacobian[elbow](THESIS, targets)
            assert np.all(np.isfinite(np.asarray(jac)))


def test_unreachable_targets_are_flagged_finite_and_clipped_to_the_nearest_reach():
    l1, l2 = float(THESIS.l1), float(THESIS.l2)
    rng = np.random.default_rng(2)
    phi = rng.uniform(-np.pi, np.pi, N)
    r = np.concatenate(
        [
            rng.uniform(l1 + l2 + 1e-6, 1.0, N // 2 - 1),
            rng.uniform(1e-4, l1 - l2 - 1e-6, N // 2),
            [0.0],
        ]
    )
    targets = r[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    nearest_r = np.where(r > l1, l1 + l2, l1 - l2)
    for elbow in ("up", "down"):
        q, ok = _ik[elbow](THESIS, targets)
        assert not bool(np.any(ok))
        assert np.all(np.isfinite(np.asarray(q)))
        tip = np.asarray(_tip(THESIS, q))
        np.testing.assert_allclose(np.linalg.norm(tip, axis=1), nearest_r, rtol=1e-12)
        far = r > 0
        # the clipped tip points along the target direction
        np.testing.assert_allclose(_cross(tip[far], targets[far]), 0.0, atol=1e-12)
        assert np.all(np.einsum("ij,ij->i", tip[far], targets[far]) > 0)

        def total(x, elbow=elbow):
            return jnp.sum(jnp.sin(inverse_kinematics(THESIS, x, elbow)[0]))

        grads = jax.jit(jax.vmap(jax.grad(total)))(targets)  # reverse mode
        assert np.all(np.isfinite(np.asarray(grads)))
        assert np.all(np.isfinite(np.asarray(_ik_jacobian[elbow](THESIS, targets))))  # forward


def test_ik_rejects_an_unknown_branch():
    with pytest.raises(ValueError, match="elbow"):
        inverse_kinematics(THESIS, jnp.array([0.1, 0.0]), "left")


@PARAMS
def test_jacobian_matches_autodiff_of_fk(params):
    q, _, _ = _random_states(np.random.default_rng(3))
    J = _jacobian(params, q)
    J_ad = jax.jit(jax.vmap(jax.jacfwd(fingertip, argnums=1), (None, 0)))(params, q)
    np.testing.assert_allclose(np.asarray(J), np.asarray(J_ad), rtol=1e-13, atol=1e-15)


@PARAMS
def test_jacobian_dot_matches_finite_differences(params):
    q, qd, _ = _random_states(np.random.default_rng(4))
    jdot = np.asarray(jax.jit(jax.vmap(tip_jacobian_dot, (None, 0, 0)))(params, q, qd))

    def fd(h):
        plus, minus = _jacobian(params, q + h * qd), _jacobian(params, q - h * qd)
        return (np.asarray(plus) - np.asarray(minus)) / (2 * h)

    e1, e2 = np.abs(fd(1e-4) - jdot).max(), np.abs(fd(5e-5) - jdot).max()
    assert e1 <= 1e-6 * np.abs(jdot).max()
    assert 3.5 < e1 / e2 < 4.5  # O(h²)


@PARAMS
def test_joint_motion_matches_finite_differences_of_ik_along_a_smooth_tip_path(params):
    l1, l2 = float(params.l1), float(params.l2)
    centre = np.array([0.6 * (l1 + l2), 0.25 * (l1 + l2)])
    amp = 0.15 * min(l1, l2)

    def path(t):  # a smooth tip path inside the workspace, with its exact derivatives
        w = 2.0 * np.pi
        p = centre + amp * np.stack([np.cos(w * t), np.sin(2 * w * t)], axis=-1)
        v = amp * np.stack([-w * np.sin(w * t), 2 * w * np.cos(2 * w * t)], axis=-1)
        a = amp * np.stack([-(w**2) * np.cos(w * t), -4 * w**2 * np.sin(2 * w * t)], axis=-1)
        return p, v, a

    t = np.linspace(0.0, 1.0, N)
    p, v, a = path(t)
    for elbow in ("up", "down"):
        m = _motion[elbow](params, p, v, a)
        assert bool(np.all(m.reachable)) and not bool(np.any(m.singular))

        def errors(h, elbow=elbow, m=m):
            qp, _ = _ik[elbow](params, path(t + h)[0])
            q0, _ = _ik[elbow](params, p)
            qm, _ = _ik[elbow](params, path(t - h)[0])
            qp, q0, qm = (np.unwrap(np.asarray(x), axis=0) for x in (qp, q0, qm))
            qd_fd = (qp - qm) / (2 * h)
            qdd_fd = (qp - 2 * q0 + qm) / h**2
            return (
                np.abs(qd_fd - np.asarray(m.qd)).max() / np.abs(m.qd).max(),
                np.abs(qdd_fd - np.asarray(m.qdd)).max() / np.abs(m.qdd).max(),
            )

        e1, e2 = np.array(errors(1e-3)), np.array(errors(5e-4))
        assert np.all(e1 < 1e-4), e1
        assert np.all((e1 / e2 > 3.5) & (e1 / e2 < 4.5)), e1 / e2


def test_singular_configurations_are_flagged_not_nan():
    q = np.stack([np.full(5, 0.3), [0.0, 1e-9, np.pi, -np.pi + 1e-10, 0.5]], axis=1)
    rates = jax.jit(jax.vmap(joint_rates, (None, 0, None, None)))
    qd, qdd, singular = rates(THESIS, q, jnp.array([0.1, -0.2]), jnp.array([1.0, 2.0]))
    np.testing.assert_array_equal(np.asarray(singular), [True, True, True, True, False])
    assert np.all(np.isfinite(np.asarray(qd))) and np.all(np.isfinite(np.asarray(qdd)))


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, 0, 0, 0))
def _com_kinematics_by_autodiff(params, q, qd, qdd):
    """x(q) = (COM1, COM2, θ1, θ2); ẋ = x'(q) q̇;  ẍ = x'(q) q̈ + x''(q)[q̇, q̇]."""

    def coms(q):
        pts = forward_kinematics(params, q)
        return jnp.concatenate([pts.com1, pts.com2, jnp.array([q[0], q[0] + q[1]])])

    x, xd = jax.jvp(coms, (q,), (qd,))
    _, xdd_v = jax.jvp(lambda q: jax.jvp(coms, (q,), (qd,))[1], (q,), (qd,))
    return x, xd, xdd_v + jax.jvp(coms, (q,), (qdd,))[1]


@PARAMS
def test_link_kinematics_match_autodiff_of_the_com_positions(params):
    q, qd, qdd = _random_states(np.random.default_rng(5))
    x, xd, xdd = (np.asarray(y) for y in _com_kinematics_by_autodiff(params, q, qd, qdd))
    k = jax.jit(jax.vmap(link_kinematics, (None, 0, 0, 0)))(params, q, qd, qdd)
    got_x = np.concatenate([k.com1, k.com2], axis=1)
    got_v = np.concatenate([k.vel1, k.vel2, np.stack([k.omega1, k.omega2], 1)], axis=1)
    got_a = np.concatenate([k.acc1, k.acc2, np.stack([k.alpha1, k.alpha2], 1)], axis=1)
    np.testing.assert_allclose(got_x, x[:, :4], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got_v, xd, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(got_a, xdd, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- dynamics


def _kinetic(params, q, qd):
    """Kinetic energy written from the COM positions and link angles alone (autodiff)."""

    def positions(q):
        pts = forward_kinematics(params, q)
        return pts.com1, pts.com2, q[0], q[0] + q[1]

    _, (v1, v2, w1, w2) = jax.jvp(positions, (q,), (qd,))
    return 0.5 * (params.m1 * v1 @ v1 + params.m2 * v2 @ v2 + params.i1 * w1**2 + params.i2 * w2**2)


def _potential(params, q):
    pts = forward_kinematics(params, q)
    return -(params.m1 * params.gravity @ pts.com1 + params.m2 * params.gravity @ pts.com2)


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, 0, 0))
def _euler_lagrange(params, q, qd):
    """M = ∂²K/∂q̇²;  d/dt ∂K/∂q̇ − ∂K/∂q = M q̈ + [(∂²K/∂q̇∂q) q̇ − ∂K/∂q];  g = ∂V/∂q."""
    M = jax.hessian(_kinetic, argnums=2)(params, q, qd)
    mixed = jax.jacfwd(jax.grad(_kinetic, argnums=2), argnums=1)(params, q, qd)
    cq = mixed @ qd - jax.grad(_kinetic, argnums=1)(params, q, qd)
    return M, cq, jax.grad(_potential, argnums=1)(params, q)


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, 0, 0))
def _lagrangian_terms(params, q, qd):
    return mass_matrix(params, q), coriolis(params, q, qd), gravity_torque(params, q)


@PARAMS
def test_lagrangian_terms_match_euler_lagrange_by_autodiff(params):
    q, qd, _ = _random_states(np.random.default_rng(6))
    for got, want in zip(_lagrangian_terms(params, q, qd), _euler_lagrange(params, q, qd)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-11, atol=1e-14)


@PARAMS
def test_coriolis_matrix_is_consistent_and_mdot_minus_2c_is_skew(params):
    q, qd, _ = _random_states(np.random.default_rng(7))

    def check(q, qd):
        C = coriolis_matrix(params, q, qd)
        m_dot = jax.jvp(lambda q: mass_matrix(params, q), (q,), (qd,))[1]
        return C @ qd - coriolis(params, q, qd), m_dot - 2 * C

    resid, n = jax.jit(jax.vmap(check))(q, qd)
    np.testing.assert_allclose(np.asarray(resid), 0.0, atol=1e-14)
    n = np.asarray(n)
    np.testing.assert_allclose(n + np.swapaxes(n, 1, 2), 0.0, atol=1e-14)


@jax.jit
@functools.partial(jax.vmap, in_axes=(None, 0, 0, 0))
def _point_kinematics(params, q, qd, qdd):
    """COM1, COM2, joint 2, tip positions (4, 2) and COM accelerations (2, 2), by autodiff."""

    def points(q):
        pts = forward_kinematics(params, q)
        return jnp.stack([pts.com1, pts.com2, pts.joint2, pts.tip])

    second = jax.jvp(lambda q: jax.jvp(points, (q,), (qd,))[1], (q,), (qd,))[1]
    acc = second + jax.jvp(points, (q,), (qdd,))[1]
    return points(q), acc[:2]


def _newton_euler_torques(params, q, qd, qdd, f23):
    """Solve docs/model.md's link-1 and link-2 Newton–Euler equations for T1, T2, F14, F12.

    Unknowns x = (F14x, F14y, F12x, F12y, T1, T2); F_ij is the force on i from j,
    R_ij the vector from body i's COM to its joint/contact with j, r × f = rx fy − ry fx.

        link 1:  F14 + F12 = m1 a1 − m1 g          T1 − T2 + R14×F14 + R12×F12 = I1 α1
        link 2: −F12 + F23 = m2 a2 − m2 g          T2 − R21×F12 + R23×F23      = I2 α2

    Batched over the leading axis of q, qd, qdd, f23 (n, 2); one numpy solve per state.
    Kinematics come from autodiff of the point positions, not from the module's formulas.
    """
    m1, m2, i1, i2 = (float(getattr(params, k)) for k in ("m1", "m2", "i1", "i2"))
    g = np.asarray(params.gravity)
    pts, accs = (np.asarray(x) for x in _point_kinematics(params, q, qd, qdd))

    def cross_row(r):  # coefficients of (Fx, Fy) in r × F
        return [-r[1], r[0]]

    out = []
    for (c1, c2, j2, tip), (a1, a2), qdd_k, f in zip(pts, accs, qdd, f23):
        r14, r12, r21, r23 = -c1, j2 - c1, j2 - c2, tip - c2
        A = np.array(
            [
                [1, 0, 1, 0, 0, 0],
                [0, 1, 0, 1, 0, 0],
                [*cross_row(r14), *cross_row(r12), 1, -1],
                [0, 0, -1, 0, 0, 0],
                [0, 0, 0, -1, 0, 0],
                [0, 0, *[-x for x in cross_row(r21)], 0, 1],
            ],
            dtype=float,
        )
        b = np.array(
            [
                *(m1 * a1 - m1 * g),
                i1 * qdd_k[0],
                *(m2 * a2 - m2 * g - f),
                i2 * (qdd_k[0] + qdd_k[1]) - _cross(r23, f),
            ]
        )
        out.append(np.linalg.solve(A, b))
    x = np.array(out)
    return x[:, 4:], x[:, :2], x[:, 2:4]


_inverse_dynamics = jax.jit(jax.vmap(inverse_dynamics, (None, 0, 0, 0, 0)))


@PARAMS
def test_inverse_dynamics_matches_newton_euler_of_model_md(params):
    rng = np.random.default_rng(8)
    q, qd, qdd = _random_states(rng)
    f23 = rng.normal(size=(N, 2)) * 5.0
    tau = np.asarray(_inverse_dynamics(params, q, qd, qdd, f23))
    t_ne, _, _ = _newton_euler_torques(params, q, qd, qdd, f23)
    np.testing.assert_allclose(tau, t_ne, rtol=0, atol=1e-10 * np.abs(tau).max())


def test_static_finger_holds_gravity_and_contact_force():
    """At rest the base carries the finger's weight less the contact push."""
    rng = np.random.default_rng(9)
    q, _, _ = _random_states(rng)
    zero = np.zeros_like(q)
    f23 = np.tile([0.3, 2.0], (N, 1))  # the object pushes up on the tip
    tau = np.asarray(_inverse_dynamics(THESIS, q, zero, zero, f23))
    t_ne, f14, _ = _newton_euler_torques(THESIS, q, zero, zero, f23)
    np.testing.assert_allclose(tau, t_ne, atol=1e-12)
    weight = float(THESIS.m1 + THESIS.m2) * np.asarray(THESIS.gravity)
    np.testing.assert_allclose(f14 + f23 + weight, 0.0, atol=1e-12)


# ---------------------------------------------------------------- parameters


def test_thesis_parameters_match_tables():
    assert float(THESIS.i1) == pytest.approx(2.667e-4, rel=2e-4)
    assert float(THESIS.i2) == pytest.approx(6.25e-5, rel=1e-12)
    np.testing.assert_allclose(np.asarray(THESIS.gravity), [0.0, -9.80665])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"l1": 0.0}, r"l1 must be > 0"),
        ({"l2": -0.05}, r"l2 must be > 0"),
        ({"m1": 0.0}, r"m1 must be > 0"),
        ({"m2": float("nan")}, r"m2 must be a finite number"),
        ({"i1": -1e-5}, r"i1 must be ≥ 0"),
        ({"i2": float("inf")}, r"i2 must be a finite number"),
        ({"lc1": 0.09}, r"lc1 must lie in \[0, l1\]"),
        ({"lc2": -0.01}, r"lc2 must lie in \[0, l2\]"),
        ({"l1": "long"}, r"l1 must be a finite number"),
        ({"gravity": (0.0, -9.8, 0.0)}, r"gravity must be a finite \(2,\) vector"),
        ({"gravity": (0.0, float("nan"))}, r"gravity"),
    ],
)
def test_finger_params_validation(kwargs, match):
    args = {"l1": 0.08, "l2": 0.05, "m1": 0.5, "m2": 0.3} | kwargs
    with pytest.raises(ValueError, match=match):
        FingerParams.create(**args)


def test_params_are_a_pytree_that_vmaps_and_differentiates():
    lengths = jnp.linspace(0.06, 0.1, 5)
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (5, *x.shape)), THESIS)
    batch = dataclasses.replace(batch, l1=lengths)
    q = jnp.array([0.4, -1.0])
    tips = jax.jit(jax.vmap(fingertip, (0, None)))(batch, q)
    np.testing.assert_allclose(
        np.asarray(tips[:, 0]), np.asarray(lengths * np.cos(0.4) + 0.05 * np.cos(-0.6))
    )
    d = jax.jit(jax.grad(lambda p: inverse_dynamics(p, q, q, q, q)[0]))(THESIS)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(d))
