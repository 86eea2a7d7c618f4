"""TOML configs → validated, typed parameters → (Primitive, PlanOptions).

Every assumption the thesis leaves open is an explicit field (docs/model.md, "Gaps"):
the object's COM position, the elbow branch, the frame the contact point is given in,
the ground model and the friction-cone frame. Unknown keys, wrong types and
out-of-range values raise :class:`ConfigError` naming the field, its value and what
is allowed.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal

import jax.numpy as jnp
from jax.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .dynamics import FingerParams
from .dynamics.mechanism import Scene
from .dynamics.primitives import LAWS, Kind, law
from .planner import PlanOptions, Primitive

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class ConfigError(ValueError):
    """A config that cannot be planned; the message names the field."""


def check_c_range(c_range) -> None:
    """ValueError unless c_range = [c_min, c_max] with c_min ≤ c_max (±inf allowed)."""
    lo, hi = c_range
    if math.isnan(lo) or math.isnan(hi) or not lo <= hi:
        raise ValueError(f"c_range must be [c_min, c_max] with c_min ≤ c_max, got {[lo, hi]}")


class Section(BaseModel):
    """A config table: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class FingerSection(Section):
    link_lengths: tuple[Pos, Pos]
    link_masses: tuple[Pos, Pos]
    link_inertias: tuple[NonNeg, NonNeg] | None = None  # default m L²/12 (slender rod)
    com_fractions: tuple[
        Annotated[float, Field(ge=0, le=1)], Annotated[float, Field(ge=0, le=1)]
    ] = (0.5, 0.5)
    elbow: Literal["up", "down"] = "up"


class ObjectSection(Section):
    shape: Literal["box", "disk"]
    mass: Pos
    size: list[Pos] = Field(description="box: [width, height]; disk: [radius]")
    inertia: NonNeg | None = None  # default: box m(w²+h²)/12 (Eq 2.69), disk m r²/2 (Eq 2.55)
    position: tuple[Finite, Finite] = Field(description="COM at the start, finger-base frame")

    @model_validator(mode="after")
    def _size_matches_shape(self):
        want = 2 if self.shape == "box" else 1
        if len(self.size) != want:
            raise ValueError(
                f"size must have {want} value(s) for a {self.shape} "
                f"({'[width, height]' if want == 2 else '[radius]'}), got {self.size}"
            )
        return self

    @property
    def extent(self) -> tuple[float, float]:
        return (self.size[0], self.size[1]) if self.shape == "box" else (2 * self.size[0],) * 2


class ContactSection(Section):
    position: tuple[Finite, Finite]
    frame: Literal["com", "bottom_center"] = "com"
    normal: tuple[Finite, Finite] | None = None  # body-axes outward normal; default per shape
    mu_finger: NonNeg
    mu_ground: NonNeg


class EnvironmentSection(Section):
    gravity: NonNeg = 9.80665
    gravity_direction: Finite = 3 * math.pi / 2  # radians from +x; 3π/2 points down


class PrimitiveSection(Section):
    kind: Literal["sliding", "rolling", "tipping"]
    waypoints: list[Finite] = Field(min_length=2)
    durations: list[Pos] = Field(min_length=1)
    dt: Pos = 0.01

    @model_validator(mode="after")
    def _lengths(self):
        if len(self.waypoints) != len(self.durations) + 1:
            raise ValueError(
                f"waypoints needs len(durations) + 1 = {len(self.durations) + 1} "
                f"values, got {len(self.waypoints)}"
            )
        if self.dt > sum(self.durations):
            raise ValueError(f"dt = {self.dt} exceeds the total duration {sum(self.durations)}")
        return self


class SolverSection(Section):
    objective: Literal["sum", "max", "lightest", "margin"] = "sum"
    ground_model: Literal["thesis", "edges"] = "thesis"
    derivatives: Literal["analytic", "finite_difference"] = "analytic"
    cone: Literal["world", "contact"] = "world"
    solver: Literal["exact", "ipm"] = "exact"
    actuation: Literal["positive", "negative", "either"] = "either"


