"""Random LPs with a planted optimum, for tests and benchmarks.

An optimum is planted by choosing x*, an active set and strictly positive multipliers
on it, then setting ``c = −(Aᵀy + Gᵀz − z_l + z_u)`` so that (x*, y, z, z_l, z_u)
satisfies the KKT conditions exactly. The optimal value is therefore known without a
solver; tests still compare against HiGHS as the independent reference.
"""

from __future__ import annotations

from typing import NamedTuple, TypedDict

import numpy as np


class LPArrays(TypedDict):
    """The LP arrays of a :class:`RandomLP`, by :func:`ihm_jax.opt.solve_lp`'s argument names."""

    c: np.ndarray
    A_eq: np.ndarray
    b_eq: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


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

    def kwargs(self) -> LPArrays:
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


# ----------------------------------------------------------------------------
# Support-force SOCPs of random grasps


class RandomGrasp(NamedTuple):
    r"""A batch of grasp SOCPs in the form of :func:`ihm_jax.opt.solve_socp` (numpy, float64).

    Variables ``x = (f_1, …, f_K, t)``, ``f_i = (f_x, f_y, f_z)`` in contact i's frame
    (z along the inward normal). For K contact slots, of which the first ``contacts``
    are real (the others have zero wrench columns, so their force does nothing):

    .. math::

        \min t \quad\text{s.t.}\quad \sum_i \begin{bmatrix}R_i\\ [p_i]_\times R_i
        \end{bmatrix} f_i + w = 0,\quad \|(f_x, f_y)_i\| \le \mu_i f_{z,i},\quad
        \|f_i\| \le t,

    i.e. ``A_eq = [A_1 … A_K 0]`` (6, 3K+1), ``b_eq = −w``, cones
    ``q = (3,)·K + (4,)·K`` (friction cones (μf_z, f_x, f_y), then epigraph cones
    (t, f)), ``h = 0``.
    """

    c: np.ndarray  # (B, 3K+1)
    A_eq: np.ndarray  # (B, 6, 3K+1)
    b_eq: np.ndarray  # (B, 6)
    G: np.ndarray  # (B, 7K, 3K+1)
    h: np.ndarray  # (B, 7K)
    contacts: np.ndarray  # (B,) number of real contacts
    mu: np.ndarray  # (B, K) friction coefficients (0 on unused slots)
    f_star: np.ndarray  # (B, K, 3) planted forces (local frames)
    q: tuple[int, ...]  # cone sizes, shared by the batch

    def kwargs(self) -> dict:
        return dict(c=self.c, A_eq=self.A_eq, b_eq=self.b_eq, G=self.G, h=self.h, q=self.q)


