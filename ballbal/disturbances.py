"""What the controller's model does not know: the experiment's ``disturbances:`` section.

One schema for ``simulate``, ``batch`` and the virtual rig (``run``), so that a scenario runs
the same everywhere. Times are seconds from the start of the run (``simulate``: t = 0; the
virtual rig: its start, when the loop waits for the ball; the loop then catches it, so put
events after the catch, ~1 s). Example::

    disturbances:
      pushes: [{time: 3.0, dv: [0.2, 0.0]}]       # the ball's velocity in P changes (m/s)
      placements:                                  # the ball put down (rolling in), m and m/s
        - {time: 0.0, position: [0.1, 0.0], velocity: [-0.2, 0.0]}
      force: [0.0, 0.05]          # N on the ball's centre, in P (a draught; a plate mounted
                                  #   delta off level: m g sin(delta))
      viscous_damping: 0.0        # N s/m, force -c v on the ball
      rolling_resistance: 0.0     # dimensionless c_rr: force c_rr m g against the motion
      mismatch:                   # the true plant against the design and estimator model
        mass_factor: 1.3          # true ball mass / the model's
        inertia_factor: 1.3
        radius_factor: 1.0
        robot_pole_factor: 0.7    # true inner-loop poles / the model's (all axes)
        ball_delay_frames: 1      # true vision delay - the model's, frames (-1, 0, +1, ...)
        robot_delay_frames: 0

The force, the damping, the rolling resistance and the mismatch act in the **plant only**
(:func:`plant_params`); the design and the estimator keep the experiment's model
(``Experiment.model_params``). Pushes and placements are events applied at the first control
instant at or after their time in ``simulate`` (the virtual rig applies them at its next FRI
tick, 2 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from ballbal.model.params import BallParams, ModelParams, PlantDisturbance

#: Largest |dv| of a push and |velocity| of a placement (m/s): faster leaves any plate.
MAX_SPEED = 5.0
#: Largest event time (s), the longest simulation.
MAX_TIME = 3600.0


def _time(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0 <= value <= MAX_TIME):
        raise ValueError(f"{name}: must lie in [0, {MAX_TIME:g}] s, got {value!r}")


def _speed(name: str, value: tuple[float, float]) -> None:
    if not all(map(math.isfinite, value)) or math.hypot(*value) > MAX_SPEED:
        raise ValueError(f"{name}: must be finite with |{name}| <= {MAX_SPEED:g} m/s, got "
                         f"{list(value)!r}")


@dataclass(frozen=True)
class Push:
    """At ``time`` (s) the ball's velocity in P changes by ``dv`` (m/s) (a flick of a finger)."""

    time: float
    dv: tuple[float, float]

    def __post_init__(self) -> None:
        _time("time", self.time)
        _speed("dv", self.dv)


@dataclass(frozen=True)
class Placement:
    """At ``time`` (s) the ball is put on the plate at ``position`` (m, in P) with ``velocity``
    (m/s, relative to the plate) and no spin relative to the plate: rolling in."""

    time: float
    position: tuple[float, float]
    velocity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _time("time", self.time)
        if not all(map(math.isfinite, self.position)):
            raise ValueError(f"position: must be finite, got {list(self.position)!r}")
        _speed("velocity", self.velocity)


@dataclass(frozen=True)
class Mismatch:
    """The true plant against the experiment's model: factors on the ball and the robot's
    inner-loop poles, and frames of delay more (+) or less (-) than the model assumes."""

    mass_factor: float = 1.0
    inertia_factor: float = 1.0
    radius_factor: float = 1.0
    robot_pole_factor: float = 1.0
    ball_delay_frames: int = 0
    robot_delay_frames: int = 0

    def __post_init__(self) -> None:
        for name in ("mass_factor", "inertia_factor", "radius_factor", "robot_pole_factor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 10.0):
                raise ValueError(f"{name}: must lie in [0.1, 10], got {value!r}")
        for name in ("ball_delay_frames", "robot_delay_frames"):
            if not -10 <= getattr(self, name) <= 10:
                raise ValueError(f"{name}: must lie in [-10, 10] frames, got "
                                 f"{getattr(self, name)!r}")

    @property
    def is_zero(self) -> bool:
        """True when the plant is the model."""
        return self == Mismatch()


@dataclass(frozen=True)
class Disturbances:
    """The experiment's ``disturbances:`` section (see the module docstring)."""

    pushes: tuple[Push, ...] = ()
    placements: tuple[Placement, ...] = ()
    force: tuple[float, float] = (0.0, 0.0)
    viscous_damping: float = 0.0
    rolling_resistance: float = 0.0
    mismatch: Mismatch = field(default_factory=Mismatch)

    def __post_init__(self) -> None:
        # the plant's terms are validated where they live (PlantDisturbance)
        self.plant_terms  # noqa: B018

    @property
    def plant_terms(self) -> PlantDisturbance:
        """The added terms of the plant's ball dynamics."""
        return PlantDisturbance(force=self.force, viscous_damping=self.viscous_damping,
                                rolling_resistance=self.rolling_resistance)

    @property
    def events(self) -> tuple[Push | Placement, ...]:
        """Pushes and placements in time order (a placement before a push at the same time)."""
        return tuple(sorted((*self.placements, *self.pushes),
                            key=lambda e: (e.time, isinstance(e, Push))))

    @property
    def is_zero(self) -> bool:
        """True when the plant is the model and nothing happens to the ball."""
        return self == Disturbances()


def true_ball(ball: BallParams, mismatch: Mismatch) -> BallParams:
    """The plant's ball: the model's scaled by the mismatch factors (validated: I <= m r^2)."""
    if mismatch.mass_factor == mismatch.inertia_factor == mismatch.radius_factor == 1.0:
        return ball
    return BallParams(name=f"{ball.name}-true", radius=ball.radius * mismatch.radius_factor,
                      mass=ball.mass * mismatch.mass_factor,
                      inertia=ball.inertia * mismatch.inertia_factor)


def plant_params(model: ModelParams, disturbances: Disturbances) -> ModelParams:
    """The true plant's parameters: the model's, with the mismatch and the added terms."""
    mismatch = disturbances.mismatch
    poles = tuple(tuple(p * mismatch.robot_pole_factor for p in axis)
                  for axis in model.robot_poles)
    return replace(model, ball=true_ball(model.ball, mismatch), robot_poles=poles,
                   disturbance=disturbances.plant_terms)
