"""The per-step outcome codes of plans and support plans (enums only: the figure and
report writers read them from saved arrays without importing the solvers).

Compare statuses by member (``status == StepStatus.OK``), never by value.
"""

from __future__ import annotations

import enum

__all__ = ["StepStatus", "SupportStatus"]


class StepStatus(enum.IntEnum):
    """Outcome of one time step of a plan."""

    OK = 0
    INFEASIBLE = 1  # no torques satisfy the cones, signs and limits
    UNREACHABLE = 2  # the contact point is outside the finger's workspace
    SINGULAR = 3  # the finger is straight or folded (J not invertible)
    SOLVER_FAILED = 4  # the LP solver did not converge (IPM path)
    PADDING = 5  # past the end of a shorter primitive in a padded batch
    INVALID_INPUT = 6  # NaN/inf in this step's data
    UNBOUNDED = 7  # the objective has no finite optimum ("margin" with no limit that binds)


class SupportStatus(enum.IntEnum):
    """Outcome of one instant of a support-force problem."""

    OK = 0
    INFEASIBLE = 1  # no forces inside the friction cones balance the wrench (certified)
    UNREACHABLE = 2  # a support contact is off its finger's plane or out of its workspace
    SOLVER_FAILED = 3  # the SOCP solver did not converge
    PRIMITIVE_FAILED = 4  # the planar primitive's step itself was not OK
    INVALID_INPUT = 5  # NaN/inf in the data
