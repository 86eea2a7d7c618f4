"""Skill TOML configs → a validated :class:`SkillConfig` (task, object, hand, search).

A skill config names the skill and its parameters (distance, start), the object, the
friction coefficients, the hand (a hand TOML, or the built-in three-finger hand) with
its transmission range, and the search grid of the composer. Every table is optional
except ``[skill]``; unknown keys and bad values raise
:class:`~ihm_jax.config.ConfigError` naming the field.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..config import ConfigError, Finite, Pos, Section, check_c_range, parse_model, read_toml
from ..hand.config import HandConfig, parse_hand_config
from .task import SKILLS, Task, skill_task

__all__ = [
    "SearchSection",
    "SkillConfig",
    "load_hand",
    "load_skill_config",
    "skill_preset",
]

Frac = Annotated[float, Field(ge=-1, le=1, allow_inf_nan=False)]


class SkillSection(Section):
    kind: Literal["shift", "palm-to-finger", "finger-to-palm"]
    distance: Pos | None = None  # m; default per skill (ihm_jax.skills.task.SKILL_DEFAULTS)
    start: tuple[Finite, Finite, Finite] | None = None  # COM in the hand frame, m


class ObjectSection(Section):
    shape: Literal["box"] = "box"
    mass: Pos = 0.05
    size: tuple[Pos, Pos] = (0.05, 0.03)  # [width along the motion, height], m
    depth: Pos = 0.05  # extent normal to the manipulating finger's plane, m
    inertia: Pos | None = None  # planar inertia, default m (w² + h²) / 12


class ContactSection(Section):
    mu_finger: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.9
    mu_ground: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.1  # planar model's
    mu_support: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None  # default: grasp's


class HandRef(Section):
    config: str | None = None  # hand TOML, relative to this file; None: the built-in hand
    # The transmission; unset, the hand config's [transmission] (default: unlimited).
    c_range: tuple[float, float] | None = None  # T1/T2
    torque_limit: tuple[Pos, Pos] | None = None  # |T1|, |T2| [N m]

    @model_validator(mode="after")
    def _order(self):
        if self.c_range is not None:
            check_c_range(self.c_range)
        return self


class SearchSection(Section):
    """The composer's candidate grid and score (see :mod:`ihm_jax.skills.composer`)."""

    grid: Annotated[int, Field(ge=1, le=24)] = 12  # split points per leg
    speeds: list[Pos] = Field(default=[0.015, 0.03, 0.06], min_length=1, max_length=8)  # m/s
    contact_offsets: list[Frac] = Field(
        default=[-1.0, -0.5, 0.0, 0.5, 1.0], min_length=1, max_length=16
    )  # × w/2
    support_spreads: list[Annotated[float, Field(gt=0, le=1)]] = Field(
        default=[0.4, 0.8], min_length=1, max_length=8
    )  # × w/2
    max_primitives: Annotated[int, Field(ge=1, le=24)] = 4
    min_duration: Pos = 0.3
    max_duration: Pos = 3.0  # the longest primitive: longer segments are split
    regrasp_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.25
    w_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1.0  # per s
    w_torque: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 1.0  # per N m
    w_force: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0  # per N of support
    dt: Pos = 0.01

    @model_validator(mode="after")
    def _durations(self):
        if self.min_duration > self.max_duration:
            raise ValueError(
                f"min_duration {self.min_duration} exceeds max_duration {self.max_duration}"
            )
        if self.max_duration / self.dt > 2000:
            raise ValueError(
                f"max_duration / dt = {self.max_duration / self.dt:.0f} steps exceeds 2000 "
                "(every candidate is planned on that grid)"
            )
        if self.dt * 4 > self.min_duration:
            raise ValueError(f"dt {self.dt} must be ≤ min_duration / 4 = {self.min_duration / 4}")
        for name in ("speeds", "contact_offsets", "support_spreads"):
            v = getattr(self, name)
            if len(set(v)) != len(v):
                raise ValueError(f"{name} has a repeated value: {v}")
        return self


class SimulationSection(Section):
    closed_loop: bool = True
    settle_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.3


class SkillConfig(Section):
    skill: SkillSection
    object: ObjectSection = ObjectSection()
    contact: ContactSection = ContactSection()
    hand: HandRef = HandRef()
    search: SearchSection = SearchSection()
    simulation: SimulationSection = SimulationSection()

    def limits(self, hc: HandConfig) -> tuple[tuple[float, float], tuple[float, float] | None]:
        """(c_range, torque_limit): this config's, else the hand's ``[transmission]``."""
        t = hc.transmission
        c = self.hand.c_range if self.hand.c_range is not None else t.c_range
        tl = self.hand.torque_limit if self.hand.torque_limit is not None else t.torque_limit
        return c, tl

    def task(self) -> Task:
        s = self.skill
        return skill_task(s.kind, s.distance, s.start, height=self.object.size[1])


def parse_skill_config(data: dict) -> SkillConfig:
    return parse_model(SkillConfig, data)


def load_hand(ref: HandRef, here: Path | None) -> HandConfig:
    """The hand a skill config names (its ``[primitive]`` is not used by skills)."""
    if ref.config is None:
        text = resources.files("ihm_jax").joinpath("data/hands/three_finger.toml").read_text()
        return parse_hand_config(tomllib.loads(text))
    path = Path(ref.config)
    if not path.is_absolute() and here is not None:
        path = here / path
    try:
        return parse_hand_config(read_toml(path))
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def load_skill_config(path: str | Path) -> tuple[SkillConfig, HandConfig]:
    """Read and validate a skill config and its hand."""
    p = Path(path)
    try:
        cfg = parse_skill_config(read_toml(p))
        return cfg, load_hand(cfg.hand, p.parent)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None


def skill_preset(kind: str) -> tuple[SkillConfig, HandConfig]:
    """A skill's built-in task on the default hand with the default object and grid."""
    if kind not in SKILLS:
        raise ValueError(f"unknown skill {kind!r}; choose one of {SKILLS}")
    cfg = parse_skill_config({"skill": {"kind": kind}})
    return cfg, load_hand(cfg.hand, None)
