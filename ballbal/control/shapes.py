"""Planar reference shapes: circle, heart, rectangle and any parametric curve (thesis 4.1.3, C.2).

The shapes share three timing fields (:class:`Timing`):

- ``time_scale`` (-): the path runs at ``time_scale`` times its nominal speed, so "heart slow"
  and "heart fast" differ in this one number; velocities scale by ``time_scale``, accelerations
  by its square.
- ``start_time`` (s): the path parameter is ``s = time_scale * (t - start_time)``; before it the
  reference rests at ``centre``.
- ``ramp_time`` (s): the shape's size about ``centre`` grows from 0 to 1 along a C4 polynomial
  (:func:`~ballbal.control.samples.smoothstep`) over this time (0: the shape starts at full size, a jump from the centre).

With amplitude ``a(t)`` and path ``p(s)``: ``pos = c + a p``, ``vel = a' p + a k p'``,
``acc = a'' p + 2 a' k p' + a k^2 p''`` with ``k = time_scale``.

Each spec's ``evaluate(t)`` gives :class:`~ballbal.control.samples.Samples` (n, k) with analytic
derivatives (central differences for a :class:`CurveSpec` without user derivatives).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ballbal.control.samples import (BALL_COORDINATES, FD_STEP_S, Samples, as_times,
                                     check_coordinates, require, require_finite,
                                     require_non_negative, require_positive, smoothstep)

__all__ = ["CircleSpec", "CurveSpec", "HeartSpec", "RectangleSpec", "Timing"]


def _check_planar(spec: CircleSpec | HeartSpec | RectangleSpec) -> None:
    """The fields every planar shape has: centre, two coordinates, timing (lists become tuples)."""
    require(len(spec.centre) == 2, "centre", f"needs 2 values, got {spec.centre!r}")
    require_finite("centre", np.asarray(spec.centre, dtype=float))
    object.__setattr__(spec, "centre", tuple(float(c) for c in spec.centre))
    object.__setattr__(spec, "coordinates", tuple(spec.coordinates))
    check_coordinates("coordinates", spec.coordinates, 2)
    _check_timing(spec)


def _check_timing(spec: Timing) -> None:
    require_positive("time_scale", spec.time_scale)
    require_finite("start_time", spec.start_time)
    require_non_negative("ramp_time", spec.ramp_time)


#: A path p(s) -> (p, dp/ds, d2p/ds2), each (n, k), of path times s (n,).
PathFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _shaped(t: np.ndarray, path: PathFunction, centre: np.ndarray, timing: Timing) -> Samples:
    """Time scaling, start time and amplitude ramp applied to a path p(s), p', p'' (each (n, k))."""
    t = as_times(t)
    k = timing.time_scale
    a, da, dda = smoothstep(t, timing.start_time, timing.ramp_time)
    s = k * (t - timing.start_time)
    p, dp, ddp = path(s)
    a, da, dda = a[:, None], da[:, None], dda[:, None]
    return Samples(
        position=centre + a * p,
        velocity=da * p + a * k * dp,
        acceleration=dda * p + 2 * da * k * dp + a * k**2 * ddp,
    )


