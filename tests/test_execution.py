"""Execution: the thesis primitives and variants of them under feedback, in MuJoCo's C
engine and on MJX, judged by the execution criterion of docs/validation.md.

The criterion is written out here from the issue that set it, not read from the code
under test: finite throughout, finger contact on ≥ 95 % of physics steps, every
control step OK, COM error ≤ 5 mm all along and ≤ 1 mm at the end (sliding, rolling),
tilt error ≤ 0.05 rad all along and ≤ 0.01 rad at the end (tipping).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.cli import main
from ihm_jax.planner import StepStatus, make_model, plan, plan_batch
from ihm_jax.presets import preset, randomized
from ihm_jax.sim.batch import (
    Thresholds,
    Verdict,
    make_batch_rollout,
    plan_inputs,
    variant_models,
    verdict_of_metrics,
)
from ihm_jax.sim.control import ClosedLoopOptions, loop_periods, physics_substeps
from ihm_jax.sim.model import SimOptions, build_model
from ihm_jax.sim.rollout import closed_loop, tracking_metrics

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "thesis"


def executed(kind: str, m: dict) -> bool:
    """The issue's success criterion on a C-engine rollout's metrics."""
    if not m["finite"] or m["contact_loss_fraction"] > 0.05 or m["control_failure_steps"]:
        return False
    if kind == "tipping":
        return m["max_angle_error_rad"] <= 0.05 and m["final_angle_error_rad"] <= 0.01
    return m["max_position_error_m"] <= 5e-3 and m["final_position_error_m"] <= 1e-3


@pytest.mark.parametrize("kind", ["sliding", "rolling", "tipping"])
def test_thesis_preset_executes_closed_loop(kind, tmp_path):
    """`ihm-jax simulate configs/thesis/<kind>.toml --closed-loop`, default settings, the
    solid ground contact: the primitive executes."""
    out = tmp_path / kind
    assert main(["simulate", str(CONFIGS / f"{kind}.toml"), "--closed-loop", "--no-figures",
                 "--out", str(out)]) == 0  # fmt: skip
    s = json.loads((out / "summary.json").read_text())
    assert s["sim_options"]["ground_contact"] == "solid"
    m = s["metrics"]
    assert executed(kind, m), m
    assert s["execution"]["verdict"] == "VALIDATED" and s["execution"]["success"]
    # The run went through the whole motion (not stopped early) and the object moved.
    npz = np.load(out / "trajectory.npz")
    assert npz["t"][-1] >= 0.99 * (1.5 if kind == "sliding" else 1.0 if kind == "rolling" else 1.6)
    travel = np.ptp(npz["object_pose"][:, 2 if kind == "tipping" else 0])
    assert travel > (0.7 if kind == "tipping" else 0.004)


def test_failures_are_reported_as_such_in_both_engines():
    """A control step that becomes infeasible, a lost contact and poisoned data are
    verdicts of their own, the same in the C engine and on MJX, never VALIDATED."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    prim0, opts = preset("tipping")
    cl = ClosedLoopOptions(period=opts.dt, settle_time=0.1)
    sopts = SimOptions()
    th = Thresholds.execution("tipping")
    sm = build_model(prim0.scene, "tipping", opts.elbow, sopts)
    # 1. Torque limits 2 % above the plan's peaks, and a box 4× heavier in physics than
    #    planned: feedback asks for torques beyond the limits, and those periods' steps
    #    are infeasible (torques held).
    peak = np.max(np.abs(np.asarray(plan(prim0, opts).tau)), axis=0)
    tight = dataclasses.replace(
        prim0, scene=dataclasses.replace(prim0.scene, torque_limit=jnp.asarray(1.02 * peak))
    )
    heavy = dataclasses.replace(
        prim0.scene, mass=4 * prim0.scene.mass, inertia=4 * prim0.scene.inertia
    )
    sm_heavy = build_model(heavy, "tipping", opts.elbow, sopts)
    p = plan(tight, opts)
    assert (np.asarray(p.status) == StepStatus.OK).all()  # a feasible plan
    m = tracking_metrics(closed_loop(sm_heavy, make_model(tight, opts), cl, p), p, sm_heavy)
    assert m["control_failure_steps"] > 0 and not executed("tipping", m)
    failed = (Verdict.CONTROL_FAILED, Verdict.EXPLODED, Verdict.NON_FINITE)  # worst first
    assert verdict_of_metrics(m, th) in failed
    # 2. The finger force on its cone edge (objective "lightest"): the box is lost.
    light = dataclasses.replace(opts, objective="lightest")
    p = plan(prim0, light)
    m = tracking_metrics(closed_loop(sm, make_model(prim0, light), cl, p), p, sm)
    assert not executed("tipping", m), m
    assert verdict_of_metrics(m, th) in (
        Verdict.CONTACT_LOST,
        Verdict.NON_FINITE,
        Verdict.EXPLODED,
        Verdict.CONTROL_FAILED,
        Verdict.TRACKING_ERROR,
    )
    # 3. MJX, one batch: the heavy world of case 1 (its own model), and a world poisoned
    #    by a NaN torque limit (every step INVALID_INPUT: torques held at 0).
    prims = jax.tree.map(lambda a: jnp.stack([a, a]), tight)
    nan_lim = prims.scene.torque_limit.at[1].set(jnp.nan)
    prims = dataclasses.replace(prims, scene=dataclasses.replace(prims.scene, torque_limit=nan_lim))
    scenes = jax.tree.map(lambda a, b: jnp.stack([a, b]), heavy, prim0.scene)
    fields = variant_models(sm, prim0.scene, scenes)
    tau, pose, ok = plan_inputs(plan_batch(jax.tree.map(lambda a: jnp.stack([a, a]), tight), opts))
    fn = make_batch_rollout(
        sm,
        mjx.put_model(sm.model),
        physics_substeps(opts.dt, sopts.timestep),
        th,
        closed_loop=(make_model(prim0, opts), cl, loop_periods(prim0.durations, cl)),
    )
    models = jax.vmap(lambda q: make_model(q, opts))(prims)  # world 1's is poisoned
    res = fn(tau, pose, ok, models=models, model_fields=fields)
    v = [Verdict(int(x)) for x in np.asarray(res.verdict)]
    assert v[0] in failed and v[1] == Verdict.CONTROL_FAILED, v
    assert np.all(np.asarray(res.control_failure_steps) > 0)


