"""Batches spread over several local devices (``ihm_jax._devices``).

The test process has one CPU device; the multi-device checks run in a fresh
interpreter with two (``use_cpu_cores(2)``) and compare every spread result with the
same call kept on one device.
"""

import subprocess
import sys
import textwrap
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax import _devices, split_batch, use_cpu_cores
from ihm_jax.opt import solve_lp
from ihm_jax.opt.problems import random_feasible_lp

from .fresh import DEVICE_COUNT, SUITE_COMPILE, env, run_ok


def test_one_device_never_spreads():
    assert jax.local_device_count() == 1
    assert _devices.shard_count([jnp.zeros(3)], 10_000, 1, None) == 1


def test_split_batch_refuses_what_it_cannot_split():
    with pytest.raises(ValueError, match=r"got shapes \[\(2,\), \(4, 2\)\]"):
        split_batch({"a": np.ones((4, 2)), "b": np.ones(2)})
    with pytest.raises(ValueError, match="same leading batch axis"):
        split_batch({"a": np.float64(1.0)})
    with pytest.raises(ValueError, match="devices must be None or an integer"):
        split_batch({"a": np.ones(4)}, devices=0)
    one = split_batch({"a": np.ones(3)})  # one device: one block
    assert one["a"].shape == (3,)


@pytest.mark.parametrize("bad", [0, -1, True, 1.5, "2"])
def test_bad_device_counts_are_refused(bad):
    with pytest.raises(ValueError, match="devices must be"):
        solve_lp(c=jnp.ones((4, 2)), lb=jnp.zeros(2), devices=bad)
    with pytest.raises(ValueError, match="n must be"):
        use_cpu_cores(bad)


def test_use_cpu_cores_after_start_warns_and_changes_nothing():
    jnp.zeros(1).block_until_ready()  # the backend has started
    with pytest.warns(UserWarning, match="already started"):
        assert use_cpu_cores(2) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert use_cpu_cores(2, warn=False) == 1


def test_use_cpu_cores_defers_to_xla_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    assert use_cpu_cores() == 3  # the flag decides; nothing is changed


