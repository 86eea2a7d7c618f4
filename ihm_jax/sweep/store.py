"""The sweep's Zarr store: one array per result, chunked along the variant axis.

Layout of ``OUT/results.zarr`` (N variants, chunk C, n steps, F varied fields)::

    params          (N, F)     the varied fields' values (attrs: fields)
    status          (N,)       uint8 StepStatus of the variant (OK, or first failure)
    failed_steps    (N,)       int32
    peak_torque … ne_residual  (N,) per-variant metrics (see expand.VariantSummary)
    steps_tau       (N, n, 2)  only with outputs = "full"; also steps_c, steps_F23,
    …                          steps_F34, steps_status, and t (n,)
    done            (N / C,)   uint8, 1 once every array's chunk j is written

Chunk j of every array (rows ``[jC, (j+1)C)``) is written by exactly one process, and
its ``done`` flag last: an interrupted run leaves chunks without the flag, which a
resumed run plans and writes again (same values: nothing lost, nothing twice).
The group's attributes hold the spec's text and a fingerprint of everything that
determines the numbers; a store is only resumed by the same sweep.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np

from .. import __version__
from ..planner import StepStatus
from .expand import STEP_FIELDS, SUMMARY_FIELDS
from .spec import SpecError, SweepSpec

__all__ = ["FORMAT", "Layout", "create_store", "open_store"]

# The random draws' version (expand.field_values): 2, float32 uniforms in both precisions.
SAMPLER = 2

FORMAT = "ihm-jax-sweep/1"
# Written where a variant has not been planned (never left after a finished run).
UNWRITTEN = 255


class Layout:
    """Shapes, chunking and fingerprint of a sweep's store."""

    def __init__(self, spec: SweepSpec, n_steps: int, chunk: int, micro: int, dtype: str):
        self.spec = spec
        self.n = spec.n_variants
        self.n_steps = n_steps
        self.chunk = chunk
        self.micro = micro
        self.dtype = dtype
        self.n_chunks = -(-self.n // chunk)

    def fingerprint(self) -> str:
        """Hash of what fixes the results bit for bit (chunk size excluded: it does not).

        The parsed spec (not its text: comments may change), the base config, the grid,
        micro-batch and precision, and where the numbers are computed: backend, device
        kind, and the versions of ihm-jax, jax and jaxlib.
        """
        import jax

        spec = self.spec
        key = {
            "rules": {f: r.model_dump(mode="json") for f, r in zip(spec.fields, spec.rules)},
            "sweep": [spec.samples, spec.seed, spec.outputs],
            "base": spec.base.model_dump(mode="json"),
            "n_steps": self.n_steps,
            "micro": self.micro,
            "dtype": self.dtype,
            "backend": jax.default_backend(),
            "device_kind": jax.local_devices()[0].device_kind,
            "versions": [__version__, jax.__version__, _jaxlib_version()],
            "sampler": SAMPLER,
        }
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()

    def arrays(self) -> dict[str, tuple[tuple[int, ...], str, object]]:
        """name → (shape, dtype, fill value)."""
        n, f, s = self.n, self.dtype, self.n_steps
        out: dict[str, tuple[tuple[int, ...], str, object]] = {
            "params": ((n, len(self.spec.fields)), f, np.nan),
            "status": ((n,), "uint8", UNWRITTEN),
            "failed_steps": ((n,), "int32", -1),
        }
        for name in SUMMARY_FIELDS:
            out.setdefault(name, ((n,), f, np.nan))
        if self.spec.outputs == "full":
            shapes = {
                "steps_tau": ((n, s, 2), f, np.nan),
                "steps_c": ((n, s), f, np.nan),
                "steps_F23": ((n, s, 2), f, np.nan),
                "steps_F34": ((n, s, 2), f, np.nan),
                "steps_status": ((n, s), "uint8", UNWRITTEN),
            }
            assert tuple(shapes) == STEP_FIELDS
            out |= shapes
        return out

    def attrs(self) -> dict:
        return {
            "format": FORMAT,
            "fingerprint": self.fingerprint(),
            "spec": self.spec.text,
            "base_config": self.spec.base.model_dump(mode="json"),
            "kind": self.spec.kind,
            "fields": list(self.spec.fields),
            "rules": {
                f: r.model_dump(mode="json", exclude_none=True)
                for f, r in zip(self.spec.fields, self.spec.rules)
            },
            "grid_fields": list(self.spec.grid_fields),
            "random_fields": list(self.spec.random_fields),
            "n_variants": self.n,
            "n_steps": self.n_steps,
            "dt": self.spec.base.primitive.dt,
            "chunk": self.chunk,
            "micro": self.micro,
            "dtype": self.dtype,
            "outputs": self.spec.outputs,
            "status_names": {int(s): s.name for s in StepStatus},
            "version": __version__,
        }


def _jaxlib_version() -> str:
    import jaxlib

    return getattr(jaxlib, "__version__", "?")


def create_store(path: Path, layout: Layout, t: np.ndarray | None = None):
    """Create the store atomically (built beside ``path``, then renamed into place)."""
    import zarr

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        g = zarr.open_group(tmp, mode="w")
        g.attrs.update(layout.attrs())
        rows = layout.chunk
        for name, (shape, dtype, fill) in layout.arrays().items():
            a = g.create_array(
                name, shape=shape, chunks=(rows, *shape[1:]), dtype=dtype, fill_value=fill
            )
            if name == "params":
                a.attrs["fields"] = list(layout.spec.fields)
        g.create_array("done", shape=(layout.n_chunks,), chunks=(1,), dtype="uint8", fill_value=0)
        if t is not None:
            g.create_array("t", data=np.asarray(t, dtype=layout.dtype))
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def open_store(path: Path, layout: Layout | None = None, mode: Literal["r", "r+"] = "r+"):
    """Open a sweep store; with ``layout``, refuse one written by a different sweep."""
    import zarr

    if not (path / "zarr.json").is_file():
        raise SpecError(f"no sweep results at {path}")
    g = zarr.open_group(path, mode=mode)
    if g.attrs.get("format") != FORMAT:
        raise SpecError(f"{path} is not an ihm-jax sweep store")
    if layout is not None:
        a = g.attrs
        if a["fingerprint"] != layout.fingerprint():
            raise SpecError(
                f"{path} holds the results of a different sweep (spec, base config, grid, "
                "micro-batch, precision, backend, device kind or versions differ); choose "
                "another --out or delete it"
            )
        if a["chunk"] != layout.chunk:
            raise SpecError(
                f"{path} was written in chunks of {a['chunk']}; resume with --chunk {a['chunk']}"
            )
    return g
