"""Hand model, 2D→3D placement, support-force SOCP and torques, against independent
references: numpy/scipy formulas for the rigid-body tools, numpy recomputation of the
wrench balance and cones, cvxpy + Clarabel for the SOCP, finite-difference virtual
work for τ = Jᵀ f.

Compilation dominates: the sliding support plan is compiled once (module fixture) and
every other single-grasp case reuses its shapes; one batch of two grasps compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ihm_jax.config import ConfigError
from ihm_jax.hand import (
    SupportStatus,
    contact_matrix,
    finger_jacobian,
    finger_params,
    inverse_transform,
    plane_normal,
    point_to_plane,
    point_to_world,
    rot_x,
    rot_y,
    rot_z,
    rotation_rpy,
    skew,
    support_plan,
    support_plan_batch,
    transform,
    transform_point,
    wrench_adjoint,
)
from ihm_jax.hand.config import hand_preset, parse_hand_config
from ihm_jax.planner import plan

from .socp_reference import cvxpy_grasp

RNG = np.random.default_rng(5)


def _rodrigues(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _random_pose():
    R = Rotation.random(random_state=RNG.integers(1 << 30)).as_matrix()
    return R, RNG.standard_normal(3)


# ---------------------------------------------------------------- rigid-body tools


def test_basic_rotations_and_rpy_match_independent_formulas():
    for a in RNG.uniform(-4, 4, 5):
        for fn, axis in ((rot_x, (1, 0, 0)), (rot_y, (0, 1, 0)), (rot_z, (0, 0, 1))):
            np.testing.assert_allclose(fn(a), _rodrigues(axis, a), atol=1e-15)
    for _ in range(10):
        al, be, ga = RNG.uniform(-3, 3, 3)
        want = Rotation.from_euler("ZYX", [ga, be, al]).as_matrix()  # Rz Ry Rx (Eq 2.6)
        R = np.asarray(rotation_rpy(jnp.array([al, be, ga])))
        np.testing.assert_allclose(R, want, atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)


def test_transform_inverse_and_points():
    for _ in range(10):
        R, p = _random_pose()
        g = np.asarray(transform(R, p))
        np.testing.assert_allclose(np.asarray(inverse_transform(g)), np.linalg.inv(g), atol=1e-13)
        x = RNG.standard_normal(3)
        np.testing.assert_allclose(
            np.asarray(transform_point(g, x)), (g @ np.append(x, 1.0))[:3], atol=1e-14
        )


def test_skew_adjoint_and_contact_matrix():
    for _ in range(10):
        p, v = RNG.standard_normal(3), RNG.standard_normal(3)
        np.testing.assert_allclose(np.asarray(skew(p)) @ v, np.cross(p, v), atol=1e-14)
        R, p = _random_pose()
        f, tau = RNG.standard_normal(3), RNG.standard_normal(3)
        # A wrench (f, τ) at the origin of frame c, seen in frame b: force R f and moment
        # about b's origin p × R f + R τ.
        want = np.concatenate([R @ f, np.cross(p, R @ f) + R @ tau])
        Ad = np.asarray(wrench_adjoint(transform(R, p)))
        np.testing.assert_allclose(Ad @ np.concatenate([f, tau]), want, atol=1e-13)
        R2, p2 = _random_pose()
        g1, g2 = transform(R, p), transform(R2, p2)
        np.testing.assert_allclose(
            np.asarray(wrench_adjoint(g1 @ g2)),
            Ad @ np.asarray(wrench_adjoint(g2)),
            atol=1e-12,
        )
        np.testing.assert_allclose(np.asarray(contact_matrix(p, R)), Ad[:, :3], atol=1e-14)


def test_plane_embedding_eq_4_1():
    ident = np.eye(4)
    np.testing.assert_allclose(np.asarray(point_to_world(ident, [0.3, -0.2])), [0, 0.3, -0.2])
    R, p = _random_pose()
    g = transform(R, p)
    uv = RNG.standard_normal(2)
    x = point_to_world(g, uv)
    back, off = point_to_plane(g, x + 0.7 * R[:, 0])
    np.testing.assert_allclose(np.asarray(back), uv, atol=1e-13)
    assert abs(float(off) - 0.7) < 1e-13
    np.testing.assert_allclose(np.asarray(plane_normal(g)), R[:, 0])


# ---------------------------------------------------------------- the sliding example


@pytest.fixture(scope="module")
def sliding():
    cfg, prim_cfg = hand_preset("sliding")
    prim = prim_cfg.primitive_arrays()
    p = plan(prim, prim_cfg.options())
    hand, grasp, opts = cfg.hand_arrays(), cfg.grasp_arrays(prim_cfg), cfg.options()
    sp = support_plan(p, prim.scene, hand, grasp, opts)
    return dict(
        cfg=cfg,
        prim=prim,
        prim_opts=prim_cfg.options(),
        plan=p,
        hand=hand,
        grasp=grasp,
        opts=opts,
        sp=sp,
    )


def _wrench_np(sp):
    """Σ A_i f_i + w per step, from world forces and points (np.cross), (n, 6)."""
    P = sp.placed
    com, pts, fw = (np.asarray(a) for a in (P.com, P.support_points, sp.f_world))
    force = fw.sum(axis=1)
    moment = np.cross(pts - com[:, None], fw).sum(axis=1)
    return np.concatenate([force, moment], axis=1) + np.asarray(P.wrench)


def test_sliding_every_step_solved_and_balanced(sliding):
    sp = sliding["sp"]
    st = np.asarray(sp.status)
    assert (st == SupportStatus.OK).all(), np.bincount(st)
    assert np.abs(_wrench_np(sp)).max() <= 1e-9
    assert float(np.asarray(sp.wrench_residual).max()) <= 1e-9
    # With the object's inertia included the supports supply exactly what the planar
    # ground supplied (its F34, placed in the finger's plane).
    sum_f = np.asarray(sp.f_world).sum(axis=1)
    np.testing.assert_allclose(sum_f, np.asarray(sp.placed.ground_force), atol=1e-9)
    # The wrench the manipulating finger puts on the object, recomputed here: −F23 in
    # its plane (base identity: planar (x, y) → (0, x, y)).
    F23 = np.asarray(sliding["plan"].F23)
    Fm = np.stack([np.zeros(len(F23)), -F23[:, 0], -F23[:, 1]], axis=1)
    np.testing.assert_allclose(np.asarray(sp.placed.manip_force), Fm, atol=1e-15)


def test_sliding_forces_inside_their_cones(sliding):
    sp, mu = sliding["sp"], np.asarray(sliding["grasp"].mu)
    f = np.asarray(sp.f_local)
    margin = mu[None] * f[..., 2] - np.hypot(f[..., 0], f[..., 1])
    assert margin.min() >= -1e-9
    assert (f[..., 2] > 0).all()
    np.testing.assert_allclose(np.asarray(sp.cone_margin), margin, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(sp.max_force), np.linalg.norm(f, axis=-1).max(axis=1), atol=1e-12
    )


def test_support_socp_matches_cvxpy_clarabel(sliding):
    sp = sliding["sp"]
    P = sp.placed
    mu = np.asarray(sliding["grasp"].mu)
    n = len(np.asarray(sp.t))
    steps = [0, 10, 49, 50, 51, 75, 100, 120, n - 1]
    for k in steps:
        com = np.asarray(P.com[k])
        A6 = np.concatenate(
            [
                np.concatenate([Q, np.cross(p - com, Q.T).T], axis=0)  # [Q; p̂ Q], by columns
                for p, Q in zip(np.asarray(P.support_points[k]), np.asarray(P.support_frames[k]))
            ],
            axis=1,
        )
        status, value = cvxpy_grasp(A6, np.asarray(P.wrench[k]), mu)
        assert status == "optimal"
        assert abs(float(sp.max_force[k]) - value) <= 1e-6 * max(1.0, value), (k, value)


def test_infeasible_grasps_are_reported(sliding):
    s = sliding
    # μ = 0: the box needs tangential support wherever the planar ground pushed sideways.
    frictionless = dataclasses.replace(s["grasp"], mu=jnp.zeros(2))
    sp = support_plan(s["plan"], s["prim"].scene, s["hand"], frictionless, s["opts"])
    st = np.asarray(sp.status)
    needs_friction = np.abs(np.asarray(s["sp"].placed.ground_force)[:, 1]) > 1e-6
    assert needs_friction.sum() > 100
    assert (st[needs_friction] == SupportStatus.INFEASIBLE).all(), np.bincount(st)
    # Gravity along x: a moment about the line through the two support contacts, which
    # no pair of point contacts can resist.
    tilted = dataclasses.replace(s["hand"], gravity=jnp.array([2.0, 0.0, -9.6]))
    sp = support_plan(s["plan"], s["prim"].scene, tilted, s["grasp"], s["opts"])
    assert (np.asarray(sp.status) == SupportStatus.INFEASIBLE).all()


def test_unreachable_invalid_and_failed_primitive_steps_are_flagged(sliding):
    """Each failure path of the support plan gets its own per-step status, never OK."""
    s = sliding
    scene, hand, grasp, opts = s["prim"].scene, s["hand"], s["grasp"], s["opts"]
    j, i = 0, grasp.supports[0]
    # A support finger too short to reach its contact: every step UNREACHABLE.
    f = hand.fingers
    short = dataclasses.replace(f, l1=f.l1.at[i].set(0.01), l2=f.l2.at[i].set(0.01))
    sp = support_plan(s["plan"], scene, dataclasses.replace(hand, fingers=short), grasp, opts)
    assert (np.asarray(sp.status) == SupportStatus.UNREACHABLE).all()
    # A contact moved off its finger's plane (beyond plane_tol): UNREACHABLE.
    n = np.asarray(plane_normal(hand.bases[i]))  # the finger plane's normal (hand axes)
    off = grasp.contacts.at[j].add(jnp.asarray(1e-3 * n))  # 1 mm ≫ plane_tol
    sp = support_plan(s["plan"], scene, hand, dataclasses.replace(grasp, contacts=off), opts)
    st = np.asarray(sp.status)
    assert (st != SupportStatus.OK).all() and (st == SupportStatus.UNREACHABLE).any()
    # NaN friction: INVALID_INPUT on every step, no NaN forces reported as OK.
    bad = dataclasses.replace(grasp, mu=grasp.mu.at[1].set(jnp.nan))
    sp = support_plan(s["plan"], scene, hand, bad, opts)
    assert (np.asarray(sp.status) == SupportStatus.INVALID_INPUT).all()
    # A planar step that failed is PRIMITIVE_FAILED, whatever the SOCP says.
    failed = s["plan"]._replace(status=s["plan"].status.at[10:20].set(1))
    sp = support_plan(failed, scene, hand, grasp, opts)
    st = np.asarray(sp.status)
    assert (st[10:20] == SupportStatus.PRIMITIVE_FAILED).all()
    np.testing.assert_array_equal(st[:10], np.asarray(s["sp"].status)[:10])


def _tip_np(base, l1, l2, q):
    e = np.array([[0, 0], [1, 0], [0, 1.0]])
    uv = np.array(
        [l1 * np.cos(q[0]) + l2 * np.cos(q[0] + q[1]), l1 * np.sin(q[0]) + l2 * np.sin(q[0] + q[1])]
    )
    return base[:3, 3] + base[:3, :3] @ e @ uv


def test_torques_equal_finite_difference_virtual_work(sliding):
    sp, hand, grasp = sliding["sp"], sliding["hand"], sliding["grasp"]
    bases = np.asarray(hand.bases)
    h = 1e-6
    for j, i in enumerate(grasp.supports):
        l1, l2 = float(hand.fingers.l1[i]), float(hand.fingers.l2[i])
        for k in (0, 33, 77, 140):
            q = np.asarray(sp.q[k, j])
            tip = _tip_np(bases[i], l1, l2, q)
            np.testing.assert_allclose(tip, np.asarray(sp.placed.support_points[k, j]), atol=1e-12)
            f = np.asarray(sp.f_world[k, j])
            fd = [
                f
                @ (_tip_np(bases[i], l1, l2, q + h * e) - _tip_np(bases[i], l1, l2, q - h * e))
                / (2 * h)
                for e in np.eye(2)
            ]
            np.testing.assert_allclose(np.asarray(sp.tau[k, j]), fd, atol=1e-8)
            J = np.asarray(finger_jacobian(finger_params(hand, i), bases[i], q))
            assert np.abs(J.T @ bases[i][:3, 0]).max() < 1e-15  # no torque from f · n_B
        oop = np.asarray(sp.f_world[:, j]) @ bases[i][:3, 0]
        np.testing.assert_allclose(np.asarray(sp.out_of_plane[:, j]), oop, atol=1e-14)
    # The default hand's support planes are tilted 30°: half of each normal force is a
    # structural (bearing) load.
    assert np.abs(np.asarray(sp.out_of_plane)).min() > 0.5


def test_batch_of_grasps_equals_loop(sliding):
    s = sliding
    g0 = s["grasp"]
    # Contacts moved along y (still in both planes) and other friction coefficients.
    moved = g0.contacts.at[:, 1].set(jnp.array([-0.012, 0.016]))
    g1 = dataclasses.replace(g0, contacts=moved, mu=jnp.array([0.5, 0.7]))
    grasps = type(g0)(
        contacts=jnp.stack([g0.contacts, g1.contacts]),
        normals=jnp.stack([g0.normals, g1.normals]),
        mu=jnp.stack([g0.mu, g1.mu]),
        depth=jnp.stack([g0.depth, g1.depth]),
        manipulator=g0.manipulator,
        supports=g0.supports,
    )
    sb = support_plan_batch(s["plan"], s["prim"].scene, s["hand"], grasps, s["opts"])
    for b, g in enumerate((g0, g1)):
        one = (
            s["sp"] if b == 0 else support_plan(s["plan"], s["prim"].scene, s["hand"], g, s["opts"])
        )
        np.testing.assert_array_equal(np.asarray(sb.status[b]), np.asarray(one.status))
        # F^max is unique; the split of force below it need not be (the finger with the
        # smaller force has slack), so forces are compared through what is unique.
        np.testing.assert_allclose(
            np.asarray(sb.max_force[b]), np.asarray(one.max_force), rtol=1e-9, atol=0
        )
        sub = jax.tree.map(lambda a, b=b: a[b], sb)
        assert np.abs(_wrench_np(sub)).max() <= 1e-9
        assert float(np.asarray(sb.cone_margin[b]).min()) >= -1e-9
    assert (np.asarray(sb.status) == SupportStatus.OK).all()
    assert np.abs(np.asarray(sb.max_force[1] - sb.max_force[0])).max() > 1e-3  # a new grasp


def test_batch_of_plans_with_one_grasp_equals_loop(sliding):
    """``_support_plans`` (the skill composer's batch: plans and scenes batched, one
    solve_support call over every step) gives what ``support_plan`` gives per plan."""
    from ihm_jax.hand.plan3d import _support_plans

    s = sliding
    heavy = dataclasses.replace(s["prim"].scene, mass=2.0 * s["prim"].scene.mass)
    p1 = plan(dataclasses.replace(s["prim"], scene=heavy), s["prim_opts"])
    plans = jax.tree.map(lambda a, b: jnp.stack([a, b]), s["plan"], p1)
    scenes = jax.tree.map(lambda a, b: jnp.stack([a, b]), s["prim"].scene, heavy)
    sb = jax.jit(lambda p, sc: _support_plans(p, sc, s["hand"], s["grasp"], s["opts"]))(
        plans, scenes
    )
    for b, (pb, sc) in enumerate(((s["plan"], s["prim"].scene), (p1, heavy))):
        one = support_plan(pb, sc, s["hand"], s["grasp"], s["opts"])
        np.testing.assert_array_equal(np.asarray(sb.status[b]), np.asarray(one.status))
        np.testing.assert_allclose(
            np.asarray(sb.max_force[b]), np.asarray(one.max_force), rtol=1e-9, atol=0
        )
        np.testing.assert_allclose(np.asarray(sb.tau[b]), np.asarray(one.tau), rtol=1e-6, atol=1e-9)
    assert np.abs(np.asarray(sb.max_force[1] - sb.max_force[0])).max() > 1e-3  # heavier


# ---------------------------------------------------------------- config and CLI


def _default_dict():
    import tomllib
    from importlib import resources

    text = resources.files("ihm_jax").joinpath("data/hands/three_finger.toml").read_text()
    return tomllib.loads(text)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["grasp"].update(colour="red"), "colour"),
        (lambda d: d["grasp"].update(manipulator="thumb"), "manipulator"),
        (lambda d: d["grasp"]["supports"][0].update(mu=-0.1), "mu"),
        (lambda d: d["grasp"]["supports"][1].update(finger="manipulator"), "supports.1.finger"),
        (lambda d: d["hand"]["fingers"][1].update(link_lengths=[0.08, 0]), "link_lengths"),
    ],
)
def test_bad_hand_configs_name_the_field(edit, field):
    d = _default_dict()
    edit(d)
    with pytest.raises(ConfigError, match=field):
        parse_hand_config(d)


def test_hand_config_checked_against_primitive():
    from ihm_jax.presets import preset_config

    prim = preset_config("sliding")
    d = _default_dict()
    d["grasp"]["supports"][0]["contact"] = [0.0, -0.02, -0.01]  # inside the box
    with pytest.raises(ConfigError, match=r"supports\.0\.contact"):
        parse_hand_config(d).grasp_arrays(prim)
    d = _default_dict()
    d["hand"]["fingers"][0]["link_lengths"] = [0.07, 0.05]
    with pytest.raises(ConfigError, match=r"fingers\.0\.link_lengths"):
        parse_hand_config(d).check_primitive(prim)
    d = _default_dict()
    d["hand"]["fingers"][0]["base_rpy"] = [0.3, 0.0, 0.0]
    with pytest.raises(ConfigError, match="gravity"):
        parse_hand_config(d).check_primitive(prim)


def test_cli_bad_config_writes_nothing(tmp_path):
    from ihm_jax.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[hand]\ngravity = [0, 0, -9.8]\n[grasp]\nmanipulator = "x"\n')
    out = tmp_path / "out"
    assert main(["support", str(bad), "--out", str(out)]) == 2
    assert not out.exists()


def test_cli_writes_forces_summary_and_figures(sliding, tmp_path):
    import json

    from ihm_jax.cli import main

    out = tmp_path / "sup"
    assert main(["support", "--preset", "sliding", "--out", str(out)]) == 0  # same shapes: cached
    s = json.loads((out / "summary.json").read_text())
    assert s["feasible"] and s["status_counts"]["OK"] == s["steps"] == 151
    tr = s["manipulator_transmission"]  # the default hand's c_range is unbounded (null)
    assert tr["c_range_config"] == [None, None] and tr["c_within_range"]
    c = np.asarray(sliding["plan"].c)[np.asarray(sliding["plan"].c_defined)]
    assert tr["c_range_plan"] == [float(c.min()), float(c.max())]
    z = np.load(out / "support.npz")
    np.testing.assert_allclose(
        z["support_rear_force_world"], np.asarray(sliding["sp"].f_world[:, 0])
    )
    assert z["support_front_tau"].shape == (151, 2)
    for name in s["figures"]:
        assert (out / name).stat().st_size > 10_000
    # The same workflow as a library call: the same arrays and summary, nothing printed
    # unless asked.
    from ihm_jax.hand.config import hand_preset
    from ihm_jax.hand.report import support_report, write_support_report

    said: list[str] = []
    r = support_report(*hand_preset("sliding"), label="preset:sliding", say=said.append)
    assert said and "solving the support forces" in said[0]
    lib = write_support_report(r, tmp_path / "lib", figures=False)
    z_lib = np.load(tmp_path / "lib" / "support.npz")
    assert sorted(z_lib.files) == sorted(z.files)
    for k in z.files:
        np.testing.assert_array_equal(z_lib[k], z[k], err_msg=k)
    for d in (lib, s):
        d.pop("seconds_including_compile"), d.pop("figures", None)
    from ihm_jax.io import jsonable

    assert jsonable(lib) == s  # as write_json writes it
