"""Sweep specs: which config fields vary, and how, over one base config (TOML).

A spec names a base config (a built-in preset or a config file) and, per varied
field, one sampling rule::

    [sweep]
    base = "sliding"        # preset name, or a config TOML (path relative to the spec)
    samples = 1000          # random draws per grid point (default 1)
    seed = 0
    outputs = "summary"     # or "full": also per-step torques, c, forces and status

    [vary]
    "object.mass" = { uniform = [0.03, 0.08] }             # random, U(lo, hi)
    "contact.mu_ground" = { log_uniform = [0.05, 0.3] }    # random, log-uniform
    "contact.mu_finger" = { values = [0.5, 0.7, 0.9] }     # grid axis, explicit list
    "primitive.durations[1]" = { linspace = [0.3, 0.7, 5] }  # grid axis, n points

Fields are addressed as in :meth:`ihm_jax.config.Config.numeric_fields`. The variants
are the Cartesian product of the grid axes (in spec order, the last varying fastest)
times ``samples`` random draws: variant ``i`` is grid point ``i // samples``, draw
``i % samples``. Random draws are a counter-based function of (seed, field name,
``i``), so any chunk of variants is generated on its own, on the device, and the same
variant always gets the same values.

Every rule is checked before any work: each grid value and each range end is put into
the base config and validated by its own rules (the other fields at their base
values), and the primitive is built from it. Combinations are planned as given; one
the planner cannot satisfy gets a non-OK status, not an error.
"""

from __future__ import annotations

import difflib
import math
import tomllib
import zlib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from ..config import (
    Config,
    ConfigError,
    Finite,
    Section,
    load_config,
    parse_config,
    validation_message,
)
from ..dynamics.primitives import law
from ..presets import PRESETS, preset_config

__all__ = ["MAX_VARIANTS", "FieldRule", "SpecError", "SweepSpec", "load_spec", "parse_spec"]

# Variant indices are folded into the random key as one uint32, and are int32 in
# float32 mode (x64 off).
MAX_VARIANTS = 2**32 - 1
MAX_VARIANTS_X32 = 2**31 - 1
MAX_GRID = 10**6  # points per grid axis

# Continuous fields that cannot vary within one sweep, and why.
_STATIC = {
    "primitive.dt": "sets the time grid, which one sweep shares; run one sweep per dt",
}


class SpecError(ValueError):
    """A sweep spec that cannot run; the message names the field."""


class FieldRule(Section):
    """One varied field: exactly one of the four rules."""

    values: list[Finite] | None = Field(default=None, min_length=1)
    linspace: tuple[Finite, Finite, Annotated[int, Field(ge=1)]] | None = None
    uniform: tuple[Finite, Finite] | None = None
    log_uniform: tuple[Annotated[float, Field(gt=0, allow_inf_nan=False)], Finite] | None = None

    @model_validator(mode="after")
    def _one_rule(self):
        given = [k for k in ("values", "linspace", "uniform", "log_uniform") if getattr(self, k)]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of values, linspace, uniform, log_uniform"
                + (f" (got {', '.join(given)})" if given else "")
            )
        for name in ("uniform", "log_uniform"):
            r = getattr(self, name)
            if r is not None and not r[0] < r[1]:
                raise ValueError(f"{name} needs lo < hi, got {list(r)}")
        if self.linspace is not None:
            lo, hi, n = self.linspace
            if n == 1 and lo != hi:
                raise ValueError(f"linspace with 1 point needs lo = hi, got {list(self.linspace)}")
            if n > MAX_GRID:
                raise ValueError(f"linspace has {n:,} points; at most {MAX_GRID:,} per axis")
        if self.values is not None and len(set(self.values)) != len(self.values):
            raise ValueError(f"values lists a value twice: {self.values}")
        return self

    @property
    def is_grid(self) -> bool:
        return self.values is not None or self.linspace is not None

    def grid(self) -> list[float]:
        """The grid axis's points (grid rules only)."""
        if self.values is not None:
            return list(self.values)
        lo, hi, n = self.linspace  # type: ignore[misc]
        return [lo] if n == 1 else [lo + (hi - lo) * k / (n - 1) for k in range(n)]

    def probes(self) -> list[float]:
        """The values checked up front: every listed value, or both ends of an interval.

        The config's rules on one field are intervals, so the ends of ``linspace``,
        ``uniform`` and ``log_uniform`` stand for every value between them.
        """
        if self.values is not None:
            return list(self.values)
        lo, hi = (self.linspace or self.uniform or self.log_uniform)[:2]  # type: ignore[index]
        return [lo, hi]

    def bounds(self) -> tuple[float, float]:
        p = self.probes()
        return min(p), max(p)


