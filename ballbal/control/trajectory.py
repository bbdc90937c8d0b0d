"""Reference trajectories for the ball (in P) and the plate (in W), superimposed.

Thesis 4.1.3 and appendix C.2.

Every reference is a frozen spec whose ``evaluate(t)`` takes times ``t`` (n,) in seconds and returns
:class:`Samples`: position, velocity and acceleration, each (n, k) for the k coordinates it drives
(named as in ``model/state.py``: ``x_B, y_B`` for the ball, ``x_P .. alpha_y`` for the plate).
Derivatives are analytic except for :class:`CurveSpec` without user derivatives (central
differences). A :class:`Reference` sums any number of specs per coordinate and gives the full
reference state (19 or 20 states) and the plate pose command.

The shapes (circle, heart, rectangle, custom curve) are in :mod:`ballbal.control.shapes`,
imported here too.

Feed-forward: :func:`feedforward_plate` turns a desired ball acceleration into plate tilt (small
angles, flat plate, ``r_B ddalpha`` neglected). The tilt follows the ball's acceleration, so its
own acceleration needs the reference's fourth derivative: a shape that starts without a ramp (or
a sharp rectangle corner) gives an impulse there. The command is the plate pose reference
itself (the robot inner loop has unit static gain); its lag is left to the feedback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ballbal.control.samples import (BALL_COORDINATES, FD_STEP_S, PLATE_COORDINATES, Samples,
                                     Spec, as_times, check_coordinates, require,
                                     require_finite, require_non_negative, require_positive,
                                     smoothstep)
from ballbal.control.shapes import CircleSpec, CurveSpec, HeartSpec, RectangleSpec
from ballbal.model.state import ACCEL, BALL_POS, BALL_VEL, POSE, RATE, n_states

__all__ = ["BALL_COORDINATES", "GRAVITY", "PLATE_COORDINATES", "CircleSpec", "CurveSpec",
           "FeedforwardSpec", "HeartSpec", "RectangleSpec", "Reference", "Samples", "Spec",
           "StepSpec", "feedforward_plate", "smoothstep"]

GRAVITY = 9.81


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
        check_coordinates("coordinate", (self.coordinate,), 1)
        require_finite("initial", self.initial)
        require_non_negative("transition_time", self.transition_time)
        for step in self.steps:
            require(len(step) == 2, "steps", f"each step is a (time_s, value) pair, got {step!r}")
        object.__setattr__(self, "steps", tuple((float(a), float(b)) for a, b in self.steps))
        times = [s[0] for s in self.steps]
        require_finite("steps", np.array(self.steps, dtype=float))
        require(bool(np.all(np.diff(times) > 0)), "steps", f"times must increase, got {times}")

    @property
    def coordinates(self) -> tuple[str, ...]:
        return (self.coordinate,)

    def evaluate(self, t: np.ndarray) -> Samples:
        """Position, velocity, acceleration (each (n, 1)) at times t (n,)."""
        t = as_times(t)
        out = [np.full_like(t, self.initial), np.zeros_like(t), np.zeros_like(t)]
        previous = self.initial
        for time, value in self.steps:
            for acc, part in zip(out, smoothstep(t, time, self.transition_time)):
                acc += (value - previous) * part
            previous = value
        return Samples(*(x[:, None] for x in out))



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
    require(0 < zeta <= 1, "zeta", f"must be in (0, 1], got {zeta!r}")
    require_positive("gravity", gravity)
    acc = np.asarray(ball_acceleration, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != 2:
        raise ValueError(f"ball_acceleration must have shape (n, 2), got {acc.shape}")
    plate = np.zeros_like(acc) if plate_acceleration is None else np.asarray(plate_acceleration)
    if plate.shape != acc.shape:
        raise ValueError(f"plate_acceleration must have shape {acc.shape}, got {plate.shape}")
    alpha_y = (acc[:, 0] / zeta + plate[:, 0]) / gravity
    alpha_x = -(acc[:, 1] / zeta + plate[:, 1]) / gravity
    return np.stack([alpha_x, alpha_y], axis=-1)


@dataclass(frozen=True)
class FeedforwardSpec:
    """Tilt feed-forward of the ball reference (see :func:`feedforward_plate`)."""

    zeta: float
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        require(0 < self.zeta <= 1, "zeta", f"must be in (0, 1], got {self.zeta!r}")
        require_positive("gravity", self.gravity)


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
                require(not bad, f"{group}[{i}].coordinates",
                         f"{bad} not allowed here; allowed: {', '.join(allowed)}")

    def ball_samples(self, t: np.ndarray) -> Samples:
        """Ball reference [x_B, y_B] in P: position, velocity, acceleration, each (n, 2)."""
        return _accumulate(self.ball, BALL_COORDINATES, as_times(t))

    def plate_samples(self, t: np.ndarray) -> Samples:
        """Plate pose reference [x_P .. alpha_y] in W with any feed-forward tilt, each (n, 5)."""
        t = as_times(t)
        plate = _accumulate(self.plate, PLATE_COORDINATES, t)
        if self.feedforward is None:
            return plate
        h = 10 * FD_STEP_S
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
        t = as_times(t)
        x = np.zeros((len(t), n_states(spin)))
        plate, ball = self.plate_samples(t), self.ball_samples(t)
        x[:, POSE], x[:, RATE], x[:, ACCEL] = plate.position, plate.velocity, plate.acceleration
        x[:, BALL_POS], x[:, BALL_VEL] = ball.position, ball.velocity
        return x

    def command(self, t: np.ndarray) -> np.ndarray:
        """Nominal plate pose command r (n, 5): the plate pose reference (the robot inner loop has
        unit static gain), including any feed-forward tilt."""
        return self.plate_samples(t).position.copy()
