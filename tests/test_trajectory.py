"""SVAJ polynomials against closed forms, numpy polynomials and finite differences."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.trajectory import (
    SVAJ,
    boundary_matrix,
    grid_size,
    padded_steps,
    sample_svaj,
    svaj_coefficients,
    time_grid,
    validate_svaj,
    whole_steps,
)

N_SEG = 4  # one shape for all random paths: one compilation per function


@functools.partial(jax.jit, static_argnames="order")
def _coeffs(wp, T, v, a, j, order):
    return svaj_coefficients(wp, T, v, a, j if order == 7 else None, order=order)


_sample = jax.jit(sample_svaj)


def _random_path(rng, order):
    """Random boundary conditions, durations log-uniform in [1e-3, 10]."""
    T = 10.0 ** rng.uniform(-3, 1, N_SEG)
    wp = rng.normal(size=N_SEG + 1)
    v, a, j = (rng.normal(size=N_SEG + 1) for _ in range(3))
    return wp, T, v, a, j


def _np_derivs(coeffs_k, T_k, u, n):
    """s, v, a, (j) of one segment at u, with numpy's own polynomial class."""
    poly = np.polynomial.Polynomial(np.asarray(coeffs_k))
    return [poly.deriv(d)(u) / T_k**d if d else poly(u) for d in range(n)]


@pytest.mark.parametrize("order", [5, 7])
def test_boundary_conditions_hold_at_every_waypoint(order):
    rng = np.random.default_rng(order)
    n_bc = (order + 1) // 2
    for _ in range(20):
        wp, T, v, a, j = _random_path(rng, order)
        c = np.asarray(_coeffs(wp, T, v, a, j, order))
        want = np.stack([wp, v, a, j][:n_bc])  # (n_bc, S+1)
        for k in range(N_SEG):
            got0 = _np_derivs(c[k], T[k], 0.0, n_bc)
            got1 = _np_derivs(c[k], T[k], 1.0, n_bc)
            for d in range(n_bc):
                for got, w in ((got0[d], want[d, k]), (got1[d], want[d, k + 1])):
                    # relative to the scale the BC enters b with (T^d · value)
                    assert abs(got - w) * T[k] ** d <= 1e-10 * (1 + abs(w) * T[k] ** d)
        # sample_svaj at the waypoint times: right-continuous start values, and the end
        times = np.concatenate([[0.0], np.cumsum(T)])
        smp = _sample(c, T, times)
        scale = [1.0, 1.0 / T.min(), 1.0 / T.min() ** 2, 1.0 / T.min() ** 3]
        for d, field in enumerate(["s", "v", "a", "j"][:n_bc]):
            np.testing.assert_allclose(
                np.asarray(getattr(smp, field)), want[d], rtol=1e-9, atol=1e-10 * scale[d]
            )


def test_rest_to_rest_quintic_is_the_345_closed_form():
    wp = np.array([0.05, 0.08, 0.05, 0.08])
    T = np.array([0.5, 0.7, 0.3])
    path = SVAJ.from_waypoints(wp, T)
    starts = np.concatenate([[0.0], np.cumsum(T)[:-1]])
    for k in range(3):
        u = np.linspace(0.0, 1.0, 41)[:-1]
        s = np.asarray(path(starts[k] + u * T[k]).s)
        closed = wp[k] + (wp[k + 1] - wp[k]) * (10 * u**3 - 15 * u**4 + 6 * u**5)
        np.testing.assert_allclose(s, closed, rtol=0, atol=1e-14)
    # coefficients are exactly (s0, 0, 0, 10Δ, -15Δ, 6Δ)
    d = wp[1] - wp[0]
    np.testing.assert_allclose(
        np.asarray(path.coeffs[0]), [wp[0], 0, 0, 10 * d, -15 * d, 6 * d], atol=1e-14
    )


def test_boundary_matrix_is_eq_2_19_at_x_i_0_x_f_1():
    x_i, x_f = 0.0, 1.0
    a = np.array(  # Eq 2.19 verbatim
        [
            [1, x_i, x_i**2, x_i**3, x_i**4, x_i**5],
            [0, 1, 2 * x_i, 3 * x_i**2, 4 * x_i**3, 5 * x_i**4],
            [0, 0, 2, 6 * x_i, 12 * x_i**2, 20 * x_i**3],
            [1, x_f, x_f**2, x_f**3, x_f**4, x_f**5],
            [0, 1, 2 * x_f, 3 * x_f**2, 4 * x_f**3, 5 * x_f**4],
            [0, 0, 2, 6 * x_f, 12 * x_f**2, 20 * x_f**3],
        ]
    )
    np.testing.assert_array_equal(boundary_matrix(5), a)


