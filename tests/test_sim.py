"""Simulation: the MJCF builder, C-engine rollouts, the re-planning loop, MJX batches.

References are independent of the code under test: the config values themselves, the
planner's own forward kinematics, and MuJoCo's C engine for MJX.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import tomllib
from importlib import resources

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ihm_jax.config import parse_config
from ihm_jax.planner import make_model, plan
from ihm_jax.presets import preset, preset_config
from ihm_jax.sim.batch import Verdict, make_batch_rollout, plan_inputs
from ihm_jax.sim.control import ClosedLoopOptions, solve_step
from ihm_jax.sim.model import SimOptions, build_model
from ihm_jax.sim.rollout import check_plan, closed_loop, open_loop, tracking_metrics

PRESETS = ("sliding", "rolling", "tipping")


@pytest.fixture(scope="module")
def sliding():
    prim, opts = preset("sliding")
    p = plan(prim, opts)
    return prim, opts, p, build_model(prim.scene, opts.kind, opts.elbow)


@pytest.mark.parametrize("name", PRESETS)
def test_builder_reproduces_config(name):
    cfg = preset_config(name)
    prim, opts = preset(name)
    m = build_model(prim.scene, opts.kind, opts.elbow).model
    (l1, l2), (m1, m2) = cfg.finger.link_lengths, cfg.finger.link_masses
    i1, i2 = cfg.finger.link_inertias
    link1, link2, obj = (m.body(n) for n in ("link1", "link2", "object"))
    np.testing.assert_allclose(
        [link1.mass[0], link2.mass[0], obj.mass[0]], [m1, m2, cfg.object.mass], rtol=1e-12
    )
    # Planar inertia about the hinge axis (MuJoCo's body y, index 1).
    w, h = cfg.object.extent
    i3 = cfg.object.inertia
    if i3 is None:
        i3 = cfg.object.mass * (w**2 + h**2) / 12
    np.testing.assert_allclose(
        [link1.inertia[1], link2.inertia[1], obj.inertia[1]], [i1, i2, i3], rtol=1e-12
    )
    np.testing.assert_allclose(link2.pos, [l1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(m.site("tip").pos, [l2, 0, 0], atol=1e-15)
    np.testing.assert_allclose([link1.ipos[0], link2.ipos[0]], [l1 / 2, l2 / 2], rtol=1e-12)
    pairs = {m.pair(i).name: m.pair(i).friction[:2] for i in range(m.npair)}
    np.testing.assert_allclose(pairs["finger_object"], [cfg.contact.mu_finger] * 2)
    np.testing.assert_allclose(pairs["object_ground"], [cfg.contact.mu_ground] * 2)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    g = cfg.environment.gravity
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -g], atol=1e-12)
    geom = m.geom("object")
    if cfg.object.shape == "box":
        np.testing.assert_allclose(geom.size[[0, 2]], [w / 2, h / 2], rtol=1e-12)
    else:
        np.testing.assert_allclose(geom.size[0], cfg.object.size[0], rtol=1e-12)


@pytest.mark.parametrize("name", PRESETS)
def test_fingertip_on_contact_point_at_t0(name):
    cfg = preset_config(name)
    prim, opts = preset(name)
    sm = build_model(prim.scene, opts.kind, opts.elbow)
    d = mujoco.MjData(sm.model)
    d.qpos[:] = sm.qpos0
    mujoco.mj_forward(sm.model, d)
    # Contact point from the config alone (object frame → world at t = 0).
    cx, cy = cfg.contact.position
    if cfg.contact.frame == "bottom_center":
        cy -= cfg.object.extent[1] / 2
    target = np.array(cfg.object.position) + [cx, cy]
    tip = d.site("tip").xpos[[0, 2]]
    assert np.linalg.norm(tip - target) <= 1e-6
    # The sphere touches there: its centre is ρ above the point (top-face normal +y).
    rho = sm.options.fingertip_radius
    centre = d.geom("fingertip").xpos[[0, 2]]
    np.testing.assert_allclose(centre, target + [0, rho], atol=1e-9)
    # MuJoCo's link-end agrees with the planner's own forward kinematics of qpos0.
    from ihm_jax.dynamics import fingertip

    np.testing.assert_allclose(
        np.asarray(fingertip(prim.scene.finger, sm.qpos0[:2])), tip, atol=1e-12
    )


def test_single_actuator_applies_c_coupling():
    prim, opts = preset("sliding")
    sm = build_model(
        prim.scene, opts.kind, opts.elbow, SimOptions(actuation="single", coupling=0.7)
    )
    assert sm.model.nu == 1
    d = mujoco.MjData(sm.model)
    d.qpos[:] = sm.qpos0
    d.ctrl[:] = [0.2]
    mujoco.mj_forward(sm.model, d)
    np.testing.assert_allclose(d.qfrc_actuator[:2], [0.7 * 0.2, 0.2], rtol=1e-12)
    with pytest.raises(ValueError, match="actuation"):
        SimOptions(actuation="three")


def test_replan_step_reproduces_planner_torques(sliding):
    """The loop's one-step LP at the plan's own motion gives the plan's torques."""
    from ihm_jax.dynamics.mechanism import ObjectMotion

    prim, opts, p, _ = sliding
    for k in (5, 40, 77, 120):
        motion = ObjectMotion(p.object_pose[k], p.object_vel[k], p.object_acc[k])
        tau, status, f23 = solve_step(prim.scene, opts, motion)
        assert int(status) == 0
        np.testing.assert_allclose(tau, p.tau[k], atol=1e-9)
        np.testing.assert_allclose(f23, p.F23[k], atol=1e-9)


