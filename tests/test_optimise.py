"""The design studies' optimisation loop (ihm_jax.design.optimise) against plain optax
loops written out here, and its non-finite handling step by step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ihm_jax.design import optimise

A = jnp.array([0.3, -1.2, 2.0])


def _quadratic(z, t):
    """(value, score, grad) of ½‖z − A‖² (score: the value)."""
    v, g = jax.value_and_grad(lambda z: 0.5 * jnp.sum((z - A) ** 2))(z)
    return v, v, g


def test_the_loop_is_optax_adam_with_its_mask_bounds_and_best_iterate():
    """Minimise a quadratic with the third parameter frozen and the first clipped at 0:
    the iterates equal a plain optax loop's (Adam on the masked gradient, then the
    update masked and the box projection), and the best iterate is the lowest value's."""
    mask = jnp.array([1.0, 1.0, 0.0])
    lo, hi = jnp.array([-5.0, -5.0, -5.0]), jnp.array([0.0, 5.0, 5.0])
    tx = optimise.adam(0.1, mask=mask)
    project = lambda z: optax.projections.projection_box(z, lo, hi)  # noqa: E731
    step = jax.jit(optimise.make_step(_quadratic, tx, project=project, maximise_score=False))
    seen = []
    state = optimise.init_state(tx, jnp.zeros(3), worst=jnp.inf)
    state = optimise.run(step, state, 50, on_iteration=lambda i, r: seen.append(r))
    # The reference, written out.
    ref = optax.adam(0.1)
    z, s = jnp.zeros(3), ref.init(jnp.zeros(3))
    values = []
    for _ in range(50):
        v, _, g = _quadratic(z, 0.0)
        values.append(float(v))
        u, s = ref.update(g * mask, s, z)
        z = jnp.clip(z + u * mask, lo, hi)
    np.testing.assert_allclose(np.asarray(state.params), np.asarray(z), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose([float(r[0]) for r in seen], values, rtol=1e-14)
    assert float(state.params[2]) == 0.0 and float(state.params[0]) <= 0.0  # frozen, clipped
    k = int(np.argmin(values))
    np.testing.assert_array_equal(np.asarray(state.best_params), np.asarray(seen[k][2]))
    assert float(state.best_score) == min(values) and int(state.rejected) == 0


def test_maximise_ascends_and_a_schedule_reaches_the_objective():
    """maximise=True ascends −½‖z − A‖² (scale(−1) before Adam); the objective sees the
    schedule's value at each iteration."""
    temps = []

    def objective(z, t):
        temps.append(t)
        v, g = jax.value_and_grad(lambda z: -0.5 * jnp.sum((z - A) ** 2))(z)
        return v, v, g

    tx = optimise.adam(0.2, maximise=True)
    state = optimise.init_state(tx, jnp.zeros(3), worst=-jnp.inf)
    sched = optax.exponential_decay(1.0, 9, 0.1)
    state = optimise.run(optimise.make_step(objective, tx), state, 10, schedule=sched)
    assert float(jnp.sum((state.params - A) ** 2)) < float(jnp.sum(A**2))
    np.testing.assert_allclose([float(t) for t in temps], 0.1 ** (np.arange(10) / 9), rtol=1e-12)


def test_a_nonfinite_gradient_is_skipped_or_retreats():
    """ "skip": the iterate stays and Adam's state is kept. "retreat": the iterate moves
    halfway back to the last one with a finite gradient, later steps are halved, and
    Adam's state is kept; both count the iteration as rejected. A NaN score never
    becomes the best."""
    bad = {2}

    def objective(z, t):
        v, _, g = _quadratic(z, t)
        nan = jnp.where(t == 2, jnp.nan, 0.0)  # iteration 2 is infeasible
        return v + nan, v + nan, g + nan

    for mode in ("skip", "retreat"):
        tx = optimise.adam(0.1, on_nonfinite=mode)
        step = optimise.make_step(objective, tx, maximise_score=False)
        state = optimise.init_state(tx, jnp.zeros(3), worst=jnp.inf)
        zs = []
        for i in range(4):
            zs.append(np.asarray(state.params))
            state, _ = step(state, float(i))
        zs.append(np.asarray(state.params))
        assert int(state.rejected) == len(bad)
        assert np.isfinite(float(state.best_score))
        if mode == "skip":
            np.testing.assert_array_equal(zs[3], zs[2])
        else:
            np.testing.assert_allclose(zs[3], zs[2] + 0.5 * (zs[1] - zs[2]), rtol=1e-15)
            # The next (finite) step is Adam's step from the kept state, scaled by ½.
            ref = optax.adam(0.1)
            s = ref.init(jnp.zeros(3))
            for z in zs[:2]:
                _, s = ref.update(_quadratic(jnp.asarray(z), 0.0)[2], s, jnp.asarray(z))
            u, _ = ref.update(_quadratic(jnp.asarray(zs[3]), 0.0)[2], s, jnp.asarray(zs[3]))
            np.testing.assert_allclose(zs[4], zs[3] + 0.5 * np.asarray(u), rtol=1e-14)


def test_options_are_checked():
    with pytest.raises(ValueError, match="on_nonfinite"):
        optimise.adam(0.1, on_nonfinite="ignore")
    tx = optimise.retreat_if_nonfinite(optax.adam(0.1))
    with pytest.raises(ValueError, match="parameters"):
        tx.update(jnp.zeros(2), tx.init(jnp.zeros(2)))