def test_raw_time_eq_2_22_gives_the_same_polynomial():
    """The thesis solves c = A⁻¹b in raw time x ∈ [0, T]; ours is the same curve."""
    rng = np.random.default_rng(3)
    wp, T, v, a, _ = _random_path(rng, 5)
    T = np.clip(T, 0.2, 2.0)
    c = np.asarray(_coeffs(wp, T, v, a, v, 5))
    for k in range(N_SEG):
        x = np.array([0.0, T[k]])
        rows = []
        for xx in x:
            rows += [
                [xx**i for i in range(6)],
                [i * xx ** (i - 1) if i else 0.0 for i in range(6)],
                [i * (i - 1) * xx ** (i - 2) if i > 1 else 0.0 for i in range(6)],
            ]
        b = np.array([wp[k], v[k], a[k], wp[k + 1], v[k + 1], a[k + 1]])
        c_raw = np.linalg.solve(np.array(rows), b)
        u = np.linspace(0, 1, 7)
        np.testing.assert_allclose(
            np.polynomial.Polynomial(c[k])(u),
            np.polynomial.Polynomial(c_raw)(u * T[k]),
            rtol=1e-9,
            atol=1e-12,
        )


@pytest.mark.parametrize("order", [5, 7])
def test_derivatives_match_finite_differences_to_second_order(order):
    rng = np.random.default_rng(10 + order)
    wp, T, v, a, j = _random_path(rng, order)
    T = rng.uniform(0.5, 2.0, N_SEG)
    c = _coeffs(wp, T, v, a, j, order)
    starts = np.concatenate([[0.0], np.cumsum(T)[:-1]])
    # interior points of every segment, away from the waypoints (jerk jumps there)
    t = (starts[:, None] + T[:, None] * np.linspace(0.1, 0.9, 9)[None]).ravel()

    def fd_errors(h):
        mid = _sample(c, T, t)
        plus, minus = _sample(c, T, t + h), _sample(c, T, t - h)
        errs = []
        for deriv, base in (("v", "s"), ("a", "v"), ("j", "a")):
            fd = (np.asarray(getattr(plus, base)) - np.asarray(getattr(minus, base))) / (2 * h)
            exact = np.asarray(getattr(mid, deriv))
            errs.append(np.max(np.abs(fd - exact)) / np.max(np.abs(exact)))
        second = (np.asarray(plus.s) - 2 * np.asarray(mid.s) + np.asarray(minus.s)) / h**2
        errs.append(np.max(np.abs(second - np.asarray(mid.a))) / np.max(np.abs(mid.a)))
        return np.array(errs)

    e1, e2 = fd_errors(1e-3), fd_errors(5e-4)
    assert np.all(e1 < 1e-4), e1  # relative to the largest value of each derivative
    ratio = e1 / e2
    assert np.all((ratio > 3.5) & (ratio < 4.5)), ratio  # O(h²)


def test_grad_wrt_durations_and_waypoints_matches_finite_differences():
    rng = np.random.default_rng(7)
    wp, _, v, a, _ = _random_path(rng, 5)
    T = rng.uniform(0.5, 1.5, N_SEG)
    t = np.array([0.3, 1.1, 1.9, 2.6])  # fixed times, inside the path
    w = rng.normal(size=t.shape)

    def f(wp, T):
        smp = sample_svaj(svaj_coefficients(wp, T, v, a), T, t)
        return jnp.sum(w * smp.s) + 0.1 * jnp.sum(w * smp.v)

    g_wp, g_T = jax.jit(jax.grad(f, argnums=(0, 1)))(wp, T)
    f_jit = jax.jit(f)
    eps = 1e-6
    for x, g, which in ((wp, g_wp, 0), (T, g_T, 1)):
        for i in range(x.shape[0]):
            dx = np.zeros_like(x)
            dx[i] = eps
            args_p = [wp, T]
            args_m = [wp, T]
            args_p[which] = x + dx
            args_m[which] = x - dx
            fd = (f_jit(*args_p) - f_jit(*args_m)) / (2 * eps)
            assert abs(float(g[i]) - float(fd)) <= 1e-6 * (1 + abs(float(fd))), (which, i)
    assert np.any(np.abs(np.asarray(g_T)) > 1e-3)  # the test is not vacuous


