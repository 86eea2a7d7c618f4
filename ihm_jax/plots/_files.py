"""Atomic writes for the figure writers (re-exported from :mod:`ihm_jax.io`)."""

from __future__ import annotations

from ..io import atomic_target as atomic_target
from ..io import write_bytes as write_bytes
