"""Hand TOML configs → validated :class:`Hand`, :class:`Grasp` and the primitive they run.

A hand config names its fingers (2R parameters, base pose), the grasp (which finger
performs the primitive; where each support finger touches the object, its inward
normal and μ), the planar primitive (a built-in preset or a primitive config file,
relative to the hand config) and the support-problem options. Unknown keys, wrong
types and out-of-range values raise :class:`~ihm_jax.config.ConfigError` naming the
field; so do a manipulating finger that differs from the primitive's finger, a gravity
that the primitive's plane does not contain, and contacts off the object's surface.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

import jax.numpy as jnp
import numpy as np
from pydantic import Field, model_validator

from ..config import (
    Config,
    ConfigError,
    Finite,
    NonNeg,
    Pos,
    Section,
    check_c_range,
    load_config,
    parse_model,
    read_toml,
)
from ..dynamics import FingerParams
from .model import Grasp, Hand
from .plan3d import SupportOptions
from .rigid import rotation_rpy, transform

Vec3 = tuple[Finite, Finite, Finite]

HAND_PRESETS = ("sliding",)


class FingerSection(Section):
    name: str = Field(min_length=1)
    link_lengths: tuple[Pos, Pos]
    link_masses: tuple[Pos, Pos]
    link_inertias: tuple[NonNeg, NonNeg] | None = None  # default m L²/12
    elbow: Literal["up", "down"] = "up"
    base_position: Vec3 = (0.0, 0.0, 0.0)  # m, in the hand frame
    base_rpy: Vec3 = (0.0, 0.0, 0.0)  # rad, R = Rz(γ) Ry(β) Rx(α) (Eq 2.6)


class HandSection(Section):
    gravity: Vec3 = (0.0, 0.0, -9.80665)
    fingers: list[FingerSection] = Field(min_length=2)

    @model_validator(mode="after")
    def _unique(self):
        names = [f.name for f in self.fingers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"finger names must be unique, {dup[0]!r} repeats")
        return self


class SupportContact(Section):
    finger: str
    contact: Vec3 = Field(description="object body frame: x depth, y width, z height")
    normal: Vec3 = Field(description="inward normal, object body frame")
    mu: NonNeg


class GraspSection(Section):
    manipulator: str
    object_depth: Pos
    supports: list[SupportContact] = Field(min_length=1)


class PrimitiveRef(Section):
    preset: Literal["sliding", "rolling", "tipping"] | None = None
    config: str | None = None  # path relative to this file

    @model_validator(mode="after")
    def _one(self):
        if (self.preset is None) == (self.config is None):
            raise ValueError("give exactly one of preset or config")
        return self


class SupportSection(Section):
    wrench: Literal["newton_euler", "static"] = "newton_euler"
    out_of_plane: Literal["load", "zero"] = "load"
    plane_tol: Pos = 1e-6
    solver: Literal["auto", "socp"] = "auto"


class TransmissionSection(Section):
    """The manipulating finger's transmission: the ratio c = T1/T2 it can produce and
    its torque limits (used by skills and hand scores)."""

    c_range: tuple[float, float] = (-math.inf, math.inf)
    torque_limit: tuple[Pos, Pos] | None = None  # |T1|, |T2| [N m]; None: unlimited

    @model_validator(mode="after")
    def _order(self):
        check_c_range(self.c_range)
        return self


class HandConfig(Section):
    hand: HandSection
    grasp: GraspSection
    primitive: PrimitiveRef
    transmission: TransmissionSection = TransmissionSection()
    support: SupportSection = SupportSection()

    @model_validator(mode="after")
    def _names(self):
        names = [f.name for f in self.hand.fingers]
        g = self.grasp
        if g.manipulator not in names:
            raise ValueError(f"grasp.manipulator {g.manipulator!r} is not a finger ({names})")
        used = [s.finger for s in g.supports]
        for k, s in enumerate(g.supports):
            if s.finger not in names:
                raise ValueError(f"grasp.supports.{k}.finger {s.finger!r} is not a finger")
            if s.finger == g.manipulator:
                raise ValueError(f"grasp.supports.{k}.finger {s.finger!r} is the manipulator")
            if used.count(s.finger) > 1:
                raise ValueError(f"grasp.supports.{k}.finger {s.finger!r} is used twice")
            if math.hypot(*s.normal) == 0:
                raise ValueError(f"grasp.supports.{k}.normal must be non-zero")
        return self

    def options(self) -> SupportOptions:
        s = self.support
        return SupportOptions(
            wrench=s.wrench, out_of_plane=s.out_of_plane, plane_tol=s.plane_tol, solver=s.solver
        )

    def hand_arrays(self) -> Hand:
        fs = self.hand.fingers
        params = []
        for f in fs:
            i1, i2 = f.link_inertias or (None, None)
            params.append(
                FingerParams.create(
                    l1=f.link_lengths[0],
                    l2=f.link_lengths[1],
                    m1=f.link_masses[0],
                    m2=f.link_masses[1],
                    i1=i1,
                    i2=i2,
                )
            )
        stacked = FingerParams(
            *(jnp.stack([getattr(p, k) for p in params]) for k in FingerParams.__dataclass_fields__)
        )
        bases = jnp.stack(
            [
                transform(rotation_rpy(jnp.asarray(f.base_rpy)), jnp.asarray(f.base_position))
                for f in fs
            ]
        )
        return Hand(
            bases=bases,
            fingers=stacked,
            gravity=jnp.asarray(self.hand.gravity),
            names=tuple(f.name for f in fs),
            elbows=tuple(f.elbow for f in fs),
        )

    def grasp_arrays(self, primitive: Config) -> Grasp:
        """The grasp, checked against the primitive's object (its surface, COM frame)."""
        names = [f.name for f in self.hand.fingers]
        g = self.grasp
        o = primitive.object
        w, h = o.extent
        half = np.array([g.object_depth / 2, w / 2, h / 2])
        normals = []
        for k, s in enumerate(g.supports):
            p = np.asarray(s.contact, float)
            n = np.asarray(s.normal, float) / np.linalg.norm(s.normal)
            field = f"grasp.supports.{k}"
            if o.shape == "box":
                ratio = np.abs(p) / half
                on_surface = abs(ratio.max() - 1.0) <= 1e-6
            else:  # disk → cylinder along body x
                rr = math.hypot(p[1], p[2])
                on_surface = (abs(rr / o.size[0] - 1) <= 1e-6 and abs(p[0]) <= half[0]) or (
                    abs(abs(p[0]) / half[0] - 1) <= 1e-6 and rr <= o.size[0]
                )
            if not on_surface:
                raise ConfigError(
                    f"{field}.contact {list(s.contact)} is not on the object's surface "
                    f"(half extents x, y, z = {half.tolist()} m)"
                )
            if not float(n @ -p) > 0:
                raise ConfigError(f"{field}.normal {list(s.normal)} must point into the object")
            normals.append(n)
        return Grasp(
            contacts=jnp.asarray([s.contact for s in g.supports], dtype=float),
            normals=jnp.asarray(np.stack(normals)),
            mu=jnp.asarray([s.mu for s in g.supports], dtype=float),
            depth=jnp.asarray(g.object_depth),
            manipulator=names.index(g.manipulator),
            supports=tuple(names.index(s.finger) for s in g.supports),
        )

    def check_primitive(self, primitive: Config) -> None:
        """The manipulating finger must be the primitive's, and its plane must hold the
        hand's gravity as the primitive's in-plane gravity."""
        names = [f.name for f in self.hand.fingers]
        i = names.index(self.grasp.manipulator)
        f, pf = self.hand.fingers[i], primitive.finger
        for key in ("link_lengths", "link_masses"):
            if not np.allclose(getattr(f, key), getattr(pf, key), rtol=1e-12, atol=0):
                raise ConfigError(
                    f"hand.fingers.{i}.{key} {list(getattr(f, key))} must equal the "
                    f"primitive's finger.{key} {list(getattr(pf, key))} (it performs that plan)"
                )
        e = primitive.environment
        g2 = np.array([math.cos(e.gravity_direction), math.sin(e.gravity_direction)]) * e.gravity
        R = np.asarray(rotation_rpy(jnp.asarray(f.base_rpy)))
        g3 = R @ np.array([0.0, g2[0], g2[1]])
        want = np.asarray(self.hand.gravity)
        if np.linalg.norm(g3 - want) > 1e-6 * max(1.0, float(np.linalg.norm(want))):
            raise ConfigError(
                f"hand.gravity {list(self.hand.gravity)} differs from the primitive's gravity "
                f"placed in hand.fingers.{i}'s plane ({np.round(g3, 9).tolist()}); turn the "
                "manipulating finger (base_rpy) or set hand.gravity"
            )


