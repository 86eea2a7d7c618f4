"""Figures of a plan (matplotlib, Agg backend; nothing here is imported by the solvers)."""

from ._plan import plan_figures as plan_figures
