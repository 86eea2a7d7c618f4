"""Shared test setup: float64 is the reference precision on CPU.

The test process is pinned to one CPU before JAX starts. jaxlib 0.10's CPU kernels for
batched LAPACK calls (getrf, gesdd, trsm) can deadlock when XLA runs them on several
threads (a known problem, see docs/benchmarks.md); on one thread they never did.
Under pytest-xdist (``-n N``) worker k takes the k-th allowed CPU, so the workers
share the machine instead of one core.

Compiled programs go to a persistent compilation cache that the run's processes share:
a program that several tests compile (after the per-test cache drops below) is compiled
once and loaded after that. The folder is new for each run, and removed at its end,
unless ``JAX_COMPILATION_CACHE_DIR`` is set. JAX writes entries without a lock: a worker
that reads one another is still writing warns and compiles the program itself.

The suite is bound by XLA's compile time, so the tests compile with the CPU backend's
code optimisation off (``--xla_backend_optimization_level=0``, appended to
``XLA_FLAGS``) and with XLA:CPU's legacy fusion emitters
(``--xla_cpu_use_fusion_emitters=false``, where the installed XLA knows the flag): one
solver program then compiles in less than half the time. The results are the same up
to rounding (``tests/test_devices.py`` checks one solver batch against XLA's defaults in
a fresh process). ``IHM_JAX_TEST_XLA_OPT=default`` runs the suite with XLA's defaults
instead.
"""

import atexit
import os
import shutil
import subprocess
import sys
import tempfile

OPT_FLAG = "--xla_backend_optimization_level=0"
LEGACY_EMITTERS = "--xla_cpu_use_fusion_emitters=false"


def _xla_knows(flag: str) -> bool:
    """XLA aborts the process on a flag it does not know, so ask a child process."""
    env = {**os.environ, "XLA_FLAGS": flag, "JAX_PLATFORMS": "cpu"}
    code = "import jax.numpy as j; j.zeros(1).block_until_ready()"
    try:
        run = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, timeout=300
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return run.returncode == 0


if os.environ.get("IHM_JAX_TEST_XLA_OPT", "0") != "default":
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:  # the controller (workers inherit it)
        flags = f"{flags} {OPT_FLAG}"
        if "xla_cpu_use_fusion_emitters" not in flags and _xla_knows(LEGACY_EMITTERS):
            flags = f"{flags} {LEGACY_EMITTERS}"
        os.environ["XLA_FLAGS"] = flags.strip()

if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # the controller (workers inherit it)
    _cache = tempfile.mkdtemp(prefix="ihm-jax-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

if hasattr(os, "sched_setaffinity"):
    try:
        # The CPUs allowed before pinning, kept for xdist workers (children inherit the
        # controller's pinned affinity).
        cpus = [int(c) for c in os.environ.get("IHM_JAX_TEST_CPUS", "").split(",") if c]
        if not cpus:
            cpus = sorted(os.sched_getaffinity(0))
            os.environ["IHM_JAX_TEST_CPUS"] = ",".join(map(str, cpus))
        worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")  # gw0, gw1, …
        k = int(worker[2:]) if worker[2:].isdigit() else 0
        os.sched_setaffinity(0, {cpus[k % len(cpus)]})
    except OSError:
        pass

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import gc  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _fresh_compilation_caches():
    """Drop the compiled programs of each test module when it ends.

    The whole suite in one process compiles a few hundred large programs; with all of
    them kept, XLA's CPU compiler crashed (segmentation fault) compiling a later one,
    reproducibly at the same test, which passes in a fresh process.
    """
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture
def drop_compiled_programs():
    """The same after each test, for modules of many large programs (each LP program
    holds the exact line path and the whole IPM): with the module-level drop alone the
    same crash came back in tests/test_lp.py."""
    yield
    jax.clear_caches()


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per CPU allowed at start (the controller is pinned by now)."""
    return max(1, min(4, len(cpus))) if "cpus" in globals() else 1