class LimitsSection(Section):
    c_range: tuple[float, float] = (-math.inf, math.inf)
    torque_limit: tuple[Pos, Pos] = (math.inf, math.inf)
    force_limit: Pos = math.inf

    @model_validator(mode="after")
    def _order(self):
        check_c_range(self.c_range)
        return self


class RobustSection(Section):
    """Margins the plan keeps from the edges where physics flips it (docs/model.md)."""

    friction_safety: tuple[
        Annotated[float, Field(ge=1, allow_inf_nan=False)],
        Annotated[float, Field(ge=1, allow_inf_nan=False)],
    ] = (1.0, 1.0)  # the plan's cones use μ/s (finger, ground)
    normal_floor: NonNeg = 0.0  # N: every contact's normal force at least this


class Config(Section):
    finger: FingerSection
    object: ObjectSection
    contact: ContactSection
    environment: EnvironmentSection = EnvironmentSection()
    primitive: PrimitiveSection
    solver: SolverSection = SolverSection()
    limits: LimitsSection = LimitsSection()
    robust: RobustSection = RobustSection()

    @model_validator(mode="after")
    def _start_matches_path(self):
        p = self.primitive
        lw = law(p.kind)
        if not lw.static_ground and self.robust.friction_safety[1] != 1.0:
            raise ValueError(
                f"robust.friction_safety[1] = {self.robust.friction_safety[1]} applies to a "
                "static ground contact (rolling, tipping); sliding's ground friction is "
                "kinetic, a law rather than a bound: leave it at 1"
            )
        self.check_objective(self.solver.objective)
        if lw.start_on_path and abs(self.object.position[0] - p.waypoints[0]) > 1e-9:
            raise ValueError(
                f"object.position[0] = {self.object.position[0]} must equal "
                f"primitive.waypoints[0] = {p.waypoints[0]} for {p.kind} (the waypoints are "
                "the COM x coordinate)"
            )
        if not lw.start_on_path and abs(p.waypoints[0]) > 1e-12:
            raise ValueError(
                f"primitive.waypoints[0] must be 0 for tipping (the tilt starts "
                f"from rest on the ground), got {p.waypoints[0]}"
            )
        if (Kind(p.kind), self.solver.ground_model) not in LAWS:
            raise ValueError(
                f"solver.ground_model = '{self.solver.ground_model}' applies to sliding only"
            )
        if self.object.shape != lw.shape:
            raise ValueError(f"primitive.kind = '{p.kind}' needs object.shape = '{lw.shape}'")
        self._contact_on_surface()
        return self

    def check_objective(self, objective: str) -> None:
        """ValueError if ``objective`` cannot be planned with this config's limits:
        "margin" needs a finite torque or force limit, else the margins grow without
        bound as the finger squeezes harder."""
        lim = self.limits
        if objective == "margin" and not (
            any(math.isfinite(t) for t in lim.torque_limit) or math.isfinite(lim.force_limit)
        ):
            raise ValueError(
                "objective 'margin' needs a finite limits.torque_limit or limits.force_limit: "
                "without one the margins grow without bound as the finger squeezes harder"
            )

    def _contact_on_surface(self) -> None:
        """The fingertip touches the object: the contact point lies on its boundary
        (within 1e-6 of its size), else the plan would push on air."""
        o, c = self.object, self.contact
        x, y = c.position
        if o.shape == "box":
            w, h = o.size[0] / 2, o.size[1] / 2
            y = y - h if c.frame == "bottom_center" else y
            tol = 1e-6 * max(w, h)
            inside = abs(x) <= w + tol and abs(y) <= h + tol
            on = inside and (abs(abs(x) - w) <= tol or abs(abs(y) - h) <= tol)
            where = f"a face of the {2 * w:g} × {2 * h:g} m box (|x| = {w:g} or |y| = {h:g})"
        else:
            r = o.size[0]
            y = y - r if c.frame == "bottom_center" else y
            tol = 1e-6 * r
            on = abs(math.hypot(x, y) - r) <= tol
            where = f"the disk's rim (radius {r:g} m)"
        if not on:
            raise ValueError(
                f"contact.position {list(c.position)} ({c.frame} frame) is not on the "
                f"object's surface: it must lie on {where}, in the COM frame"
            )

    def options(self, n_steps: int | None = None) -> PlanOptions:
        s = self.solver
        return PlanOptions(
            kind=Kind(self.primitive.kind),
            ground_model=s.ground_model,
            derivatives=s.derivatives,
            objective=s.objective,
            cone=s.cone,
            elbow=self.finger.elbow,
            actuation=s.actuation,
            solver=s.solver,
            dt=self.primitive.dt,
            n_steps=n_steps,
        )

    def numeric_fields(self) -> dict[str, float]:
        """Every continuous field by its address (``"finger.link_lengths[0]"``, ``"object.mass"``).

        Optional fields appear only when the config sets them (``finger.link_inertias``,
        ``object.inertia``, ``contact.normal``); unset, they follow their defaults.
        """
        out: dict[str, float] = {}
        for section, fields in self.model_dump().items():
            for name, value in fields.items():
                key = f"{section}.{name}"
                if isinstance(value, bool) or isinstance(value, str) or value is None:
                    continue
                if isinstance(value, (int, float)):
                    out[key] = float(value)
                else:
                    out |= {f"{key}[{i}]": float(x) for i, x in enumerate(value)}
        return out

    def primitive_arrays(self, values: Mapping[str, ArrayLike] | None = None) -> Primitive:
        """The planner's arrays; ``values`` overrides fields of :meth:`numeric_fields` by address.

        Overrides may be traced (jit/vmap): sweeps build each variant's primitive this
        way, so derived quantities (default inertias, a ``bottom_center`` contact, a
        disk's normal) follow the varied fields exactly as they follow the config.
        Overrides are not validated here; :mod:`ihm_jax.sweep` checks them up front.
        """
        base = self.numeric_fields()
        values = dict(values or {})
        unknown = sorted(set(values) - set(base))
        if unknown:
            raise ConfigError(f"not a continuous field of this config: {', '.join(unknown)}")

        def v(key: str):
            return jnp.asarray(values[key] if key in values else base[key], dtype=float)

        def pair(key: str):
            return v(f"{key}[0]"), v(f"{key}[1]")

        f, o, c = self.finger, self.object, self.contact
        (l1, l2), (m1, m2) = pair("finger.link_lengths"), pair("finger.link_masses")
        if f.link_inertias is None:
            i1, i2 = m1 * l1**2 / 12.0, m2 * l2**2 / 12.0
        else:
            i1, i2 = pair("finger.link_inertias")
        k1, k2 = pair("finger.com_fractions")
        g, gd = v("environment.gravity"), v("environment.gravity_direction")
        finger = FingerParams(
            l1=l1,
            l2=l2,
            lc1=k1 * l1,
            lc2=k2 * l2,
            m1=m1,
            m2=m2,
            i1=i1,
            i2=i2,
            gravity=jnp.stack([g * jnp.cos(gd), g * jnp.sin(gd)]),
        )
        mass = v("object.mass")
        if o.shape == "box":
            w, h = pair("object.size")
        else:
            w = h = 2.0 * v("object.size[0]")
        if o.inertia is not None:
            inertia = v("object.inertia")
        elif o.shape == "box":
            inertia = mass * (w**2 + h**2) / 12.0
        else:
            inertia = mass * w**2 / 8.0  # m r² / 2 with r = w / 2
        cx, cy = pair("contact.position")
        contact = jnp.stack([cx, cy - (h / 2 if c.frame == "bottom_center" else 0.0)])
        if c.normal is not None:
            normal = jnp.stack(pair("contact.normal"))
        elif o.shape == "disk":
            r = jnp.hypot(contact[0], contact[1])
            normal = contact / jnp.where(r > 0, r, 1.0)  # radial; (0, 0) at the centre
        else:
            normal = jnp.array([0.0, 1.0])  # top face
        nn = jnp.hypot(normal[0], normal[1])
        if not values and float(nn) == 0:
            raise ConfigError("contact.normal must be non-zero")
        normal = normal / nn
        n_way = len(self.primitive.waypoints)
        waypoints = jnp.stack([v(f"primitive.waypoints[{i}]") for i in range(n_way)])
        durations = jnp.stack(
            [v(f"primitive.durations[{i}]") for i in range(len(self.primitive.durations))]
        )
        scene = Scene(
            finger=finger,
            size=jnp.stack([w, h]),
            mass=mass,
            inertia=inertia,
            start=jnp.stack(pair("object.position")),
            contact=contact,
            normal=normal,
            mu_finger=v("contact.mu_finger"),
            mu_ground=v("contact.mu_ground"),
            c_range=jnp.stack(pair("limits.c_range")),
            torque_limit=jnp.stack(pair("limits.torque_limit")),
            force_limit=v("limits.force_limit"),
            friction_safety=jnp.stack(pair("robust.friction_safety")),
            normal_floor=v("robust.normal_floor"),
        )
        return Primitive(scene=scene, waypoints=waypoints, durations=durations)


