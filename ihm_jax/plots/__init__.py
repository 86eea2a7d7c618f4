"""Figures of a plan (matplotlib, Agg backend; nothing here is imported by the solvers)."""

from ._axes import tidy_ylim as tidy_ylim
from ._plan import plan_figures as plan_figures
from ._plan import svaj_curves as svaj_curves
