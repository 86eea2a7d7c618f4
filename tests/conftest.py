"""Shared test setup: float64 is the reference precision on CPU.

The test process is pinned to one CPU before JAX starts. jaxlib 0.10's CPU kernels for
batched LAPACK calls (getrf, gesdd, trsm) can deadlock when XLA runs them on several
threads (a known problem, see docs/benchmarks.md); on one thread they never did.
"""

import os

if hasattr(os, "sched_setaffinity"):
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except OSError:
        pass

import jax

jax.config.update("jax_enable_x64", True)
