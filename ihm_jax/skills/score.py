r"""A hand's skill score: the standard skill tasks over object sizes, attempted by the composer.

The thesis proposes Exner's in-hand manipulation skills as a metric for robot hands.
Here a hand design (its fingers and bases, its transmission range and torque limits)
attempts every skill of :data:`~ihm_jax.skills.task.SKILLS` on every box of
:data:`OBJECT_SIZES`; a task *succeeds* when the composer finds a sequence of primitives
whose every step's LP (torques within the transmission range and limits, friction at
every contact) and support SOCP is solved. The score is the fraction that succeed;
two hands scored on the same set compare on the same footing.

Boxes of one density (that of the default 0.05 × 0.03 × 0.05 m, 50 g box), resting on
the support plane. Each starts with its palm-side edge where the default box's is at
its skill's start (COM y = y₀ + (w − 0.05)/2), so a larger box does not start inside
the fingers' bases.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..hand.config import HandConfig
from .composer import compose
from .config import SkillConfig, parse_skill_config
from .task import SKILL_DEFAULTS, SKILLS, skill_task

__all__ = ["OBJECT_SIZES", "HandScore", "score_hand"]

# name → (width along the motion, height, depth) [m]
OBJECT_SIZES = {
    "small": (0.03, 0.02, 0.03),
    "medium": (0.05, 0.03, 0.05),
    "large": (0.07, 0.04, 0.07),
}
DENSITY = 0.05 / (0.05 * 0.03 * 0.05)  # kg/m³ of the default box


@dataclasses.dataclass(frozen=True)
class HandScore:
    """One hand's results on the standard set (one row per skill × size)."""

    name: str
    rows: list[dict]
    seconds: float

    @property
    def score(self) -> float:
        return float(np.mean([r["success"] for r in self.rows]))

    def table(self) -> dict:
        return {"hand": self.name, "score": self.score, "tasks": self.rows}


def score_hand(hc: HandConfig, name: str, base: SkillConfig | None = None, progress=None):
    """Attempt every skill on every object size with the hand ``hc``.

    Args:
      hc: the hand (its ``[transmission]`` sets c_range and torque limits).
      name: a label for the tables.
      base: skill config whose friction and search grid are used (default: the
        built-in defaults); its skill, object, distance and [hand] are replaced.
      progress: optional callable taking one message string.
    """
    say = progress or (lambda msg: None)
    base = base or parse_skill_config({"skill": {"kind": "shift"}})
    # the hand's own [transmission], not the base config's override
    base = base.model_copy(update={"hand": type(base.hand)()})
    rows = []
    t0 = time.perf_counter()
    for skill in SKILLS:
        for size_name, (w, h, depth) in OBJECT_SIZES.items():
            mass = DENSITY * w * h * depth
            cfg = base.model_copy(
                update={
                    "skill": base.skill.model_copy(
                        update={"kind": skill, "start": None, "distance": None}
                    ),
                    "object": base.object.model_copy(
                        update={"size": (w, h), "depth": depth, "mass": mass, "inertia": None}
                    ),
                }
            )
            y0 = SKILL_DEFAULTS[skill][1] + (w - 0.05) / 2
            task = skill_task(skill, None, start=(0.0, y0, h / 2), height=h)
            comp = compose(task, cfg, hc)
            row = {
                "skill": skill,
                "object": size_name,
                "size_m": [w, h, depth],
                "distance_m": float(task.poses[-1, 1, 3] - task.poses[0, 1, 3]),
                "mass_kg": round(mass, 6),
                "success": comp.feasible,
                "reason": comp.reason,
                "primitives": len(comp.primitives),
                "time_s": comp.total_time if comp.feasible else math.nan,
                "peak_torque_Nm": max((p.peak_torque for p in comp.primitives), default=math.nan),
                "c_min": min((p.c_range[0] for p in comp.primitives), default=math.nan),
                "c_max": max((p.c_range[1] for p in comp.primitives), default=math.nan),
                "max_support_force_N": max(
                    (p.max_support_force for p in comp.primitives), default=math.nan
                ),
                "candidates": comp.stats["candidates_planned"],
            }
            rows.append(row)
            say(f"{name}: {skill} / {size_name}: {'ok' if comp.feasible else 'impossible'}")
    return HandScore(name, rows, time.perf_counter() - t0)
