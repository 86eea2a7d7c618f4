"""Plan metrics and their gradients, the timing tuner and the transmission-range study.

References: central finite differences of the same metrics (float64), the IPM path
of the planner for the per-step LP gradients, and the planner itself with the
transmission range imposed for the study's verdicts.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.design import Temperatures, design_steps, plan_metrics
from ihm_jax.design.study import CRanges, feasibility_map, narrowest_range
from ihm_jax.design.tune import TuneOptions, tune
from ihm_jax.dynamics import mechanism as mech
from ihm_jax.planner import StepStatus, plan, solve_step
from ihm_jax.presets import preset

METRICS = ("peak_torque", "rms_torque", "c_min", "c_max", "finger_margin", "total_time")


def _tipping():
    """Tipping off the thesis grid (totals not multiples of dt), c ≥ 0.2 imposed (binds)."""
    prim, opts = preset("tipping")
    scene = dataclasses.replace(prim.scene, c_range=jnp.array([0.2, jnp.inf]))
    prim = dataclasses.replace(
        prim, scene=scene, durations=prim.durations * jnp.array([1.0123, 0.9871])
    )
    return prim, opts, design_steps(1.7, opts.dt)


# (name, getter, setter): every continuous input kind of the issue.
def _scene_leaf(field):
    return (
        lambda p: getattr(p.scene, field),
        lambda p, v: dataclasses.replace(p, scene=dataclasses.replace(p.scene, **{field: v})),
    )


def _finger_leaf(field):
    return (
        lambda p: getattr(p.scene.finger, field),
        lambda p, v: dataclasses.replace(
            p,
            scene=dataclasses.replace(
                p.scene, finger=dataclasses.replace(p.scene.finger, **{field: v})
            ),
        ),
    )


INPUTS = {
    "durations": (lambda p: p.durations, lambda p, v: dataclasses.replace(p, durations=v)),
    "waypoints": (lambda p: p.waypoints, lambda p, v: dataclasses.replace(p, waypoints=v)),
    "link_length_l1": _finger_leaf("l1"),
    "link_length_l2": _finger_leaf("l2"),
    "link_mass_m1": _finger_leaf("m1"),
    "link_mass_m2": _finger_leaf("m2"),
    "mu_finger": _scene_leaf("mu_finger"),
    "mu_ground": _scene_leaf("mu_ground"),
    "contact_position": _scene_leaf("contact"),
    "c_range_min": (
        lambda p: p.scene.c_range[..., :1],
        lambda p, v: dataclasses.replace(
            p, scene=dataclasses.replace(p.scene, c_range=p.scene.c_range.at[:1].set(v))
        ),
    ),
}


@pytest.fixture(scope="module")
def gradients():
    """Forward-mode Jacobian of every metric w.r.t. every input, and central differences."""
    prim, opts, n = _tipping()

    def vec(p):
        m = plan_metrics(p, opts, n)
        return jnp.stack([getattr(m, k) for k in METRICS])

    base = plan_metrics(prim, opts, n)
    assert bool(base.feasible)
    jac = jax.jit(jax.jacfwd(vec))(prim)
    perturbed, steps, sizes = [], {}, {}
    for name, (get, put) in INPUTS.items():
        x = np.asarray(get(prim), dtype=np.float64)
        h = 1e-6 * np.maximum(1.0, np.abs(x))
        steps[name], sizes[name] = h.ravel(), x.size
        for i in range(x.size):
            for sgn in (1.0, -1.0):
                xi = x.copy()
                xi.flat[i] += sgn * h.flat[i]
                perturbed.append(put(prim, jnp.asarray(xi)))
    # One batch for every central difference: one compiled call.
    batch = jax.tree.map(lambda *a: jnp.stack(a), *perturbed)
    vals = np.asarray(jax.jit(jax.vmap(vec))(batch))
    out, row = {}, 0
    for name, (get, _put) in INPUTS.items():
        k = sizes[name]
        v = vals[row : row + 2 * k].reshape(k, 2, len(METRICS))
        row += 2 * k
        fd = ((v[:, 0] - v[:, 1]) / (2 * steps[name][:, None])).T  # (metrics, inputs)
        an = np.asarray(get(jac)).reshape(len(METRICS), -1)
        out[name] = (an, fd)
    return base, out


@pytest.mark.parametrize("name", list(INPUTS))
def test_gradients_match_central_differences(gradients, name):
    """rel. err ≤ 1e-4 per metric wherever the derivative is not negligibly small."""
    _base, out = gradients
    an, fd = out[name]
    assert np.all(np.isfinite(an)), (name, an)
    significant = 0
    for j, metric in enumerate(METRICS):
        if metric == "c_min":  # pinned on the imposed bound: see the next test
            continue
        nfd = np.linalg.norm(fd[j])
        err = np.linalg.norm(an[j] - fd[j])
        if nfd > 1e-6:
            significant += 1
            assert err <= 1e-4 * nfd, (name, metric, an[j], fd[j])
        else:  # a flat metric must have a flat gradient too
            assert err <= 1e-6, (name, metric, an[j], fd[j])
    assert significant >= 1, f"no metric depends on {name}: the check would prove nothing"


def test_c_range_gradient_is_that_of_a_binding_constraint(gradients):
    """With c ≥ 0.2 imposed, the plan's c_min sits on the bound: ∂c_min/∂c_lo = 1."""
    base, out = gradients
    an, fd = out["c_range_min"]
    assert abs(float(base.c_min) - 0.2) < 1e-5
    j = METRICS.index("c_min")
    assert abs(an[j, 0] - 1.0) < 1e-3 and abs(fd[j, 0] - 1.0) < 1e-3
    assert abs(an[METRICS.index("rms_torque"), 0]) > 1e-3  # the bound costs torque


