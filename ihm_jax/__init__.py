"""ihm-jax: planning in-hand manipulation with underactuated fingers, in JAX."""

from ._devices import default_compile_cache as default_compile_cache
from ._devices import live_programs as live_programs
from ._devices import no_compile_cache as no_compile_cache
from ._devices import set_max_programs as set_max_programs
from ._devices import split_batch as split_batch
from ._devices import use_compile_cache as use_compile_cache
from ._devices import use_cpu_cores as use_cpu_cores

__version__ = "0.1.0"
__all__ = [
    "default_compile_cache",
    "live_programs",
    "no_compile_cache",
    "set_max_programs",
    "split_batch",
    "use_compile_cache",
    "use_cpu_cores",
]
