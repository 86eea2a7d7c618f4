"""Small dense factorisations written for batches of tiny systems.

Everything here works on one instance (a static-size matrix) and is meant to be
batched with ``jax.vmap``. Two families are offered so the KKT solve can pick the
faster for the problem size and backend (see ``docs/benchmarks.md``):

* ``ldl_*`` — a quasi-definite LDLᵀ factorisation unrolled over the static size:
  every operation is a scalar operation, so under ``vmap`` the whole factorisation is
  element-wise over the batch and XLA fuses it into a few loops (no batched GEMM,
  no LAPACK call per matrix). Best for N ≲ 24.
* ``lu_*`` — ``jax.scipy.linalg`` LU with partial pivoting, for larger systems.

Quasi-definite matrices ``[[H + δI, Aᵀ], [A, −δI]]`` (H ⪰ 0) have an LDLᵀ
factorisation for every symmetric permutation (Vanderbei, 1995), so no pivoting is
needed; pivots of the wrong sign (rank deficiency, round-off) are replaced by
``sign·δ_dyn`` (dynamic regularisation, as QDLDL/Clarabel do) and the caller refines
iteratively against the unregularised matrix.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jax import Array


def ldl_factor(K: Array, signs: tuple[int, ...], dyn_reg: float) -> tuple[Array, Array]:
    """LDLᵀ of a symmetric quasi-definite matrix, unrolled.

    Args:
      K: (N, N) symmetric; only the lower triangle is read.
      signs: static tuple of ±1, the expected sign of each pivot.
      dyn_reg: magnitude used for a pivot whose sign is wrong or that is tiny.

    Returns:
      L: (N, N) unit lower-triangular; d: (N,) pivots, with ``K ≈ L diag(d) Lᵀ``.
    """
    n = K.shape[-1]
    rows = [[K[i, j] for j in range(i + 1)] for i in range(n)]
    L: list[list[Array]] = [[None] * n for _ in range(n)]  # type: ignore[list-item]
    d: list[Array] = []
    # w[i][k] = L[i][k] * d[k], reused in every later column.
    w: list[list[Array]] = [[None] * n for _ in range(n)]  # type: ignore[list-item]
    for j in range(n):
        dj = rows[j][j]
        for k in range(j):
            dj = dj - L[j][k] * w[j][k]
        sgn = signs[j]
        dj = jnp.where(sgn * dj > dyn_reg, dj, sgn * dyn_reg)
        d.append(dj)
        inv = 1.0 / dj
        for i in range(j + 1, n):
            acc = rows[i][j]
            for k in range(j):
                acc = acc - L[i][k] * w[j][k]
            L[i][j] = acc * inv
            w[i][j] = acc  # = L[i][j] * d[j]
    one = jnp.ones((), K.dtype)
    zero = jnp.zeros((), K.dtype)
    Lmat = jnp.stack(
        [jnp.stack([L[i][j] if j < i else (one if i == j else zero) for j in range(n)]) for i in range(n)]
    )
    return Lmat, jnp.stack(d)


def ldl_solve(L: Array, d: Array, b: Array) -> Array:
    """Solve ``L diag(d) Lᵀ x = b`` for b of shape (N,) or (N, r), unrolled."""
    n = L.shape[-1]
    y: list[Array] = []
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc = acc - L[i, k] * y[k]
        y.append(acc)
    x: list[Array] = [None] * n  # type: ignore[list-item]
    for i in reversed(range(n)):
        acc = y[i] / d[i]
        for k in range(i + 1, n):
            acc = acc - L[k, i] * x[k]
        x[i] = acc
    return jnp.stack(x)


def lu_factor(K: Array) -> tuple[Array, Array]:
    """LU with partial pivoting (LAPACK getrf / cuSOLVER)."""
    return jsl.lu_factor(K)


def lu_solve(fac: tuple[Array, Array], b: Array) -> Array:
    return jsl.lu_solve(fac, b)
