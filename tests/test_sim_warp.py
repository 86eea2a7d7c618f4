"""Batched rollouts on MJX's Warp implementation (MuJoCo Warp through XLA's FFI), CPU.

Warp keeps the contacts of every world of a block in one list, in no fixed order, so
the rollout finds each world's finger contact through the world's own constraint rows
(their efc id indexes the list). The checks here: each world agrees with JAX's MJX and
its own C-engine rollout, and with itself run alone (a world reading a neighbour's
contact would not); the finger force is JAX MJX's and the C engine's; planted failures
are flagged in the batch without touching the other worlds.
Warp is single precision: the bounds are float32's.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ihm_jax.planner import plan_batch
from ihm_jax.presets import preset
from ihm_jax.sim.batch import Verdict, make_batch_rollout, plan_inputs
from ihm_jax.sim.model import build_model
from ihm_jax.sim.rollout import open_loop
from ihm_jax.variants import randomize

STEPS = 4  # plan steps: 80 physics steps of 0.5 ms


@pytest.fixture(scope="module")
def warp_batch():
    """Three sliding variants and three planted failures, one Warp rollout (float32)."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    prim, opts = preset("sliding")
    sm = build_model(prim.scene, opts.kind, opts.elbow)
    variants = randomize(prim, 3, seed=3, spread=0.3, vary_scene=False, keep_total_duration=True)
    p = plan_batch(variants, opts)
    p = p._replace(**{k: np.asarray(v)[:, : STEPS + 1] for k, v in p.steps().items()})
    tau, pose, ok = plan_inputs(p)
    tau = np.concatenate([tau, tau[:1], tau[:1], tau[:1]])
    pose = np.concatenate([pose, pose[:1], pose[:1], pose[:1]])
    ok = np.concatenate([ok, ok[:1], ok[:1], [False]])  # world 5: infeasible
    tau[3, 2, 0] = np.nan  # planted NaN, the plan claims OK
    tau[4] *= 1e4  # exploding: torques far beyond the plan
    tau, pose = tau.astype(np.float32), pose.astype(np.float32)
    fn = make_batch_rollout(sm, mjx.put_model(sm.model, impl="warp"), substeps=20)
    res = fn(tau, pose, ok)
    alone = fn(tau[2:3], pose[2:3], ok[2:3])
    ref = make_batch_rollout(sm, mjx.put_model(sm.model), substeps=20)(tau[:3], pose[:3], ok[:3])
    return sm, p, res, alone, ref


def test_each_warp_world_agrees_with_jax_mjx_and_the_c_engine(warp_batch):
    """Three different plans in one block, at every plan step:

    - against JAX's MJX (float64, static contact slots): object position within 1e-6 m
      and tilt within 1e-5 rad (measured: 1.2e-8 m, 2.8e-8 rad);
    - against the C engine (float64): within 5e-4 m and 1e-3 rad, the bound JAX's MJX
      meets too (measured: 3.2e-4 m and 7.4e-4 rad for both), set by the engines'
      different sphere–box contacts (docs/validation.md), not by Warp.
    """
    sm, p, res, _, ref = warp_batch
    poses = np.asarray(res.object_pose)
    assert np.ptp(poses[:3, -1, 0]) > 1e-5  # the plans differ: a mixed-up world shows
    d_jax = np.abs(poses[:3] - np.asarray(ref.object_pose))
    assert np.max(d_jax[..., :2]) <= 1e-6
    assert np.max(d_jax[..., 2]) <= 1e-5
    for b in range(3):
        pb = p._replace(**{k: np.asarray(v)[b] for k, v in p.steps().items()})
        r = open_loop(sm, pb)
        idx = np.searchsorted(r.t, np.asarray(pb.t) + 1e-9, side="right") - 1
        diff = np.abs(poses[b] - r.object_pose[idx])
        assert np.max(diff[:, :2]) <= 5e-4, (b, diff)
        assert np.max(diff[:, 2]) <= 1e-3, (b, diff)
        assert int(res.verdict[b]) == Verdict.VALIDATED


def test_a_warp_world_is_the_same_alone_as_in_a_block(warp_batch):
    """World 2 of six and world 0 of one: same trajectory to float32 rounding. A world
    reading another's contact (or a list sized for fewer worlds) would differ."""
    _, _, res, alone, _ = warp_batch
    np.testing.assert_allclose(
        np.asarray(res.object_pose[2]), np.asarray(alone.object_pose[0]), atol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(res.finger_normal[2, 1:]), np.asarray(alone.finger_normal[0, 1:]), rtol=1e-4
    )


