"""Random LPs with a planted optimum, for tests and benchmarks.

An optimum is planted by choosing x*, an active set and strictly positive multipliers
on it, then setting ``c = −(Aᵀy + Gᵀz − z_l + z_u)`` so that (x*, y, z, z_l, z_u)
satisfies the KKT conditions exactly. The optimal value is therefore known without a
solver; tests still compare against HiGHS as the independent reference.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RandomLP(NamedTuple):
    """A batch of LPs in the form of :func:`ihm_jax.opt.solve_lp` (numpy, float64)."""

    c: np.ndarray  # (B, n)
    A_eq: np.ndarray  # (B, p, n)
    b_eq: np.ndarray  # (B, p)
    G: np.ndarray  # (B, m, n)
    h: np.ndarray  # (B, m)
    lb: np.ndarray  # (B, n)  -inf where free
    ub: np.ndarray  # (B, n)  +inf where free
    x_star: np.ndarray  # (B, n)
    objective: np.ndarray  # (B,)

    def kwargs(self) -> dict[str, np.ndarray]:
        return dict(
            c=self.c, A_eq=self.A_eq, b_eq=self.b_eq, G=self.G, h=self.h, lb=self.lb, ub=self.ub
        )


def random_feasible_lp(
    batch: int,
    n: int = 10,
    p: int = 9,
    m: int = 10,
    *,
    seed: int = 0,
    free_fraction: float = 0.3,
    nondegenerate: bool = False,
) -> RandomLP:
    """Mechanism-sized random LPs (default n=10, p=9, m=10) with a planted optimum.

    Mixed bounds: a ``free_fraction`` of variables is free, the rest get a lower bound,
    an upper bound or both. At least ``n − p`` constraints are active at x*, so the
    optimum is a vertex for generic data. With ``nondegenerate=True`` exactly ``n − p``
    inequality rows are active and no bound is, so x* is a non-degenerate vertex with
    strictly complementary duals and the solution map is differentiable there.
    """
    rng = np.random.default_rng(seed)
    B = batch
    A = rng.standard_normal((B, p, n))
    G = rng.standard_normal((B, m, n))
    x = rng.standard_normal((B, n))
    b = np.einsum("bpn,bn->bp", A, x)
    kind = rng.choice(4, size=(B, n), p=[free_fraction, *(3 * [(1 - free_fraction) / 3])])
    # 0 free, 1 lower, 2 upper, 3 both
    p_act = 0.0 if nondegenerate else 0.3
    lo_gap = np.where(rng.random((B, n)) < p_act, 0.0, rng.uniform(0.1, 2.0, (B, n)))
    hi_gap = np.where(rng.random((B, n)) < p_act, 0.0, rng.uniform(0.1, 2.0, (B, n)))
    has_lo = (kind == 1) | (kind == 3)
    has_hi = (kind == 2) | (kind == 3)
    hi_gap = np.where(has_lo & has_hi & (lo_gap == 0), np.maximum(hi_gap, 0.1), hi_gap)
    lb = np.where(has_lo, x - lo_gap, -np.inf)
    ub = np.where(has_hi, x + hi_gap, np.inf)
    # Active inequality rows: random, but at least n - p active constraints in total.
    act = rng.random((B, m)) < (0.0 if nondegenerate else 0.4)
    need = n - p if nondegenerate else max(n - p, 1)
    if need > m:
        raise ValueError(f"need m ≥ n − p = {need} inequality rows, got m = {m}")
    act[:, :need] = True
    slack = np.where(act, 0.0, rng.uniform(0.1, 2.0, (B, m)))
    h = np.einsum("bmn,bn->bm", G, x) + slack
    y = rng.standard_normal((B, p))
    z = np.where(act, rng.uniform(0.1, 1.0, (B, m)), 0.0)
    zl = np.where(has_lo & (lo_gap == 0), rng.uniform(0.1, 1.0, (B, n)), 0.0)
    zu = np.where(has_hi & (hi_gap == 0), rng.uniform(0.1, 1.0, (B, n)), 0.0)
    c = -(np.einsum("bpn,bp->bn", A, y) + np.einsum("bmn,bm->bn", G, z) - zl + zu)
    obj = np.einsum("bn,bn->b", c, x)
    return RandomLP(c, A, b, G, h, lb, ub, x, obj)