def test_vmap_over_durations_equals_loop():
    rng = np.random.default_rng(11)
    wp, _, v, a, _ = _random_path(rng, 5)
    batch_T = rng.uniform(0.2, 1.0, (6, N_SEG))
    n = grid_size(float(batch_T.sum(axis=1).max()), 0.01)

    def one(T):
        grid = time_grid(jnp.sum(T), 0.01, n_steps=n)
        smp = sample_svaj(svaj_coefficients(wp, T, v, a), T, grid.times)
        return smp, grid.valid

    batched, valid = jax.jit(jax.vmap(one))(batch_T)
    one_jit = jax.jit(one)
    for b in range(batch_T.shape[0]):
        single, valid_b = one_jit(batch_T[b])
        np.testing.assert_array_equal(np.asarray(valid[b]), np.asarray(valid_b))
        for field in ("s", "v", "a", "j"):
            np.testing.assert_allclose(
                np.asarray(getattr(batched, field)[b]),
                np.asarray(getattr(single, field)),
                rtol=1e-12,
                atol=1e-12,
            )
        # the padded tail is clamped to the end: the final waypoint and its velocity
        tail = ~np.asarray(valid_b)
        np.testing.assert_allclose(np.asarray(single.s)[tail], wp[-1], atol=1e-14)
        np.testing.assert_allclose(np.asarray(single.v)[tail], v[-1], rtol=1e-9)
    assert (~np.asarray(valid)).sum(axis=1).min() == 0  # the longest fills the grid
    assert (~np.asarray(valid)).sum(axis=1).max() > 10  # the others are padded


def test_outside_the_path_it_rests_at_the_end_points():
    path = SVAJ.from_waypoints([1.0, 2.0, -1.0], [0.5, 0.25], velocities=[0.5, 1.0, 3.0])
    before, after = path(jnp.array([-1.0, -1e-9])), path(jnp.array([0.75 + 1e-9, 5.0]))
    np.testing.assert_allclose(np.asarray(before.s), 1.0)
    np.testing.assert_allclose(np.asarray(after.s), -1.0)
    for smp in (before, after):
        for field in ("v", "a", "j"):
            np.testing.assert_array_equal(np.asarray(getattr(smp, field)), 0.0)
    # the end itself belongs to the path: its boundary velocity, not rest
    np.testing.assert_allclose(float(path(0.75).v), 3.0, rtol=1e-12)
    assert float(path.total_duration) == pytest.approx(0.75)
    assert path.order == 5


def test_time_grid_shapes_and_mask():
    grid = time_grid(1.0, 0.1)
    assert grid.times.shape == (11,) and bool(grid.valid.all())
    np.testing.assert_allclose(np.asarray(grid.times), np.arange(11) * 0.1, atol=1e-15)
    padded = time_grid(0.5, 0.1, n_steps=11)
    assert int(padded.valid.sum()) == 6
    np.testing.assert_allclose(np.asarray(padded.times)[6:], 0.5)
    assert grid_size(1.505, 0.01) == 151
    with pytest.raises(ValueError, match="n_steps"):
        jax.jit(lambda T: time_grid(T, 0.1).times)(1.0)
    with pytest.raises(ValueError, match="dt"):
        time_grid(1.0, 0.0)


