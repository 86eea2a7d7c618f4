"""Adversarial LP and SOCP families for the solver-trust suite (``test_adversarial.py``).

Every LP family is built at one shape, n = 8 variables, p = 3 equality rows and
m = 12 inequality rows (rows a family does not use are absent: h = +inf), so that a
pool of all of them is one batch and each solver option compiles one program. The
truth of each instance comes from its construction (a planted optimum, a planted
Farkas certificate or recession ray); the tests still ask HiGHS and Clarabel.

In the spirit of HiGHS's ``check/TestSpecialLps.cpp`` and Clarabel's and OSQP's
infeasibility tests: degenerate vertices, duplicate and nearly dependent rows,
infeasibility of several constructions, unbounded problems with free and bounded
variables, problems both primal and dual infeasible, free, fixed and empty problems,
each at cost and row scales from 10⁻⁸ to 10⁸.
"""

from __future__ import annotations

import numpy as np

from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

N, P, M = 8, 3, 12
KEYS = ("c", "A_eq", "b_eq", "G", "h", "lb", "ub")
SOLVED, PRIMAL_INFEASIBLE, DUAL_INFEASIBLE = "solved", "primal infeasible", "dual infeasible"


def _planted(k: int, seed: int, m_used: int = 10, **kw) -> dict:
    """Planted-optimum LPs with ``m_used`` inequality rows, the rest absent."""
    lp = random_feasible_lp(k, N, P, m_used, seed=seed, **kw)
    d = {key: np.array(v, float) for key, v in lp.kwargs().items()}
    d["G"] = np.concatenate([d["G"], np.zeros((k, M - m_used, N))], axis=1)
    d["h"] = np.concatenate([d["h"], np.full((k, M - m_used), np.inf)], axis=1)
    d["x_star"] = lp.x_star
    return d


def feasible(k: int, seed: int) -> dict:
    return _planted(k, seed)


