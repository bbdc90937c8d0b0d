"""Reference trajectories for the ball (in P) and the plate (in W), superimposed.

Thesis 4.1.3 and appendix C.2.

Every reference is a frozen spec whose ``evaluate(t)`` takes times ``t`` (n,) in seconds and returns
:class:`Samples`: position, velocity and acceleration, each (n, k) for the k coordinates it drives
(named as in ``model/state.py``: ``x_B, y_B`` for the ball, ``x_P .. alpha_y`` for the plate).
Derivatives are analytic except for :class:`CurveSpec` without user derivatives (central
differences). A :class:`Reference` sums any number of specs per coordinate and gives the full
reference state (19 or 20 states) and the plate pose command.

Shapes (circle, heart, rectangle, custom curve) share three timing fields:

- ``time_scale`` (-): the path runs at ``time_scale`` times its nominal speed, so "heart slow"
  and "heart fast" differ in this one number; velocities scale by ``time_scale``, accelerations
  by its square.
- ``start_time`` (s): the path parameter is ``s = time_scale * (t - start_time)``; before it the
  reference rests at ``centre``.
- ``ramp_time`` (s): the shape's size about ``centre`` grows from 0 to 1 along a C4 polynomial
  (:func:`smoothstep`) over this time (0: the shape starts at full size, a jump from the centre).

With amplitude ``a(t)`` and path ``p(s)``: ``pos = c + a p``, ``vel = a' p + a k p'``,
``acc = a'' p + 2 a' k p' + a k^2 p''`` with ``k = time_scale``.

Feed-forward: :func:`feedforward_plate` turns a desired ball acceleration into plate tilt (small
angles, flat plate, ``r_B ddalpha`` neglected). The tilt follows the ball's acceleration, so its
own acceleration needs the reference's fourth derivative: a shape that starts without a ramp (or
a sharp rectangle corner) gives an impulse there. The command is the plate pose reference
itself (the robot inner loop has unit static gain); its lag is left to the feedback.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ballbal.model.state import ACCEL, BALL_POS, BALL_VEL, POSE, POSE_NAMES, RATE, n_states

BALL_COORDINATES = ("x_B", "y_B")
PLATE_COORDINATES = POSE_NAMES
GRAVITY = 9.81
_FD_STEP_S = 1e-4  # central-difference step for derivatives that have no closed form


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


# --- validation helpers -------------------------------------------------------------------------

def _require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{name}: {message}")


def _positive(name: str, value: float) -> None:
    _require(np.isfinite(value) and value > 0, name, f"must be a finite number > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    _require(np.isfinite(value) and value >= 0, name,
             f"must be a finite number >= 0, got {value!r}")


def _finite(name: str, value: float) -> None:
    _require(bool(np.all(np.isfinite(value))), name, f"must be finite, got {value!r}")


def _check_coordinates(name: str, coordinates: tuple[str, ...], size: int | None) -> None:
    allowed = BALL_COORDINATES + PLATE_COORDINATES
    _require(size is None or len(coordinates) == size, name,
             f"needs {size} coordinate names, got {coordinates!r}")
    _require(len(coordinates) > 0, name, "needs at least one coordinate name")
    for c in coordinates:
        _require(c in allowed, name, f"unknown coordinate {c!r}; allowed: {', '.join(allowed)}")
    _require(len(set(coordinates)) == len(coordinates), name, f"repeats a name: {coordinates!r}")


def _check_planar(spec: CircleSpec | HeartSpec | RectangleSpec) -> None:
    """The fields every planar shape has: centre, two coordinates, timing (lists become tuples)."""
    _require(len(spec.centre) == 2, "centre", f"needs 2 values, got {spec.centre!r}")
    _finite("centre", np.asarray(spec.centre, dtype=float))
    object.__setattr__(spec, "centre", tuple(float(c) for c in spec.centre))
    object.__setattr__(spec, "coordinates", tuple(spec.coordinates))
    _check_coordinates("coordinates", spec.coordinates, 2)
    _check_timing(spec)


def _check_timing(spec: _Timing) -> None:
    _positive("time_scale", spec.time_scale)
    _finite("start_time", spec.start_time)
    _non_negative("ramp_time", spec.ramp_time)


def _times(t: np.ndarray) -> np.ndarray:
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
    t = _times(t)
    if duration == 0:
        return (t >= start).astype(float), np.zeros_like(t), np.zeros_like(t)
    u = np.clip((t - start) / duration, 0.0, 1.0)
    value = u**5 * (126 - 420 * u + 540 * u**2 - 315 * u**3 + 70 * u**4)
    d = 630 * (u * (1 - u)) ** 4 / duration
    dd = 2520 * (u * (1 - u)) ** 3 * (1 - 2 * u) / duration**2
    return value, d, dd


Path = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _shaped(t: np.ndarray, path: Path, centre: np.ndarray, timing: _Timing) -> Samples:
    """Time scaling, start time and amplitude ramp applied to a path p(s), p', p'' (each (n, k))."""
    t = _times(t)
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
class _Timing:
    time_scale: float = field(default=1.0, kw_only=True)
    start_time: float = field(default=0.0, kw_only=True)
    ramp_time: float = field(default=0.0, kw_only=True)


