r"""Variant index → field values → planned summary, in JAX (jit/vmap/shard_map-safe).

Variant :math:`i` of a spec with grid shape :math:`(n_1, …, n_G)` and :math:`S` samples
is grid point :math:`g = \lfloor i / S \rfloor` (unravelled in C order over the axes)
and draw :math:`s = i \bmod S`. A random field :math:`f` with rule ``uniform = [a, b]``
takes :math:`a + (b - a)\,u`, ``log_uniform`` takes :math:`a\,(b/a)^u`, with
:math:`u \sim U[0, 1)`, a float32 draw (in either precision) from the threefry key
``fold_in(fold_in(key(seed), crc32(f)), i)``:
a pure function of the index, so the values do not depend on how variants are chunked
or on which device plans them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..design.metrics import design_steps, metrics_of_plan
from ..planner import PlanOptions, StepStatus, plan
from .spec import SweepSpec

__all__ = ["VariantSummary", "config_values", "field_values", "plan_variant", "sweep_options"]


class VariantSummary(NamedTuple):
    """What a sweep stores per variant (``steps_*`` only when ``outputs = "full"``)."""

    params: Array  # (F,) the varied fields' values, spec order
    status: Array  # () uint8 StepStatus: OK, or the first failing valid step's status
    failed_steps: Array  # () int32 valid steps whose status is not OK
    peak_torque: Array  # () max |T_i| over the OK steps [N m]
    rms_torque: Array  # () [N m] (design.metrics)
    c_min: Array  # () smallest c = T1/T2 where defined (+inf if nowhere)
    c_max: Array  # () largest (−inf if nowhere)
    finger_margin: Array  # () [N] smallest μN − |F_t| at the finger
    ground_margin: Array  # () [N] same at the ground (sliding: the normal force)
    total_time: Array  # () [s]
    ne_residual: Array  # () max Newton–Euler residual over the OK steps
    steps_tau: Array | None = None  # (n, 2)
    steps_c: Array | None = None  # (n,)
    steps_F23: Array | None = None  # (n, 2) finger force on the object
    steps_F34: Array | None = None  # (n, 2) ground force on the object
    steps_status: Array | None = None  # (n,) uint8


SUMMARY_FIELDS = tuple(f for f in VariantSummary._fields if not f.startswith("steps_"))
STEP_FIELDS = tuple(f for f in VariantSummary._fields if f.startswith("steps_"))


def sweep_options(spec: SweepSpec) -> PlanOptions:
    """The base config's options on the grid that holds the longest variant (+1 padding)."""
    opts = spec.base.options()
    return dataclasses.replace(opts, n_steps=design_steps(spec.max_total_duration(), opts.dt))


def field_values(spec: SweepSpec, i: Array) -> dict[str, Array]:
    """The varied fields' values for variant ``i`` (int), in spec order."""
    out: dict[str, Array] = {}
    g = i // spec.samples
    for f, size in reversed(list(zip(spec.grid_fields, spec.grid_shape))):
        points = jnp.asarray(np.asarray(spec.rule(f).grid(), dtype=np.float64), dtype=float)
        out[f] = points[g % size]
        g = g // size
    key = jax.random.key(spec.seed)
    for f in spec.random_fields:
        r = spec.rule(f)
        k = jax.random.fold_in(jax.random.fold_in(key, spec.field_key(f)), i.astype(jnp.uint32))
        # Drawn in float32 in either precision, so float32 and float64 sweeps sample
        # the same variants (2⁻²³ resolution).
        u = jax.random.uniform(k, dtype=jnp.float32).astype(float)
        if r.uniform is not None:
            lo, hi = r.uniform
            out[f] = lo + (hi - lo) * u
        else:
            lo, hi = r.log_uniform  # type: ignore[misc]
            out[f] = lo * jnp.exp(jnp.log(hi / lo) * u)
    return {f: out[f] for f in spec.fields}


def config_values(spec: SweepSpec, values: dict[str, Array]) -> dict[str, Array]:
    """The config fields the varied values set, with the tied ones.

    A sliding/rolling start carries its path: when ``object.position[0]`` varies, the
    first waypoint equals it and the others move by the same shift (a varied waypoint
    is relative to the base start).
    """
    out = dict(values)
    base = spec.base
    for f in spec.fields:
        tied = spec.tied(f)
        if tied:
            shift = values[f] - base.object.position[0]
            for j, w in enumerate(base.primitive.waypoints):
                t = tied[j]
                out[t] = values[f] if j == 0 else values.get(t, jnp.asarray(w, dtype=float)) + shift
    return out


def plan_variant(spec: SweepSpec, opts: PlanOptions, i: Array) -> VariantSummary:
    """Build, plan and summarise variant ``i`` (one element; vmap for a chunk)."""
    values = field_values(spec, i)
    prim = spec.base.primitive_arrays(config_values(spec, values))
    p = plan(prim, opts)
    m = metrics_of_plan(p, jnp.sum(prim.durations), opts.dt)
    ok = p.valid & (p.status == StepStatus.OK)
    bad = p.valid & ~ok
    first = jnp.argmax(bad)
    status = jnp.where(jnp.any(bad), p.status[first], StepStatus.OK).astype(jnp.uint8)
    summary = VariantSummary(
        params=jnp.stack([values[f] for f in spec.fields]),
        status=status,
        failed_steps=m.n_failed.astype(jnp.int32),
        peak_torque=m.peak_torque,
        rms_torque=m.rms_torque,
        c_min=m.c_min,
        c_max=m.c_max,
        finger_margin=m.finger_margin,
        ground_margin=m.ground_margin,
        total_time=m.total_time,
        ne_residual=jnp.max(jnp.where(ok, p.ne_residual, 0.0)),
    )
    if spec.outputs == "full":
        summary = summary._replace(
            steps_tau=p.tau,
            steps_c=p.c,
            steps_F23=p.F23,
            steps_F34=p.F34,
            steps_status=p.status.astype(jnp.uint8),
        )
    return summary
