"""Small dense factorisations written for batches of tiny systems.

Everything here works on one instance (a static-size matrix) and is meant to be
batched with ``jax.vmap``. The Cholesky factorisation is unrolled over the static size
with whole-column (rank-1) updates and static slices: under ``vmap`` every operation is
element-wise over the batch, XLA fuses the loop, and nothing calls LAPACK per matrix.
The LU pair wraps ``jax.scipy.linalg`` (LAPACK getrf on CPU, cuSOLVER/cuBLAS batched on
GPU) for the general, pivoted path. Which is faster where is measured in
``docs/benchmarks.md``.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jax import Array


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
    n = L.shape[-1]
    idx = jnp.arange(n)
    y = b
    for i in range(n):
        yi = y[i] / L[i, i]
        y = jnp.where(idx > i, y - L[:, i] * yi, y).at[i].set(yi)
    x = y
    for i in reversed(range(n)):
        xi = x[i] / L[i, i]
        x = jnp.where(idx < i, x - L[i, :] * xi, x).at[i].set(xi)
    return x


def lu_factor(K: Array) -> tuple[Array, Array]:
    """LU with partial pivoting (LAPACK getrf / cuSOLVER)."""
    return jsl.lu_factor(K)


def lu_solve(fac: tuple[Array, Array], b: Array) -> Array:
    return jsl.lu_solve(fac, b)
