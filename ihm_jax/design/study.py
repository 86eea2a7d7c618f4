r"""Transmission-range study: which mechanism ranges [c_min, c_max] a library needs.

For each primitive of a library (random variants of the three thesis primitives,
:func:`ihm_jax.presets.randomized`), the free plan (no transmission constraint) gives
the c(t) = T1/T2 range it uses, :math:`[\underline c_i, \overline c_i]`. A mechanism
with range :math:`[a, b]` *realises* primitive i when the free plan is feasible and
:math:`a \le \underline c_i,\ \overline c_i \le b`; the feasibility map is the fraction
of realised primitives over a grid of (a, b).

This is a sufficient condition: the minimum-torque plan itself fits the range. With
the range imposed as a constraint (``Scene.c_range``) the planner may find other,
costlier torques that fit a narrower range, so the map is a lower bound on what the
planner can do; :func:`check_range` measures the gap on a sample.

The narrowest range covering a fraction p (:func:`narrowest_range`) is exact over the
library: the optimum has :math:`a = \underline c_i` for some i, and for each such a the
best b is the ⌈pN⌉-th smallest :math:`\overline c_j` among the j with
:math:`\underline c_j \ge a` (a heap over the library sorted by :math:`\underline c`).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import params
from ..planner import PlanOptions, Primitive, StepStatus, plan_batch
from ..presets import PRESETS, randomized

__all__ = [
    "CRanges",
    "StudySpec",
    "c_ranges",
    "check_range",
    "feasibility_map",
    "library",
    "narrowest_range",
]


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """A design study: the library and the grid of mechanism ranges.

    Attributes:
      kinds: primitive kinds in the library.
      per_kind: primitives per kind.
      seed, spread: of :func:`ihm_jax.presets.randomized` (factors U(1 ± spread)).
      vary_size: also scale each object's size (and contact, COM height, inertia).
      target: the fraction of the library the recommended range must realise.
      grid: grid points per axis of the feasibility map.
      c_lo, c_hi: axis limits of the map (None: from the library's 1 % / 99 % quantiles).
      chunk: primitives planned per call.
    """

    kinds: tuple[str, ...] = PRESETS
    per_kind: int = 3334
    seed: int = 0
    spread: float = 0.3
    vary_size: bool = True
    target: float = 0.9
    grid: int = 61
    c_lo: float | None = None
    c_hi: float | None = None
    chunk: int = 1024

    def __post_init__(self):
        bad = [k for k in self.kinds if k not in PRESETS]
        if not self.kinds or bad:
            raise ValueError(
                f"study.kinds must be a non-empty subset of {PRESETS}, got {self.kinds}"
            )
        if not (isinstance(self.per_kind, int) and self.per_kind >= 1):
            raise ValueError(f"study.per_kind must be an integer ≥ 1, got {self.per_kind!r}")
        if not (0.0 <= self.spread < 1.0):
            raise ValueError(f"study.spread must be in [0, 1), got {self.spread!r}")
        if not (0.0 < self.target <= 1.0):
            raise ValueError(f"study.target must be in (0, 1], got {self.target!r}")
        if not (isinstance(self.grid, int) and self.grid >= 2):
            raise ValueError(f"study.grid must be an integer ≥ 2, got {self.grid!r}")
        if not (isinstance(self.chunk, int) and self.chunk >= 1):
            raise ValueError(f"study.chunk must be an integer ≥ 1, got {self.chunk!r}")
        lo, hi = self.c_lo, self.c_hi
        for name, v in (("c_lo", lo), ("c_hi", hi)):
            if v is not None and not math.isfinite(v):
                raise ValueError(f"study.{name} must be finite, got {v!r}")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"study.c_lo must be < study.c_hi, got {lo} and {hi}")


class CRanges(NamedTuple):
    """Per-primitive results of the free plans (N primitives)."""

    kind: np.ndarray  # (N,) index into StudySpec.kinds
    c_min: np.ndarray  # (N,) smallest c over the OK steps where c is defined
    c_max: np.ndarray  # (N,)
    feasible: np.ndarray  # (N,) every step of the free plan OK (c_min/c_max may be ±inf)
    status_counts: np.ndarray  # (N, len(StepStatus)) steps per status


def library(spec: StudySpec, kind: str) -> tuple[Primitive, PlanOptions]:
    """The ``spec.per_kind`` random variants of one kind (distinct seed per kind)."""
    seed = spec.seed * 1000 + PRESETS.index(kind)
    return randomized(kind, spec.per_kind, seed=seed, spread=spec.spread, vary_size=spec.vary_size)


def _ranges_chunk(p) -> tuple[np.ndarray, ...]:
    """c range of each plan: ±inf where a loaded step has T2 = 0 (c unbounded there)."""
    st = np.asarray(p.status)
    valid = np.asarray(p.valid)
    ok = st == StepStatus.OK
    defined = np.asarray(p.c_defined) & ok
    tau = np.asarray(p.tau)
    unloaded = np.all(np.abs(tau) <= 1e-9, axis=-1)  # no torque: any c will do
    unbounded = np.any(ok & ~defined & ~unloaded, axis=1)
    c = np.asarray(p.c)
    lo = np.where(defined, c, np.inf).min(axis=1)
    hi = np.where(defined, c, -np.inf).max(axis=1)
    lo = np.where(unbounded, -np.inf, lo)
    hi = np.where(unbounded, np.inf, hi)
    feasible = np.all(ok | ~valid, axis=1)
    counts = np.stack([(st == s).sum(axis=1) for s in StepStatus], axis=1)
    return lo, hi, feasible, counts


def c_ranges(
    spec: StudySpec, progress: Callable[[str], None] | None = None
) -> tuple[CRanges, list[tuple[str, Primitive, PlanOptions]]]:
    """Plan the whole library (free plans, exact path) in chunks; the per-primitive ranges."""
    out = []
    libs = []
    for ki, kind in enumerate(spec.kinds):
        prims, opts = library(spec, kind)
        libs.append((kind, prims, opts))
        n = spec.per_kind
        total = np.asarray(jnp.sum(prims.durations, axis=1))
        from .metrics import design_steps

        o = dataclasses.replace(opts, n_steps=design_steps(float(total.max()), opts.dt))
        for start in range(0, n, spec.chunk):
            stop = min(start + spec.chunk, n)
            idx = np.arange(start, start + spec.chunk).clip(max=n - 1)  # one shape per call
            chunk = jax.tree.map(lambda a, idx=idx: a[idx], prims)
            lo, hi, feas, counts = _ranges_chunk(plan_batch(chunk, o))
            k = stop - start
            out.append((np.full(k, ki), lo[:k], hi[:k], feas[:k], counts[:k]))
            if progress:
                progress(f"{kind}: planned {stop}/{n}")
    cat = [np.concatenate(x) for x in zip(*out)]
    return CRanges(*cat), libs


def feasibility_map(r: CRanges, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) fraction of the library realised by [a_i, b_j] (NaN where a > b)."""
    feas = r.feasible
    N = feas.size
    lo_ok = (r.c_min[None, :] >= a[:, None]) & feas[None, :]  # (A, N)
    hi_ok = (r.c_max[None, :] <= b[:, None]).astype(np.float64)  # (B, N)
    frac = (lo_ok.astype(np.float64) @ hi_ok.T) / N
    return np.where(a[:, None] <= b[None, :], frac, np.nan)


def narrowest_range(r: CRanges, target: float) -> tuple[float, float] | None:
    """The narrowest [a, b] realising ≥ ``target`` of the library; None if impossible."""
    N = r.feasible.size
    k = math.ceil(target * N - 1e-9)
    idx = np.flatnonzero(r.feasible & np.isfinite(r.c_min) & np.isfinite(r.c_max))
    if idx.size < k or k < 1:
        return None
    lo, hi = r.c_min[idx], r.c_max[idx]
    order = np.argsort(-lo, kind="stable")  # decreasing lower ends
    heap: list[float] = []  # max-heap (negated) of the k smallest upper ends seen
    best = None
    for j in order:
        h = float(hi[j])
        if len(heap) < k:
            heapq.heappush(heap, -h)
        elif h < -heap[0]:
            heapq.heapreplace(heap, -h)
        if len(heap) == k:
            a, b = float(lo[j]), -heap[0]
            if best is None or b - a < best[1] - best[0]:
                best = (a, b)
    return best


def check_range(
    prims: Primitive, opts: PlanOptions, c_range: tuple[float, float], realised: np.ndarray
) -> dict:
    """Plan ``prims`` with ``c_range`` imposed; compare with the map's verdicts ``realised``.

    Every primitive the map counts as realised must be feasible under the constraint
    (the free plan satisfies it); the others may or may not be.
    """
    from .metrics import design_steps

    total = float(np.asarray(jnp.sum(prims.durations, axis=1)).max())
    o = dataclasses.replace(opts, n_steps=design_steps(total, opts.dt))
    p = plan_batch(params.replace(prims, {"scene.c_range": c_range}), o)
    st = np.asarray(p.status)
    feas = np.all((st == StepStatus.OK) | ~np.asarray(p.valid), axis=1)
    return {
        "checked": int(feas.size),
        "map_realised": int(realised.sum()),
        "map_realised_but_infeasible": int((realised & ~feas).sum()),
        "feasible_with_constraint": int(feas.sum()),
        "feasible_but_not_in_map": int((feas & ~realised).sum()),
    }