def _stack(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class Timing:
    """The timing fields every shape has (keyword only, see the module docstring): the
    ``time_scale`` (-), ``start_time`` (s) and ``ramp_time`` (s)."""

    time_scale: float = field(default=1.0, kw_only=True)
    start_time: float = field(default=0.0, kw_only=True)
    ramp_time: float = field(default=0.0, kw_only=True)


@dataclass(frozen=True)
class CircleSpec(Timing):
    """A circle of ``radius`` (m) about ``centre`` (m), one lap per ``period`` (s) or at the
    tangential ``speed`` (m/s) -- give exactly one -- starting at angle ``phase`` (rad, from the
    first coordinate's axis), counter-clockwise unless ``clockwise``.
    """

    radius: float
    period: float | None = None
    speed: float | None = None
    centre: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0
    clockwise: bool = False
    coordinates: tuple[str, str] = BALL_COORDINATES

    def __post_init__(self) -> None:
        require_positive("radius", self.radius)
        require((self.period is None) != (self.speed is None), "period",
                 "give exactly one of period (s) and speed (m/s)")
        require_positive("period" if self.period is not None else "speed",
                  self.period if self.period is not None else self.speed)
        require_finite("phase", self.phase)
        _check_planar(self)

    @property
    def lap_time(self) -> float:
        """Time of one lap at ``time_scale`` 1, s."""
        return self.period if self.period is not None else 2 * np.pi * self.radius / self.speed

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = (-1.0 if self.clockwise else 1.0) * 2 * np.pi / self.lap_time
        theta = self.phase + w * s
        c, sn = np.cos(theta), np.sin(theta)
        r = self.radius
        return r * _stack(c, sn), r * w * _stack(-sn, c), -r * w**2 * _stack(c, sn)

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 2)) at times t (n,)."""
        return _shaped(t, self._path, np.asarray(self.centre, dtype=float), self)


def _heart_raw(theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """The classic heart x = 16 sin^3, y = 13 cos - 5 cos 2 - 2 cos 3 - cos 4, and d/dtheta."""
    s, c = np.sin(theta), np.cos(theta)
    x = 16 * s**3
    dx = 48 * s**2 * c
    ddx = 96 * s * c**2 - 48 * s**3
    y = 13 * c - 5 * np.cos(2 * theta) - 2 * np.cos(3 * theta) - np.cos(4 * theta)
    dy = -13 * s + 10 * np.sin(2 * theta) + 6 * np.sin(3 * theta) + 4 * np.sin(4 * theta)
    ddy = -13 * c + 20 * np.cos(2 * theta) + 18 * np.cos(3 * theta) + 16 * np.cos(4 * theta)
    return x, dx, ddx, y, dy, ddy


@functools.cache
def _heart_y_mid() -> float:
    """The bounding-box centre of the raw curve's y (computed on first use, not on import)."""
    y = _heart_raw(np.linspace(0, 2 * np.pi, 200001))[3]
    return 0.5 * float(y.max() + y.min())


_HEART_WIDTH = 32.0