def parse_hand_config(data: dict) -> HandConfig:
    return parse_model(HandConfig, data)


def _primitive(cfg: HandConfig, here: Path | None) -> Config:
    from ..presets import preset_config

    ref = cfg.primitive
    if ref.preset is not None:
        return preset_config(ref.preset)
    assert ref.config is not None  # PrimitiveRef holds exactly one of the two
    path = Path(ref.config)
    if not path.is_absolute() and here is not None:
        path = here / path
    return load_config(path)


def load_hand_config(path: str | Path) -> tuple[HandConfig, Config]:
    """Read and validate a hand config and the primitive it names: (hand cfg, primitive cfg)."""
    p = Path(path)
    data = read_toml(p)
    try:
        cfg = parse_hand_config(data)
        prim = _primitive(cfg, p.parent)
        cfg.check_primitive(prim)
        cfg.grasp_arrays(prim)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None
    return cfg, prim


def hand_preset(name: str = "sliding") -> tuple[HandConfig, Config]:
    """The default three-finger hand (``ihm_jax/data/hands/three_finger.toml``) holding the
    thesis's ``name`` primitive (only "sliding" has a grasp for it)."""
    if name not in HAND_PRESETS:
        raise ValueError(f"unknown hand preset {name!r}; choose one of {HAND_PRESETS}")
    text = resources.files("ihm_jax").joinpath("data/hands/three_finger.toml").read_text()
    cfg = parse_hand_config(tomllib.loads(text))
    prim = _primitive(cfg, None)
    cfg.check_primitive(prim)
    cfg.grasp_arrays(prim)
    return cfg, prim
