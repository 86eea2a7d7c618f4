r"""Hand design by gradient: finger link lengths that widen what a mechanism can do.

Given a library of primitives and a transmission mechanism with range
:math:`[a, b]`, find link lengths :math:`L_1, L_2`, shared by the whole library (one
hand), that maximise the fraction of primitives it realises. A primitive is realised
when its free plan is feasible and its range :math:`[\underline c, \overline c]` of
:math:`c = T_1/T_2` lies inside :math:`[a, b]`, as in :mod:`ihm_jax.design.study`.

Parametrisation: :math:`L_k = L_k^{(0)} e^{z_k}`, positive by construction. Each link's
COM distance scales with its length, and its inertia about the COM with
:math:`(L_k/L_k^{(0)})^2` (a rod of the same mass). Objective: the mean smooth
coverage

.. math::

    \bar r(z) = \frac1N \sum_i \sigma\!\Big(\frac{\operatorname{asinh}\underline c_i
    - \operatorname{asinh} a}{\tau}\Big)\,
    \sigma\!\Big(\frac{\operatorname{asinh} b - \operatorname{asinh}\overline c_i}
    {\tau}\Big)

over the feasible plans. :math:`\underline c, \overline c` are smooth min and max
(:mod:`ihm_jax.design.metrics`), and :math:`\tau` is a temperature in asinh units,
because c has heavy tails where :math:`T_2 \to 0`. An infeasible plan counts 0 and
gives no gradient. Gradients are forward mode (2 tangents) through the per-step LP
solutions. The optimiser is Adam (optax, ``apply_if_finite``), and the result is the
best iterate by the *exact* coverage (hard counts, no smoothing), evaluated on the
library at every iteration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import params
from ..planner import PlanOptions, Primitive
from . import optimise
from .metrics import Temperatures, design_steps, plan_metrics

__all__ = ["LinkDesign", "LinkDesignResult", "coverage", "design_links", "scale_links"]


@dataclasses.dataclass(frozen=True)
class LinkDesign:
    """Settings of :func:`design_links` (validated on construction).

    Attributes:
      c_range: the mechanism's [a, b] (finite, a < b).
      iterations: Adam iterations.
      learning_rate: Adam step on z = log(L / L0).
      temperature: of the smooth coverage, in asinh(c) units (and of the smooth c min/max).
      max_scale: |z| ≤ log(max_scale): lengths stay within [L0 / s, s L0].
    """

    c_range: tuple[float, float]
    iterations: int = 40
    learning_rate: float = 0.05
    temperature: float = 0.1
    max_scale: float = 1.6

    def __post_init__(self):
        a, b = self.c_range
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"c_range must be finite with a < b, got {self.c_range}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be an integer ≥ 1, got {self.iterations!r}")
        for name in ("learning_rate", "temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.max_scale > 1:
            raise ValueError(f"max_scale must be > 1, got {self.max_scale!r}")


class LinkDesignResult(NamedTuple):
    scale: np.ndarray  # (2,) best L / L0
    lengths: np.ndarray  # (2,) best L1, L2 [m] (of the first primitive's finger)
    coverage_before: float  # exact fraction realised at z = 0
    coverage_after: float  # exact fraction realised at the best iterate
    history: np.ndarray  # (iterations, 4): smooth coverage, exact coverage, scale1, scale2


def scale_links(prims: Primitive, z: jax.Array) -> Primitive:
    """Primitives whose finger links are scaled by e^z (2,): lengths, COMs, rod inertias."""
    k1, k2 = jnp.exp(z[0]), jnp.exp(z[1])
    by = {"l1": k1, "l2": k2, "lc1": k1, "lc2": k2, "i1": k1**2, "i2": k2**2}
    return params.replace(
        prims, {f"scene.finger.{name}": (lambda v, k=k: v * k) for name, k in by.items()}
    )


def coverage(
    prims: Primitive,
    opts: PlanOptions,
    n_steps: int,
    z: jax.Array,
    c_range: tuple[float, float],
    temperature: float | None,
) -> tuple[jax.Array, jax.Array]:
    """(smooth coverage, exact coverage) of a batch of primitives at link scales e^z."""
    temps = Temperatures(c=temperature) if temperature is not None else None
    p = scale_links(prims, z)
    m = jax.vmap(lambda q: plan_metrics(q, opts, n_steps, temps))(p)
    exact = jax.vmap(lambda q: plan_metrics(q, opts, n_steps))(jax.lax.stop_gradient(p))
    a, b = np.arcsinh(c_range[0]), np.arcsinh(c_range[1])
    t = 1.0 if temperature is None else temperature
    lo, hi = jnp.arcsinh(m.c_min), jnp.arcsinh(m.c_max)
    soft = jax.nn.sigmoid((lo - a) / t) * jax.nn.sigmoid((b - hi) / t)
    soft = jnp.where(m.feasible & jnp.isfinite(soft), soft, 0.0)
    hard = exact.feasible & (exact.c_min >= c_range[0]) & (exact.c_max <= c_range[1])
    return jnp.mean(soft), jnp.mean(hard.astype(soft.dtype))


def design_links(
    prims: Primitive,
    opts: PlanOptions,
    design: LinkDesign,
    progress: Callable[[int, float, float], None] | None = None,
) -> LinkDesignResult:
    """Link lengths (shared by the batch) that maximise the realised fraction of ``prims``.

    Args:
      prims: a library of one kind (a leading axis on every leaf), all with the same
        finger at z = 0.
      opts: their plan options.
      design: the mechanism range and optimiser settings.
      progress: called as ``progress(iteration, smooth, exact)`` every 10 iterations.
    """
    T = np.asarray(prims.durations)
    if T.ndim != 2:
        raise ValueError("prims must have a leading batch axis (durations of shape (B, S))")
    n_steps = design_steps(float(T.sum(axis=1).max()), opts.dt)
    bound = float(np.log(design.max_scale))

    def value(z):
        return coverage(prims, opts, n_steps, z, design.c_range, design.temperature)

    def objective(z, _t):  # forward mode: two tangents
        basis = jnp.eye(2, dtype=z.dtype)
        (soft, hard), (tan, _) = jax.vmap(lambda v: jax.jvp(value, (z,), (v,)))(basis)
        return soft[0], hard[0], tan

    tx = optimise.adam(design.learning_rate, maximise=True)  # ascend the coverage
    step = jax.jit(optimise.make_step(objective, tx, project=lambda z: jnp.clip(z, -bound, bound)))
    history = []

    def record(it, rec):
        soft, hard, z = float(rec[0]), float(rec[1]), np.asarray(rec[2])
        history.append([soft, hard, *np.exp(z)])
        if progress and (it % 10 == 0 or it == design.iterations - 1):
            progress(it, soft, hard)

    state = optimise.init_state(tx, jnp.zeros(2), worst=-1.0)
    state = optimise.run(step, state, design.iterations, on_iteration=record)
    best_z, best_hard = state.best_params, float(state.best_score)
    before = float(jax.jit(value)(jnp.zeros(2))[1])
    f = jax.tree.map(lambda a: a[0], prims.scene.finger)
    scale = np.exp(np.asarray(best_z))
    lengths = np.array([float(f.l1), float(f.l2)]) * scale
    return LinkDesignResult(scale, lengths, before, best_hard, np.asarray(history))
