"""Solver status codes shared by the LP and SOCP solvers."""

from __future__ import annotations

import enum


class LPStatus(enum.IntEnum):
    """Outcome of one solve. Batched results carry one code per element.

    Compare by name (``status == LPStatus.SOLVED``), never by value.
    """

    SOLVED = 0
    PRIMAL_INFEASIBLE = 1
    DUAL_INFEASIBLE = 2
    MAX_ITERATIONS = 3
    NUMERICAL_ERROR = 4
    INVALID_INPUT = 5

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    LPStatus.SOLVED: "optimal to the requested tolerances (re-checked on the original data)",
    LPStatus.PRIMAL_INFEASIBLE: (
        "primal infeasible: a Farkas certificate (y, z) was found (also when the dual is "
        "infeasible too)"
    ),
    LPStatus.DUAL_INFEASIBLE: (
        "dual infeasible: a recession ray was found (LP: and a feasible point, so it is "
        "unbounded below; docs/solvers.md)"
    ),
    LPStatus.MAX_ITERATIONS: "iteration limit reached before convergence",
    LPStatus.NUMERICAL_ERROR: (
        "numerical trouble (stalled step, non-finite iterate, or a failed re-check)"
    ),
    LPStatus.INVALID_INPUT: "problem data contain NaN or inf where a finite value is required",
}

# The SOCP solver reports the same outcomes.
SOCPStatus = LPStatus

# Internal marker while iterating; never returned.
RUNNING = -1