class SweepSection(Section):
    base: str = Field(min_length=1)
    samples: Annotated[int, Field(ge=1)] = 1
    seed: Annotated[int, Field(ge=0, lt=2**32)] = 0
    outputs: Literal["summary", "full"] = "summary"


class _SpecFile(Section):
    sweep: SweepSection
    vary: dict[str, FieldRule] = Field(min_length=1)

    @field_validator("vary", mode="before")
    @classmethod
    def _flatten(cls, v):
        """Dotted bare keys parse as nested tables: ``object.mass = {…}``."""
        if not isinstance(v, dict):
            return v
        out: dict = {}

        rule_keys = {"values", "linspace", "uniform", "log_uniform"}

        def walk(prefix, d):
            for k, x in d.items():
                key = f"{prefix}.{k}" if prefix else k
                nested = isinstance(x, dict) and x and all(isinstance(v, dict) for v in x.values())
                if nested and not (set(x) & rule_keys):
                    walk(key, x)
                elif key in out:
                    raise ValueError(f"{key} is given twice (as a dotted and a quoted key)")
                else:
                    out[key] = x

        walk("", v)
        return out


class SweepSpec:
    """A validated sweep: the base config, the rules, and the variant count.

    Attributes:
      text: the spec's TOML text (stored with the results).
      base: the validated base :class:`~ihm_jax.config.Config`.
      fields: the varied fields' addresses, in spec order.
      rules: their :class:`FieldRule`, same order.
      samples, seed, outputs: from ``[sweep]``.
      grid_fields, random_fields: the two groups, in spec order.
      grid_shape: points per grid axis.
      n_variants: ``prod(grid_shape) * samples``.
    """

    def __init__(self, text: str, base: Config, data: _SpecFile):
        self.text = text
        self.base = base
        self.fields = tuple(data.vary)
        self.rules = tuple(data.vary.values())
        self.samples = data.sweep.samples
        self.seed = data.sweep.seed
        self.outputs = data.sweep.outputs
        self.grid_fields = tuple(f for f, r in data.vary.items() if r.is_grid)
        self.random_fields = tuple(f for f, r in data.vary.items() if not r.is_grid)
        self.grid_shape = tuple(len(data.vary[f].grid()) for f in self.grid_fields)
        self.n_variants = math.prod(self.grid_shape) * self.samples

    @property
    def kind(self) -> str:
        return self.base.primitive.kind

    def rule(self, field: str) -> FieldRule:
        return self.rules[self.fields.index(field)]

    def field_key(self, field: str) -> int:
        """The field's random stream: a hash of its address (order-independent)."""
        return zlib.crc32(field.encode())

    def max_total_duration(self) -> float:
        """The longest Σ durations any variant can have (sets the shared grid)."""
        total = 0.0
        for i, d in enumerate(self.base.primitive.durations):
            f = f"primitive.durations[{i}]"
            total += self.rule(f).bounds()[1] if f in self.fields else d
        return total

    def tied(self, field: str) -> tuple[str, ...]:
        """Fields that move with ``field``: a sliding/rolling start moves its whole path."""
        if field == "object.position[0]" and law(self.kind).start_on_path:
            return tuple(
                f"primitive.waypoints[{i}]" for i in range(len(self.base.primitive.waypoints))
            )
        return ()