def degenerate(k: int, seed: int) -> dict:
    """Primal degenerate: each active row at x* is repeated in an absent row's slot,
    scaled (the vertex has more active rows than variables); a quarter with c = 0 (every
    feasible point is optimal)."""
    rng = np.random.default_rng(seed)
    d = _planted(k, seed)
    x = d["x_star"]
    for i in range(k):
        act = np.flatnonzero(np.abs(d["G"][i, :10] @ x[i] - d["h"][i, :10]) < 1e-12)
        for j, r in enumerate(act[: M - 10]):
            s = rng.uniform(0.5, 2.0)
            d["G"][i, 10 + j], d["h"][i, 10 + j] = s * d["G"][i, r], s * d["h"][i, r]
    d["c"][: k // 4] = 0.0
    return d


def dependent(k: int, seed: int) -> dict:
    """Duplicate equality rows (row 2 = row 0), nearly dependent ones (row 2 = row 0 +
    10⁻⁶ noise, consistent at x*) and duplicate inequality rows, cycled."""
    rng = np.random.default_rng(seed)
    d = _planted(k, seed)
    x = d["x_star"]
    for i in range(k):
        kind = i % 3
        if kind == 0:
            d["A_eq"][i, 2], d["b_eq"][i, 2] = d["A_eq"][i, 0], d["b_eq"][i, 0]
        elif kind == 1:
            d["A_eq"][i, 2] = d["A_eq"][i, 0] + 1e-6 * rng.standard_normal(N)
            d["b_eq"][i, 2] = d["A_eq"][i, 2] @ x[i]
        else:
            d["G"][i, 10:12], d["h"][i, 10:12] = d["G"][i, 0:2], d["h"][i, 0:2]
    return d


def primal_infeasible(k: int, seed: int) -> dict:
    """Four constructions, cycled: two parallel contradictory rows (g·x ≤ h₀ and
    −g·x ≤ −h₀ − δ, δ ∈ [10⁻³, 1]); a redundant but inconsistent equality row; a
    planted Farkas certificate (Aᵀy + Gᵀz = 0, z ≥ 0, bᵀy + hᵀz < 0); contradictory
    bounds and a row (x₀ ≥ 1 by its bound, x₀ ≤ 0 by a row)."""
    rng = np.random.default_rng(seed)
    d = _planted(k, seed)
    for i in range(k):
        kind = i % 4
        if kind == 0:
            d["G"][i, 10] = -d["G"][i, 0]
            d["h"][i, 10] = -d["h"][i, 0] - 10 ** rng.uniform(-3, 0)
        elif kind == 1:
            d["A_eq"][i, 2] = d["A_eq"][i, 0]
            d["b_eq"][i, 2] = d["b_eq"][i, 0] + rng.uniform(0.1, 1.0)
        elif kind == 2:
            d["lb"][i], d["ub"][i] = -np.inf, np.inf
            y = rng.standard_normal(P)
            z = np.r_[1.0, rng.uniform(0.1, 1.0, 9)]
            # Row 0 closes Aᵀy + Gᵀz = 0 (weight 1); h₀ then makes bᵀy + hᵀz < 0.
            d["G"][i, 0] = -(d["A_eq"][i].T @ y + d["G"][i, 1:10].T @ z[1:])
            val = d["b_eq"][i] @ y + d["h"][i, :10] @ z - d["h"][i, 0]
            d["h"][i, 0] = -val - rng.uniform(0.1, 1.0)
        else:
            d["lb"][i, 0], d["ub"][i, 0] = 1.0, np.inf
            d["G"][i, 10] = np.eye(N)[0] * rng.uniform(0.5, 2.0)
            d["h"][i, 10] = 0.0
    return d


def unbounded(k: int, seed: int) -> dict:
    """A planted recession ray r (A r = 0, G r ≤ 0, cᵀr < 0) through a feasible point;
    half with every variable free, half with bounds on the side the ray leaves free."""
    rng = np.random.default_rng(seed)
    d = _planted(k, seed)
    x0 = d["x_star"]
    for i in range(k):
        r = rng.standard_normal(N)
        A = d["A_eq"][i]
        A -= np.outer(A @ r, r) / (r @ r)
        G = d["G"][i, :10]
        G -= np.outer(G @ r + rng.uniform(0.1, 1.0, 10), r) / (r @ r)
        d["b_eq"][i] = A @ x0[i]
        d["h"][i, :10] = G @ x0[i] + rng.uniform(0.0, 1.0, 10)
        c = rng.standard_normal(N)
        d["c"][i] = c - ((c @ r) + rng.uniform(0.1, 1.0)) * r / (r @ r)
        if i % 2:
            d["lb"][i] = np.where(r >= 0, x0[i] - 1.0, -np.inf)
            d["ub"][i] = np.where(r <= 0, x0[i] + 1.0, np.inf)
        else:
            d["lb"][i], d["ub"][i] = -np.inf, np.inf
    return d


def both_infeasible(k: int, seed: int) -> dict:
    """Primal and dual infeasible: contradictory parallel rows in variables 0…6, and a
    free variable x₇ in no constraint with cost −1 (so no dual point exists either)."""
    rng = np.random.default_rng(seed)
    d = primal_infeasible(k, seed)
    for i in range(k):
        d["A_eq"][i, :, 7] = 0.0
        d["G"][i, :, 7] = 0.0
        d["G"][i, 11] = 0.0
        g = np.r_[rng.standard_normal(7), 0.0]
        d["G"][i, 10], d["G"][i, 11] = g, -g
        d["h"][i, 10], d["h"][i, 11] = 1.0, -1.0 - rng.uniform(0.1, 1.0)
        d["lb"][i, 7], d["ub"][i, 7] = -np.inf, np.inf
        d["c"][i, 7] = -1.0
    return d


def free_fixed_empty(k: int, seed: int) -> dict:
    """Cycled: all variables free (planted optimum); half the variables fixed (lb = ub
    at x*); no constraint at all with c = 0 (optimum 0 at any x)."""
    d = _planted(k, seed, nondegenerate=True)
    x = d["x_star"]
    for i in range(k):
        kind = i % 3
        if kind == 0:
            # Free: bounds dropped; the planted rows keep x* optimal only if no bound was
            # active, which nondegenerate planting ensures.
            d["lb"][i], d["ub"][i] = -np.inf, np.inf
        elif kind == 1:
            fix = np.arange(N) % 2 == 0
            d["lb"][i] = np.where(fix, x[i], d["lb"][i])
            d["ub"][i] = np.where(fix, x[i], d["ub"][i])
        else:
            d["c"][i] = 0.0
            d["A_eq"][i], d["b_eq"][i] = 0.0, 0.0
            d["G"][i], d["h"][i] = 0.0, np.inf
            d["lb"][i], d["ub"][i] = -np.inf, np.inf
    return d


FAMILIES = {
    "feasible": feasible,
    "degenerate": degenerate,
    "dependent": dependent,
    "primal_infeasible": primal_infeasible,
    "unbounded": unbounded,
    "both_infeasible": both_infeasible,
    "free_fixed_empty": free_fixed_empty,
}


def lp_pool(per_family: int, seed: int) -> tuple[dict, np.ndarray]:
    """Every family, ``per_family`` each, as one batch, and each instance's family name."""
    parts, names = [], []
    for j, (name, make) in enumerate(FAMILIES.items()):
        parts.append(make(per_family, seed + 101 * j))
        names += [name] * per_family
    pool = {key: np.concatenate([p[key] for p in parts]) for key in KEYS}
    return pool, np.array(names)


def scaled(pool: dict, cost: float = 1.0, rows: float = 1.0, seed: int | None = None) -> dict:
    """``pool`` with c × ``cost`` and every constraint row (with its right-hand side) ×
    ``rows``, or, with ``seed``, × 10^U(−|log₁₀ rows|, |log₁₀ rows|) row by row. The
    same problems: the same optima (× cost) and statuses."""
    d = {key: np.array(v) for key, v in pool.items()}
    d["c"] = d["c"] * cost
    if seed is None:
        ra, rg = rows, rows
    else:
        e = abs(np.log10(rows))
        rng = np.random.default_rng(seed)
        ra = 10 ** rng.uniform(-e, e, d["b_eq"].shape)
        rg = 10 ** rng.uniform(-e, e, d["h"].shape)
    ra, rg = np.broadcast_to(ra, d["b_eq"].shape), np.broadcast_to(rg, d["h"].shape)
    d["A_eq"], d["b_eq"] = d["A_eq"] * ra[..., None], d["b_eq"] * ra
    d["G"] = d["G"] * rg[..., None]
    d["h"] = np.where(np.isfinite(d["h"]), d["h"] * rg, np.inf)
    return d


def socp_pool(per_kind: int, seed: int) -> tuple[dict, tuple[int, ...], np.ndarray]:
    """Grasp SOCPs (4 contact slots): feasible, and infeasible by tangential load, by
    frictionless contacts and by pull (``random_grasp_socp``), plus unbounded ones
    (the grasp's force bound t dropped from the cost's floor: minimise −t with t free
    above, the planted forces feasible). One batch, one cone layout."""
    parts, names = [], []
    for j, kind in enumerate(("feasible", "tangential", "frictionless", "pull")):
        g = random_grasp_socp(per_kind, seed=seed + 7 * j, kind=kind)
        parts.append({key: np.array(getattr(g, key), float) for key in KEYS[:5]})
        names += [kind] * per_kind
        q = g.q
    g = random_grasp_socp(per_kind, seed=seed + 29, kind="feasible")
    ub = {key: np.array(getattr(g, key), float) for key in KEYS[:5]}
    ub["c"] = -ub["c"]  # maximise the force bound t: t ≥ ‖f_i‖ only bounds t below
    parts.append(ub)
    names += ["unbounded"] * per_kind
    pool = {key: np.concatenate([p[key] for p in parts]) for key in KEYS[:5]}
    return pool, q, np.array(names)


def socp_both_infeasible(k: int, seed: int) -> tuple[dict, tuple[int, ...]]:
    """Grasp SOCPs infeasible by ``kind`` (pull, tangential, frictionless in turn) with
    one more variable in no constraint and cost −1: primal and dual infeasible (the
    ray e_last descends, and no point is feasible). One batch, one cone layout."""
    parts = []
    for j, kind in enumerate(("pull", "tangential", "frictionless")):
        g = random_grasp_socp(k, seed=seed + 11 * j, kind=kind)
        d = {key: np.array(getattr(g, key), float) for key in KEYS[:5]}
        d["c"] = np.concatenate([d["c"], -np.ones((k, 1))], axis=1)
        d["A_eq"] = np.concatenate([d["A_eq"], np.zeros((*d["A_eq"].shape[:2], 1))], axis=2)
        d["G"] = np.concatenate([d["G"], np.zeros((*d["G"].shape[:2], 1))], axis=2)
        parts.append(d)
        q = g.q
    return {key: np.concatenate([p[key] for p in parts]) for key in KEYS[:5]}, q


def socp_dependent(k: int, seed: int) -> tuple[dict, tuple[int, ...], np.ndarray]:
    """Grasp SOCPs, feasible then infeasible by pull, with their equality rows 0 and 1
    repeated (row 0 exactly, row 1 × 10³) and, for a quarter of the feasible ones, c = 0
    (every feasible point optimal): rank-deficient, degenerate problems whose statuses
    and optima are those of the originals. Returns the data, the cone sizes and the
    originals' construction names."""
    parts, names = [], []
    for j, kind in enumerate(("feasible", "pull")):
        g = random_grasp_socp(k, seed=seed + 13 * j, kind=kind)
        d = {key: np.array(getattr(g, key), float) for key in KEYS[:5]}
        d["A_eq"] = np.concatenate([d["A_eq"], d["A_eq"][:, :1], 1e3 * d["A_eq"][:, 1:2]], axis=1)
        d["b_eq"] = np.concatenate([d["b_eq"], d["b_eq"][:, :1], 1e3 * d["b_eq"][:, 1:2]], axis=1)
        if kind == "feasible":
            d["c"][: k // 4] = 0.0
        parts.append(d)
        names += [kind] * k
        q = g.q
    return {key: np.concatenate([p[key] for p in parts]) for key in KEYS[:5]}, q, np.array(names)


def socp_scaled(pool: dict, q: tuple[int, ...], cost: float = 1.0, rows: float = 1.0) -> dict:
    """``pool`` with c × ``cost`` and every equality row and every cone block of G (one
    factor per block, which keeps the cone) × ``rows``."""
    d = {key: np.array(v) for key, v in pool.items()}
    d["c"] = d["c"] * cost
    d["A_eq"], d["b_eq"] = d["A_eq"] * rows, d["b_eq"] * rows
    d["G"], d["h"] = d["G"] * rows, d["h"] * rows
    assert sum(q) == d["G"].shape[1]
    return d
