"""Designing with gradients: plan metrics, a timing tuner, transmission-range studies and
link-length design."""

from .links import LinkDesign, LinkDesignResult, design_links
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
    "LinkDesign",
    "LinkDesignResult",
    "PlanMetrics",
    "Temperatures",
    "design_links",
    "design_steps",
    "metrics_of_plan",
    "plan_metrics",
    "smooth_max",
    "smooth_min",
]
