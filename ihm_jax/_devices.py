"""Spreading one batched call over the local devices (CPU cores or GPUs).

JAX shows a CPU as one device, and XLA runs the small fused operations of a batched
interior-point solve on one core (docs/benchmarks.md). :func:`use_cpu_cores` exposes
one device per core instead; the batched entry points (``solve_lp``, ``solve_socp``,
``plan_batch``, the MJX rollouts of ``make_batch_rollout``) then cut their batch into
one shard per local device, at least one chunk each, and run the shards side by side
(``shard_map`` over a 1-D mesh). On a host with several GPUs the same path is plain
data parallelism.

Only top-level calls on uncommitted data are spread: inside a caller's ``jit``,
``vmap``, ``grad`` or ``shard_map`` (captured constants included), and for data the
caller committed to a device, the call stays on one device, so it composes with the
caller's own transformations and placement.
"""

from __future__ import annotations

import collections
import functools
import inspect
import itertools
import os
import re
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.compilation_cache import compilation_cache
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"
Shards = int | Mesh  # a device count, or the mesh a split batch lies on (split_mesh)

# XLA options for the top-level programs of the batched solvers and planners. XLA:CPU's
# YNNPACK fusions run these programs' tiny batched products slower than its own
# emitters, so they are turned off (docs/benchmarks.md). GPUs ignore the option.
CPU_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def _options_known() -> bool:
    """The installed XLA knows :data:`CPU_COMPILER_OPTIONS` (else they are left out)."""
    try:
        jax.jit(lambda x: x, compiler_options=CPU_COMPILER_OPTIONS).lower(np.float32(0)).compile()
    except Exception:  # an XLA without the option: "No such compile option"
        return False
    return True


# Compiled programs the tuned entry points keep alive, least recently used first:
# (instance serial, call signature) → the jax.jit wrapper that holds that program.
# Each solver program holds thousands of memory maps of its code on XLA:CPU
# (docs/benchmarks.md), and Linux stops a process at vm.max_map_count (65,530 by
# default): XLA's compiler then aborts. So the count is bounded, and on Linux the
# process's maps too.
_PROGRAMS: collections.OrderedDict[tuple, Any] = collections.OrderedDict()
_SERIAL = itertools.count()
MAX_PROGRAMS = 12  # default bound (ihm_jax.set_max_programs; IHM_JAX_MAX_PROGRAMS)
MAP_BUDGET = 0.5  # evict while the process holds more than this share of max_map_count
_limits: dict[str, int | None] = {"programs": None}


def set_max_programs(n: int | None = None) -> int:
    """Keep at most ``n`` compiled programs of ihm-jax's batched entry points alive
    (``solve_lp``, ``solve_socp``, ``plan_batch``, the hand and sweep planners), dropping
    the least recently used first (None: ``IHM_JAX_MAX_PROGRAMS``, else
    :data:`MAX_PROGRAMS`). A dropped program is compiled again (or loaded from the
    compile cache) when its shape comes back. On Linux programs are also dropped while
    the process holds more than half of ``vm.max_map_count`` memory maps, whatever
    ``n``. Programs a caller's own ``jit`` compiles around these functions are the
    caller's. Returns the bound in effect."""
    if n is None:
        env = os.environ.get("IHM_JAX_MAX_PROGRAMS", "").strip()
        if env and not (env.isdigit() and int(env) >= 1):
            raise ValueError(f"IHM_JAX_MAX_PROGRAMS must be an integer ≥ 1, got {env!r}")
        n = int(env) if env else MAX_PROGRAMS
    if not _is_count(n):
        raise ValueError(f"n must be an integer ≥ 1, got {n!r}")
    _limits["programs"] = n
    _evict(keep=0)
    return n


def live_programs() -> int:
    """The number of compiled programs ihm-jax's batched entry points hold now."""
    return sum(w._cache_size() for w in _PROGRAMS.values())


def _max_map_count() -> int | None:
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read())
    except (OSError, ValueError):
        return None


_MAX_MAPS = _max_map_count()


