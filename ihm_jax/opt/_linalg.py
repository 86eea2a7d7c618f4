"""Small dense factorisations written for batches of tiny systems.

Everything here works on one instance (a static-size matrix) and is meant to be
batched with ``jax.vmap``. The Cholesky factorisation is unrolled over the static size
with whole-column (rank-1) updates and static slices: under ``vmap`` every operation is
element-wise over the batch, XLA fuses the loop, and nothing calls LAPACK per matrix.
The LU pair (partial pivoting, for the general path) is written in JAX on the CPU, a
``fori_loop`` of rank-1 updates (the row exchange one of them), so no CPU solver
program calls LAPACK: jaxlib's batched LAPACK kernels can deadlock on a multi-core
CPU. On a GPU it is ``jax.lax.linalg.lu`` (cuSOLVER/cuBLAS batched), which compiles
quickly where large unrolled programs compile too slowly (``docs/benchmarks.md``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax

from . import _ipm


def chol_factor(K: Array, min_pivot: float) -> Array:
    """Lower Cholesky factor of a symmetric positive-definite (N, N) matrix.

    Pivots below ``min_pivot`` (round-off on a nearly singular matrix) are raised to
    it, so the factor is always finite; callers refine against the true matrix.

    Returns:
      L: (N, N) lower-triangular with ``K ≈ L Lᵀ``.
    """
    n = K.shape[-1]
    idx = jnp.arange(n)
    S = K
    cols = []
    for j in range(n):
        piv = jnp.sqrt(jnp.maximum(S[j, j], min_pivot))
        col = jnp.where(idx >= j, S[:, j] / piv, 0.0)
        col = col.at[j].set(piv)
        below = jnp.where(idx > j, col, 0.0)
        S = S - below[:, None] * below[None, :]
        cols.append(col)
    return jnp.stack(cols, axis=1)


def chol_solve(L: Array, b: Array) -> Array:
    """Solve ``L Lᵀ x = b`` for b of shape (N,), unrolled substitutions."""
    return solve_upper(L.T, solve_lower(L, b))


def solve_lower(L: Array, b: Array) -> Array:
    """Solve ``L x = b`` for lower-triangular L (N, N), by unrolled column updates."""
    n = L.shape[-1]
    idx = jnp.arange(n)
    y = b
    for i in range(n):
        yi = y[i] / L[i, i]
        y = jnp.where(idx > i, y - L[:, i] * yi, y).at[i].set(yi)
    return y


def solve_upper(U: Array, b: Array) -> Array:
    """Solve ``U x = b`` for upper-triangular U (N, N), by unrolled column updates."""
    n = U.shape[-1]
    idx = jnp.arange(n)
    x = b
    for i in reversed(range(n)):
        xi = x[i] / U[i, i]
        x = jnp.where(idx < i, x - U[:, i] * xi, x).at[i].set(xi)
    return x


def lu_factor(K: Array) -> tuple[Array, Array]:
    """LU with partial pivoting of an (N, N) matrix, ``K[perm] = L U``: in JAX on the
    CPU (:func:`pivoted_lu`), ``jax.lax.linalg.lu`` elsewhere."""
    return lax.platform_dependent(K, cpu=pivoted_lu, default=_library_lu)


def _library_lu(K: Array) -> tuple[Array, Array]:
    lu, _, perm = lax.linalg.lu(K)
    return lu, perm.astype(jnp.int32)


def pivoted_lu(K: Array) -> tuple[Array, Array]:
    """LU with partial pivoting of an (N, N) matrix, ``K[perm] = L U``, no LAPACK.

    Step k takes the largest remaining entry of column k as pivot and exchanges rows k
    and π by the rank-1 update ``M + (e_k − e_π)(M_π − M_k)ᵀ`` (zero when π = k), so
    under ``vmap`` every operation is element-wise over the batch. The steps are one
    ``fori_loop``, which compiles faster than the unrolled steps and runs as fast
    (docs/benchmarks.md). A zero pivot (an exactly singular K) is left in U; the solve
    then gives non-finite entries, which callers test.

    Returns:
      lu: (N, N) with U on and above the diagonal and L's multipliers (unit diagonal
        implied) below it.
      perm: (N,) int32 row order: ``K[perm] = L U``.
    """
    n = K.shape[-1]
    idx = jnp.arange(n)

    def step(k, state):
        M, perm = state
        col = jnp.where(idx >= k, jnp.abs(M[:, k]), -1.0)
        e = (idx == jnp.argmax(col)).astype(M.dtype)
        ek = (idx == k).astype(M.dtype)
        M = M + jnp.outer(ek - e, e @ M - M[k])
        perm = perm + (ek - e) * (e @ perm - perm[k])
        piv = M[k, k]
        mult = jnp.where(idx > k, M[:, k] / jnp.where(piv == 0, 1.0, piv), 0.0)
        M = M - jnp.outer(mult, jnp.where(idx > k, M[k], 0.0))
        M = jnp.where((idx == k)[None, :] & (idx > k)[:, None], mult[:, None], M)
        return M, perm

    M, perm = lax.fori_loop(0, n, step, (K, idx.astype(K.dtype)))
    return M, perm.astype(jnp.int32)


def lu_solve(fac: tuple[Array, Array], b: Array) -> Array:
    """Solve ``K x = b`` for b of shape (N,) from :func:`lu_factor`'s ``(lu, perm)``: two
    substitutions in ``fori_loop`` on the CPU, ``lax.linalg.triangular_solve`` (cuBLAS)
    elsewhere, where a loop of N dependent steps is N kernel launches."""
    lu, perm = fac
    return lax.platform_dependent(lu, perm, b, cpu=_looped_lu_solve, default=_library_lu_solve)


def _library_lu_solve(lu: Array, perm: Array, b: Array) -> Array:
    y = lax.linalg.triangular_solve(
        lu, b[perm][:, None], left_side=True, lower=True, unit_diagonal=True
    )
    return lax.linalg.triangular_solve(lu, y, left_side=True, lower=False)[:, 0]


def _looped_lu_solve(lu: Array, perm: Array, b: Array) -> Array:
    n = lu.shape[-1]
    unit_lower, upper = jnp.tril(lu, -1) + jnp.eye(n, dtype=lu.dtype), jnp.triu(lu)
    idx = jnp.arange(n)

    def down(i, y):  # L y = b[perm], column by column
        yi = y[i] / unit_lower[i, i]
        return jnp.where(idx > i, y - unit_lower[:, i] * yi, y).at[i].set(yi)

    def up(j, x):  # U x = y, from the last column
        i = n - 1 - j
        xi = x[i] / upper[i, i]
        return jnp.where(idx < i, x - upper[:, i] * xi, x).at[i].set(xi)

    return lax.fori_loop(0, n, up, lax.fori_loop(0, n, down, b[perm]))


def pivoted_qr(M: Array, rank_tol: float, tiny: float):
    """Householder QR with column pivoting of M (n, k): Qᵀ M Π = [T; 0].

    Unrolled over min(n, k) steps (no LAPACK). A step whose pivot column norm is below
    ``rank_tol · max column norm`` is skipped (identity reflector).

    Returns:
      Q: (n, n) orthogonal; its first ``rank`` columns span range(M).
      T: (kk, kk) upper triangular, kk = min(n, k), ``T = (Qᵀ M Π)[:kk]``.
      Pi: (k, kk) one-hot columns: the original column chosen at each step.
      on: (kk,) bool, step j was taken (j < rank).
    """
    n, k = M.shape
    kk = min(n, k)
    dt = M.dtype
    idx = jnp.arange(n)
    R = M
    Q = jnp.eye(n, dtype=dt)
    used = jnp.zeros(k, bool)
    norm0 = jnp.sqrt(jnp.max(jnp.sum(M * M, axis=0))) if k else jnp.zeros((), dt)
    pis, ons = [], []
    for j in range(kk):
        rows = idx >= j
        cn = jnp.sum(jnp.where(rows[:, None], R * R, 0.0), axis=0)
        cn = jnp.where(used, -1.0, cn)
        e = jax.nn.one_hot(jnp.argmax(cn), k, dtype=dt)
        x = jnp.where(rows, R @ e, 0.0)
        xn = jnp.sqrt(jnp.sum(x * x))
        on = xn > rank_tol * jnp.maximum(norm0, tiny)
        sgn = jnp.where(x[j] >= 0, 1.0, -1.0)
        v = x.at[j].add(sgn * xn)
        vn = jnp.sqrt(jnp.sum(v * v))
        v = jnp.where(on, v / jnp.where(on, vn, 1.0), 0.0)
        R = R - 2.0 * jnp.outer(v, v @ R)
        Q = Q - 2.0 * jnp.outer(Q @ v, v)
        used = used | (e > 0)
        pis.append(e)
        ons.append(on)
    if kk == 0:
        return Q, jnp.zeros((0, 0), dt), jnp.zeros((k, 0), dt), jnp.zeros(0, bool)
    Pi = jnp.stack(pis, axis=1)
    T = (R @ Pi)[:kk]
    return Q, jnp.triu(T), Pi, jnp.stack(ons)


def householder_qr(M: Array) -> tuple[Array, Array]:
    """Householder QR of M (n, k), k ≤ n, without pivoting: M = Q [T; 0].

    Unrolled over k steps on shrinking static blocks (no LAPACK). No rank decision is
    made: a rank-deficient M gives a (near) zero diagonal entry of T.

    Returns:
      Q: (n, n) orthogonal; for M of rank k its first k columns span range(M) and the
        rest its orthogonal complement.
      T: (k, k) upper triangular.
    """
    n, k = M.shape
    dt = M.dtype
    R = M
    Q = jnp.eye(n, dtype=dt)
    for j in range(k):
        x = R[j:, j]
        xn = jnp.sqrt(jnp.sum(x * x))
        sgn = jnp.where(x[0] >= 0, 1.0, -1.0)
        v = x.at[0].add(sgn * xn)
        vv = jnp.sum(v * v)
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        Rb = R[j:, j:]
        R = R.at[j:, j:].set(Rb - (beta * v)[:, None] * (v @ Rb)[None, :])
        Qb = Q[:, j:]
        Q = Q.at[:, j:].set(Qb - (Qb @ v)[:, None] * (beta * v)[None, :])
    return Q, jnp.triu(R[:k])


def gauss_jordan_inverse(M: Array, min_pivot: float) -> Array:
    """Inverse of an (N, N) matrix that needs no pivoting (SPD, or triangular with a
    nonzero diagonal), by unrolled Gauss–Jordan: N rank-1 updates, no LAPACK.

    Pivots below ``min_pivot`` in magnitude are raised to it, so the result is finite.
    A solve is then one matrix–vector product, which batches far better on CPU than
    N dependent substitution steps.
    """
    n = M.shape[-1]
    idx = jnp.arange(n)
    for k in range(n):
        p = M[k, k]
        p = jnp.where(jnp.abs(p) >= min_pivot, p, jnp.where(p < 0, -min_pivot, min_pivot))
        row = (M[k, :] / p).at[k].set(1.0 / p)
        col = jnp.where(idx == k, 0.0, M[:, k])
        M = M.at[:, k].set(0.0) - jnp.outer(col, row)
        M = M.at[k, :].set(row)
    return M


class EqualityBasis(NamedTuple):
    """Orthogonal basis of the equality constraints A x = b (p, n), once per solve.

    With Aᵀ Π = Q [T; 0] (pivoted QR, rank r): x = Q w, the first r entries of w are
    fixed by the constraints and the rest (``null``) span null(A).
    """

    Q: Array  # (n, n) orthogonal; first r columns span range(Aᵀ)
    Rr: Array  # (kk, p) w_r = Rr q solves A Q w_r = q on the pivot rows (T⁻ᵀ Πᵀ)
    Ry: Array  # (p, kk) y = Ry g solves Aᵀ y = Q g on the range rows (Π T⁻¹)
    null: Array  # (n,) 1.0 on null(A) directions of Q
    consistent: Array  # () b ∈ range(A) (redundant rows agree)
    b_perp: Array  # (p,) component of b in null(Aᵀ): −b_perp/|b_perp|² is a Farkas y
    full_rank: Array  # () rank min(n, p): null(A) is spanned by the last n − min(n, p) columns


def equality_basis(
    A: Array,
    b: Array,
    rank_tol: float,
    tiny: float,
    feas: float,
    batch_axis: str | None = None,
    used: Array | bool = True,
):
    """:class:`EqualityBasis` of A x = b by unrolled pivoted QRs of Aᵀ and of A.

    The QR of A only tests b ∈ range(A). Rows of full rank (p ≤ n) span ℝᵖ, so it is
    skipped when they are full rank in every element of the vmap ``batch_axis`` whose
    result is ``used`` (False: invalid data, whose solve is discarded).
    """
    p, n = A.shape
    dt = A.dtype
    Q, T, Pi, on = pivoted_qr(A.T, rank_tol, tiny)
    kk = T.shape[0]
    null = jnp.ones(n, dt).at[:kk].set(jnp.where(on, 0.0, 1.0))
    full_rank = jnp.all(on) if kk else jnp.ones((), bool)

    def range_test(b):
        QA, _, _, onA = pivoted_qr(A, rank_tol, tiny)
        rk = jnp.zeros(p, bool).at[: onA.shape[0]].set(onA)
        b_perp = QA @ jnp.where(rk, 0.0, QA.T @ b)
        return jnp.max(jnp.abs(b_perp)) <= feas * (1.0 + jnp.max(jnp.abs(b))), b_perp

    if not p:
        consistent, b_perp = jnp.ones((), bool), b
    elif p <= n:
        consistent, b_perp = _ipm.by_kind(
            full_rank,
            jnp.asarray(used),
            batch_axis,
            lambda b: (jnp.ones((), bool), jnp.zeros_like(b)),
            range_test,
            b,
        )
    else:
        consistent, b_perp = range_test(b)
    # T restricted to the taken steps (a prefix), identity elsewhere, then inverted.
    onf = on.astype(dt)
    Tm = T * onf[:, None] * onf[None, :] + jnp.diag(1.0 - onf)
    Tinv = gauss_jordan_inverse(Tm, tiny) * onf[:, None] * onf[None, :]
    return EqualityBasis(Q, Tinv.T @ Pi.T, Pi @ Tinv, null, consistent, b_perp, full_rank)
