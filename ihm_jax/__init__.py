"""ihm-jax: planning in-hand manipulation with underactuated fingers, in JAX."""

from ._devices import use_cpu_cores as use_cpu_cores

__version__ = "0.1.0"
__all__ = ["use_cpu_cores"]
