"""Validation helpers shared by the configuration dataclasses of the motion package."""
from __future__ import annotations

import math


def finite_range(name: str, v, lo: float, hi: float) -> tuple[float, float]:
    """``v`` as a (lo, hi) float pair with ``lo <= v[0] <= v[1] <= hi``; a one-line ``ValueError`` otherwise."""
    if (not isinstance(v, (tuple, list)) or len(v) != 2
            or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
        raise ValueError(f'{name} must be two finite numbers (lo, hi), got {v!r}')
    a, b = float(v[0]), float(v[1])
    if not lo <= a <= b <= hi:
        raise ValueError(f'{name} must satisfy {lo} <= lo <= hi <= {hi}, got {v!r}')
    return a, b
