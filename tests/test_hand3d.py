"""The 3-D MuJoCo model of the whole hand (ihm_jax.sim.hand3d)."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ihm_jax.dynamics.finger import forward_kinematics
from ihm_jax.hand.config import hand_preset
from ihm_jax.hand.model import point_to_world
from ihm_jax.hand.plan3d import support_plan
from ihm_jax.planner import plan
from ihm_jax.sim.hand3d import build_hand_model, hand_tip_positions, object_inertia
from ihm_jax.sim.hand_control import HandLoopOptions, hand_plant
from ihm_jax.sim.hand_rollout import hand_closed_loop, hand_metrics, hand_success

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def default_hand():
    hc, pc = hand_preset("sliding")
    hand, grasp = hc.hand_arrays(), hc.grasp_arrays(pc)
    prim = pc.primitive_arrays()
    p = plan(prim, pc.options())
    sp = support_plan(p, prim.scene, hand, grasp, hc.options())
    hm = build_hand_model(sp, prim.scene, hand, grasp)
    return SimpleNamespace(hc=hc, pc=pc, hand=hand, grasp=grasp, prim=prim, sp=sp, hm=hm)


def test_the_model_reproduces_the_hand_config(default_hand):
    """Placements, link lengths, masses, inertias, friction and gravity as configured."""
    h = default_hand
    m = h.hm.model
    d = mujoco.MjData(m)
    d.qpos[:] = h.hm.qpos0
    mujoco.mj_kinematics(m, d)
    assert h.hm.names == ("manipulator", "support_rear", "support_front")
    for f in h.hc.hand.fingers:
        base = d.body(f"{f.name}_base")
        i = h.hand.names.index(f.name)
        np.testing.assert_allclose(base.xpos, f.base_position, atol=1e-15)
        np.testing.assert_allclose(
            base.xmat.reshape(3, 3), np.asarray(h.hand.bases[i, :3, :3]), atol=1e-15
        )
        np.testing.assert_allclose(m.body(f"{f.name}_link2").pos, [0, f.link_lengths[0], 0])
        np.testing.assert_allclose(m.site(f"{f.name}_tip").pos, [0, f.link_lengths[1], 0])
        np.testing.assert_allclose(
            [m.body(f"{f.name}_link1").mass[0], m.body(f"{f.name}_link2").mass[0]], f.link_masses
        )
        # The planar inertia about the hinge axis (body x).
        np.testing.assert_allclose(m.body(f"{f.name}_link1").inertia[0], f.link_inertias[0])
        np.testing.assert_allclose(m.body(f"{f.name}_link2").inertia[0], f.link_inertias[1])
        np.testing.assert_array_equal(m.joint(f"{f.name}_q1").axis, [1, 0, 0])
    obj = m.body("object")
    assert obj.mass[0] == pytest.approx(h.pc.object.mass)
    assert obj.inertia[0] == pytest.approx(float(h.prim.scene.inertia))  # about the depth axis
    np.testing.assert_allclose(
        2 * m.geom("object").size, [h.hc.grasp.object_depth, *h.pc.object.size], atol=1e-15
    )
    assert m.jnt_type[m.joint("object").id] == mujoco.mjtJoint.mjJNT_FREE
    np.testing.assert_allclose(m.opt.gravity, h.hc.hand.gravity)
    friction = {m.pair_geom1[k]: m.pair_friction[k, 0] for k in range(m.npair)}
    tip = lambda n: m.geom(f"{n}_tip").id  # noqa: E731
    assert friction[tip("manipulator")] == pytest.approx(h.pc.contact.mu_finger)
    for s in h.hc.grasp.supports:
        assert friction[tip(s.finger)] == pytest.approx(s.mu)
    assert m.nu == 6  # a torque motor on every joint


def test_at_t0_every_fingertip_is_on_its_contact_point(default_hand):
    """The link ends sit on the planned contact points (≤ 1e-6 m), those points lie on
    the box's surface, and each tip sphere touches the box at them."""
    h = default_hand
    tips = hand_tip_positions(h.hm, h.hm.qpos0)
    assert np.linalg.norm(tips - h.hm.contacts0, axis=1).max() <= 1e-6
    m = h.hm.model
    d = mujoco.MjData(m)
    d.qpos[:] = h.hm.qpos0
    mujoco.mj_kinematics(m, d)
    half = m.geom("object").size
    R, com = d.body("object").xmat.reshape(3, 3), d.body("object").xpos
    rho = h.hm.options.fingertip_radius
    for k, name in enumerate(h.hm.names):
        body = R.T @ (h.hm.contacts0[k] - com)
        assert np.max(np.abs(body) / half) == pytest.approx(1.0, abs=1e-9)  # on a face
        centre = d.geom(f"{name}_tip").xpos
        # The sphere touches the box at the contact, 1 µm into it (every contact found).
        assert np.linalg.norm(centre - h.hm.contacts0[k]) == pytest.approx(rho - 1e-6, rel=1e-9)
        inside = np.all(np.abs(R.T @ (centre - com)) < half)
        assert not inside
    mujoco.mj_forward(m, d)
    touching = set()
    for c in d.contact[: d.ncon]:
        touching |= {m.geom(int(g)).name for g in c.geom} - {"object"}
    assert touching == {f"{n}_tip" for n in h.hm.names}