# --- the shapes ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class StepSpec:
    """Set-point steps of one coordinate: ``initial``, then ``value_i`` from ``time_i`` on.

    ``steps`` is a sequence of ``(time_s, value)`` pairs with strictly increasing times (values in
    m or rad, absolute, not increments). ``transition_time`` > 0 replaces each jump by the C4
    :func:`smoothstep` of that duration starting at its time; overlapping transitions superpose.
    Example (thesis 5.4): ``StepSpec("y_P", ((2.0, 0.2),))``.
    """

    coordinate: str
    steps: tuple[tuple[float, float], ...] = ()
    initial: float = 0.0
    transition_time: float = 0.0

    def __post_init__(self) -> None:
        _check_coordinates("coordinate", (self.coordinate,), 1)
        _finite("initial", self.initial)
        _non_negative("transition_time", self.transition_time)
        for step in self.steps:
            _require(len(step) == 2, "steps", f"each step is a (time_s, value) pair, got {step!r}")
        object.__setattr__(self, "steps", tuple((float(a), float(b)) for a, b in self.steps))
        times = [s[0] for s in self.steps]
        _finite("steps", np.array(self.steps, dtype=float))
        _require(bool(np.all(np.diff(times) > 0)), "steps", f"times must increase, got {times}")

    @property
    def coordinates(self) -> tuple[str, ...]:
        return (self.coordinate,)

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 1)) at times t (n,)."""
        t = _times(t)
        out = [np.full_like(t, self.initial), np.zeros_like(t), np.zeros_like(t)]
        previous = self.initial
        for time, value in self.steps:
            for acc, part in zip(out, smoothstep(t, time, self.transition_time)):
                acc += (value - previous) * part
            previous = value
        return Samples(*(x[:, None] for x in out))


@dataclass(frozen=True)
class CircleSpec(_Timing):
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
        _positive("radius", self.radius)
        _require((self.period is None) != (self.speed is None), "period",
                 "give exactly one of period (s) and speed (m/s)")
        _positive("period" if self.period is not None else "speed",
                  self.period if self.period is not None else self.speed)
        _finite("phase", self.phase)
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


_HEART_Y = _heart_raw(np.linspace(0, 2 * np.pi, 200001))[3]
_HEART_Y_MID = 0.5 * (_HEART_Y.max() + _HEART_Y.min())  # bounding-box centre of the raw curve
_HEART_WIDTH = 32.0


@dataclass(frozen=True)
class HeartSpec(_Timing):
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
        _positive("size", self.size)
        _positive("period", self.period)
        _finite("phase", self.phase)
        _check_planar(self)

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2 * np.pi / self.period
        x, dx, ddx, y, dy, ddy = _heart_raw(self.phase + w * s)
        g = self.size / _HEART_WIDTH
        return (g * _stack(x, y - _HEART_Y_MID), g * w * _stack(dx, dy),
                g * w**2 * _stack(ddx, ddy))

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 2)) at times t (n,)."""
        return _shaped(t, self._path, np.asarray(self.centre, dtype=float), self)