def _infeasible():
    text = resources.files("ihm_jax").joinpath("data/thesis/sliding.toml").read_text()
    data = tomllib.loads(text)
    data["contact"]["mu_finger"] = 0.01  # the finger cannot push the box along
    cfg = parse_config(data)
    prim, opts = cfg.primitive_arrays(), cfg.options()
    return prim, opts, plan(prim, opts)


def test_infeasible_plan_is_refused_not_simulated(tmp_path):
    prim, opts, p = _infeasible()
    assert (np.asarray(p.status) != 0).any()
    sm = build_model(prim.scene, opts.kind, opts.elbow)
    with pytest.raises(ValueError, match="not feasible"):
        check_plan(p)
    with pytest.raises(ValueError, match="not feasible"):
        open_loop(sm, p)
    with pytest.raises(ValueError, match="not feasible"):
        closed_loop(sm, make_model(prim, opts), p=p)
    _, _, ok = plan_inputs(p)
    assert not ok.any()
    # The CLI: one line, exit 2, nothing written.
    from ihm_jax.cli import main

    cfg_path = tmp_path / "bad.toml"
    text = resources.files("ihm_jax").joinpath("data/thesis/sliding.toml").read_text()
    cfg_path.write_text(text.replace("mu_finger = 0.9", "mu_finger = 0.01"))
    out = tmp_path / "out"
    assert main(["simulate", str(cfg_path), "--out", str(out), "--no-figures"]) == 2
    assert not out.exists()


