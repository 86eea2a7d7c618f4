"""Boundary checks of LP/SOCP data: shapes and batch axes (:func:`batch_arrays`) and
the optional value validation (Python level, concrete arrays only)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


class LPInputError(ValueError):
    """Invalid LP data, naming the offending array and index."""


def concrete(arrays: dict, error: type[ValueError], result: str) -> dict[str, np.ndarray]:
    """The given (non-None) arrays as float NumPy arrays; a traced one raises ``error``."""
    out = {}
    for name, a in arrays.items():
        if a is None:
            continue
        try:
            out[name] = np.asarray(a, dtype=float)
        except Exception as e:  # traced values have no concrete data
            raise error(
                f"{name} cannot be validated (is it a traced value? pass validate=False "
                f"inside jit/vmap and read {result}.status instead)"
            ) from e
    return out


def iteration_cap(max_iter) -> np.int32:
    """``max_iter`` as the traced int32 the solvers take (an integer in [0, 2³¹))."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer):
        raise ValueError(f"max_iter must be an integer, got {max_iter!r}")
    if not 0 <= max_iter < 2**31:
        raise ValueError(f"max_iter must be in [0, 2**31), got {max_iter}")
    return np.int32(max_iter)


def is_integer(v) -> bool:
    """``v`` is a Python or NumPy integer (not a bool, not a float of integral value)."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def whole_number(name: str, v, low: int = 0) -> int:
    """``v`` as an int ≥ ``low``; a float, a bool or anything else raises, naming ``name``."""
    if not is_integer(v):
        raise ValueError(f"{name} must be an integer, got {v!r}")
    if v < low:
        raise ValueError(f"{name} must be ≥ {low}, got {v}")
    return int(v)


def check_options(tols: dict, *, refine, ruiz_iters) -> None:
    """Raise ``ValueError`` naming the first bad solver option: a tolerance that is not
    None or a finite number > 0, or an iteration count that is not an integer ≥ 0."""
    for name, v in tols.items():
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise ValueError(f"{name} must be a number > 0 or None, got {v!r}")
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0 or None, got {v!r}")
    whole_number("refine", refine)
    whole_number("ruiz_iters", ruiz_iters)


def first_bad(
    name: str, v: np.ndarray, bad: np.ndarray, error: type[ValueError] = LPInputError, why=""
) -> None:
    """Raise ``error`` naming the first entry of ``v`` where ``bad`` holds."""
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise error(f"{name}{list(idx)} = {v[idx]!r} is not allowed{why}")


def validate_lp(*, c, A_eq=None, b_eq=None, G=None, h=None, lb=None, ub=None) -> None:
    """Raise :class:`LPInputError` for the first NaN/inf that makes the LP meaningless.

    Allowed: ``h = +inf`` (row dropped), ``lb = -inf``, ``ub = +inf``.
    Not allowed: any NaN; inf in c, A_eq, b_eq, G; ``h = -inf``; ``lb = +inf``;
    ``ub = -inf``; ``lb > ub``.
    """
    arrays = {"c": c, "A_eq": A_eq, "b_eq": b_eq, "G": G, "h": h, "lb": lb, "ub": ub}
    for name, v in concrete(arrays, LPInputError, "LPSolution").items():
        if name in ("c", "A_eq", "b_eq", "G"):
            first_bad(name, v, ~np.isfinite(v))
        elif name == "h":
            first_bad(name, v, np.isnan(v) | (v == -np.inf))
        elif name == "lb":
            first_bad(name, v, np.isnan(v) | (v == np.inf))
        else:
            first_bad(name, v, np.isnan(v) | (v == -np.inf))
    if lb is not None and ub is not None:
        lo, hi = np.broadcast_arrays(np.asarray(lb, float), np.asarray(ub, float))
        bad = lo > hi
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise LPInputError(f"lb{list(idx)} = {lo[idx]} > ub{list(idx)} = {hi[idx]}")


def prepare(c, A_eq, b_eq, G, h, *, rows: str, bounds=None):
    """The blocks of ``min cᵀx s.t. A_eq x = b_eq, G x ⋯ h`` (and ``lb ≤ x ≤ ub`` where
    ``bounds = (lb, ub)``): omitted ones filled in, shapes checked, batch axes flattened.

    ``rows`` names G's rows in error messages. Returns :func:`batch_arrays`'s
    (arrays, axes, batch_shape), arrays ordered c, A_eq, b_eq, G, h[, lb, ub].
    """
    given = _as_arrays(c, A_eq, b_eq, G, h, *(bounds or ()))
    c, A_eq, b_eq, G, h = given[:5]
    if np.ndim(c) < 1:
        raise ValueError(f"c must have shape (..., n), got {np.shape(c)}")
    dt = solve_dtype(given)
    n = np.shape(c)[-1]
    if n == 0:
        raise ValueError(f"c has no variables (shape {np.shape(c)}): n must be ≥ 1")
    if (A_eq is None) != (b_eq is None):
        raise ValueError("A_eq and b_eq must be given together")
    if (G is None) != (h is None):
        raise ValueError("G and h must be given together")
    named = {
        "c": c,
        "A_eq": np.zeros((0, n), dt) if A_eq is None else A_eq,
        "b_eq": np.zeros((0,), dt) if b_eq is None else b_eq,
        "G": np.zeros((0, n), dt) if G is None else G,
        "h": np.zeros((0,), dt) if h is None else h,
    }
    p, m = _row_count(named["A_eq"]), _row_count(named["G"])
    expect = {"c": (n,), "A_eq": (p, n), "b_eq": (p,), "G": (m, n), "h": (m,)}
    if bounds is not None:
        lb, ub = given[5:]
        named["lb"] = np.full((n,), -np.inf, dt) if lb is None else lb
        named["ub"] = np.full((n,), np.inf, dt) if ub is None else ub
        expect |= {"lb": (n,), "ub": (n,)}
    return batch_arrays(named, expect, dt, rows)


def solve_dtype(arrays) -> np.dtype:
    """The floating dtype a solve runs in: the promoted type of the floating arrays
    (at least float32); integer and boolean arrays take any floating one's type, and
    all-integer data JAX's default float (float64 with ``jax_enable_x64``)."""
    floats = [a.dtype for a in arrays if a is not None and jnp.issubdtype(a.dtype, jnp.inexact)]
    if not floats:
        return jnp.dtype(jnp.zeros(()).dtype)
    dt = jnp.result_type(*floats, jnp.float32)
    if not jnp.issubdtype(dt, jnp.floating):
        raise ValueError(f"complex data are not supported (dtype {dt})")
    return dt