def grasp_socp_matrices(mu: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Cone rows for friction coefficients ``mu`` (B, K): ``G`` (B, 7K, 3K+1), ``h`` = 0.

    Friction cone i: ``h − G x = (μ_i f_z, f_x, f_y)``; epigraph cone i:
    ``h − G x = (t, f_x, f_y, f_z)``.
    """
    B, K = mu.shape[0], slots
    n = 3 * K + 1
    G = np.zeros((B, 7 * K, n))
    for i in range(K):
        r, col = 3 * i, 3 * i
        G[:, r, col + 2] = -mu[:, i]
        G[:, r + 1, col] = -1.0
        G[:, r + 2, col + 1] = -1.0
        r = 3 * K + 4 * i
        G[:, r, n - 1] = -1.0
        G[:, r + 1 : r + 4, col : col + 3] = -np.eye(3)
    return G, np.zeros((B, 7 * K))


def _contact_frames(rng, B: int, K: int):
    """Random contact points on a unit sphere and frames R = [t₁ t₂ n] (n inward)."""
    p = rng.standard_normal((B, K, 3))
    p /= np.linalg.norm(p, axis=-1, keepdims=True)
    n = -p  # inward normal
    a = rng.standard_normal((B, K, 3))
    t1 = a - np.sum(a * n, axis=-1, keepdims=True) * n
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    R = np.stack([t1, t2, n], axis=-1)  # columns
    return p, R


def _wrench_matrix(p: np.ndarray, R: np.ndarray, active: np.ndarray) -> np.ndarray:
    """A (B, 6, 3K+1): [R_i; [p_i]× R_i] per active contact, zero columns elsewhere."""
    B, K = p.shape[:2]
    A = np.zeros((B, 6, 3 * K + 1))
    for i in range(K):
        px = np.zeros((B, 3, 3))
        x, y, z = p[:, i, 0], p[:, i, 1], p[:, i, 2]
        px[:, 0, 1], px[:, 0, 2], px[:, 1, 0] = -z, y, z
        px[:, 1, 2], px[:, 2, 0], px[:, 2, 1] = -x, -y, x
        blk = np.concatenate([R[:, i], px @ R[:, i]], axis=1) * active[:, i, None, None]
        A[:, :, 3 * i : 3 * i + 3] = blk
    return A


def _planted_forces(rng, mu, ratio, scale):
    """Forces with f_z = scale and tangential magnitude ratio · μ f_z in a random direction."""
    B, K = mu.shape
    fz = scale
    ang = rng.uniform(0, 2 * np.pi, (B, K))
    ft = ratio * mu * fz
    return np.stack([ft * np.cos(ang), ft * np.sin(ang), fz], axis=-1)


def random_grasp_socp(
    batch: int,
    slots: int = 4,
    *,
    seed: int = 0,
    mu_range: tuple[float, float] = (0.05, 2.0),
    kind: str = "feasible",
) -> RandomGrasp:
    """Random grasps with 1…``slots`` contacts, μ ∈ ``mu_range``, as padded SOCPs.

    ``kind``:

    * ``"feasible"``: planted contact forces f* inside their friction cones (a tenth
      exactly on the cone surface, a tenth with zero force at one contact — the cone
      apex) and the external wrench ``w = −A f*``, so a feasible point is known.
      With one contact A has full column rank and f* is the unique feasible force,
      so ``‖f*‖`` is the optimum (two contacts already allow an internal squeeze).
    * ``"tangential"`` (infeasible): one contact, a planted force with tangential load
      1.1…3 × what μ allows; the balancing force is unique, so no force inside the cone
      balances w.
    * ``"frictionless"`` (infeasible): μ = 0 at every contact and a wrench with a
      tangential component at 1 or 2 contacts (normal forces on the sphere all pass
      through its centre, so they cannot balance the planted moment), or, with 3…K
      contacts, a random wrench (normal forces alone span at most K of the 6 wrench
      directions).
    * ``"pull"`` (infeasible): 3…K contacts whose friction cones all lie in the
      half-space ``d·F > 0`` and an external force along +d: the fingers can only push
      the object further along d.
    """
    rng = np.random.default_rng(seed)
    B, K = batch, slots
    if kind == "tangential":
        k = np.ones(B, int)
    elif kind == "pull":
        k = rng.integers(min(3, K), K + 1, B)
    else:
        k = rng.integers(1, K + 1, B)
    active = np.arange(K)[None, :] < k[:, None]
    mu = np.exp(rng.uniform(np.log(mu_range[0]), np.log(mu_range[1]), (B, K)))
    p, R = _contact_frames(rng, B, K)
    scale = rng.uniform(0.2, 5.0, (B, K))
    ratio = rng.uniform(0.0, 0.95, (B, K))
    if kind == "feasible":
        u = rng.random(B)
        on_surface = u < 0.1
        ratio[on_surface] = 1.0
        apex = (u >= 0.1) & (u < 0.2) & (k >= 2)
        scale[apex, 0] = 0.0
    elif kind == "tangential":
        j = rng.integers(0, k)
        ratio[np.arange(B), j] = rng.uniform(1.1, 3.0, B)
    elif kind == "frictionless":
        mu = np.zeros((B, K))
        ratio = np.ones((B, K))
    elif kind == "pull":
        d = rng.standard_normal((B, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # Normals within 45° of d and μ ≤ 0.8 (cone half-angle < 39°): every cone force
        # F satisfies d·F > 0.
        tilt = rng.standard_normal((B, K, 3)) * 0.3
        nrm = d[:, None, :] + tilt
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        cosang = np.sum(nrm * d[:, None, :], axis=-1)
        nrm = np.where((cosang > np.cos(np.pi / 4))[..., None], nrm, d[:, None, :])
        a = rng.standard_normal((B, K, 3))
        t1 = a - np.sum(a * nrm, axis=-1, keepdims=True) * nrm
        t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
        R = np.stack([t1, np.cross(nrm, t1), nrm], axis=-1)
        p = -nrm
        mu = np.minimum(mu, 0.8)
    else:
        raise ValueError(f"unknown kind {kind!r}")
    mu = np.where(active, mu, 0.0)
    A = _wrench_matrix(p, R, active)
    f = _planted_forces(rng, mu, ratio, scale) * active[..., None]
    if kind == "frictionless":
        f[..., :2] = rng.standard_normal((B, K, 2)) * scale[..., None]
        f *= active[..., None]
    w = -np.einsum("bmn,bn->bm", A[:, :, :-1], f.reshape(B, -1))
    if kind == "frictionless":
        many = k >= 3
        w[many] = rng.standard_normal((int(many.sum()), 6)) * 3.0
    if kind == "pull":
        F = rng.uniform(0.5, 5.0, B)[:, None] * d
        w = np.concatenate([F, np.cross(rng.standard_normal((B, 3)) * 0.1, F)], axis=1)
    G, h = grasp_socp_matrices(mu, K)
    c = np.zeros((B, 3 * K + 1))
    c[:, -1] = 1.0
    return RandomGrasp(c, A, -w, G, h, k, mu, f, (3,) * K + (4,) * K)