def _check_field(base: Config, field: str, rule: FieldRule) -> None:
    allowed = base.numeric_fields()
    if field in _STATIC:
        raise SpecError(f"vary.{field}: cannot vary: it {_STATIC[field]}")
    if field not in allowed:
        close = difflib.get_close_matches(field, list(allowed), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        opt = {
            "finger.link_inertias": "set finger.link_inertias in the base config",
            "object.inertia": "set object.inertia in the base config",
            "contact.normal": "set contact.normal in the base config",
        }
        unset = next((v for k, v in opt.items() if field.startswith(k)), None)
        if unset:
            hint = f"; the base config leaves it at its default ({unset} to vary it)"
        raise SpecError(f"vary.{field}: not a continuous field of the base config{hint}")
    on_path = law(base.primitive.kind).start_on_path
    if field == "primitive.waypoints[0]":
        where = (
            "it is the start, tied to object.position[0]; vary that and the path moves with it"
            if on_path
            else "a tip starts from rest at angle 0"
        )
        raise SpecError(f"vary.{field}: cannot vary: {where}")
    full = base.model_dump()
    data = base.model_dump(exclude_defaults=True)  # the infinite defaults stay implicit
    for value in rule.probes():
        d = {k: dict(v) for k, v in data.items()}
        assign_field(d, full, field, value)
        if field == "object.position[0]" and on_path:
            shift = value - base.object.position[0]
            d.setdefault("primitive", {})["waypoints"] = [
                w + shift for w in base.primitive.waypoints
            ]
        try:
            parse_config(d).primitive_arrays()
        except ConfigError as err:
            raise SpecError(f"vary.{field} = {value!r}: {err}") from None


def assign_field(d: dict, full: dict, field: str, value: float) -> None:
    section, rest = field.split(".", 1)
    table = d.setdefault(section, {})
    if rest.endswith("]"):
        name, idx = rest[:-1].split("[")
        seq = list(full[section][name])
        seq[int(idx)] = value
        table[name] = seq
    else:
        table[rest] = value


def parse_spec(text: str, root: str | Path = ".") -> SweepSpec:
    """Validate a spec's TOML text; a ``base`` path is relative to ``root``.

    Raises:
      SpecError: naming the first bad field (unknown keys, wrong types, a field that is
        not continuous or cannot vary, a value the config's rules reject, too many
        variants).
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"not valid TOML: {err}") from None
    try:
        data = _SpecFile.model_validate(raw)
    except ValidationError as err:
        raise SpecError(validation_message(err)) from None
    name = data.sweep.base
    if name in PRESETS:
        base = preset_config(name)
    else:
        path = Path(root) / name
        if not path.is_file():
            raise SpecError(f"sweep.base: neither a preset {PRESETS} nor a config file: {name!r}")
        try:
            base = load_config(path)
        except ConfigError as err:
            raise SpecError(f"sweep.base: {err}") from None
    for field, rule in data.vary.items():
        _check_field(base, field, rule)
    spec = SweepSpec(text, base, data)
    if spec.random_fields == () and spec.samples > 1:
        raise SpecError(
            f"sweep.samples = {spec.samples} repeats identical variants: no field has a "
            "random rule (uniform, log_uniform)"
        )
    if spec.n_variants > MAX_VARIANTS:
        raise SpecError(
            f"the spec makes {spec.n_variants:,} variants; at most {MAX_VARIANTS:,} per sweep "
            "(split it, e.g. over a grid field)"
        )
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SpecError(f"spec file not found: {p}") from None
    try:
        return parse_spec(text, root=p.parent)
    except SpecError as err:
        raise SpecError(f"{p}: {err}") from None