def memory_maps() -> int | None:
    """This process's memory maps (Linux), else None."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return f.read().count(b"\n")
    except OSError:
        return None


def _over_budget() -> bool:
    if _MAX_MAPS is None:
        return False
    maps = memory_maps()
    return maps is not None and maps > MAP_BUDGET * _MAX_MAPS


def _evict(keep: int = 1) -> None:
    """Drop least recently used programs past the bound (keeping the ``keep`` newest)."""
    limit = _limits["programs"] or set_max_programs()
    while len(_PROGRAMS) > keep and (len(_PROGRAMS) > limit or _over_budget()):
        _, wrapper = _PROGRAMS.popitem(last=False)
        wrapper.clear_cache()  # frees the executable and its code's memory maps


def _leaf_signature(x) -> tuple:
    """What of one argument leaf selects a compiled program (as jax.jit's own key)."""
    if isinstance(x, jax.Array):
        return (x.shape, x.dtype, x.weak_type, x.sharding)
    if isinstance(x, np.ndarray | np.generic):
        return (x.shape, x.dtype)
    return (type(x),)


class TunedJit:
    """``jax.jit(fun, **jit_kwargs)`` whose own programs compile with
    :data:`CPU_COMPILER_OPTIONS` where XLA knows them, and count against the process's
    bound on live programs (:func:`set_max_programs`): each call signature (argument
    shapes, dtypes and shardings, static arguments) has its own ``jax.jit`` wrapper,
    dropped least recently used first. Called inside a caller's transformation, it is
    part of the caller's program and takes the caller's options."""

    def __init__(self, fun: Callable, **jit_kwargs):
        self.fun = fun
        self.jit_kwargs = jit_kwargs
        self.tuned = jax.jit(fun, compiler_options=CPU_COMPILER_OPTIONS, **jit_kwargs)
        self.plain = jax.jit(fun, **jit_kwargs)
        self._serial = next(_SERIAL)
        self._signature = inspect.signature(fun)
        names = jit_kwargs.get("static_argnames", ())
        self._static = frozenset((names,) if isinstance(names, str) else names)
        functools.update_wrapper(self, fun)

    def _jitted(self, args=(), kwargs=None):
        nested = _tracing(jax.tree.leaves((args, kwargs)))  # JAX refuses options there
        return self.plain if nested or not _options_known() else self.tuned

    def _key(self, args, kwargs) -> tuple:
        bound = self._signature.bind(*args, **kwargs).arguments
        static = tuple((k, v) for k, v in bound.items() if k in self._static)
        leaves, treedef = jax.tree.flatten([v for k, v in bound.items() if k not in self._static])
        return (
            self._serial,
            jax.config.read("jax_enable_x64"),
            static,
            treedef,
            tuple(_leaf_signature(x) for x in leaves),
        )

    def __call__(self, *args, **kwargs):
        if _tracing(jax.tree.leaves((args, kwargs))):
            return self.plain(*args, **kwargs)
        key = self._key(args, kwargs)
        wrapper = _PROGRAMS.pop(key, None)
        fresh = wrapper is None
        if wrapper is None:
            options = {"compiler_options": CPU_COMPILER_OPTIONS} if _options_known() else {}
            # A function object of its own: evicting this wrapper drops only its traces.
            own = functools.wraps(self.fun)(lambda *a, **k: self.fun(*a, **k))
            wrapper = jax.jit(own, **options, **self.jit_kwargs)  # type: ignore[call-overload]
        _PROGRAMS[key] = wrapper  # most recently used last
        out = wrapper(*args, **kwargs)
        if fresh:
            _evict()
        return out

    def lower(self, *args, **kwargs):
        return self._jitted(args, kwargs).lower(*args, **kwargs)

    def _cache_size(self) -> int:
        """Compiled programs this function holds now (all its call signatures)."""
        return sum(w._cache_size() for k, w in _PROGRAMS.items() if k[0] == self._serial)


def tuned_jit(**jit_kwargs) -> Callable[[Callable], TunedJit]:
    """Decorator form of :class:`TunedJit`."""
    return lambda fun: TunedJit(fun, **jit_kwargs)


def use_cpu_cores(n: int | None = None, *, warn: bool = True) -> int:
    """Expose ``n`` CPU devices to JAX (default: the cores this process may run on).

    Call it right after ``import jax``, before the first JAX computation: JAX fixes its
    devices when its backend starts. An ``XLA_FLAGS`` that already sets
    ``--xla_force_host_platform_device_count`` wins. Returns the CPU device count in
    effect, without starting the backend (``jax.distributed.initialize`` may follow);
    if the backend has already started, nothing changes and the current count is
    returned (with a warning unless ``warn=False``).
    """
    if n is None:
        try:
            n = len(os.sched_getaffinity(0))
        except AttributeError:  # not Linux
            n = os.cpu_count() or 1
    if not _is_count(n):
        raise ValueError(f"n must be an integer ≥ 1, got {n!r}")
    forced = re.search(
        r"xla_force_host_platform_device_count=(\d+)", os.environ.get("XLA_FLAGS", "")
    )
    if forced:
        return int(forced.group(1))
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started; asking it now starts nothing new
        if warn:
            warnings.warn(
                "use_cpu_cores: JAX has already started; call it before the first JAX "
                "computation. The CPU device count is unchanged.",
                stacklevel=2,
            )
        return len(jax.local_devices(backend="cpu"))
    return n  # the backend is not started here (jax.distributed may still initialise)


def default_compile_cache() -> Path:
    """``$XDG_CACHE_HOME/ihm-jax/xla-<jaxlib version>`` (``~/.cache`` when unset).

    One folder per jaxlib: executables of another XLA build are not loaded.
    """
    import jaxlib

    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "ihm-jax" / f"xla-{jaxlib.__version__}"


def use_compile_cache(
    path: str | os.PathLike | None = None, *, min_compile_s: float | None = None
) -> Path | None:
    """Keep compiled XLA programs in ``path`` (default :func:`default_compile_cache`),
    so that a later process loads them instead of compiling them again.

    Compiling a solver is most of a first call, and loading the program back takes a
    fraction of that time (docs/benchmarks.md). Loaded programs are the compiled ones,
    so results are bit for bit the same. It applies to the programs compiled after the
    call; calling it again with another folder moves the cache there.
    A ``JAX_COMPILATION_CACHE_DIR`` set in the environment wins over ``path``.
    ``min_compile_s``: programs that compile faster are not stored (default:
    ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` if set, else 1 s). The folder is
    never pruned. Returns the folder in use, or None (with a warning) if it cannot be
    created.
    """
    if min_compile_s is None:
        min_compile_s = float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", 1.0))
    if not min_compile_s >= 0:
        raise ValueError(f"min_compile_s must be ≥ 0, got {min_compile_s!r}")
    env = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    chosen = env or path
    folder = Path(chosen).expanduser() if chosen else default_compile_cache()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warnings.warn(f"use_compile_cache: cannot use {folder} ({e})", stacklevel=2)
        return None
    if getattr(jax.config, "jax_compilation_cache_dir", None) != str(folder):
        compilation_cache.reset_cache()  # JAX sets its cache up once; start it again
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    return folder


def no_compile_cache() -> None:
    """Compile every program afresh, also when ``JAX_COMPILATION_CACHE_DIR`` is set."""
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()


def _is_count(v) -> bool:
    """An integer ≥ 1 (bool excluded)."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def _check_devices(devices) -> None:
    if devices is not None and not _is_count(devices):
        raise ValueError(f"devices must be None or an integer ≥ 1, got {devices!r}")


def resolve_chunk(chunk: int | None, cpu_default: int) -> int | None:
    """``-1``: the backend's default (CPU: ``cpu_default`` per chunk; GPU: one vmap)."""
    if chunk == -1:
        return cpu_default if jax.default_backend() == "cpu" else None
    if chunk is not None and not _is_count(chunk):
        raise ValueError(f"chunk must be None, -1 or an integer ≥ 1, got {chunk!r}")
    return chunk


def shard_count(leaves: Sequence, batch: int, per_shard: int, devices: int | None) -> int:
    """How many local devices a batch of ``batch`` elements is spread over.

    ``devices``: None, all local devices of the default backend, or at most that
    many. Calls inside a caller's transformation, data committed to a device, and
    batches with fewer than ``per_shard`` elements per device stay on one device.
    """
    _check_devices(devices)
    avail = jax.local_device_count()
    d = avail if devices is None else min(devices, avail)
    if d <= 1 or batch <= 0 or _tracing(leaves) or _committed(leaves):
        return 1
    return max(1, min(d, batch // max(per_shard, 1)))


def _tracing(leaves: Sequence) -> bool:
    """Inside a caller's transformation (also when the data are captured constants)."""
    if any(isinstance(a, jax.core.Tracer) for a in leaves):
        return True
    try:
        from jax._src import core  # no public test for an active trace

        return not core.trace_state_clean()
    except (ImportError, AttributeError):
        return False


def _committed(leaves: Sequence) -> bool:
    """Data the caller placed on a device (``jax.device_put(x, device)``) stay there."""
    return any(isinstance(a, jax.Array) and a.committed for a in leaves)


@functools.cache
def _mesh(shards: int) -> Mesh:
    return Mesh(np.asarray(jax.local_devices()[:shards]), (AXIS,))


def _pad_and_place(arrays: Sequence, axes: Sequence, size: int, shards: int) -> tuple:
    """The arrays padded to ``size`` (:func:`pad_batch`) and, for ``shards > 1``, placed
    one block per device (shared arrays replicated).

    Host data (NumPy, or uncommitted CPU arrays, which NumPy views without a copy) are
    padded on the host; for ``shards > 1`` they are sent block by block in one
    ``device_put`` (:func:`_host_blocks`; cheaper than padding and placing array by
    array, or than one jitted program), for one shard they stay NumPy arrays for the
    solver's own transfer. Data committed to a device are padded there and moved by
    ``device_put``. Other data (on a GPU, or a Python scalar among them) are padded and
    placed by one small jitted program, so GPU data never pass through the host.
    """
    if all(_host_side(a) for a in arrays):
        host = [np.asarray(a) for a in arrays]
        if shards == 1:
            return tuple(pad_batch(host, axes, size))
        return _host_blocks(host, axes, size, shards)
    if shards > 1 and _committed(arrays):  # a jitted program refuses mixed devices
        return tuple(jax.device_put(pad_batch(arrays, axes, size), _shardings(axes, shards)))
    return _placer(tuple(axes), size, shards)(tuple(arrays))


def _host_blocks(host: Sequence, axes: Sequence, size: int, shards: int) -> tuple:
    """Host arrays as arrays of ``size`` split one block per device, sent in one
    ``device_put``. A block the batch fills is a view of the host data; only the block
    where the batch ends is padded (as :func:`pad_batch`), so at most one block is copied
    instead of the whole batch (docs/benchmarks.md)."""
    per = size // shards

    def block(a, k):
        b = a[k * per : (k + 1) * per]
        if b.shape[0] == per:
            return b
        fill = np.broadcast_to(a[:1], (per - b.shape[0], *a.shape[1:]))  # as pad_batch
        return np.concatenate([b, fill])

    pieces = [a if ax != 0 else block(a, k) for a, ax in zip(host, axes) for k in range(shards)]
    bufs = jax.device_put(pieces, jax.local_devices()[:shards] * len(host))
    return tuple(
        jax.make_array_from_single_device_arrays(
            (size, *a.shape[1:]) if ax == 0 else a.shape, sh, bufs[i * shards : (i + 1) * shards]
        )
        for i, (a, ax, sh) in enumerate(zip(host, axes, _shardings(axes, shards)))
    )


def split_batch(tree, devices: int | None = None):
    """``tree`` with every array leaf split over ``devices`` local devices (None: all),
    one block each along axis 0, on a 1-D mesh: a batch that :func:`spread` (and so
    ``solve_lp``, ``solve_socp``, ``plan_batch`` and the MJX rollouts) runs where it
    lies. Every leaf must have the same leading batch size, divisible by the device
    count; put shared data (no batch axis) beside the tree, not in it. Split data
    skip the batch buckets: each new batch size compiles its own program.
    """
    _check_devices(devices)
    leaves, treedef = jax.tree.flatten(tree)
    k = min(devices or jax.local_device_count(), jax.local_device_count())
    sizes = {np.shape(a)[0] if np.ndim(a) else -1 for a in leaves}
    if len(sizes) != 1 or -1 in sizes:
        shapes = sorted({np.shape(a) for a in leaves})
        raise ValueError(f"every leaf needs the same leading batch axis, got shapes {shapes}")
    (batch,) = sizes
    if batch % k:
        raise ValueError(f"a batch of {batch} does not split into {k} equal blocks")
    sh = NamedSharding(_mesh(k), P(AXIS))
    return jax.tree.unflatten(treedef, jax.device_put(leaves, [sh] * len(leaves)))


def split_mesh(arrays: Sequence, axes: Sequence, batch: int) -> Mesh | None:
    """The 1-D mesh over which the batch already lies split, one block per device, or
    None.

    Split means: every batched array (``axes[i] == 0``) is a ``jax.Array`` with
    ``NamedSharding(mesh, P(name))`` on one 1-D mesh of k > 1 addressable devices (as
    :func:`split_batch` makes), and every shared array is host data, uncommitted, or
    ``NamedSharding(mesh, P())``. Meshes with Explicit axes work only outside a
    caller's transformation.
    """
    batched = [a for a, ax in zip(arrays, axes) if ax == 0]
    if batch <= 0 or not batched or _tracing(arrays) or not isinstance(batched[0], jax.Array):
        return None
    sh = batched[0].sharding
    if not isinstance(sh, NamedSharding) or not isinstance(sh.mesh, Mesh):
        return None
    mesh = sh.mesh
    if len(mesh.axis_names) != 1 or mesh.size <= 1 or not batched[0].is_fully_addressable:
        return None
    for a, ax in zip(arrays, axes):
        if ax != 0 and (_host_side(a) or (isinstance(a, jax.Array) and not a.committed)):
            continue  # shared data the program sends to every device
        if not isinstance(a, jax.Array) or not isinstance(a.sharding, NamedSharding):
            return None
        spec = tuple(a.sharding.spec)
        want = (mesh.axis_names[0],) if ax == 0 else ()
        if a.sharding.mesh != mesh or spec[: len(want)] != want:
            return None
        if any(s is not None for s in spec[len(want) :]):
            return None
    return mesh


def _usable_split(arrays: Sequence, axes: Sequence, batch: int, devices) -> Mesh | None:
    """:func:`split_mesh`, if a call capped at ``devices`` may run on all of it."""
    _check_devices(devices)
    mesh = split_mesh(arrays, axes, batch)
    return mesh if mesh is not None and (devices is None or mesh.size <= devices) else None


def _explicitly_split(a) -> bool:
    """``a`` (an array or a tracer) is sharded over a mesh axis of Explicit type."""
    sh = getattr(jax.typeof(a), "sharding", None) if hasattr(a, "dtype") else None
    types = getattr(getattr(sh, "mesh", None), "axis_types", ())
    spec = getattr(sh, "spec", ())
    return jax.sharding.AxisType.Explicit in types and any(s is not None for s in spec)


def _multi_device(a) -> bool:
    return isinstance(a, jax.Array) and len(a.sharding.device_set) > 1


def _host_side(a) -> bool:
    if isinstance(a, np.ndarray | np.generic):
        return True
    return (
        isinstance(a, jax.Array)
        and not a.committed
        and all(d.platform == "cpu" for d in a.devices())
    )


def _shardings(axes: Sequence, shards: int) -> list:
    mesh = _mesh(shards)
    return [NamedSharding(mesh, P(AXIS) if ax == 0 else P()) for ax in axes]


@functools.lru_cache(maxsize=256)
def _placer(axes: tuple, size: int, shards: int) -> Callable:
    """One small program: :func:`pad_batch` to ``size``, then one block per device."""

    def pad(arrays):
        return tuple(pad_batch(arrays, axes, size))

    if shards == 1:
        return jax.jit(pad)
    return jax.jit(pad, out_shardings=tuple(_shardings(axes, shards)))


@functools.lru_cache(maxsize=256)
def _cutter(batch: int) -> Callable:
    """One small program that cuts every output to its first ``batch`` elements (an eager
    slice per output of a sharded array is slower)."""
    return jax.jit(lambda tree: jax.tree.map(lambda a: a[:batch], tree))


def over_shards(fn: Callable, arrays: Sequence, axes: Sequence, shards: Shards):
    """``fn(*arrays)`` with the batched arrays split over devices (in jit).

    ``fn`` maps a batch to outputs with the same leading batch axis; each device runs
    it on its own block. ``shards``: a device count (the first ``shards`` local devices;
    1 is ``fn`` itself) or the 1-D mesh a split batch lies on (:func:`split_mesh`).
    """
    if not isinstance(shards, Mesh):
        if shards == 1:
            return fn(*arrays)
        shards = _mesh(shards)
    name = shards.axis_names[0]
    specs = tuple(P(name) if ax == 0 else P() for ax in axes)
    return jax.shard_map(fn, mesh=shards, in_specs=specs, out_specs=P(name), check_vma=False)(
        *arrays
    )


def place(arrays: Sequence, axes: Sequence, batch: int, per_shard: int | None, devices):
    """(arrays, shards): the arrays placed for :func:`over_shards` (see :func:`spread`);
    a batch already split (:func:`split_mesh`) stays where it lies, with its mesh."""
    mesh = _usable_split(arrays, axes, batch, devices)
    if mesh is not None:
        return tuple(arrays), mesh
    shards = shard_count(arrays, batch, per_shard or 1, devices)
    if shards == 1:
        return tuple(arrays), 1
    return _pad_and_place(arrays, axes, batch + (-batch % shards), shards), shards


BUCKET_MAX = 1 << 16  # batches up to this size are padded to a bucket (bucket_size)


def bucket_size(batch: int, unit: int | None) -> int:
    """The padded size a batch of ``batch`` elements compiles for (``unit``: the chunk).

    Up to 128 elements or one unit: the next power of two (at most one unit). Above:
    the next size m · 2ᵉ with m ∈ {8, …, 15} (at most 12.5 % padding). Both are rounded
    up to whole units, which the chunked solve pads to anyway. Above
    :data:`BUCKET_MAX`: the size itself. A bucket's batch sizes share one compiled
    program, where each size would otherwise compile its own (a solver's compile is
    most of a first call; docs/benchmarks.md).
    """
    if batch <= 0 or batch > BUCKET_MAX:
        return batch
    unit = unit or 1
    if batch <= unit:
        return min(1 << (batch - 1).bit_length(), unit)
    if batch <= 128:
        size = 1 << (batch - 1).bit_length()
    else:
        e = batch.bit_length() - 4
        size = -(-batch // (1 << e)) << e
    return -(-size // unit) * unit


def pad_batch(arrays: Sequence, axes: Sequence, size: int) -> list:
    """The batched arrays (``axes[i] == 0``) padded to ``size`` with copies of element
    0, host arrays on the host; shared arrays unchanged."""
    out = []
    for a, ax in zip(arrays, axes):
        pad = size - a.shape[0] if ax == 0 else 0
        if pad > 0:
            xp = np if isinstance(a, np.ndarray) else jnp
            a = xp.concatenate([a, xp.broadcast_to(a[:1], (pad, *a.shape[1:]))])
        out.append(a)
    return out


def spread(
    call: Callable,
    arrays: Sequence,
    axes: Sequence,
    batch: int,
    per_shard: int | None,
    devices: int | None,
    bucket: bool = False,
):
    """``call(arrays, shards)`` with the batch spread over local devices.

    ``batch``: the flattened batch size of the arrays with ``axes[i] == 0`` (0:
    unbatched); ``call`` runs :func:`over_shards` inside its jit. Each device gets at
    least ``per_shard`` elements. ``bucket``: outside a caller's transformation, pad
    the batch to :func:`bucket_size` first, so that nearby batch sizes reuse one
    compiled program. The padding is cut off the outputs again. A batch already split
    over k ≤ ``devices`` devices (:func:`split_mesh`) runs there as it lies, compiled
    for its own size: nothing is padded, copied or cut, and ``call`` gets the mesh for
    ``shards``. Arrays spread over several devices in any other way are gathered to the
    host first.
    """
    mesh = _usable_split(arrays, axes, batch, devices)
    if mesh is not None:
        return call(tuple(arrays), mesh)  # where the data lie, for their size: no bucket
    traced = _tracing(arrays)
    if traced and any(_explicitly_split(a) for a in arrays):
        raise ValueError(
            "data split over a mesh with Explicit axes are not supported inside a caller's "
            "jit, vmap or grad; split them over a mesh with Auto axes (ihm_jax.split_batch "
            "does), or call outside the transformation"
        )
    size = batch
    if not traced:  # data spread over devices some other way are gathered first
        arrays = [np.asarray(a) if _multi_device(a) else a for a in arrays]
        if bucket and batch > 0:
            size = bucket_size(batch, per_shard)
    shards = shard_count(arrays, size, per_shard or 1, devices)
    padded = size + (-size % shards)
    if padded != batch or shards > 1:
        arrays = _pad_and_place(arrays, axes, padded, shards)
    out = call(tuple(arrays), shards)
    return out if padded == batch else _cutter(batch)(out)
