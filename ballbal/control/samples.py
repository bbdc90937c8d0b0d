"""Sampled references: the :class:`Samples` record, the :class:`Spec` protocol every reference
spec follows, the coordinate names, argument checks and the C4 ramp :func:`smoothstep`.

The building blocks of :mod:`ballbal.control.shapes` and :mod:`ballbal.control.trajectory`;
times in s, positions in m or rad, coordinates named as in ``model/state.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ballbal.model.state import POSE_NAMES

BALL_COORDINATES = ("x_B", "y_B")
PLATE_COORDINATES = POSE_NAMES
FD_STEP_S = 1e-4  # central-difference step for derivatives that have no closed form


@dataclass(frozen=True)
class Samples:
    """A reference sampled at n times: position, velocity, acceleration, each (n, k)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class Spec(Protocol):
    """What every reference spec offers."""

    @property
    def coordinates(self) -> tuple[str, ...]: ...

    def evaluate(self, t: np.ndarray) -> Samples: ...


# --- argument checks (a ValueError naming the field) ----------------------------------------

def require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{name}: {message}")


def require_positive(name: str, value: float) -> None:
    require(np.isfinite(value) and value > 0, name, f"must be a finite number > 0, got {value!r}")


def require_non_negative(name: str, value: float) -> None:
    require(np.isfinite(value) and value >= 0, name,
             f"must be a finite number >= 0, got {value!r}")


def require_finite(name: str, value: float) -> None:
    require(bool(np.all(np.isfinite(value))), name, f"must be finite, got {value!r}")


def check_coordinates(name: str, coordinates: tuple[str, ...], size: int | None) -> None:
    allowed = BALL_COORDINATES + PLATE_COORDINATES
    require(size is None or len(coordinates) == size, name,
             f"needs {size} coordinate names, got {coordinates!r}")
    require(len(coordinates) > 0, name, "needs at least one coordinate name")
    for c in coordinates:
        require(c in allowed, name, f"unknown coordinate {c!r}; allowed: {', '.join(allowed)}")
    require(len(set(coordinates)) == len(coordinates), name, f"repeats a name: {coordinates!r}")


def as_times(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (n,), got {t.shape}")
    return t



# --- building blocks ----------------------------------------------------------------------------

def smoothstep(t: np.ndarray, start: float, duration: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C4 ramp from 0 (t <= start) to 1 (t >= start + duration), with its derivatives.

    ``sigma(u) = u^5 (126 - 420 u + 540 u^2 - 315 u^3 + 70 u^4)``, ``u = (t - start) / duration``,
    so ``sigma' = 630 u^4 (1 - u)^4``: derivatives up to the fourth vanish at both ends. C4 (not
    just C2) because the tilt feed-forward follows the acceleration, and its own acceleration
    needs the fourth derivative to be continuous. ``duration = 0`` is a unit step at ``start``
    whose derivatives are taken as 0 (the impulse is not representable).

    Returns
    -------
    value, d/dt, d2/dt2 : each (n,).
    """
    t = as_times(t)
    if duration == 0:
        return (t >= start).astype(float), np.zeros_like(t), np.zeros_like(t)
    u = np.clip((t - start) / duration, 0.0, 1.0)
    value = u**5 * (126 - 420 * u + 540 * u**2 - 315 * u**3 + 70 * u**4)
    d = 630 * (u * (1 - u)) ** 4 / duration
    dd = 2520 * (u * (1 - u)) ** 3 * (1 - 2 * u) / duration**2
    return value, d, dd