@pytest.mark.parametrize("unit", [None, 64, 100, 128])
def test_bucket_sizes_pad_little_and_are_few(unit):
    u = unit or 1
    sizes = [_devices.bucket_size(b, unit) for b in range(1, 70_001)]
    prev = 0
    for b, s in enumerate(sizes, start=1):
        assert s >= b, (b, s)  # never smaller, and monotone where bucketed
        assert s >= prev or b == _devices.BUCKET_MAX + 1, (b, s)
        prev = s
        chunks = -(-b // u) * u  # what a chunked solve pads to anyway
        if b <= u:
            assert s == min(1 << (b - 1).bit_length(), u), (b, s)  # ≤ one chunk
        elif b <= 128:
            assert s % u == 0 and s <= max(chunks, 2 * b), (b, s)
        elif b <= _devices.BUCKET_MAX:
            assert s % u == 0 and s <= max(chunks, -(-(b * 9 // 8 + 1) // u) * u), (b, s)
        else:
            assert s == b
    # 8 sizes per octave: from 10³ to 10⁴ elements, at most 8 · log2(10) + 1 programs.
    assert len(set(sizes[999:10_000])) <= 28


def test_nearby_batch_sizes_share_one_compiled_program():
    from ihm_jax.opt import _lp
    from ihm_jax.opt.problems import random_feasible_lp

    lp = random_feasible_lp(7, 4, 2, 3, seed=4)
    kw = lp.kwargs()
    first = solve_lp(**{k: v[:5] for k, v in kw.items()})  # 5 → bucket of 8
    before = _lp._solve_batched._cache_size()
    seven = solve_lp(**kw)
    assert _lp._solve_batched._cache_size() == before
    assert seven.x.shape == (7, 4) and first.x.shape == (5, 4)
    # The padding (copies of element 0) changes no element's result: same bits.
    for f in ("x", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(
            np.asarray(getattr(first, f)), np.asarray(getattr(seven, f))[:5]
        )
    for i in (0, 6):  # and one LP alone gives the same solution
        one = solve_lp(**{k: v[i] for k, v in kw.items()})
        np.testing.assert_allclose(np.asarray(one.x), np.asarray(seven.x)[i], rtol=1e-9, atol=1e-9)


SPREAD = textwrap.dedent(
    """
    import jax
    from ihm_jax import use_cpu_cores
    assert use_cpu_cores(2) == 2
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    from ihm_jax.opt import LPStatus, solve_lp, solve_socp
    from ihm_jax.opt.problems import random_feasible_lp

    def same(a, b, tol):
        sa, sb = np.asarray(a.status), np.asarray(b.status)
        assert (sa == sb).all(), (sa != sb).sum()
        ok = sa == 0
        for f in ("x", "objective"):
            d = np.abs(np.asarray(getattr(a, f)) - np.asarray(getattr(b, f)))[ok]
            assert d.max() <= tol, (f, d.max())

    # LPs: 301 = 2 shards of ≥ 128 with one padded element.
    P = random_feasible_lp(301, n=4, p=2, m=3, seed=3)
    kw = {k: jnp.asarray(v) for k, v in P.kwargs().items()}
    kw["c"] = kw["c"].at[5, 0].set(jnp.nan)  # a poisoned element stays local to itself
    one, two = solve_lp(**kw, devices=1), solve_lp(**kw)
    assert len(two.x.sharding.device_set) == 2  # really spread
    assert int(two.status[5]) == LPStatus.INVALID_INPUT and two.x.shape == (301, 4)
    assert (np.asarray(two.status) == 0).sum() == 300
    same(one, two, 1e-8)
    # A 2-D batch shape, data committed to one device, and a traced call (one device).
    grid = solve_lp(**{k: v.reshape(7, 43, *v.shape[1:]) for k, v in kw.items()})
    same(one, type(grid)(*(f.reshape(301, *f.shape[2:]) for f in grid)), 1e-8)
    # Data committed to a device stay there; calls inside a caller's jit (traced data or
    # captured constants) stay on one device.
    d1 = jax.devices()[1]
    on1 = solve_lp(**{k: jax.device_put(v, d1) for k, v in kw.items()})
    assert on1.x.devices() == {d1}
    same(one, on1, 1e-8)
    traced = jax.jit(lambda c: solve_lp(**{**kw, "c": c}).objective)(kw["c"])
    ok = np.asarray(one.status) == 0
    assert np.abs(np.asarray(traced) - np.asarray(one.objective))[ok].max() <= 1e-8
    y1 = jax.device_put(jnp.ones(301), d1)
    captured = jax.jit(lambda y: solve_lp(**kw).objective + y)(y1)
    assert captured.devices() == {d1}
    assert np.abs(np.asarray(captured) - 1 - np.asarray(one.objective))[ok].max() <= 1e-8

    # A batch already split over both devices (under a mesh of the caller's, with either
    # axis type) runs where it lies: nothing is padded, placed or cut, and each LP's
    # result is bit-identical to the spread call's (384 = the bucket of 301, so the
    # same program runs; the extra 83 LPs take the place of the padding).
    from jax.sharding import AxisType, NamedSharding, PartitionSpec
    from ihm_jax import _devices
    both = {k: jnp.concatenate([v, v[:83]]) for k, v in kw.items()}
    place, cut = _devices._pad_and_place, _devices._cutter
    for kind in (AxisType.Explicit, AxisType.Auto):
        mesh = jax.make_mesh((2,), ("b",), axis_types=(kind,))
        blocks = NamedSharding(mesh, PartitionSpec("b"))
        split = {k: jax.device_put(v, blocks) for k, v in both.items()}
        split["lb"] = jax.device_put(both["lb"][0], NamedSharding(mesh, PartitionSpec()))  # shared
        _devices._pad_and_place = _devices._cutter = None  # any copy or cut would fail
        try:
            got = solve_lp(**split)
        finally:
            _devices._pad_and_place, _devices._cutter = place, cut
        assert got.x.shape == (384, 4) and len(got.x.sharding.device_set) == 2
        ref = solve_lp(**{**kw, "lb": kw["lb"][0]})
        for f in ("x", "objective", "status", "iterations"):
            g, r = np.asarray(getattr(got, f)), np.asarray(getattr(ref, f))
            np.testing.assert_array_equal(g[:301], r)
    # Inside a caller's jit, data split over Explicit axes are refused with a clear error.
    ex = jax.make_mesh((2,), ("b",), axis_types=(AxisType.Explicit,))
    ex_blocks = NamedSharding(ex, PartitionSpec("b"))
    ex_split = {k: jax.device_put(v[:8], ex_blocks) for k, v in kw.items()}
    try:
        jax.jit(lambda d: solve_lp(**d).objective)(ex_split)
        raise AssertionError("Explicit split data accepted under jit")
    except ValueError as e:
        assert "Explicit axes" in str(e), e
    # Split data the call may not use as they lie (devices=1) are gathered first.
    split = {k: jax.device_put(v, blocks) for k, v in both.items()}
    lone = solve_lp(**split, devices=1)
    assert len(lone.x.sharding.device_set) == 1
    np.testing.assert_array_equal(np.asarray(lone.objective)[:301], np.asarray(one.objective))

    # Host data placed block by block equal the padded batch, also where a block holds
    # padding only; shared arrays are replicated.
    for rows, size in ((3, 8), (5, 8), (8, 8)):
        a, s = np.arange(rows * 2.0).reshape(rows, 2), np.arange(3.0)
        got = _devices._host_blocks([a, s], (0, None), size, 2)
        want = _devices.pad_batch([a, s], (0, None), size)
        for g, w in zip(got, want):
            assert len(g.sharding.device_set) == 2
            np.testing.assert_array_equal(np.asarray(g), w)

    # SOCPs, 2 shards of 64: min cᵀx s.t. ‖x‖ ≤ 1, optimum −‖c‖.
    c = np.random.default_rng(1).standard_normal((130, 2))
    G = np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0]])
    sa = solve_socp(c=c, G=G, h=np.array([1.0, 0.0, 0.0]), q=(3,), chunk=64, devices=1)
    sb = solve_socp(c=c, G=G, h=np.array([1.0, 0.0, 0.0]), q=(3,), chunk=64)
    assert len(sb.x.sharding.device_set) == 2
    same(sa, sb, 1e-8)
    assert np.abs(np.asarray(sb.objective) + np.linalg.norm(c, axis=1)).max() <= 1e-7

    # Plans: 3 primitives in chunks of 1 = 2 shards, one padded.
    from ihm_jax.planner import plan_batch
    from ihm_jax.presets import randomized
    prims, opts = randomized("sliding", 3, seed=2)
    pa, pb = plan_batch(prims, opts, chunk=1, devices=1), plan_batch(prims, opts, chunk=1)
    assert pb.tau.shape == pa.tau.shape
    for a, b in zip(pa.steps().values(), pb.steps().values()):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-12)
    # The same 3 and a fourth, split over both devices: the spread call's program (its
    # bucket is 4), run as the primitives lie.
    from ihm_jax import split_batch
    four = split_batch(jax.tree.map(lambda v: np.concatenate([v, v[:1]]), prims))
    try:
        split_batch({"a": np.ones(3)})
        raise AssertionError("3 split into 2 blocks")
    except ValueError as e:
        assert "does not split into 2 equal blocks" in str(e)
    ps = plan_batch(four, opts, chunk=1)
    assert len(ps.tau.sharding.device_set) == 2
    for a, b in zip(pb.steps().values(), ps.steps().values()):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:3])
    print("OK")
    """
)


def test_two_cpu_devices_agree_with_one():
    run_ok(SPREAD, DEVICE_COUNT)


DEFAULT_LEVEL = textwrap.dedent(
    """
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from ihm_jax.opt import solve_lp
    sol = solve_lp(**np.load(sys.argv[1]))
    np.savez(sys.argv[2], **{f: np.asarray(getattr(sol, f)) for f in ("x", "objective", "status")})
    """
)


def test_tests_compile_level_gives_the_default_levels_results(tmp_path):
    """The suite compiles with XLA's backend optimisation off and its legacy fusion
    emitters (tests/conftest.py). The same batch, solved in a fresh process with XLA's
    defaults, gives the same statuses, and solutions equal up to rounding."""
    kw = random_feasible_lp(300, n=10, p=9, m=10, seed=5).kwargs()
    kw["b_eq"][7] += 1e3  # one infeasible LP
    data, out = tmp_path / "lps.npz", tmp_path / "default.npz"
    np.savez(data, **kw)
    r = subprocess.run(
        [sys.executable, "-c", DEFAULT_LEVEL, str(data), str(out)],
        env=env(SUITE_COMPILE),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    ref = np.load(out)
    sol = solve_lp(**kw)
    np.testing.assert_array_equal(np.asarray(sol.status), ref["status"])
    assert int(ref["status"][7]) != 0 and (ref["status"] == 0).sum() >= 295
    ok = ref["status"] == 0
    np.testing.assert_allclose(np.asarray(sol.x)[ok], ref["x"][ok], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(np.asarray(sol.objective)[ok], ref["objective"][ok], rtol=1e-11)


def test_default_compile_cache_follows_xdg_and_jaxlib(monkeypatch, tmp_path):
    import jaxlib

    from ihm_jax import default_compile_cache, use_compile_cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_compile_cache() == tmp_path / "ihm-jax" / f"xla-{jaxlib.__version__}"
    with pytest.raises(ValueError, match="min_compile_s"):
        use_compile_cache(tmp_path, min_compile_s=-1.0)
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    with pytest.warns(UserWarning, match="cannot use"):
        assert use_compile_cache(blocked / "sub") is None


CACHED = textwrap.dedent(
    """
    import sys
    import jax, jax.numpy as jnp, numpy as np
    from jax import monitoring
    from ihm_jax import use_compile_cache
    jax.config.update("jax_enable_x64", True)
    hits = []
    monitoring.register_event_listener(
        lambda e, **kw: hits.append(e) if e == "/jax/compilation_cache/cache_hits" else None
    )
    print(use_compile_cache(sys.argv[1], min_compile_s=0.0))
    f = jax.jit(lambda x: jnp.linalg.solve(x @ x.T + jnp.eye(4), jnp.sin(x).sum(1)))
    x = np.random.default_rng(0).standard_normal((4, 4))
    print(np.asarray(f(x)).tobytes().hex(), len(hits))
    """
)


def test_compile_cache_is_written_and_loads_the_same_program(tmp_path):
    """Two processes with one cache folder: the first writes the program, the second
    gives the same bits (loaded where the host accepts the stored program)."""
    fresh_env = env("")
    fresh_env.pop("JAX_COMPILATION_CACHE_DIR", None)
    folder = tmp_path / "xla"
    runs = [
        subprocess.run(
            [sys.executable, "-c", CACHED, str(folder)],
            env=fresh_env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        for _ in range(2)
    ]
    for r in runs:
        assert r.returncode == 0, r.stderr[-3000:]
    out = [r.stdout.split() for r in runs]
    assert out[0][0] == str(folder) and any(folder.iterdir())
    assert out[0][1] == out[1][1]  # bit for bit
    assert out[0][2] == "0"  # the first run compiled
    if out[1][2] == "0":  # XLA:CPU's feature check refuses some hosts' own programs
        pytest.skip("this host refused the stored program (compiled afresh): " + r.stderr[-300:])


def test_cli_compile_cache_flags(tmp_path, monkeypatch):
    from jax.experimental.compilation_cache import compilation_cache

    from ihm_jax.cli import apply_compile_cache, build_parser

    parser = build_parser()
    with pytest.raises(SystemExit):  # the two flags exclude each other
        parser.parse_args(["--compile-cache", str(tmp_path), "--no-compile-cache", "lp-demo"])
    before = jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir
    try:
        apply_compile_cache(parser.parse_args(["--no-compile-cache", "lp-demo"]))
        assert not jax.config.jax_enable_compilation_cache  # also with the variable set
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        apply_compile_cache(parser.parse_args(["--compile-cache", str(tmp_path / "c"), "lp-demo"]))
        assert jax.config.jax_enable_compilation_cache
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    finally:
        jax.config.update("jax_enable_compilation_cache", before[0])
        jax.config.update("jax_compilation_cache_dir", before[1])
        compilation_cache.reset_cache()


def test_tuned_programs_fall_back_where_xla_lacks_the_option(monkeypatch):
    """The solvers' programs compile with the CPU options where the installed XLA knows
    them (this one does), and without them where it does not."""
    from ihm_jax import _devices

    f = _devices.TunedJit(lambda x: x @ x + 1.0)
    x = np.arange(9.0).reshape(3, 3)
    assert _devices._options_known() and f._jitted() is f.tuned
    np.testing.assert_array_equal(f(x), x @ x + 1.0)
    monkeypatch.setattr(_devices, "CPU_COMPILER_OPTIONS", {"xla_no_such_option": 1})
    _devices._options_known.cache_clear()
    try:
        assert not _devices._options_known() and f._jitted() is f.plain
        np.testing.assert_array_equal(f(x), x @ x + 1.0)
    finally:
        monkeypatch.undo()
        _devices._options_known.cache_clear()
    assert _devices._options_known()


@pytest.fixture
def program_bound():
    """Restores the default bound on live programs after a test that sets its own."""
    yield _devices.set_max_programs
    _devices.set_max_programs()


def test_live_programs_stay_bounded_least_recently_used_first(program_bound):
    """Issue 37, point 7: 200 distinct programs of one tuned function leave at most the
    bound alive, and their memory maps do not grow with the count; the program used
    last is kept, the least recently used one dropped and compiled again on demand."""
    traces = []

    def body(x):
        traces.append(x.shape)
        return jnp.sort(x * 2.0, axis=-1).cumsum(axis=0)

    f = _devices.TunedJit(body)
    per = None
    if _devices.memory_maps() is not None:  # Linux: one such program's maps, unbounded
        program_bound(1000)
        m0 = _devices.memory_maps()
        for k in range(10):
            f(np.ones((2, k + 1)))
        per = (_devices.memory_maps() - m0) / 10
        assert per >= 3, per
    program_bound(3)
    maps = []
    for k in range(200):
        np.testing.assert_array_equal(f(np.ones((1, k + 1))), np.full((1, k + 1), 2.0))
        assert f._cache_size() <= 3 and _devices.live_programs() <= 3
        maps.append(_devices.memory_maps())
    assert len(traces) == 210
    if per is not None:  # the maps of the 197 dropped programs were freed
        assert max(maps[20:]) - maps[20] < 10 * per, (maps[20], max(maps[20:]), per)
    f(np.ones((1, 198)))  # in the cache: not traced again, and now the newest
    assert len(traces) == 210
    f(np.ones((1, 7)))  # dropped long ago: traced and compiled again, dropping 199's
    f(np.ones((1, 198)))
    assert len(traces) == 211
    f(np.ones((1, 199)))
    assert len(traces) == 212


def test_solver_programs_count_against_the_bound(program_bound):
    """With a bound of one, a second LP shape drops the first shape's program: the
    process's live solver programs stay at one and its memory maps at about one
    program's worth."""
    program_bound(1)
    maps = [_devices.memory_maps()]
    for n in (4, 5, 6):
        kw = random_feasible_lp(3, n, n - 1, 3, seed=n).kwargs()
        assert (np.asarray(solve_lp(**kw).status) == 0).all()
        assert _devices.live_programs() == 1
        maps.append(_devices.memory_maps())
    if maps[0] is not None:
        one = maps[1] - maps[0]
        assert one > 100 and max(maps[2:]) - maps[1] < 0.5 * one, maps


def test_bad_program_bounds_are_refused(program_bound, monkeypatch):
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="n must be an integer ≥ 1"):
            program_bound(bad)
    for bad in ("0", "many", "-3"):
        monkeypatch.setenv("IHM_JAX_MAX_PROGRAMS", bad)
        with pytest.raises(ValueError, match="IHM_JAX_MAX_PROGRAMS must be an integer ≥ 1"):
            program_bound()
    monkeypatch.setenv("IHM_JAX_MAX_PROGRAMS", "5")
    assert program_bound() == 5
    monkeypatch.delenv("IHM_JAX_MAX_PROGRAMS")