_UNITS = {
    "finger.link_lengths": "m",
    "finger.link_masses": "kg",
    "finger.link_inertias": "kg m²",
    "object.mass": "kg",
    "object.size": "m",
    "object.inertia": "kg m²",
    "object.position": "m",
    "contact.position": "m",
    "environment.gravity": "m/s²",
    "environment.gravity_direction": "rad",
    "primitive.durations": "s",
    "primitive.dt": "s",
    "limits.torque_limit": "N m",
    "limits.force_limit": "N",
    "robust.normal_floor": "N",
}


def field_unit(path: str, kind: str) -> str:
    """The unit of a config field (``"object.mass"``, ``"primitive.durations[1]"``) for a
    primitive ``kind``, or "" (μ, com_fractions, c_range, contact.normal: none).
    Waypoints are the primitive's coordinate: m (sliding: COM x; rolling: centre x),
    rad (tipping: the tilt)."""
    base = path.split("[", 1)[0]
    if base == "primitive.waypoints":
        return law(kind).coordinate[2]
    return _UNITS.get(base, "")


def validation_message(err: ValidationError) -> str:
    """A pydantic error as one line: ``field.path: message (got value)``, ``; ``-joined."""
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-"))
        val = e.get("input")
        if e["type"] == "missing" or isinstance(val, dict):
            parts.append(f"{loc}: {e['msg']}")
        else:
            parts.append(f"{loc}: {e['msg']} (got {val!r})" if loc else e["msg"])
    return "; ".join(parts)


def parse_model(model: type[Section], data: dict):
    """Validate ``data`` as ``model``; errors become one :class:`ConfigError` line."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(validation_message(err)) from None


def parse_config(data: dict) -> Config:
    """Validate a config dict (as read from TOML)."""
    return parse_model(Config, data)


def read_toml(path: Path) -> dict:
    """A TOML file as a dict; a missing file or bad TOML raises :class:`ConfigError`."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file."""
    p = Path(path)
    data = read_toml(p)
    try:
        return parse_config(data)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def config_toml(data: dict, header: str = "") -> str:
    """A config dict (``Config.model_dump()``) as TOML text; None values are omitted."""
    lines = [f"# {h}" for h in header.splitlines()]
    for section, fields in data.items():
        lines.append(f"\n[{section}]")
        for k, v in fields.items():
            if v is not None:
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines).lstrip("\n") + "\n"
