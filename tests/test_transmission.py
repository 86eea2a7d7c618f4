"""Single-actuator (fixed c) fingers: the exact realisability test and the design.

References: HiGHS on each step's LP with T1 = c T2 added as an equality row; the
planner with c imposed as a range of width 2e-6 (1 + |c|); central differences of
the smooth coverage.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.design.links import scale_links
from ihm_jax.design.metrics import design_steps
from ihm_jax.design.transmission import (
    FixedCDesign,
    best_fixed_c,
    coverage,
    design_fixed_c,
    fixed_c_margins,
    narrowest_exact_range,
    range_requirements,
    step_margins,
)
from ihm_jax.planner import StepStatus, plan, plan_batch, step_lp, torque_segments
from ihm_jax.presets import preset, randomized

from .lp_reference import highs


def _planner_realises(prims, opts, c):
    eps = 1e-6 * (1 + abs(c))
    B = prims.durations.shape[0]
    rng = jnp.broadcast_to(jnp.array([c - eps, c + eps]), (B, 2))
    scene = dataclasses.replace(prims.scene, c_range=rng)
    p = plan_batch(
        dataclasses.replace(prims, scene=scene), dataclasses.replace(opts, actuation="either")
    )
    ok = (np.asarray(p.status) == StepStatus.OK) | ~np.asarray(p.valid)
    return np.all(ok, axis=1)


@pytest.fixture(scope="module")
def library():
    return randomized("tipping", 32, seed=0, spread=0.3)


@pytest.mark.parametrize("kind", ["tipping", "rolling"])
def test_step_margins_match_highs_with_the_equality_imposed(kind):
    """Per step, margin ≥ 0 ⇔ HiGHS finds the LP with T1 = c T2 feasible."""
    prim, opts = preset(kind)
    p = plan(prim, opts)
    seg = torque_segments(prim, opts)
    free = dataclasses.replace(prim.scene, c_range=jnp.array([-jnp.inf, jnp.inf]))
    valid = np.flatnonzero(np.asarray(p.valid))[::4]
    checked = 0
    for c in (-2.0, -0.3, 0.0, 0.7, 3.0, 25.0):
        m = np.asarray(step_margins(seg, math.atan(c)))
        for k in valid:
            lp = step_lp(free, opts, p.q[k], p.qd[k], p.qdd[k], _motion(p, k), 1.0)
            row = np.zeros((1, lp.A.shape[1]))
            row[0, 8], row[0, 9] = 1.0, -c
            A = np.vstack([np.asarray(lp.A), row])
            b = np.concatenate([np.asarray(lp.b), [0.0]])
            h = np.asarray(lp.h)
            st, _ = highs(
                np.zeros(A.shape[1]), A, b, np.asarray(lp.G), np.where(np.isfinite(h), h, 1e30)
            )
            if abs(m[k]) < 1e-5:
                continue  # on the arc's end: decided by rounding
            assert (st == 0) == (m[k] >= 0), (c, k, m[k], st)
            checked += 1
    assert checked > 100
    with pytest.raises(ValueError, match="actuation='either'"):
        fixed_c_margins(*_one_sided(kind), 1.0)  # one sign only: not this analysis


def _one_sided(kind):
    prims, opts = randomized(kind, 2, seed=0)
    return prims, dataclasses.replace(opts, actuation="positive")


def _motion(p, k):
    from ihm_jax.dynamics.mechanism import ObjectMotion

    return ObjectMotion(p.object_pose[k], p.object_vel[k], p.object_acc[k])


def test_margins_agree_with_the_planner_imposing_c(library):
    prims, opts = library
    for c in (-1.0, 0.5, 1.3, 2.2, 8.0):
        m = fixed_c_margins(prims, opts, c)
        ref = _planner_realises(prims, opts, c)
        close = np.abs(m) < 1e-5  # within the planner's ±1e-6 (1 + |c|) window
        assert np.array_equal((m >= 0)[~close], ref[~close]), c


def test_best_fixed_c_is_the_grid_maximum(library):
    prims, opts = library
    c, cov, grid = best_fixed_c(prims, opts, grid=128)
    assert cov == pytest.approx(np.mean(_planner_realises(prims, opts, c)))
    # No other c does better, by the planner's own count (c imposed), on and off the grid.
    for psi in (-1.2, -0.6, -0.1, 0.3, 0.7, 0.95, 1.05, 1.2, 1.4):
        assert cov >= np.mean(_planner_realises(prims, opts, math.tan(psi))), psi
    assert grid.shape == (128,) and cov == grid.max()


def test_smooth_coverage_gradient_matches_central_differences(library):
    prims, opts = library
    n = design_steps(float(prims.durations.sum(1).max()), opts.dt)
    theta = jnp.array([0.05, -0.04, math.atan(1.1)])
    tau = 0.05
    f = jax.jit(lambda th: coverage(prims, opts, n, th, tau)[0])
    g = np.asarray(jax.grad(f)(theta))
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (float(f(theta + e)) - float(f(theta - e))) / (2 * h)
        assert abs(g[i] - fd) <= 1e-4 * max(abs(fd), 1e-3), (i, g[i], fd)


def test_design_widens_what_one_fixed_c_realises(library):
    prims, opts = library
    r = design_fixed_c(prims, opts, FixedCDesign(iterations=30, grid=256))
    assert r.coverage >= r.coverage_before + 0.2, r
    designed = scale_links(prims, jnp.log(jnp.asarray(r.scale)))
    ref = _planner_realises(designed, opts, r.c)
    assert r.coverage == pytest.approx(float(np.mean(ref)))
    assert r.coverage_before == pytest.approx(
        float(np.mean(_planner_realises(prims, opts, r.c_before)))
    )


def test_design_options_are_validated():
    for bad in (
        dict(iterations=0),
        dict(temperature=(0.1, 0.0)),
        dict(max_scale=1.0),
        dict(grid=4),
    ):
        with pytest.raises(ValueError):
            FixedCDesign(**bad)
    prim, opts = preset("tipping")
    with pytest.raises(ValueError, match="batch axis"):
        best_fixed_c(prim, opts)


def test_exact_range_requirements_match_the_planner_imposing_the_range(library):
    """[a, b] realises a primitive ⇔ the planner with c ∈ [a, b] imposed finds every step."""
    prims, opts = library
    a = np.array([-np.inf, -3.0, -0.2, 0.0, 0.4, 2.0])
    need = range_requirements(prims, opts, a)
    checked = 0
    for i, lo in enumerate(a):
        for hi in (lo + 0.5, lo + 5.0, np.inf) if np.isfinite(lo) else (-0.5, 1.0):
            B = prims.durations.shape[0]
            rng = jnp.broadcast_to(jnp.array([lo, hi]), (B, 2))
            scene = dataclasses.replace(prims.scene, c_range=rng)
            p = plan_batch(dataclasses.replace(prims, scene=scene), opts)
            ok = (np.asarray(p.status) == StepStatus.OK) | ~np.asarray(p.valid)
            np.testing.assert_array_equal(need[:, i] <= hi, np.all(ok, axis=1), err_msg=f"{lo, hi}")
            checked += B
    # The narrowest exact range realises the target; no range of the grid's lower ends
    # that is narrower by a hair does (counted directly, no sorting).
    grid = np.sinh(np.linspace(-6, 6, 121))
    need = range_requirements(prims, opts, grid)
    lo, hi = narrowest_exact_range(need, grid, 0.5)
    j = int(np.argmin(np.abs(grid - lo)))
    assert np.mean(need[:, j] <= hi) >= 0.5
    width = hi - lo
    for jj in range(grid.size):
        shorter = grid[jj] + width - 1e-9 * (1 + abs(width))
        assert np.mean(need[:, jj] <= shorter) < 0.5, grid[jj]


def test_design_study_writes_the_exact_map_and_the_fixed_c_curve(tmp_path):
    import json

    from ihm_jax.cli import main

    spec = tmp_path / "spec.toml"
    spec.write_text("[study]\nper_kind = 12\nchunk = 12\ngrid = 9\ntarget = 0.6\n")
    out = tmp_path / "study"
    assert main(["design-study", str(spec), "--out", str(out), "--check", "12"]) == 0
    for name in ("feasibility_map_exact.png", "fixed_c_coverage.png", "fixed_c_coverage.npz"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    # the range to build is the exact one; the free-plan one is reported beside it
    exact, free = summary["exact"], summary["free_plan_inside"]
    assert summary["recommended_c_range"] == exact["narrowest_range"]
    assert exact["narrowest_range"] == exact["narrowest_range_by_target"]["0.6"]
    assert free["narrowest_range"] == free["narrowest_range_by_target"]["0.6"]
    for check in summary["exact"]["planner_check_of_recommended_range"].values():
        assert check["map_realised_but_infeasible"] == 0
        assert check["feasible_but_not_in_map"] == 0  # exact: both directions
    # The exact map is never below the sufficient one.
    exact = np.load(out / "feasibility_map_exact.npz")["fraction"]
    suff = np.load(out / "feasibility_map.npz")["fraction"]
    ok = np.isfinite(suff)
    assert np.all(exact[ok] >= suff[ok] - 1e-12)
    single = summary["single_actuator_fixed_c"]
    assert set(single) == {"sliding", "rolling", "tipping", "all_kinds"}
    # The workflow is a library call the command only wraps: the same spec gives the
    # same arrays and summary, and computing writes nothing.
    from ihm_jax.design.report import design_study, load_study_spec
    from ihm_jax.io import jsonable

    r = design_study(load_study_spec(spec), check=12)
    for name, arrays in r.files.items():
        saved = np.load(out / name)
        assert sorted(saved.files) == sorted(arrays), name
        for k, v in arrays.items():
            np.testing.assert_array_equal(saved[k], v, err_msg=f"{name}:{k}")
    lib = jsonable(r.summary)  # as write_json writes it
    lib.pop("seconds"), summary.pop("seconds")
    assert lib == summary
    (tmp_path / "bad.toml").write_text("[study]\nper_kin = 3\n")
    with pytest.raises(ValueError, match="unknown study field"):
        load_study_spec(tmp_path / "bad.toml")


def test_margins_have_finite_gradients_at_zero_and_masked_segments():
    """A segment ending on τ = 0, an infeasible step with NaN data, a whole line."""
    from ihm_jax.planner import TorqueSegments

    def margins(tau0, psi):
        seg = TorqueSegments(
            t=jnp.zeros(3),
            valid=jnp.array([True, True, True]),
            ok=jnp.array([True, False, True]),
            tau0=tau0,
            dtau=jnp.array([[1.0, 0.5], [1.0, 1.0], [0.3, 1.0]]),
            t_lower=jnp.array([0.0, 0.0, -jnp.inf]),
            t_upper=jnp.array([2.0, 1.0, jnp.inf]),
            feasible=jnp.array([True, False, True]),
        )
        return jnp.sum(step_margins(seg, psi))

    tau0 = jnp.array([[0.0, 0.0], [jnp.nan, jnp.nan], [1.0, -2.0]])
    g_tau, g_psi = jax.grad(margins, argnums=(0, 1))(tau0, 0.4)
    assert np.all(np.isfinite(np.asarray(g_tau)[[0, 2]])) and np.isfinite(float(g_psi))
    m = step_margins(
        TorqueSegments(
            jnp.zeros(3),
            jnp.ones(3, bool),
            jnp.array([True, False, True]),
            tau0,
            jnp.array([[1.0, 0.5], [1.0, 1.0], [0.3, 1.0]]),
            jnp.array([0.0, 0.0, -jnp.inf]),
            jnp.array([2.0, 1.0, jnp.inf]),
            jnp.array([True, False, True]),
        ),
        0.4,
    )
    np.testing.assert_allclose(np.asarray(m), [math.pi / 2, -math.pi / 2, math.pi / 2])