def test_mjx_closed_loop_with_variant_models_agrees_with_the_c_engine():
    """Three rolling variants (masses, inertias, μ, durations, travel), each world with
    its own model on MJX: every verdict and error as in each variant's own C-engine
    model; the per-world models matter (the nominal model gives other trajectories)."""
    from ihm_jax.sim.mjx import load_mjx

    mjx = load_mjx()
    prim0, opts = preset("rolling")
    prims, _ = randomized("rolling", 3, seed=5, spread=0.2)
    sopts = SimOptions()
    sm = build_model(prim0.scene, "rolling", opts.elbow, sopts)
    fields = variant_models(sm, prim0.scene, prims.scene)
    assert np.ptp(fields["body_mass"], axis=0).max() > 0.01  # they differ
    cl = ClosedLoopOptions(period=opts.dt)
    pb = plan_batch(prims, opts)
    tau, pose, ok = plan_inputs(pb)
    fn = make_batch_rollout(
        sm,
        mjx.put_model(sm.model),
        physics_substeps(opts.dt, sopts.timestep),
        Thresholds.execution("rolling"),
        closed_loop=(make_model(prim0, opts), cl, loop_periods(prims.durations, cl)),
    )
    res = fn(tau, pose, ok, models=pb.model, model_fields=fields)  # each world's, as planned
    nominal = fn(tau, pose, ok, models=pb.model)  # the same program, the nominal MuJoCo model
    off = []
    for i in range(3):
        prim = jax.tree.map(lambda a, i=i: a[i], prims)
        p = plan(prim, opts)
        smi = build_model(prim.scene, "rolling", opts.elbow, sopts)
        r = closed_loop(smi, make_model(prim, opts), cl, p)
        m = tracking_metrics(r, p, smi)
        assert executed("rolling", m), m
        assert Verdict(int(res.verdict[i])) == verdict_of_metrics(
            m, Thresholds.execution("rolling")
        )
        assert Verdict(int(res.verdict[i])) == Verdict.VALIDATED
        # The metrics the verdict reads, engine against engine, to the same tenth (each
        # world's own horizon and valid plan times, as the C engine's: the durations
        # differ).
        for key, c_key, tol in (
            ("max_position_error", "max_position_error_m", 5e-4),
            ("final_position_error", "final_position_error_m", 1e-4),
            ("contact_loss_fraction", "contact_loss_fraction", 0.01),
        ):
            assert abs(float(getattr(res, key)[i]) - m[c_key]) <= tol, (key, i)
        assert int(res.control_failure_steps[i]) == m["control_failure_steps"] == 0
        # One grid rule: both engines run the same control periods (each stops at its
        # goal after the motion, or at its own motion + settling periods).
        sub = physics_substeps(opts.dt, sopts.timestep)
        assert (r.t.size - 1) % sub == 0
        assert int(res.control_periods[i]) == (r.t.size - 1) // sub, i
        # The trajectories agree with the C engine's to a tenth of the criterion's limits:
        # 0.5 mm all along, 0.1 mm at the end (measured: 0.25 mm in the start transient,
        # where the engines' contact solutions part, and below 0.03 mm after it).
        n = min(res.object_pose.shape[1], p.t.shape[0])
        idx = np.clip(np.searchsorted(r.t, np.asarray(p.t)[:n] + 1e-9, side="right") - 1, 0, None)
        gap = np.abs(np.asarray(res.object_pose[i, :n, 0]) - r.object_pose[idx, 0])
        assert gap.max() <= 5e-4 and gap[-1] <= 1e-4, (gap.max(), gap[-1])
        # The per-world model reaches the physics: the finger's mean normal force (its
        # weight on the disk) is the variant's, not the nominal model's.
        fn_c = float(np.mean(r.finger_normal[1:]))
        fn_fields = float(np.mean(np.asarray(res.finger_normal[i, 1:n])))
        fn_nominal = float(np.mean(np.asarray(nominal.finger_normal[i, 1:n])))
        assert abs(fn_fields - fn_c) <= 0.01 * fn_c, (fn_fields, fn_c)
        off.append(not np.isfinite(fn_nominal) or abs(fn_nominal - fn_c) > 0.03 * fn_c)
    assert any(off)  # somewhere the nominal model is off by more than 3 % (or lost)


