"""Plans of the thesis primitives against independent references."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.dynamics import inverse_dynamics
from ihm_jax.planner import PlanOptions, StepStatus, plan, plan_batch
from ihm_jax.presets import preset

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


def test_exact_path_equals_ipm_and_highs(planned):
    prim, opts, p = planned
    q = plan(prim, dataclasses.replace(opts, solver="ipm"))
    assert (np.asarray(q.status) == StepStatus.OK).all()
    np.testing.assert_allclose(q.objective, p.objective, rtol=0, atol=1e-9)
    # HiGHS on the same per-step LPs, rebuilt from the plan's kinematics.
    from ihm_jax.dynamics import mechanism as mech
    from ihm_jax.planner import _ipm_data, step_lp

    for k in range(0, p.t.shape[0], 17):
        motion = mech.ObjectMotion(p.object_pose[k], p.object_vel[k], p.object_acc[k])
        best = np.inf
        for sa in (1.0, -1.0):
            lp = step_lp(prim.scene, opts, p.q[k], p.qd[k], p.qdd[k], motion, sa)
            d = {k2: np.asarray(v) for k2, v in _ipm_data(lp, opts.objective).items()}
            status, obj = highs(d["c"], d["A_eq"], d["b_eq"], d["G"], d["h"], d["lb"], d["ub"])
            if status == 0:
                best = min(best, obj)
        assert abs(best - float(p.objective[k])) <= 1e-7 * (1 + abs(best))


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
    pb = plan_batch(batch, opts)
    for i in range(3):
        one = jax.tree.map(lambda a, i=i: a[i], batch)
        p = plan(one, opts)
        np.testing.assert_allclose(pb.tau[i], p.tau, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(pb.status[i], p.status)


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