def test_a_period_of_no_whole_physics_steps_is_refused_before_any_work(tmp_path, capsys):
    """A plan step (the control period) of 10 ms is no whole number of 0.3 ms physics
    steps: the C engine's closed loop, MJX's (which rounded it to 9.9 ms) and MJX's open
    loop refuse it alike, before planning, naming both; nothing is written."""
    from ihm_jax.cli import main
    from ihm_jax.sim.control import physics_substeps

    with pytest.raises(ValueError, match=r"whole number of physics steps.*0\.003"):
        physics_substeps(0.01, 0.003)
    assert physics_substeps(0.01, 5e-4) == 20 and physics_substeps(0.3, 0.1) == 3
    out = tmp_path / "out"
    common = ["--preset", "sliding", "--timestep", "0.0003", "--out", str(out)]
    for argv in (
        ["simulate", *common, "--closed-loop", "--no-figures"],
        ["simulate", *common, "--engine", "mjx", "--no-figures"],
        ["validate", *common, "--n", "2"],
        ["validate", *common, "--n", "2", "--closed-loop"],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "whole number of physics steps" in err and "0.0003" in err, err
        assert not out.exists()


@pytest.mark.parametrize("ground_contact", ["solid", "planar"])
def test_open_loop_records_consistent_contacts(sliding, ground_contact):
    """Over the first 0.1 s the C engine's contact forces balance the object's weight
    (the box's own geom on the ground, or its two bottom edges in the plane)."""
    prim, opts, p, sm = sliding
    if ground_contact == "planar":
        sopts = SimOptions(ground_contact="planar")
        sm = build_model(prim.scene, opts.kind, opts.elbow, sopts)
    n = 11
    r = open_loop(sm, p._replace(**{k: v[:n] for k, v in p.steps().items()}))
    m = tracking_metrics(r, p._replace(**{k: v[:n] for k, v in p.steps().items()}), sm)
    assert m["finite"] and m["max_position_error_m"] < 1e-3
    # Vertical balance of the object averaged over the window (soft contacts chatter):
    # F34y − F23y·(−1)… i.e. ground = weight + finger push, F23 on the finger from it.
    sel = r.t > 0.02
    mg = float(prim.scene.mass) * 9.80665
    resid = np.mean(r.F34[sel, 1] - r.F23[sel, 1] - mg)
    assert abs(resid) < 0.05 * np.mean(r.F34[sel, 1])


def test_c_engine_instability_is_flagged_not_reset(sliding):
    """MuJoCo resets the state after a bad qacc; the rollout must not read as finite."""
    _prim, _opts, p, sm = sliding
    n = 11
    short = p._replace(**{k: v[:n] for k, v in p.steps().items()})
    r = open_loop(sm, short._replace(tau=short.tau * 1e9))
    m = tracking_metrics(r, short, sm)
    assert not m["finite"]
    assert np.isnan(r.qpos[-1]).all() and r.t[-1] > 0  # not the start state at t = 0
    assert np.all(np.diff(r.t) > 0)


def test_closed_loop_sliding_reaches_goal_within_1mm(sliding):
    """The thesis's sliding example: the loop stops at the goal, within 1 mm, at rest."""
    prim, opts, p, sm = sliding
    cl = ClosedLoopOptions(period=opts.dt)
    r = closed_loop(sm, make_model(prim, opts), cl, p)
    m = tracking_metrics(r, p, sm)
    assert m["finite"]
    assert m["final_position_error_m"] <= 1e-3, m
    period = round(cl.period / sm.model.opt.timestep)  # records per control period
    mean_rate = (r.object_pose[-1, 0] - r.object_pose[-1 - period, 0]) / cl.period
    assert abs(mean_rate) <= cl.goal_tolerance / 0.1
    assert r.t[-1] >= float(np.sum(np.asarray(prim.durations))) - 1e-6  # not before the end
    assert r.t[-1] < float(np.sum(np.asarray(prim.durations))) + cl.settle_time
    assert np.all(r.status == 0)
    assert m["max_position_error_m"] <= 5e-3, m  # tracked all along, not only at the end


@pytest.fixture(scope="module")
def mjx_batch(sliding):
    """One compiled MJX rollout (float64, 3 plan steps = 60 physics steps) for 4 plans."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()

    _prim, _opts, p, sm = sliding
    n = 4
    short = p._replace(**{k: v[:n] for k, v in p.steps().items()})
    tau, pose, ok = plan_inputs(short)
    tau = np.repeat(tau, 4, 0)
    pose = np.repeat(pose, 4, 0)
    ok = np.repeat(ok, 4, 0)
    tau[1, 2, 0] = np.nan  # planted NaN, the plan claims OK
    tau[2] *= 1e4  # exploding: torques far beyond the plan
    ok[3] = False  # an infeasible plan: marked, not simulated as valid
    fn = make_batch_rollout(sm, mjx.put_model(sm.model), substeps=20)
    return short, fn(tau, pose, ok)


def test_mjx_agrees_with_c_engine(sliding, mjx_batch):
    """Same model, same interpolated torques, 60 physics steps, float64.

    Tolerances: the object position within MJX's qpos tolerance, 1e-4 m; the tilt
    within 1e-3 rad. The tilt is the box rocking on its bottom edges, a fast lightly
    damped contact mode in which the two engines' contact points (MJX's convex
    sphere–box vs the C engine's analytic one) differ at 1e-6 m and the difference
    grows; docs/validation.md gives the measured numbers.
    """
    _prim, _opts, _p, sm = sliding
    short, res = mjx_batch
    r = open_loop(sm, short)
    idx = [int(np.searchsorted(r.t, t + 1e-9, side="right") - 1) for t in np.asarray(short.t)]
    diff = np.abs(np.asarray(res.object_pose[0]) - r.object_pose[idx])
    assert np.max(diff[:, :2]) <= 1e-4
    assert np.max(diff[:, 2]) <= 1e-3
    assert int(res.verdict[0]) == Verdict.VALIDATED


def test_planted_nan_and_explosion_flagged(mjx_batch):
    _, res = mjx_batch
    v = [Verdict(int(x)) for x in np.asarray(res.verdict)]
    assert v[0] == Verdict.VALIDATED
    assert v[1] == Verdict.NON_FINITE and not bool(res.finite[1])
    assert v[2] in (Verdict.EXPLODED, Verdict.NON_FINITE)
    assert v[3] == Verdict.PLAN_INFEASIBLE
    assert math.isnan(float(res.final_position_error[3]))
    assert all(x != Verdict.VALIDATED for x in v[1:])


def test_pyramidal_cone_normal_force_is_the_facet_sum(sliding):
    """The MJX rollout reads a pyramidal contact's normal force as the sum of its 4
    facet rows; the C engine's own contact-force routine is the reference."""
    prim, opts, p, _ = sliding
    sm = build_model(prim.scene, opts.kind, opts.elbow, SimOptions(cone="pyramidal"))
    assert sm.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    d = mujoco.MjData(sm.model)
    d.qpos[:] = sm.qpos0
    d.ctrl[:] = np.asarray(p.tau)[0][: sm.model.nu]
    for _ in range(40):
        mujoco.mj_step(sm.model, d)
    f6 = np.zeros(6)
    assert d.ncon > 0
    for i in range(d.ncon):
        mujoco.mj_contactForce(sm.model, d, i, f6)
        a = d.contact[i].efc_address
        assert f6[0] > 0
        np.testing.assert_allclose(d.efc_force[a : a + 4].sum(), f6[0], rtol=1e-10)


@pytest.mark.parametrize("name", PRESETS)
def test_planar_ground_contact_is_the_section_in_the_plane(name):
    """A box touches the ground at its two bottom edges, a cylinder at its lowest line:
    at t = 0 each stand-in touches the plane there, in the finger's plane, with μ_ground."""
    cfg = preset_config(name)
    prim, opts = preset(name)
    sm = build_model(prim.scene, opts.kind, opts.elbow, SimOptions(ground_contact="planar"))
    m = sm.model
    d = mujoco.MjData(m)
    d.qpos[:] = sm.qpos0
    mujoco.mj_forward(m, d)
    ground = m.geom("ground").id
    obj = m.body("object").id
    touching = [d.contact[i] for i in range(d.ncon) if ground in d.contact[i].geom]
    assert all(m.geom_bodyid[g] == obj for c in touching for g in c.geom if g != ground)
    pairs = [m.pair(i) for i in range(m.npair) if m.pair(i).name.startswith("object_ground")]
    for pr in pairs:
        np.testing.assert_allclose(pr.friction[:2], [cfg.contact.mu_ground] * 2)
    x0 = float(np.asarray(prim.scene.start)[0])
    w = float(np.asarray(prim.scene.size)[0])
    xs = sorted(float(c.pos[0]) for c in touching)
    if cfg.object.shape == "box":
        r = sm.options.edge_radius
        assert len(pairs) == 2 and len(touching) == 2
        np.testing.assert_allclose(xs, [x0 - w / 2 + r, x0 + w / 2 - r], atol=1e-9)
    else:
        assert len(pairs) == 1 and len(touching) == 1
        np.testing.assert_allclose(xs, [x0], atol=1e-9)
    for c in touching:
        assert abs(c.dist) <= 1e-9 and abs(c.pos[1]) <= 1e-12  # on the plane, in y = 0
        np.testing.assert_allclose(c.pos[2], sm.ground_y, atol=1e-9)


def test_mjx_agrees_with_c_engine_on_planar_ground_contacts():
    """The tipping preset's first 4 plan steps (80 physics steps, torques held per step)
    on the planar model, float64: MJX's step against the C engine's, state by state.

    The ground contacts are sphere–plane, analytic in both engines, so the position
    bound is 10× tighter than for the solid box (test above); the box must be tipping
    by then, or the check would compare two boxes at rest.
    """
    import jax

    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()

    prim, opts = preset("tipping")
    p = plan(prim, opts)
    sm = build_model(prim.scene, opts.kind, opts.elbow, SimOptions(ground_contact="planar"))
    m = sm.model
    ctrl = np.repeat(np.asarray(p.tau)[:4], 20, axis=0)
    d = mujoco.MjData(m)
    d.qpos[:] = sm.qpos0
    mujoco.mj_forward(m, d)
    c_pose = []
    for u in ctrl:
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        c_pose.append(d.qpos[2:5].copy())
    mx = mjx.put_model(m)

    @jax.jit
    def roll(ctrl):
        def body(dx, u):
            dx = mjx.step(mx, dx.replace(ctrl=u))
            return dx, dx.qpos[2:5]

        dx = mjx.forward(mx, mjx.make_data(mx).replace(qpos=jnp.asarray(sm.qpos0)))
        return jax.lax.scan(body, dx, ctrl)[1]

    c_pose = np.array(c_pose)
    diff = np.abs(np.asarray(roll(jnp.asarray(ctrl))) - c_pose)
    assert c_pose[-1, 2] > 1e-3  # tipping
    assert np.max(diff[:, :2]) <= 1e-5
    assert np.max(diff[:, 2]) <= 1e-4


def test_sim_options_validated():
    with pytest.raises(ValueError, match="timestep"):
        SimOptions(timestep=-1.0)
    with pytest.raises(ValueError, match="ground_contact"):
        SimOptions(ground_contact="mesh")
    with pytest.raises(ValueError, match="edge_radius"):
        SimOptions(edge_radius=0.0)
    prim, opts = preset("sliding")
    with pytest.raises(ValueError, match="edge_radius"):
        build_model(
            prim.scene, opts.kind, opts.elbow, SimOptions(ground_contact="planar", edge_radius=0.02)
        )
    with pytest.raises(ValueError, match="solref"):
        SimOptions(timestep=0.01)
    with pytest.raises(ValueError, match="cone"):
        SimOptions(cone="cubic")
    prim, _opts = preset("tipping")
    scene = prim.scene
    far = type(scene)(**{**scene.__dict__, "start": jnp.asarray([0.5, 0.015])})
    with pytest.raises(ValueError, match="workspace"):
        build_model(far, "tipping")


def test_mjx_closed_loop_stops_at_the_goal_like_the_c_loop(sliding):
    """The closed loop in JAX on MJX (float64): it reaches the goal, as the C loop does,
    and a world at its goal is frozen there (the loop stopped)."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()

    prim0, opts, _p, sm = sliding
    prim = dataclasses.replace(prim0, waypoints=jnp.array([0.05, 0.06]), durations=jnp.array([0.3]))
    p = plan(prim, opts)
    cl = ClosedLoopOptions(period=opts.dt, settle_time=0.2)
    r = closed_loop(sm, make_model(prim, opts), cl, p)
    c_final = abs(r.object_pose[-1, 0] - 0.06)
    assert c_final <= 1e-3
    n_periods = round((0.3 + cl.settle_time) / cl.period)
    fn = make_batch_rollout(
        sm, mjx.put_model(sm.model), 20, closed_loop=(make_model(prim, opts), cl, n_periods)
    )
    tau, pose, ok = plan_inputs(p)
    res = fn(tau, pose, ok)
    x = np.asarray(res.object_pose[0, :, 0])
    assert abs(x[-1] - 0.06) <= 1e-3
    assert abs(x[-1] - r.object_pose[-1, 0]) <= 1e-3  # both engines end at the goal
    moved = np.flatnonzero(np.diff(x) != 0)
    frozen_from = moved[-1] + 1  # the world's state is constant from here on
    assert 30 <= frozen_from < x.size - 2  # after the motion (30 periods), before the end
    # One grid rule: the same control periods in both engines, up to the goal.
    assert int(res.control_periods[0]) == (r.t.size - 1) // 20 == frozen_from


def test_mjx_loads_without_printing_warp_notices():
    """MJX prints "Failed to import warp" on stdout when Warp is absent; ihm-jax's
    loader keeps stdout clean (a CLI's output may be piped)."""
    code = "from ihm_jax.sim.mjx import load_mjx; load_mjx()"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "Failed to import" not in r.stdout
    assert r.stdout == ""