def test_exact_and_ipm_step_gradients_agree():
    """d(T1, T2)/d(scene, motion) of single steps: exact line LP vs the IPM's implicit VJP."""
    prim, opts, n = _tipping()
    p = plan(prim, dataclasses.replace(opts, n_steps=n))
    ks = np.arange(5, 150, 12)
    assert np.all(np.asarray(p.status)[ks] == StepStatus.OK)
    motions = mech.ObjectMotion(p.object_pose[ks], p.object_vel[ks], p.object_acc[ks])

    weights = jnp.array([1.0, 0.7])

    def torque_grad(solver):
        # One branch and one VJP per step keep the IPM's compile short; the exact path
        # is solved on the same branch, so both see the same LPs.
        o = dataclasses.replace(opts, solver=solver, actuation="positive")

        def one(m):
            return jax.grad(lambda s, mm: weights @ solve_step(s, o, mm).tau, argnums=(0, 1))(
                prim.scene, m
            )

        return jax.tree.leaves(jax.jit(jax.vmap(one))(motions))

    exact, ipm = torque_grad("exact"), torque_grad("ipm")
    total = 0.0
    for a, b in zip(exact, ipm):
        a, b = np.asarray(a), np.asarray(b)
        total += float(np.abs(a).sum())
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-7 * (1 + np.abs(a).max()))
    assert total > 1.0  # the comparison is not between two zero gradients


def test_smooth_reductions_converge_to_exact():
    """smax_τ ∈ [max, max + τ log n] and smin_τ ∈ [min − τ log n, min]; → exact as τ → 0."""
    prim, opts, n = _tipping()
    exact = plan_metrics(prim, opts, n)
    f = jax.jit(lambda t: plan_metrics(prim, opts, n, Temperatures(t, t, t)))
    gaps = []
    for tau in (1e-2, 1e-3, 1e-4, 1e-6):
        m = f(tau)
        bound = tau * np.log(2 * n)
        gp = float(m.peak_torque - exact.peak_torque)
        gmax = float(m.c_max - exact.c_max)
        gmin = float(exact.c_min - m.c_min)
        gm = float(exact.friction_margin - m.friction_margin)
        for g in (gp, gmax, gmin, gm):
            assert -1e-12 <= g <= bound + 1e-12, (tau, g, bound)
        gaps.append(gp)
    assert gaps[0] > 10 * gaps[-1] and gaps[-1] < 1e-5


