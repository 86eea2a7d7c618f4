"""Batched, differentiable convex solvers in JAX. They know nothing of fingers."""

from ._lp import INF_BOUND as INF_BOUND
from ._lp import LPOptions as LPOptions
from ._lp import LPSolution as LPSolution
from ._lp import solve_lp as solve_lp
from ._socp import SOCPInputError as SOCPInputError
from ._socp import SOCPOptions as SOCPOptions
from ._socp import SOCPSolution as SOCPSolution
from ._socp import solve_socp as solve_socp
from ._socp import validate_socp as validate_socp
from ._status import LPStatus as LPStatus
from ._status import SOCPStatus as SOCPStatus
from ._validate import LPInputError as LPInputError
from ._validate import validate_lp as validate_lp

__all__ = [
    "INF_BOUND",
    "LPInputError",
    "LPOptions",
    "LPSolution",
    "LPStatus",
    "SOCPInputError",
    "SOCPOptions",
    "SOCPSolution",
    "SOCPStatus",
    "solve_lp",
    "solve_socp",
    "validate_lp",
    "validate_socp",
]

from ._line import LineMaximin as LineMaximin
from ._line import LineSolution as LineSolution
from ._line import solve_line_lp as solve_line_lp
from ._line import solve_line_maximin as solve_line_maximin

__all__ += ["LineMaximin", "LineSolution", "solve_line_lp", "solve_line_maximin"]
