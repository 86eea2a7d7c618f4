"""argparse types and shared options for the command line: numbers checked where they are
parsed, so a bad value fails at once with the option's name instead of after the
computation."""

from __future__ import annotations

import argparse


def positive_int(text: str) -> int:
    """An integer ≥ 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer ≥ 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1, got {v}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def add_ground_contact_option(
    parser: argparse.ArgumentParser, default: str | None = "solid"
) -> None:
    """``--ground-contact solid|planar`` (:class:`ihm_jax.sim.model.SimOptions`)."""
    parser.add_argument(
        "--ground-contact",
        choices=("solid", "planar"),
        default=default,
        help="object–ground contacts: the object's geom (solid, the reference) or its "
        "section in the finger's plane (planar: a box's two bottom edges, a cylinder's "
        "lowest point; fewer contacts)",
    )


def add_impl_option(parser: argparse.ArgumentParser) -> None:
    """``--impl jax|warp``: MJX's implementation (:func:`ihm_jax.sim.mjx.put_model`)."""
    parser.add_argument(
        "--impl",
        choices=("jax", "warp"),
        default="jax",
        help="MJX implementation: JAX, or MuJoCo Warp through XLA's FFI (always float32; "
        "needs ihm-jax[warp])",
    )
