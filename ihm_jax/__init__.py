"""ihm-jax: planning in-hand manipulation with underactuated fingers, in JAX."""

__version__ = "0.1.0"
