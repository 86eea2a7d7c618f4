"""Batch planning at scale: sweep specs, chunked and sharded execution, Zarr results.

``ihm-jax batch SPEC --out DIR`` (:mod:`ihm_jax.cli.sweep`) validates a spec
(:mod:`.spec`), plans its variants chunk by chunk on every device (:mod:`.run`,
values generated on the device from the variant index, :mod:`.expand`), writes them
to a resumable Zarr store (:mod:`.store`), and summarises the store (:mod:`.report`).
"""

from .expand import VariantSummary, field_values, plan_variant, sweep_options
from .run import RunOptions, RunResult, run_sweep, store_path
from .spec import FieldRule, SpecError, SweepSpec, load_spec, parse_spec

__all__ = [
    "FieldRule",
    "RunOptions",
    "RunResult",
    "SpecError",
    "SweepSpec",
    "VariantSummary",
    "field_values",
    "load_spec",
    "parse_spec",
    "plan_variant",
    "run_sweep",
    "store_path",
    "sweep_options",
]
