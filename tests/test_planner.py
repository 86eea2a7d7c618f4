"""Plans of the thesis primitives against independent references."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.dynamics import inverse_dynamics
from ihm_jax.planner import PlanOptions, StepStatus, plan, plan_batch
from ihm_jax.presets import preset, preset_config
from ihm_jax.trajectory import grid_size

from .lp_reference import highs

CASES = [("sliding", "thesis"), ("sliding", "edges"), ("rolling", "thesis"), ("tipping", "thesis")]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def planned(request):
    name, ground = request.param
    prim, opts = preset(name)
    opts = dataclasses.replace(opts, ground_model=ground)
    return prim, opts, plan(prim, opts)


def test_every_step_solved_with_tiny_newton_euler_residual(planned):
    _, _, p = planned
    assert (np.asarray(p.status) == StepStatus.OK).all(), np.bincount(np.asarray(p.status))
    assert float(jnp.max(p.ne_residual)) <= 1e-9


def test_the_plan_carries_its_path_samples(planned):
    """``Plan.path``: the 3-4-5 rest-to-rest SVAJ of each segment, written out in closed
    form here, s₀ + Δs (10u³ − 15u⁴ + 6u⁵) and its rates; the object follows it (x, or
    the tilt for tipping, with its velocity and acceleration)."""
    prim, opts, p = planned
    t, path = np.asarray(p.t), np.asarray(p.path)
    wp, T = np.asarray(prim.waypoints), np.asarray(prim.durations)
    ends = np.concatenate([[0.0], np.cumsum(T)])
    k = np.clip(np.searchsorted(ends, t, side="right") - 1, 0, T.size - 1)
    u = (t - ends[k]) / T[k]
    ds = wp[k + 1] - wp[k]
    s = wp[k] + ds * u**3 * (10 - 15 * u + 6 * u**2)
    v = ds / T[k] * 30 * u**2 * (1 - u) ** 2
    a = ds / T[k] ** 2 * 60 * u * (1 - 3 * u + 2 * u**2)
    j = ds / T[k] ** 3 * 60 * (1 - 6 * u + 6 * u**2)
    scale = np.abs(np.diff(wp)).max()
    for col, ref in enumerate((s, v, a, j)):  # the d-th rate scales as Δs / T^d
        np.testing.assert_allclose(path[:, col], ref, atol=1e-9 * scale / T.min() ** col)
    i = 2 if opts.kind == "tipping" else 0
    np.testing.assert_allclose(np.asarray(p.object_pose)[:, i], path[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(p.object_vel)[:, i], path[:, 1], atol=1e-12)
    np.testing.assert_allclose(np.asarray(p.object_acc)[:, i], path[:, 2], atol=1e-9)


def test_the_model_holds_the_path_once_and_batches_as_a_pytree():
    """``make_model``: the options are static (not leaves), the coefficients a leaf; a
    batch of models is a vmap, each element the model of its primitive; the model's
    path at the plan's times is the plan's path."""
    from ihm_jax.planner import PlanModel, make_model

    prim, opts = preset("rolling")
    m = make_model(prim, opts)
    p = plan(prim, opts)
    # The static part: the options, with the grid's length by the one grid rule.
    assert isinstance(m, PlanModel) and m.options == dataclasses.replace(opts, n_steps=101)
    assert m.n_steps == p.t.shape[0] == grid_size(float(jnp.sum(prim.durations)), opts.dt)
    assert len(jax.tree.leaves(m)) == len(jax.tree.leaves(prim)) + 1
    # The plan carries its model: plan(p.model) plans it again, bit for bit as plan(m).
    assert p.model.options == m.options
    np.testing.assert_array_equal(np.asarray(p.model.coefficients), np.asarray(m.coefficients))
    again, pm = plan(p.model), plan(m)
    assert all(
        np.array_equal(a, b, equal_nan=True)
        for a, b in zip(again.steps().values(), pm.steps().values())
    )
    got = m.path(p.t)
    np.testing.assert_allclose(
        np.stack([got.s, got.v, got.a, got.j], axis=-1), np.asarray(p.path), rtol=1e-13, atol=1e-13
    )
    slow = dataclasses.replace(prim, durations=prim.durations * 1.5)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), prim, slow)
    ms = jax.jit(jax.vmap(lambda q: make_model(q, opts)))(both)
    # Traced durations leave the grid's length to the caller.
    assert (
        ms.options == opts
        and ms.n_steps is None
        and ms.coefficients.shape == (2, *m.coefficients.shape)
    )
    one = make_model(slow, opts)
    np.testing.assert_allclose(ms.coefficients[1], one.coefficients, rtol=1e-14)
    # plan(model) plans the model as it is: the plan of plan(prim, opts), to rounding.
    np.testing.assert_allclose(np.asarray(pm.tau), np.asarray(p.tau), rtol=1e-12, atol=1e-12)
    assert np.array_equal(np.asarray(pm.status), np.asarray(p.status))
    with pytest.raises(ValueError, match="carries its options"):
        plan(m, opts)
    # make_model(config): the config's primitive and options, the same model.
    mc = make_model(preset_config("rolling"))
    assert mc.options == m.options
    for a, b in zip(jax.tree.leaves(mc), jax.tree.leaves(m)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="carries its options"):
        make_model(preset_config("rolling"), opts)


def test_torques_equal_lagrangian_inverse_dynamics(planned):
    prim, _, p = planned
    tau = jax.vmap(lambda q, qd, qdd, f: inverse_dynamics(prim.scene.finger, q, qd, qdd, f))(
        p.q, p.qd, p.qdd, p.F23
    )
    np.testing.assert_allclose(tau, p.tau, atol=1e-8)


def test_cones_and_signs_hold(planned):
    _, _opts, p = planned
    assert float(jnp.min(p.finger_margin)) >= -1e-9
    assert float(jnp.min(p.ground_margin)) >= -1e-9


def test_finite_difference_kinematics_converge_at_second_order():
    prim, opts = preset("tipping")
    errs = []
    for dt in (0.004, 0.002):
        o = dataclasses.replace(opts, dt=dt)
        a = plan(prim, o)
        f = plan(prim, dataclasses.replace(o, derivatives="finite_difference"))
        # Interior, away from the ends and from the waypoint at 0.8 s where the quintic's
        # jerk jumps (there the difference quotient is only first order).
        tt = np.asarray(a.t)
        inner = (tt > 0.05) & (tt < 1.55) & (np.abs(tt - 0.8) > 0.05)
        errs.append(float(jnp.max(jnp.abs(a.qdd[inner] - f.qdd[inner]))))
    order = np.log2(errs[0] / errs[1])
    assert 1.7 <= order <= 2.3, (errs, order)


def test_plan_batch_equals_loop():
    prim, opts = preset("sliding")
    scales = jnp.asarray([1.0, 0.8, 1.2])
    batch = jax.tree.map(lambda a: jnp.stack([a] * 3), prim)
    batch = dataclasses.replace(
        batch, scene=dataclasses.replace(batch.scene, mass=batch.scene.mass * scales)
    )
    pb = plan_batch(batch, opts, chunk=None)
    for i in range(3):
        one = jax.tree.map(lambda a, i=i: a[i], batch)
        p = plan(one, opts)
        np.testing.assert_allclose(pb.tau[i], p.tau, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(pb.status[i], p.status)
    # Chunked execution (2 + a remainder of 1) gives the same plans, to rounding.
    pc = plan_batch(batch, opts, chunk=2)
    for a, b in zip(pc.steps().values(), pb.steps().values()):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="chunk"):
        plan_batch(batch, opts, chunk=0)


def test_infeasible_steps_are_reported_not_planned():
    prim, opts = preset("sliding")
    tight = dataclasses.replace(
        prim, scene=dataclasses.replace(prim.scene, torque_limit=jnp.asarray([1e-3, 1e-3]))
    )
    p = plan(tight, opts)
    st = np.asarray(p.status)
    assert (st == StepStatus.INFEASIBLE).any()
    assert np.isfinite(np.asarray(p.tau)).all()


def test_unreachable_contact_is_a_step_status():
    prim, opts = preset("sliding")
    far = dataclasses.replace(prim, waypoints=prim.waypoints + 0.2)
    p = plan(far, opts)
    assert (np.asarray(p.status) == StepStatus.UNREACHABLE).all()
    assert np.isfinite(np.asarray(p.q)).all()


def test_bad_options_rejected():
    with pytest.raises(ValueError, match=r"PlanOptions\.kind"):
        PlanOptions(kind="pushing")


def _constrained_variants(prims):
    """Variant 0 (the preset) free; 1 and 2 with a transmission range; 3 with tight torque
    limits."""
    c_range = np.array([[-np.inf, np.inf], [0.5, 2.0], [-3.0, -0.2], [-np.inf, np.inf]])
    limits = np.full((4, 2), np.inf)
    limits[3] = 0.05
    scene = dataclasses.replace(
        prims.scene, c_range=jnp.asarray(c_range), torque_limit=jnp.asarray(limits)
    )
    return dataclasses.replace(prims, scene=scene)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_random_primitives_exact_equals_ipm_and_highs(case):
    """The preset and randomised variants of it, with transmission ranges and torque
    limits: the exact path, the IPM and HiGHS agree."""
    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _ipm_data, step_lp
    from ihm_jax.presets import randomized

    name, ground = case
    prim0, _ = preset(name)
    prims, opts = randomized(name, 3, seed=11, spread=0.3)
    prims = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), prim0, prims)
    opts = dataclasses.replace(opts, ground_model=ground)
    prims = _constrained_variants(prims)
    p = plan_batch(prims, opts)
    q = plan_batch(prims, dataclasses.replace(opts, solver="ipm"))
    sp, sq = np.asarray(p.status), np.asarray(q.status)
    ok = sp == StepStatus.OK
    infeasible = sp == StepStatus.INFEASIBLE
    # Every exact OK step is OK for the IPM; an exact INFEASIBLE step is never SOLVED by
    # it. The IPM may fail to certify a few nearly feasible ones within max_iter
    # (SOLVER_FAILED, at most 2 % of them: a known weakness, docs/benchmarks.md).
    np.testing.assert_array_equal(sq[ok], StepStatus.OK)
    assert np.all(np.isin(sq[infeasible], [StepStatus.INFEASIBLE, StepStatus.SOLVER_FAILED]))
    assert np.mean(sq[infeasible] == StepStatus.SOLVER_FAILED) <= 0.02
    np.testing.assert_array_equal(sp[~ok & ~infeasible], sq[~ok & ~infeasible])
    # The comparison must exercise both outcomes, else it proves nothing.
    assert ok.sum() > 100 and (sp == StepStatus.INFEASIBLE).sum() > 10, np.bincount(sp.ravel())
    np.testing.assert_allclose(np.asarray(q.objective)[ok], np.asarray(p.objective)[ok], atol=1e-9)
    assert float(np.max(np.asarray(p.ne_residual)[ok])) <= 1e-9
    # Joint torques are the Lagrangian's, for these random parameters too.
    for i in range(4):
        finger = jax.tree.map(lambda a, i=i: a[i], prims.scene.finger)
        lag = jax.vmap(lambda q, qd, qdd, f, fi=finger: inverse_dynamics(fi, q, qd, qdd, f))(
            p.q[i], p.qd[i], p.qdd[i], p.F23[i]
        )
        np.testing.assert_allclose(np.asarray(lag)[ok[i]], np.asarray(p.tau[i])[ok[i]], atol=1e-8)
    # Transmission range c_min ≤ T1/T2 ≤ c_max respected (in torque units) where OK.
    tau = np.asarray(p.tau)
    for i in (1, 2):
        lo, hi = np.asarray(prims.scene.c_range[i])
        T1, T2 = tau[i][ok[i]].T
        s = np.sign(T2)
        assert np.all(s != 0)
        assert np.all(s * (T1 - lo * T2) >= -1e-9) and np.all(s * (hi * T2 - T1) >= -1e-9)
    # HiGHS on every 13th step of every primitive, both actuation branches.
    for i in range(4):
        prim = jax.tree.map(lambda a, i=i: a[i], prims)
        for k in range(0, p.t.shape[1], 13):
            if sp[i, k] not in (StepStatus.OK, StepStatus.INFEASIBLE):
                continue
            motion = mech.ObjectMotion(p.object_pose[i, k], p.object_vel[i, k], p.object_acc[i, k])
            best = np.inf
            for sa in (1.0, -1.0):
                lp = step_lp(prim.scene, opts, p.q[i, k], p.qd[i, k], p.qdd[i, k], motion, sa)
                d = {k2: np.asarray(v) for k2, v in _ipm_data(lp, opts.objective).items()}
                status, obj = highs(d["c"], d["A_eq"], d["b_eq"], d["G"], d["h"], d["lb"], d["ub"])
                if status == 0:
                    best = min(best, obj)
            if sp[i, k] == StepStatus.OK:
                ref = float(p.objective[i, k])
                assert abs(best - ref) <= 1e-7 * (1 + abs(best)), (i, k, best, ref)
            else:
                assert best == np.inf, (i, k, best)


def test_line_of_solutions_spans_the_equalities():
    """x0 + t d satisfies A x = b for every t, d ≠ 0, on random steps of every kind."""
    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _geometry, step_lp
    from ihm_jax.presets import randomized

    rng = np.random.default_rng(5)
    for name, ground in CASES:
        prims, opts = randomized(name, 1, seed=2, spread=0.3)
        opts = dataclasses.replace(opts, ground_model=ground)
        prim = jax.tree.map(lambda a: a[0], prims)
        p = plan(prim, opts)
        for k in rng.choice(p.t.shape[0], 5, replace=False):
            motion = mech.ObjectMotion(p.object_pose[k], p.object_vel[k], p.object_acc[k])
            geo = _geometry(prim.scene, opts, p.q[k], p.qd[k], p.qdd[k], motion)
            x0, d, ok = mech.line_of_solutions(opts.law, prim.scene, geo)
            A = np.asarray(step_lp(prim.scene, opts, p.q[k], p.qd[k], p.qdd[k], motion, 1.0).A)
            assert bool(ok) and np.linalg.norm(d) > 0.5
            assert np.linalg.matrix_rank(A) == 9
            for t in (0.0, 1.0, -3.0):
                np.testing.assert_allclose(A @ (x0 + t * d), geo.b, atol=1e-12)


def _robust_variants(name):
    """The preset and two random variants, with friction safety factors, a normal-force
    floor and torque limits that bind (the margin objective needs one)."""
    from ihm_jax.presets import randomized

    prim0, _ = preset(name)
    prims, opts = randomized(name, 2, seed=3, spread=0.2)
    prims = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), prim0, prims)
    s_ground = 1.0 if name == "sliding" else 1.3
    scene = dataclasses.replace(
        prims.scene,
        friction_safety=jnp.asarray([[1.0, 1.0], [1.5, s_ground], [1.2, s_ground]]),
        normal_floor=jnp.asarray([0.0, 0.3, 0.1]),
        torque_limit=jnp.asarray([[0.6, 0.4], [0.5, 0.5], [0.8, 0.3]]),
    )
    return dataclasses.replace(prims, scene=scene), opts


IPM_CASES = {("sliding", "edges", "lightest"), ("tipping", "thesis", "margin")}


@pytest.mark.parametrize("objective", ["lightest", "margin"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_robust_objectives_exact_equal_ipm_and_highs(case, objective):
    """lightest and margin, with safety factors, a floor and torque limits: the exact
    line path, the IPM and HiGHS find the same optimum, and it is what it claims."""
    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _ipm_data, step_lp

    name, ground = case
    prims, opts = _robust_variants(name)
    opts = dataclasses.replace(opts, ground_model=ground, objective=objective)
    p = plan_batch(prims, opts)
    sp = np.asarray(p.status)
    ok = sp == StepStatus.OK
    assert ok.sum() > 100, np.bincount(sp.ravel())
    if (name, ground, objective) in IPM_CASES:  # the IPM path too (each compiles ~30 s)
        q = plan_batch(prims, dataclasses.replace(opts, solver="ipm"))
        np.testing.assert_array_equal(np.asarray(q.status)[ok], StepStatus.OK)
        np.testing.assert_allclose(
            np.asarray(q.objective)[ok], np.asarray(p.objective)[ok], atol=1e-8
        )
    assert float(np.max(np.asarray(p.ne_residual)[ok])) <= 1e-9
    # The claim of each objective, from the plan's own forces.
    scene = prims.scene
    mu_f = np.asarray(scene.mu_finger / scene.friction_safety[:, 0])[:, None]
    mu_g = np.asarray(scene.mu_ground / scene.friction_safety[:, 1])[:, None]
    F23, F34 = np.asarray(p.F23), np.asarray(p.F34)
    normal = np.array([0.0, 1.0])  # the thesis's world cone (opts.cone = "world")
    fn = F23 @ normal
    ft = F23[..., 0]
    margins = [mu_f * fn - np.abs(ft)]
    if name != "sliding":
        margins.append(mu_g * F34[..., 1] - np.abs(F34[..., 0]))
    smallest = np.min(margins, axis=0)
    floor = np.asarray(scene.normal_floor)[:, None]
    assert np.all((fn >= floor - 1e-9)[ok])
    assert np.all((smallest >= -1e-9)[ok])
    if objective == "lightest":
        np.testing.assert_allclose(np.asarray(p.objective)[ok], fn[ok], atol=1e-12)
    else:
        np.testing.assert_allclose(np.asarray(p.objective)[ok], smallest[ok], atol=1e-9)
    # HiGHS on every 11th step of every primitive, both actuation branches.
    cost_sign = -1.0 if objective == "margin" else 1.0
    for i in range(3):
        prim = jax.tree.map(lambda a, i=i: a[i], prims)
        for k in range(0, p.t.shape[1], 11):
            if not ok[i, k]:
                continue
            motion = mech.ObjectMotion(p.object_pose[i, k], p.object_vel[i, k], p.object_acc[i, k])
            best = np.inf
            for sa in (1.0, -1.0):
                lp = step_lp(prim.scene, opts, p.q[i, k], p.qd[i, k], p.qdd[i, k], motion, sa)
                data = _ipm_data(lp, objective, opts.law.friction_rows)
                d = {k2: np.asarray(v) for k2, v in data.items()}
                status, obj = highs(d["c"], d["A_eq"], d["b_eq"], d["G"], d["h"], d["lb"], d["ub"])
                if status == 0:
                    best = min(best, obj)
            ref = cost_sign * float(p.objective[i, k])
            assert abs(best - ref) <= 1e-7 * (1 + abs(best)), (i, k, best, ref)
    # The friction rows are the finger's cone, and the ground's where it is static.
    assert opts.law.friction_rows == ((0, 1) if name == "sliding" else (0, 1, 2, 3))


def test_safety_factor_and_floor_leave_physical_margin():
    """With μ/s in the plan and a floor N_min, the plan's physical margins (true μ) are at
    least (1 − 1/s) μ N and every normal force at least N_min; sum and lightest alike."""
    for name in ("sliding", "rolling", "tipping"):
        prim, opts = preset(name)
        s_f, s_g = 1.5, (1.0 if name == "sliding" else 1.25)
        scene = dataclasses.replace(
            prim.scene,
            friction_safety=jnp.asarray([s_f, s_g]),
            normal_floor=jnp.asarray(0.2),
        )
        for objective in ("sum", "lightest"):
            o = dataclasses.replace(opts, objective=objective)
            p = plan(dataclasses.replace(prim, scene=scene), o)
            assert (np.asarray(p.status) == StepStatus.OK).all(), (name, objective)
            fn = np.asarray(p.F23)[:, 1]
            mu = float(prim.scene.mu_finger)
            assert np.all(np.asarray(p.finger_margin) >= (1 - 1 / s_f) * mu * fn - 1e-9)
            assert np.all(fn >= 0.2 - 1e-9)
            N = np.asarray(p.F34)[:, 1]
            assert np.all(N >= 0.2 - 1e-9)
            if name != "sliding":
                mu_g = float(prim.scene.mu_ground)
                assert np.all(np.asarray(p.ground_margin) >= (1 - 1 / s_g) * mu_g * N - 1e-9)


def test_margin_without_a_binding_limit_is_unbounded_not_solved():
    prim, opts = preset("rolling")
    p = plan(prim, dataclasses.replace(opts, objective="margin"))
    st = np.asarray(p.status)
    assert (st == StepStatus.UNBOUNDED).sum() > 10
    assert np.all(np.isin(st, [StepStatus.OK, StepStatus.UNBOUNDED]))
    q = plan(prim, dataclasses.replace(opts, objective="margin", solver="ipm"))
    np.testing.assert_array_equal(
        np.asarray(q.status)[st == StepStatus.UNBOUNDED], StepStatus.UNBOUNDED
    )


def test_line_maximin_matches_highs():
    """Random rows and intervals, and degenerate ones: flat rows (g = 0), a single
    point (lo = hi), equal slopes, a nearly flat row; NaN data give NaN."""
    from ihm_jax.opt import solve_line_maximin

    rng = np.random.default_rng(0)
    seen_unbounded = 0
    cases = []
    for _ in range(200):
        k = int(rng.integers(1, 5))
        g, r = rng.normal(size=k), rng.normal(size=k)
        lo, hi = np.sort(rng.normal(size=2) * 3)
        lo = -np.inf if rng.random() < 0.3 else lo
        hi = np.inf if rng.random() < 0.3 else hi
        if rng.random() < 0.2:
            g[rng.integers(k)] = 0.0
        if rng.random() < 0.1:
            lo = hi = float(rng.normal())
        cases.append((g, r, lo, hi))
    cases += [
        (np.array([1.0, 1.0]), np.array([0.5, 0.2]), -1.0, 2.0),  # parallel rows
        (np.array([-1.0, -1e-16]), np.array([0.0, 5.0]), 0.0, np.inf),  # nearly flat
        (np.array([0.0, 0.0]), np.array([1.0, 2.0]), -np.inf, np.inf),  # all flat
        (np.array([2.0, -3.0]), np.array([1.0, 1.0]), 0.3, 0.3),  # one point
    ]
    for g, r, lo, hi in cases:
        k = g.size
        mm = solve_line_maximin(jnp.asarray(g), jnp.asarray(r), jnp.asarray(lo), jnp.asarray(hi))
        # max z s.t. z + g_i t ≤ r_i, lo ≤ t ≤ hi: variables (t, z), minimise −z.
        from scipy.optimize import linprog

        res = linprog(
            [0.0, -1.0],
            A_ub=np.stack([g, np.ones(k)], axis=1),
            b_ub=r,
            bounds=[(None if np.isinf(lo) else lo, None if np.isinf(hi) else hi), (None, None)],
            method="highs",
        )
        if res.status == 3:
            assert not bool(mm.bounded)
            seen_unbounded += 1
            continue
        assert res.status == 0 and bool(mm.bounded)
        np.testing.assert_allclose(float(mm.value), -res.fun, rtol=1e-10, atol=1e-10)
        t = float(mm.t)
        assert lo - 1e-12 <= t <= hi + 1e-12
        np.testing.assert_allclose(np.min(r - g * t), float(mm.value), atol=1e-10)
    assert seen_unbounded > 5
    nan = solve_line_maximin(
        jnp.asarray([1.0, np.nan]), jnp.ones(2), jnp.asarray(0.0), jnp.asarray(1.0)
    )
    assert np.isnan(float(nan.value)) and not bool(nan.bounded)
