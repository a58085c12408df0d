"""Units every module of the core uses."""

from __future__ import annotations

import math

DEG = math.pi / 180.0
"""Radians per degree: the one definition of the package."""