@pytest.mark.parametrize(("kind", "c_range"), [("rolling", (3.0, 6.0)), ("sliding", (1.0, 3.0))])
def test_closed_loop_keeps_the_transmission_range(kind, c_range):
    """With a hand's range [c_min, c_max], every torque pair the loop applies has its
    ratio inside it (T2 ≠ 0), and the primitive still executes."""
    prim0, opts = preset(kind)
    prim = dataclasses.replace(
        prim0, scene=dataclasses.replace(prim0.scene, c_range=jnp.asarray(c_range))
    )
    p = plan(prim, opts)
    assert (np.asarray(p.status) == StepStatus.OK).all()
    sm = build_model(prim.scene, kind, opts.elbow)
    r = closed_loop(sm, make_model(prim, opts), ClosedLoopOptions(period=opts.dt), p)
    assert executed(kind, tracking_metrics(r, p, sm))
    T1, T2 = r.tau[1:].T
    assert np.all(np.abs(T2) > 1e-3)  # c is defined at every applied step
    c = T1 / T2
    assert c.min() >= c_range[0] - 1e-6 and c.max() <= c_range[1] + 1e-6, (c.min(), c.max())


@pytest.mark.parametrize("kind", ["rolling", "tipping"])
def test_loop_friction_safety_plans_the_safer_step_or_falls_back(kind):
    """ClosedLoopOptions.friction_safety: the period's torques are the step planned with
    cones μ/(s_scene s_loop) where that step is OK, else the primitive's own step."""
    from ihm_jax.sim.control import control_step, initial_control_state

    prim, opts = preset(kind)
    p = plan(prim, opts)
    k = int(0.4 * p.t.shape[0])
    t = jnp.asarray(p.t[k])
    pose, vel = jnp.asarray(p.object_pose[k]), jnp.zeros(3)
    state = initial_control_state()

    def step(scene, safety):
        cl = ClosedLoopOptions(period=opts.dt, friction_safety=safety)
        model = make_model(dataclasses.replace(prim, scene=scene), opts)
        tau, status, _, _ = control_step(model, cl, t, pose, vel, state, jnp.asarray(True))
        return np.asarray(tau), int(status)

    plain, st_plain = step(prim.scene, (1.0, 1.0))
    assert st_plain == StepStatus.OK
    # Feasible margin: the same torques as planning the scene with the product of factors.
    scaled = dataclasses.replace(prim.scene, friction_safety=prim.scene.friction_safety * 1.2)
    want, st_want = step(scaled, (1.0, 1.0))
    got, st_got = step(prim.scene, (1.2, 1.2))
    assert st_want == st_got == StepStatus.OK
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert not np.allclose(got, plain, rtol=1e-6)  # the margin changed the step
    # Infeasible margin (cones almost closed): the primitive's own step, still OK.
    closed = dataclasses.replace(prim.scene, friction_safety=prim.scene.friction_safety * 1e3)
    _, st_tight = step(closed, (1.0, 1.0))
    assert st_tight != StepStatus.OK
    got, st_got = step(prim.scene, (1e3, 1e3))
    assert st_got == StepStatus.OK
    np.testing.assert_allclose(got, plain, rtol=1e-12, atol=1e-12)


def test_loop_friction_safety_is_checked():
    with pytest.raises(ValueError, match="friction_safety"):
        ClosedLoopOptions(period=0.01, friction_safety=(0.9, 1.0))
    with pytest.raises(ValueError, match="friction_safety"):
        ClosedLoopOptions(period=0.01, friction_safety=(1.2,))
