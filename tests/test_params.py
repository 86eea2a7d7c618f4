"""Addressing parameters by key path (ihm_jax.params)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax import params
from ihm_jax.planner import make_model, plan
from ihm_jax.presets import preset, randomized

jax.config.update("jax_enable_x64", True)


def test_addresses_name_every_leaf_once_in_flattening_order():
    prim, opts = preset("sliding")
    names = params.addresses(prim)
    assert len(names) == len(set(names)) == len(jax.tree.leaves(prim))
    assert names[0] == "scene.finger.l1" and "durations" in names and "scene.mass" in names
    for name, leaf in zip(names, jax.tree.leaves(prim)):
        assert params.get(prim, name) is leaf
    # A model's leaves sit under its primitive; the options are static (no address).
    model = make_model(prim, opts)
    assert params.addresses(model) == tuple(f"primitive.{n}" for n in names) + ("coefficients",)


def test_replace_sets_leaves_and_elements_of_one_tree_and_of_a_batch():
    prim, _ = preset("tipping")
    new = params.replace(prim, {"durations[1]": 0.7, "scene.mass": lambda m: 2 * m})
    np.testing.assert_array_equal(new.durations, prim.durations.at[1].set(0.7))
    assert float(new.scene.mass) == 2 * float(prim.scene.mass)
    assert new.scene.finger is not None and params.get(new, "durations[1]") == 0.7
    assert prim.durations[1] != 0.7  # the original is untouched
    batch, _ = randomized("tipping", 3, seed=0)
    nb = params.replace(batch, {"scene.start[1]": lambda y: y + 0.01, "scene.mu_finger": 0.4})
    np.testing.assert_allclose(nb.scene.start[:, 1], batch.scene.start[:, 1] + 0.01)
    np.testing.assert_array_equal(nb.scene.start[:, 0], batch.scene.start[:, 0])
    np.testing.assert_array_equal(nb.scene.mu_finger, np.full(3, 0.4))  # broadcast
    with pytest.raises(ValueError, match=r"did you mean scene\.mass"):
        params.replace(prim, {"scene.mass": 1.0, "scene.mas": 1.0})
    with pytest.raises(ValueError, match="not a leaf"):
        params.get(prim, "scene")


def test_replace_is_differentiable_and_traceable():
    """d Σ τ² / d mass through params.replace equals the central difference."""
    prim, opts = preset("sliding")

    def peak(m):
        p = plan(params.replace(prim, {"scene.mass": m}), opts)
        return jnp.sum(p.tau**2)

    m0 = float(prim.scene.mass)
    g = jax.grad(peak)(jnp.asarray(m0))
    h = 1e-6
    fd = (peak(jnp.asarray(m0 + h)) - peak(jnp.asarray(m0 - h))) / (2 * h)
    assert abs(float(g)) > 1e-3  # not a flat direction
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-6)
    jit = jax.jit(lambda t: params.replace(prim, {"durations[0]": t}).durations)
    np.testing.assert_array_equal(jit(0.25), prim.durations.at[0].set(0.25))