def test_tuning_sliding_reduces_peak_torque_and_stays_feasible():
    """The thesis sliding preset plus a variant, tuned together (vmapped)."""
    from ihm_jax.variants import randomize

    prim, opts = preset("sliding")
    variants = randomize(prim, 2, seed=3, spread=0.15)
    prims = jax.tree.map(lambda a, v: v.at[0].set(a), prim, variants)  # [preset, variant]
    r = tune(prims, opts, TuneOptions(objective="peak-torque", iterations=60))
    assert np.all(r.after.feasible)
    assert np.all(r.after.peak_torque < 0.97 * r.before.peak_torque), (r.before, r.after)
    np.testing.assert_allclose(r.durations.sum(1), r.initial_durations.sum(1), rtol=1e-9)
    # Independent re-plan of the tuned durations through the public planner.
    p = plan(
        jax.tree.map(
            lambda a: a[0], dataclasses.replace(prims, durations=jnp.asarray(r.durations))
        ),
        opts,
    )
    assert np.all(np.asarray(p.status) == StepStatus.OK)
    assert abs(float(jnp.max(jnp.abs(p.tau))) - r.after.peak_torque[0]) < 1e-12


def test_narrowest_range_is_exact_on_a_small_library():
    """The heap search equals a brute force over all (a, b) candidate pairs."""
    rng = np.random.default_rng(0)
    N = 60
    lo = -rng.exponential(1.0, N)
    hi = rng.exponential(2.0, N)
    feas = rng.random(N) > 0.1
    r = CRanges(np.zeros(N, int), lo, hi, feas, np.zeros((N, 7), int))
    for target in (0.3, 0.6, 0.85):
        k = int(np.ceil(target * N))
        best = np.inf
        for a in lo[feas]:
            for b in hi[feas]:
                if (feas & (lo >= a) & (hi <= b)).sum() >= k:
                    best = min(best, b - a)
        a, b = narrowest_range(r, target)
        assert abs((b - a) - best) < 1e-12
        frac = feasibility_map(r, np.array([a]), np.array([b]))[0, 0]
        assert frac >= target - 1e-12
    assert narrowest_range(r, 0.99) is None  # more than the feasible fraction


def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    from ihm_jax.cli import main

    out = tmp_path / "out"
    args = ["tune", "--preset", "sliding", "--objective", "time", "--iterations", "0"]
    assert main([*args, "--out", str(out)]) == 2
    assert "iterations must be an integer ≥ 1" in capsys.readouterr().err
    spec = tmp_path / "spec.toml"
    spec.write_text("[study]\nper_kind = 10\nkind = ['sliding']\n")
    assert main(["design-study", str(spec), "--out", str(out)]) == 2
    assert "unknown study field(s) ['kind']" in capsys.readouterr().err
    spec.write_text("[study]\nper_kind = 10\ntarget = 1.5\n")
    assert main(["design-study", str(spec), "--out", str(out)]) == 2
    assert "study.target must be in (0, 1]" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["sliding", "rolling", "tipping"])
def test_size_variants_keep_the_object_on_the_ground_and_the_contact_on_it(kind):
    from ihm_jax.presets import randomized

    base, _ = preset(kind)
    prims, _ = randomized(kind, 64, seed=3, spread=0.3, vary_size=True)
    s = prims.scene
    w, h = np.asarray(s.size).T
    k = w / float(base.scene.size[0])
    assert k.min() < 0.8 and k.max() > 1.2  # sizes do vary
    np.testing.assert_allclose(h / w, float(base.scene.size[1] / base.scene.size[0]))
    np.testing.assert_allclose(np.asarray(s.start)[:, 1], h / 2, rtol=1e-14)  # on the ground
    c = np.asarray(s.contact)
    if kind == "rolling":
        np.testing.assert_allclose(np.hypot(c[:, 0], c[:, 1]), w / 2, rtol=1e-14)  # on the rim
    else:
        np.testing.assert_allclose(c[:, 1], h / 2, rtol=1e-14)  # on the top face
    if kind == "tipping":
        np.testing.assert_allclose(c[:, 0], -w / 2, rtol=1e-14)  # at the corner
    np.testing.assert_allclose(
        np.asarray(s.inertia) / np.asarray(s.mass),
        float(base.scene.inertia / base.scene.mass) * k**2,
        rtol=1e-12,
    )