def test_hinges_turn_as_the_planar_model(default_hand):
    """A joint increment moves each link end as the planar forward kinematics in the
    finger's plane says (Eq 4.1): the hinge axes and signs are the planner's."""
    h = default_hand
    rng = np.random.default_rng(0)
    for k, name in enumerate(h.hm.names):
        i = h.hand.names.index(name)
        params = jax.tree.map(lambda a, i=i: a[i], h.hand.fingers)
        for _ in range(3):
            q = h.hm.qpos0.copy()
            dq = rng.uniform(-0.3, 0.3, 2)
            q[2 * k : 2 * k + 2] += dq
            want = point_to_world(
                h.hand.bases[i], forward_kinematics(params, jnp.asarray(q[2 * k : 2 * k + 2])).tip
            )
            np.testing.assert_allclose(hand_tip_positions(h.hm, q)[k], np.asarray(want), atol=1e-14)


def test_an_unreachable_support_is_refused(default_hand):
    h = default_hand
    bad = h.sp._replace(reachable=h.sp.reachable.at[0, 1].set(False))
    with pytest.raises(ValueError, match="support_front"):
        build_hand_model(bad, h.prim.scene, h.hand, h.grasp)


@pytest.fixture(scope="module")
def executed(default_hand):
    """The default hand's sliding primitive run closed loop on the whole hand."""
    h = default_hand
    p = plan(h.prim, h.pc.options())
    plant = hand_plant(h.hand, h.grasp, h.prim.scene, object_inertia(h.prim.scene, h.grasp))
    r = hand_closed_loop(h.hm, p.model, plant, HandLoopOptions(), p)
    return SimpleNamespace(p=p, plant=plant, r=r, metrics=hand_metrics(r, h.hm, h.sp, p))


def test_the_hand_executes_its_primitive_closed_loop(default_hand, executed):
    """The object ends on the plan's last pose (≤ 2 mm, ≤ 0.02 rad), nothing diverges,
    the manipulating finger never loses its contact, and a support finger only where
    the SOCP loads it with less than 1 N (the plan's margin there is small: the two
    supports' normal forces are fixed by the wrench, with no squeeze to add)."""
    m, r = executed.metrics, executed.r
    assert m["finite"] and hand_success(m)
    assert m["final_position_error_m"] <= 2e-3
    assert m["final_orientation_error_rad"] <= 0.02
    assert m["control_failure_steps"] == 0 and m["support_failure_steps"] == 0
    for f in m["fingers"]:
        assert f["max_penetration_m"] < 1e-4, f["name"]
    assert m["fingers"][default_hand.hm.manipulator]["contact_loss_steps"] == 0
    p, sp = executed.p, default_hand.sp
    t_plan = np.asarray(p.t)[np.asarray(p.valid)]
    normal = np.asarray(sp.f_local)[np.asarray(p.valid)][..., 2]  # (n, M)
    k = np.clip(np.searchsorted(t_plan, r.t, side="right") - 1, 0, t_plan.size - 1)
    for j, i in enumerate(default_hand.hm.supports):
        lost = (r.normal[1:, i] < 1e-3) & (r.t[1:] <= t_plan[-1])
        assert np.all(normal[k[1:], j][lost] < 1.0), default_hand.hm.names[i]


def test_simulated_support_forces_match_the_socp(executed):
    """Each support finger's contact force, averaged over the primitive, is the
    support SOCP's (its mean over the plan's steps) within 10 %."""
    sup = [f for f in executed.metrics["fingers"] if f["role"] == "support"]
    assert len(sup) == 2
    for f in sup:
        assert f["force_error"] <= 0.10, (f["name"], f["force_error"])
        assert np.linalg.norm(f["mean_force_planned_n"]) > 1.0  # a real load, not ~0


def test_a_removed_support_finger_is_a_failed_task(default_hand, executed):
    """With one support finger unable to touch the object, the same controller and
    plan are reported failed, never a success."""
    h = default_hand
    hm = build_hand_model(h.sp, h.prim.scene, h.hand, h.grasp, without=("support_front",))
    r = hand_closed_loop(hm, executed.p.model, executed.plant, HandLoopOptions(), executed.p)
    m = hand_metrics(r, hm, h.sp, executed.p)
    assert not hand_success(m)
    lost = {f["name"]: f["contact_loss_fraction"] for f in m["fingers"]}
    assert lost["support_front"] == 1.0


def test_without_names_a_finger_of_the_hand(default_hand):
    h = default_hand
    with pytest.raises(ValueError, match="no finger named"):
        build_hand_model(h.sp, h.prim.scene, h.hand, h.grasp, without=("thumb",))


def test_the_hand_model_runs_on_mjx(default_hand):
    """The same compiled hand steps in MJX as in MuJoCo's C engine: 40 physics steps
    (20 ms) from step 0 under the plan's step-0 torques (manipulator, supports' Jᵀf plus
    their own dynamics), all three contacts active, qpos equal within 1e-9."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    h = default_hand
    m = h.hm.model
    d = mujoco.MjData(m)
    d.qpos[:] = h.hm.qpos0
    d.ctrl[:] = np.concatenate(
        [np.asarray(h.sp.manip_tau[0]), np.asarray(h.sp.tau_dynamic[0]).ravel()]
    )
    mx, dx = mjx.put_model(m), mjx.put_data(m, d)
    step = jax.jit(mjx.step)
    for _ in range(40):
        dx = step(mx, dx)
        mujoco.mj_step(m, d)
    assert d.ncon == 3
    np.testing.assert_allclose(np.asarray(dx.qpos), d.qpos, atol=1e-9)
    assert np.linalg.norm(d.qpos[-7:-4] - h.hm.qpos0[-7:-4]) > 1e-9  # it moved