@dataclass(frozen=True)
class RectangleSpec(_Timing):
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
        _positive("width", self.width)
        _positive("height", self.height)
        _positive("speed", self.speed)
        _non_negative("corner_radius", self.corner_radius)
        _require(self.corner_radius <= 0.5 * min(self.width, self.height), "corner_radius",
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
class CurveSpec(_Timing):
    """Any parametric curve: ``function(s)`` maps path times s (n,) to positions (n, k) of the k
    ``coordinates`` (SI). ``derivative`` and ``second_derivative`` (same signature, d/ds and
    d2/ds2) are used when given, central differences otherwise. The ramp scales about 0.
    """

    function: Callable[[np.ndarray], np.ndarray]
    coordinates: tuple[str, ...] = BALL_COORDINATES
    derivative: Callable[[np.ndarray], np.ndarray] | None = None
    second_derivative: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        _require(callable(self.function), "function", "must be a callable s (n,) -> (n, k)")
        for name in ("derivative", "second_derivative"):
            value = getattr(self, name)
            _require(value is None or callable(value), name, "must be a callable or None")
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        _check_coordinates("coordinates", self.coordinates, None)
        _check_timing(self)

    def _call(self, f: Callable[[np.ndarray], np.ndarray], s: np.ndarray) -> np.ndarray:
        out = np.asarray(f(s), dtype=float).reshape(len(s), -1)
        k = len(self.coordinates)
        if out.shape[1] != k:
            raise ValueError(f"function: returned {out.shape[1]} columns for {k} coordinates")
        return out

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = _FD_STEP_S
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


# --- feed-forward and the combined reference ----------------------------------------------------

def feedforward_plate(ball_acceleration: np.ndarray, zeta: float, gravity: float = GRAVITY,
                      plate_acceleration: np.ndarray | None = None) -> np.ndarray:
    """Plate tilt that gives a desired ball acceleration on a flat plate at small angles.

    The linearised flat-plate model is ``ddx_B = zeta (g alpha_y - ddx_P) - r_B ddalpha_y`` and
    ``ddy_B = zeta (-g alpha_x - ddy_P) + r_B ddalpha_x``. Neglecting the ``r_B ddalpha`` terms
    (their size relative to ``zeta g alpha`` is ``r_B omega^2 / (zeta g)`` for a tilt at angular
    frequency omega, about 3 % for a basketball on a 5 s circle) and solving for the tilt:

        alpha_y = (ddx_B / zeta + ddx_P) / g,    alpha_x = -(ddy_B / zeta + ddy_P) / g.

    The same holds for the ``thesis`` variant (it differs only in the neglected term).

    Parameters
    ----------
    ball_acceleration : (n, 2) desired [ddx_B, ddy_B] in P, m/s^2.
    zeta : m_B / (m_B + I_B / r_B^2), in (0, 1].
    gravity : g, m/s^2.
    plate_acceleration : (n, 2) planned [ddx_P, ddy_P] in W, m/s^2, or None for a still plate.

    Returns
    -------
    (n, 2) tilt [alpha_x, alpha_y], rad.
    """
    _require(0 < zeta <= 1, "zeta", f"must be in (0, 1], got {zeta!r}")
    _positive("gravity", gravity)
    acc = np.asarray(ball_acceleration, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != 2:
        raise ValueError(f"ball_acceleration must have shape (n, 2), got {acc.shape}")
    plate = np.zeros_like(acc) if plate_acceleration is None else np.asarray(plate_acceleration)
    if plate.shape != acc.shape:
        raise ValueError(f"plate_acceleration must have shape {acc.shape}, got {plate.shape}")
    alpha_y = (acc[:, 0] / zeta + plate[:, 0]) / gravity
    alpha_x = -(acc[:, 1] / zeta + plate[:, 1]) / gravity
    return _stack(alpha_x, alpha_y)


@dataclass(frozen=True)
class FeedforwardSpec:
    """Tilt feed-forward of the ball reference (see :func:`feedforward_plate`)."""

    zeta: float
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        _require(0 < self.zeta <= 1, "zeta", f"must be in (0, 1], got {self.zeta!r}")
        _positive("gravity", self.gravity)


def _accumulate(specs: tuple[Spec, ...], names: tuple[str, ...], t: np.ndarray) -> Samples:
    out = [np.zeros((len(t), len(names))) for _ in range(3)]
    for spec in specs:
        columns = [names.index(c) for c in spec.coordinates]
        samples = spec.evaluate(t)
        for total, part in zip(out, (samples.position, samples.velocity, samples.acceleration)):
            total[:, columns] += part
    return Samples(*out)


@dataclass(frozen=True)
class Reference:
    """The superposition of ball references (in P) and plate references (in W).

    Specs driving the same coordinate add up, e.g. a circle of the plate's ``x_P, y_P`` plus a
    step of ``y_P``. With ``feedforward`` the tilt of :func:`feedforward_plate` for the ball's
    reference acceleration and the plate's planned x/y acceleration is added to the plate's
    ``alpha_x, alpha_y``; its rate and acceleration come from central differences in time.
    """

    ball: tuple[Spec, ...] = ()
    plate: tuple[Spec, ...] = ()
    feedforward: FeedforwardSpec | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "ball", tuple(self.ball))
        object.__setattr__(self, "plate", tuple(self.plate))
        for group, allowed in (("ball", BALL_COORDINATES), ("plate", PLATE_COORDINATES)):
            for i, spec in enumerate(getattr(self, group)):
                bad = [c for c in spec.coordinates if c not in allowed]
                _require(not bad, f"{group}[{i}].coordinates",
                         f"{bad} not allowed here; allowed: {', '.join(allowed)}")

    def ball_samples(self, t: np.ndarray) -> Samples:
        """Ball reference [x_B, y_B] in P: position, velocity, acceleration, each (n, 2)."""
        return _accumulate(self.ball, BALL_COORDINATES, _times(t))

    def plate_samples(self, t: np.ndarray) -> Samples:
        """Plate pose reference [x_P .. alpha_y] in W with any feed-forward tilt, each (n, 5)."""
        t = _times(t)
        plate = _accumulate(self.plate, PLATE_COORDINATES, t)
        if self.feedforward is None:
            return plate
        h = 10 * _FD_STEP_S
        tilt = [self._tilt(t + d) for d in (-h, 0.0, h)]
        rows = slice(3, 5)  # alpha_x, alpha_y
        plate.position[:, rows] += tilt[1]
        plate.velocity[:, rows] += (tilt[2] - tilt[0]) / (2 * h)
        plate.acceleration[:, rows] += (tilt[2] - 2 * tilt[1] + tilt[0]) / h**2
        return plate

    def _tilt(self, t: np.ndarray) -> np.ndarray:
        ball = self.ball_samples(t).acceleration
        plate = _accumulate(self.plate, PLATE_COORDINATES, t).acceleration[:, :2]
        ff = self.feedforward
        return feedforward_plate(ball, ff.zeta, ff.gravity, plate)

    def states(self, t: np.ndarray, spin: bool = False) -> np.ndarray:
        """Reference state vectors (n, 19), or (n, 20) with ``spin``, ordered as ``model/state.py``:
        plate pose, rate, acceleration; ball position, velocity; spin 0."""
        t = _times(t)
        x = np.zeros((len(t), n_states(spin)))
        plate, ball = self.plate_samples(t), self.ball_samples(t)
        x[:, POSE], x[:, RATE], x[:, ACCEL] = plate.position, plate.velocity, plate.acceleration
        x[:, BALL_POS], x[:, BALL_VEL] = ball.position, ball.velocity
        return x

    def command(self, t: np.ndarray) -> np.ndarray:
        """Nominal plate pose command r (n, 5): the plate pose reference (the robot inner loop has
        unit static gain), including any feed-forward tilt."""
        return self.plate_samples(t).position.copy()