def test_link_design_gradient_matches_central_differences():
    from ihm_jax.design.links import coverage
    from ihm_jax.presets import randomized

    prims, opts = randomized("tipping", 6, seed=2, spread=0.3)
    n = design_steps(float(prims.durations.sum(1).max()), opts.dt)

    def soft(z):
        return coverage(prims, opts, n, z, (-1.0, 1.0), 0.3)[0]

    z = jnp.array([-0.1, 0.12])
    g = jax.jit(jax.jacfwd(soft))(z)
    f = jax.jit(soft)
    h = 1e-6
    fd = np.array([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(2)])
    assert np.abs(g).max() > 1e-3  # the coverage does depend on the links here
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-7)


def test_link_design_widens_what_a_mechanism_realises():
    """Tipping with c ∈ [−1, 1]; the result is re-checked with plan_batch and numpy."""
    from ihm_jax.design.links import LinkDesign, design_links, scale_links
    from ihm_jax.planner import plan_batch
    from ihm_jax.presets import randomized

    prims, opts = randomized("tipping", 32, seed=0, spread=0.3)
    r = design_links(prims, opts, LinkDesign(c_range=(-1.0, 1.0), iterations=20))
    assert r.history.shape == (20, 4) and r.coverage_after >= r.history[:, 1].max() - 1e-12

    def realised(scale):
        o = dataclasses.replace(
            opts, n_steps=design_steps(float(prims.durations.sum(1).max()), opts.dt)
        )
        p = plan_batch(scale_links(prims, jnp.log(jnp.asarray(scale))), o)
        st, valid = np.asarray(p.status), np.asarray(p.valid)
        ok = (st == StepStatus.OK) | ~valid
        defined = np.asarray(p.c_defined) & (st == StepStatus.OK) & valid
        c = np.asarray(p.c)
        lo = np.where(defined, c, np.inf).min(1)
        hi = np.where(defined, c, -np.inf).max(1)
        return float(np.mean(ok.all(1) & (lo >= -1.0) & (hi <= 1.0)))

    assert realised(np.ones(2)) == pytest.approx(r.coverage_before)
    assert realised(r.scale) == pytest.approx(r.coverage_after)
    assert r.coverage_after >= r.coverage_before + 0.3
    np.testing.assert_allclose(r.lengths, np.array([0.08, 0.05]) * r.scale)


def test_cli_tune_simulates_both_plans(tmp_path):
    """``--simulate``: both plans rolled out in MuJoCo, open and closed loop, in the summary."""
    import json

    from ihm_jax.cli import main

    out = tmp_path / "tune"
    args = ["tune", "--preset", "sliding", "--objective", "peak-torque", "--iterations", "3"]
    assert main([*args, "--simulate", "--no-figures", "--out", str(out)]) == 0
    sim = json.loads((out / "summary.json").read_text())["simulation"]
    for label in ("before", "after"):
        for mode in ("open_loop", "closed_loop"):
            m = sim[label][mode]
            assert m["finite"] and np.isfinite(m["final_position_error_m"])
            assert 0 <= m["contact_loss_fraction"] <= 1


def test_cli_tune_simulates_on_planar_ground_contacts(tmp_path):
    """``--ground-contact planar`` reaches the simulated model: the tipping preset's
    closed loop holds the goal on it (on the solid box it does not, docs/validation.md)."""
    import json

    from ihm_jax.cli import main

    out = tmp_path / "tune"
    args = ["tune", "--preset", "tipping", "--objective", "peak-torque", "--iterations", "2"]
    assert (
        main([*args, "--simulate", "--ground-contact", "planar", "--no-figures", "--out", str(out)])
        == 0
    )
    sim = json.loads((out / "summary.json").read_text())["simulation"]
    assert sim["ground_contact"] == "planar"
    for label in ("before", "after"):
        assert sim[label]["closed_loop"]["final_position_error_m"] < 1e-3