@pytest.mark.parametrize("durations", [(0.35, 0.35), (0.29, 0.41), (0.7005, 0.8045), (0.1, 0.6)])
def test_one_grid_rule_for_every_consumer(durations):
    """One rule counts steps: floor(T/dt + 1e-9). The planner's grid, the traced padded
    grid's valid mask, the design studies' padded grid and the closed loop's periods,
    goal test and scored rows all follow it, for sums of durations that are (0.7 =
    0.35 + 0.35, 0.29 + 0.41 = 0.7000000000000001) and are not (1.505) whole steps."""
    import dataclasses

    from ihm_jax.design import design_steps
    from ihm_jax.planner import plan
    from ihm_jax.presets import preset
    from ihm_jax.sim.control import ClosedLoopOptions, loop_counts, loop_periods

    prim0, opts = preset("rolling")
    prim = dataclasses.replace(prim0, durations=jnp.asarray(durations))
    total, dt = float(np.sum(durations)), opts.dt
    n = math.floor(total / dt + 1e-9) + 1  # the rule, written out
    assert grid_size(total, dt) == n == int(whole_steps(total, dt)) + 1
    p = plan(prim, opts)
    assert p.t.shape == (n,) and bool(np.all(p.valid))
    assert int(np.sum(time_grid(jnp.asarray(total), dt, n_steps=n + 7).valid)) == n
    assert design_steps(total, dt) == n + 1 == padded_steps(total, dt, pad=1)
    assert padded_steps(total, dt, multiple=32) == 32 * math.ceil(n / 32)
    cl = ClosedLoopOptions(period=dt, settle_time=0.3)
    c = loop_counts(prim.durations, cl)
    assert int(c.motion_rows) == n - 1 and int(c.periods) == loop_periods(prim.durations, cl)
    assert int(c.periods) == math.floor((total + 0.3) / dt + 1e-9)
    # The goal test starts with the first period that ends at or after the motion's end.
    g = int(c.goal_from)
    assert g * dt >= total - 1e-9 > (g - 1) * dt
    # A batch counts each world as it would alone.
    batch = np.stack([np.asarray(durations), np.asarray(prim0.durations)])
    cb = loop_counts(batch, cl)
    assert int(cb.periods[0]) == int(c.periods) and int(cb.goal_from[0]) == g
    assert loop_periods(batch, cl) == max(int(x) for x in cb.periods)


def test_grid_rule_inputs_are_checked():
    with pytest.raises(ValueError, match="dt"):
        whole_steps(1.0, 0.0)
    with pytest.raises(ValueError, match="total_duration"):
        whole_steps(np.array([1.0, np.nan]), 0.01)
    with pytest.raises(ValueError, match="multiple"):
        padded_steps(1.0, 0.01, multiple=0)
    np.testing.assert_array_equal(whole_steps(np.array([0.7, 1.505, 0.0]), 0.01), [70, 150, 0])


def test_septic_jerk_boundary_conditions_through_the_constructor():
    path = SVAJ.from_waypoints([0.0, np.pi / 4, 0.0], [0.8, 0.8], jerks=[1.0, -2.0, 0.5], order=7)
    assert path.order == 7
    j = np.asarray(path(jnp.array([0.0, 0.8, 1.6])).j)
    np.testing.assert_allclose(j, [1.0, -2.0, 0.5], rtol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"durations": [0.5, 0.0]}, r"durations\[1\] = 0.0"),
        ({"durations": [-0.5, 1.0]}, r"durations\[0\] = -0.5"),
        ({"durations": [0.5, np.nan]}, r"durations\[1\]"),
        ({"durations": [0.5, np.inf]}, "finite"),
        ({"durations": []}, "S ≥ 1"),
        ({"durations": [[0.5, 0.5]]}, "shape"),
        ({"waypoints": [0.0, 1.0]}, r"waypoints must have shape \(3,\)"),
        ({"waypoints": [0.0, np.inf, 1.0]}, r"waypoints\[1\]"),
        ({"velocities": [0.0, 1.0]}, "velocities must have shape"),
        ({"accelerations": [0.0, np.nan, 0.0]}, r"accelerations\[1\]"),
        ({"jerks": [0.0, 0.0, 0.0]}, "order=7"),
        ({"order": 6}, "order must be 5 or 7"),
    ],
)
def test_bad_inputs_raise_clear_errors(kwargs, match):
    args = {"waypoints": [0.0, 1.0, 0.0], "durations": [0.5, 0.5]} | kwargs
    with pytest.raises(ValueError, match=match):
        validate_svaj(**args)
    with pytest.raises(ValueError, match=match):
        SVAJ.from_waypoints(**args)


def test_path_is_a_pytree():
    path = SVAJ.from_waypoints([0.0, 1.0], [2.0])
    leaves, treedef = jax.tree_util.tree_flatten(path)
    assert len(leaves) == 2
    again = jax.tree_util.tree_unflatten(treedef, leaves)
    s = jax.jit(lambda p, t: p(t).s)(again, 1.0)
    assert float(s) == pytest.approx(0.5)