def batch_arrays(named: dict, expect: dict[str, tuple[int, ...]], dt, rows: str):
    """Check the core shapes, broadcast the leading batch axes and flatten them to one.

    Args:
      named: name → array (any leading batch axes, then the core shape).
      expect: name → core shape.
      dt: the common floating dtype.
      rows: what the m rows are called, for the error message.

    Returns:
      (arrays, axes, batch_shape): per name, a (B, *core) array with axis 0 (B the
      product of ``batch_shape``) or, for an array without batch axes, the array with
      axis None. Host (NumPy) data stay on the host, so that a call pays one transfer;
      JAX arrays and tracers go through ``jnp``, and only where a cast, a broadcast or a
      reshape is needed.
    """
    named = {k: _as_dtype(a, dt) for k, a in named.items()}
    core = {k: len(v) for k, v in expect.items()}
    for k, a in named.items():
        if a.ndim < core[k]:
            raise ValueError(f"{k} must have at least {core[k]} dimension(s), got shape {a.shape}")
    for k, a in named.items():
        if a.shape[a.ndim - core[k] :] != expect[k]:
            n, p, m = expect["c"][0], expect["A_eq"][0], expect["G"][0]
            raise ValueError(
                f"{k} has core shape {a.shape[a.ndim - core[k] :]}, expected {expect[k]} "
                f"(n={n} variables, p={p} equalities, m={m} {rows})"
            )
    leads = {k: a.shape[: a.ndim - core[k]] for k, a in named.items()}
    try:
        batch_shape = tuple(np.broadcast_shapes(*leads.values()))
    except ValueError as e:
        raise ValueError(f"batch axes do not broadcast: {leads}") from e
    B = int(np.prod(batch_shape)) if batch_shape else 0
    arrays: list = []
    axes: list[int | None] = []
    for k, a in named.items():
        if not leads[k]:
            arrays.append(a)
            axes.append(None)
            continue
        full, flat = batch_shape + expect[k], (B,) + expect[k]
        if a.shape != full:
            a = np.broadcast_to(a, full) if isinstance(a, np.ndarray) else jnp.broadcast_to(a, full)
        arrays.append(a if a.shape == flat else a.reshape(flat))
        axes.append(0)
    return arrays, axes, batch_shape


def _as_arrays(*xs) -> tuple:
    """Each argument unchanged if it is None or has a dtype, else as a NumPy array
    (nested lists, scalars)."""
    return tuple(x if x is None or hasattr(x, "dtype") else np.asarray(x) for x in xs)


def _row_count(a) -> int:
    """Rows of a (..., m, n) matrix (0 if it has fewer than 2 axes: rejected later)."""
    return np.shape(a)[-2] if np.ndim(a) >= 2 else 0


def _as_dtype(a, dt):
    """``a`` as an array of dtype ``dt``: a JAX array (or tracer) cast only if needed,
    anything else as a NumPy array."""
    if isinstance(a, jax.Array):
        return a if a.dtype == dt else a.astype(dt)
    return np.asarray(a, dtype=dt)
