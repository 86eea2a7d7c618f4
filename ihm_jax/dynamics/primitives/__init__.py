"""The per-kind laws of the mechanism, registered by :class:`Kind`.

``law(kind, ground_model)`` is the :class:`Law` of a primitive: sliding
(:mod:`.sliding`, two ground models), rolling (:mod:`.rolling`) and tipping
(:mod:`.tipping`). The mechanism, the planner, the closed loop, the config checks and
the figures ask the law instead of comparing kind strings.
"""

from __future__ import annotations

from . import rolling, sliding, tipping
from .law import GROUND_MODELS, Kind, Law

__all__ = ["GROUND_MODELS", "KINDS", "LAWS", "Kind", "Law", "law"]

KINDS = tuple(k.value for k in Kind)

# (kind, ground model) → law; rolling and tipping have one ground model, the thesis's.
LAWS: dict[tuple[Kind, str], Law] = {
    (Kind.SLIDING, "thesis"): sliding.THESIS,
    (Kind.SLIDING, "edges"): sliding.EDGES,
    (Kind.ROLLING, "thesis"): rolling.LAW,
    (Kind.TIPPING, "thesis"): tipping.LAW,
}


def law(kind: str, ground_model: str = "thesis") -> Law:
    """The :class:`Law` of a primitive of ``kind`` under ``ground_model``.

    Rolling and tipping have a single ground contact: their ground model is ignored
    (the config refuses "edges" for them). Raises ValueError for an unknown kind or
    ground model.
    """
    try:
        k = Kind(kind)
    except ValueError:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}") from None
    if ground_model not in GROUND_MODELS:
        raise ValueError(f"ground_model must be one of {GROUND_MODELS}, got {ground_model!r}")
    return LAWS.get((k, ground_model), LAWS[(k, "thesis")])
