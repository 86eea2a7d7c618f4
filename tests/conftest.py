"""Shared test setup: float64 is the reference precision on CPU."""

import jax

jax.config.update("jax_enable_x64", True)
