"""Designing with gradients: plan metrics, a timing tuner and transmission-range studies."""

from .metrics import (
    PlanMetrics,
    Temperatures,
    design_steps,
    metrics_of_plan,
    plan_metrics,
    smooth_max,
    smooth_min,
)

__all__ = [
    "PlanMetrics",
    "Temperatures",
    "design_steps",
    "metrics_of_plan",
    "plan_metrics",
    "smooth_max",
    "smooth_min",
]
