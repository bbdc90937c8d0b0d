"""The rest-to-rest quintic blend of the supervisor's moves (engaging, levelling), pure math.

s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] starts and ends with zero rate and acceleration; its peak
ds/du is 15/8 (at u = 1/2) and its peak |d2s/du2| is 10/sqrt(3) (at u = 1/2 -+ sqrt(3)/6).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["quintic", "quintic_duration"]

_QUINTIC_PEAK_RATE = 15.0 / 8.0
_QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def quintic_duration(start: np.ndarray, end: np.ndarray, speed: np.ndarray,
                     accel: np.ndarray) -> float:
    """Shortest duration, s, of a quintic rest-to-rest path from ``start`` to ``end`` (both (5,))
    that keeps every axis within its peak ``speed`` and ``accel`` (both (5,))."""
    distance = np.abs(np.asarray(end, dtype=float) - np.asarray(start, dtype=float))
    by_speed = _QUINTIC_PEAK_RATE * distance / speed
    by_accel = np.sqrt(_QUINTIC_PEAK_ACCEL * distance / accel)
    return float(max(by_speed.max(), by_accel.max()))


def quintic(u: float) -> float:
    """Rest-to-rest quintic blend ``10u^3 - 15u^4 + 6u^5``, clipped to [0, 1] outside it."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