@dataclass(frozen=True)
class HeartSpec(Timing):
    """The classic parametric heart scaled to ``size`` (m, its width; its height is 0.904 size), its
    bounding box centred on ``centre`` (m), one lap per ``period`` (s). It starts (``phase`` = 0)
    at the cusp between the lobes, moving into the lobe on the first coordinate's + side; the
    parameterisation passes both cusps at zero speed, so it is smooth in time.
    """

    size: float
    period: float
    centre: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0
    coordinates: tuple[str, str] = BALL_COORDINATES

    def __post_init__(self) -> None:
        require_positive("size", self.size)
        require_positive("period", self.period)
        require_finite("phase", self.phase)
        _check_planar(self)

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2 * np.pi / self.period
        x, dx, ddx, y, dy, ddy = _heart_raw(self.phase + w * s)
        g = self.size / _HEART_WIDTH
        return (g * _stack(x, y - _heart_y_mid()), g * w * _stack(dx, dy),
                g * w**2 * _stack(ddx, ddy))

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 2)) at times t (n,)."""
        return _shaped(t, self._path, np.asarray(self.centre, dtype=float), self)


@dataclass(frozen=True)
class RectangleSpec(Timing):
    """A ``width`` x ``height`` rectangle (m) about ``centre``, run at constant ``speed`` (m/s)
    along its edges, starting at the middle of the lower edge (second coordinate lowest) and
    running counter-clockwise unless ``clockwise``.

    Corners: ``corner_radius`` (m) > 0 rounds them with quarter circles, so the velocity stays
    continuous and the acceleration is speed^2 / corner_radius on the arcs. ``corner_radius = 0``
    gives the sharp rectangle of the thesis: the velocity turns at once at a corner, and the
    acceleration is reported as 0 everywhere (the corner's impulse is not representable).
    """

    width: float
    height: float
    speed: float
    corner_radius: float = 0.0
    centre: tuple[float, float] = (0.0, 0.0)
    clockwise: bool = False
    coordinates: tuple[str, str] = BALL_COORDINATES

    def __post_init__(self) -> None:
        require_positive("width", self.width)
        require_positive("height", self.height)
        require_positive("speed", self.speed)
        require_non_negative("corner_radius", self.corner_radius)
        require(self.corner_radius <= 0.5 * min(self.width, self.height), "corner_radius",
                 f"must be <= half the shorter side ({0.5 * min(self.width, self.height)} m), "
                 f"got {self.corner_radius}")
        _check_planar(self)

    @property
    def path_length(self) -> float:
        """Length of one lap, m."""
        rho = self.corner_radius
        return 2 * (self.width + self.height) - (8 - 2 * np.pi) * rho

    @property
    def lap_time(self) -> float:
        """Time of one lap at ``time_scale`` 1, s."""
        return self.path_length / self.speed

    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per segment (9, counter-clockwise from the lower edge's middle): start arc length,
        start point (9, 2), start heading (rad) and curvature (1/m)."""
        rho = self.corner_radius
        a, b = self.width - 2 * rho, self.height - 2 * rho
        arc = 0.5 * np.pi * rho
        lengths = [0.5 * a, arc, b, arc, a, arc, b, arc, 0.5 * a]
        curvature = [0.0, 1 / rho if rho else 0.0] * 4 + [0.0]
        heading = [0.5 * np.pi * (i // 2) for i in range(9)]
        points = [np.array([0.0, -0.5 * self.height])]
        for length, psi, kappa in zip(lengths[:-1], heading, curvature):
            points.append(points[-1] + _advance(length, psi, kappa))
        starts = np.concatenate([[0.0], np.cumsum(lengths[:-1])])
        return starts, np.array(points), np.array(heading), np.array(curvature)

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        starts, points, heading, curvature = self._segments()
        ell = np.mod(self.speed * s, self.path_length)
        i = np.clip(np.searchsorted(starts, ell, side="right") - 1, 0, len(starts) - 1)
        d = ell - starts[i]
        p = points[i] + _advance(d, heading[i], curvature[i])
        psi = heading[i] + curvature[i] * d
        v = self.speed
        dp = v * _stack(np.cos(psi), np.sin(psi))
        ddp = v**2 * curvature[i][:, None] * _stack(-np.sin(psi), np.cos(psi))
        if self.clockwise:  # mirror the first coordinate: same start, other sense
            mirror = np.array([-1.0, 1.0])
            p, dp, ddp = p * mirror, dp * mirror, ddp * mirror
        return p, dp, ddp

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 2)) at times t (n,)."""
        return _shaped(t, self._path, np.asarray(self.centre, dtype=float), self)


def _advance(d: np.ndarray, psi: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """Displacement (..., 2) after arc length d from heading psi on a path of curvature kappa."""
    d, psi, kappa = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (d, psi, kappa)))
    straight = _stack(d * np.cos(psi), d * np.sin(psi))
    k = np.where(kappa == 0, 1.0, kappa)
    turn = _stack(np.sin(psi + k * d) - np.sin(psi), np.cos(psi) - np.cos(psi + k * d))
    turn = turn / k[..., None]
    return np.where((kappa == 0)[..., None], straight, turn)


@dataclass(frozen=True)
class CurveSpec(Timing):
    """Any parametric curve: ``function(s)`` maps path times s (n,) to positions (n, k) of the k
    ``coordinates`` (SI). ``derivative`` and ``second_derivative`` (same signature, d/ds and
    d2/ds2) are used when given, central differences otherwise. The ramp scales about 0.
    """

    function: Callable[[np.ndarray], np.ndarray]
    coordinates: tuple[str, ...] = BALL_COORDINATES
    derivative: Callable[[np.ndarray], np.ndarray] | None = None
    second_derivative: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        require(callable(self.function), "function", "must be a callable s (n,) -> (n, k)")
        for name in ("derivative", "second_derivative"):
            value = getattr(self, name)
            require(value is None or callable(value), name, "must be a callable or None")
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        check_coordinates("coordinates", self.coordinates, None)
        _check_timing(self)

    def _call(self, f: Callable[[np.ndarray], np.ndarray], s: np.ndarray) -> np.ndarray:
        out = np.asarray(f(s), dtype=float).reshape(len(s), -1)
        k = len(self.coordinates)
        if out.shape[1] != k:
            raise ValueError(f"function: returned {out.shape[1]} columns for {k} coordinates")
        return out

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = FD_STEP_S
        f, df = self.function, self.derivative
        p = self._call(f, s)
        central = (lambda g: (self._call(g, s + h) - self._call(g, s - h)) / (2 * h))
        dp = central(f) if df is None else self._call(df, s)
        if self.second_derivative is not None:
            ddp = self._call(self.second_derivative, s)
        elif df is not None:
            ddp = central(df)
        else:
            h2 = 10 * h  # balances truncation against rounding for the second difference
            ddp = (self._call(self.function, s + h2) - 2 * p
                   + self._call(self.function, s - h2)) / h2**2
        return p, dp, ddp

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, k)) at times t (n,)."""
        return _shaped(t, self._path, np.zeros(len(self.coordinates)), self)
