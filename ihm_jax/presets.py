"""The thesis's three primitives (Tables 2.1–2.3), from the built-in TOML configs.

The files are ``ihm_jax/data/thesis/{sliding,rolling,tipping}.toml`` (copies in
``configs/thesis/``); every choice the text leaves open is a commented field there.
"""

from __future__ import annotations

from importlib import resources

from .config import Config, parse_config
from .planner import PlanOptions, Primitive

PRESETS = ("sliding", "rolling", "tipping")


def preset_config(name: str) -> Config:
    """The validated :class:`~ihm_jax.config.Config` of a built-in preset."""
    import tomllib

    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {PRESETS}")
    text = resources.files("ihm_jax").joinpath(f"data/thesis/{name}.toml").read_text()
    return parse_config(tomllib.loads(text))


def preset(name: str) -> tuple[Primitive, PlanOptions]:
    """``(primitive, options)`` for "sliding" (Table 2.1), "rolling" (2.2), "tipping" (2.3)."""
    cfg = preset_config(name)
    return cfg.primitive_arrays(), cfg.options()


def randomized(
    name: str, batch: int, *, seed: int = 0, spread: float = 0.2, vary_size: bool = False
) -> tuple[Primitive, PlanOptions]:
    """``batch`` random variants of a preset (:func:`ihm_jax.variants.randomize`).

    Returns:
      (primitives with a leading batch axis on every leaf, the preset's options).
    """
    from .variants import randomize

    prim, opts = preset(name)
    return randomize(prim, batch, seed=seed, spread=spread, vary_size=vary_size), opts