def test_warp_finger_force_is_read_from_the_right_contact():
    """Physics step by step (the first plan torque held), the finger normal force and
    slip read from Warp's contact list against JAX MJX's static slot (float64) at every
    step, and the force against the C engine's at the first two (after those the impact
    chatter separates the C engine's solution from both MJX implementations')."""
    from ihm_jax.planner import plan
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    prim, opts = preset("sliding")
    sm = build_model(prim.scene, opts.kind, opts.elbow)
    tau, pose, ok = plan_inputs(plan(prim, opts))
    tau, pose = np.repeat(tau[:, :1], 8, 1), pose[:, :8]
    fn, slip = {}, {}
    for impl in ("jax", "warp"):
        roll = make_batch_rollout(sm, mjx.put_model(sm.model, impl=impl), substeps=1)
        res = roll(tau.astype(np.float32), pose.astype(np.float32), ok)
        fn[impl], slip[impl] = np.asarray(res.finger_normal[0]), np.asarray(res.slip[0])
    m = sm.model
    d = mujoco.MjData(m)
    d.qpos[:] = sm.qpos0
    mujoco.mj_forward(m, d)
    tip_obj = {m.geom("fingertip").id, m.geom("object").id}
    c = []
    for _ in range(2):
        d.ctrl[:] = tau[0, 0, : m.nu]
        mujoco.mj_step(m, d)
        f6 = np.zeros(6)
        for i in range(d.ncon):
            if set(d.contact[i].geom) == tip_obj:
                mujoco.mj_contactForce(m, d, i, f6)
        c.append(f6[0])
    assert fn["warp"][1] > 0.1 and fn["warp"][3] > 1.0  # in contact, then pressed
    np.testing.assert_allclose(fn["warp"][1:], fn["jax"][1:], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(fn["warp"][1:3], c, rtol=1e-3, atol=1e-4)
    # Slip where the contact exists, 0 where it does not (step 2: the finger bounced).
    np.testing.assert_allclose(slip["warp"], slip["jax"], rtol=1e-2, atol=1e-5)


def test_warp_planted_failures_are_flagged(warp_batch):
    _, _, res, _, _ = warp_batch
    v = [Verdict(int(x)) for x in np.asarray(res.verdict)]
    assert v[3] == Verdict.NON_FINITE and not bool(res.finite[3])
    assert v[4] in (Verdict.EXPLODED, Verdict.NON_FINITE)
    assert v[5] == Verdict.PLAN_INFEASIBLE
    assert np.isnan(float(res.final_position_error[5]))
    assert all(x == Verdict.VALIDATED for x in v[:3])


def test_warp_model_counts_every_contact_slot():
    """The Warp data are sized from MJX's static JAX layout: on the solid box that is 5
    contacts (fingertip and the box's 4 bottom corners), which the C engine makes too."""
    from ihm_jax.sim.batch import contacts_per_world

    prim, opts = preset("sliding")
    sm = build_model(prim.scene, opts.kind, opts.elbow)
    d = mujoco.MjData(sm.model)
    d.qpos[:] = sm.qpos0
    mujoco.mj_forward(sm.model, d)
    ncon, nefc = contacts_per_world(sm)
    assert ncon >= d.ncon and nefc >= d.nefc
    assert ncon == 5


def test_simulate_cli_runs_on_warp_and_refuses_it_without_mjx(tmp_path):
    """``simulate --engine mjx --impl warp``: the whole sliding primitive, open loop,
    written and finite; ``--impl warp`` with the C engine is a one-line error."""
    import json

    from ihm_jax.cli import main

    out = tmp_path / "warp"
    args = ["simulate", "--preset", "sliding", "--engine", "mjx", "--no-figures"]
    assert main([*args, "--impl", "warp", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "mjx (warp)"
    assert np.isfinite(summary["metrics"]["final_position_error"])
    assert summary["metrics"]["finite"]
    with np.load(out / "trajectory.npz") as z:
        assert np.isfinite(z["object_pose"]).all()
    bad = tmp_path / "bad"
    assert main(["simulate", "--preset", "sliding", "--impl", "warp", "--out", str(bad)]) == 2
    assert not bad.exists()


def test_warp_closed_loop_stops_at_the_goal_like_jax_mjx():
    """The closed loop on Warp (re-planning every period in JAX): it reaches the goal
    within 1 mm, as JAX's MJX does, and the world at its goal is frozen there. Warp's
    contact list belongs to the block, so freezing a world must leave it alone."""
    import dataclasses

    import jax.numpy as jnp

    from ihm_jax.planner import make_model, plan
    from ihm_jax.sim.control import ClosedLoopOptions
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    prim0, opts = preset("sliding")
    sm = build_model(prim0.scene, opts.kind, opts.elbow)
    prim = dataclasses.replace(prim0, waypoints=jnp.array([0.05, 0.06]), durations=jnp.array([0.3]))
    cl = ClosedLoopOptions(period=opts.dt, settle_time=0.2)
    n_periods = round((0.3 + cl.settle_time) / cl.period)
    tau, pose, ok = plan_inputs(plan(prim, opts))
    tau, pose, ok = (np.repeat(x, 2, 0) for x in (tau, pose, ok))
    x = {}
    for impl in ("jax", "warp"):
        mx = mjx.put_model(sm.model, impl=impl)
        fn = make_batch_rollout(sm, mx, 20, closed_loop=(make_model(prim, opts), cl, n_periods))
        x[impl] = np.asarray(fn(tau, pose, ok).object_pose[:, :, 0])
    for w in x["warp"]:
        assert abs(w[-1] - 0.06) <= 1e-3
        moved = np.flatnonzero(np.diff(w) != 0)
        assert 30 <= moved[-1] + 1 < w.size - 2  # frozen after the motion, before the end
    assert abs(x["warp"][0, -1] - x["jax"][0, -1]) <= 1e-3
