"""Physical parameters of the ball, the plate and the model, as frozen validated dataclasses.

Derived quantities (zeta, gains, the packed vector for compiled code) are properties, never
stored fields, so they cannot disagree with the parameters they come from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ballbal.model import robot
from ballbal.model.state import n_states

GRAVITY = 9.81  # m/s^2

VARIANTS = ("physical", "thesis")
SHAPES = ("flat", "rounded")


def _finite_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class BallParams:
    """A ball: radius r_B (m), mass m_B (kg), moment of inertia I_B about its centre (kg m^2).

    ``0 < I_B <= m_B r_B^2`` (a thin shell has 2/3 m r^2, a solid sphere 2/5 m r^2).
    """

    name: str
    radius: float
    mass: float
    inertia: float

    def __post_init__(self) -> None:
        _finite_positive("radius", self.radius)
        _finite_positive("mass", self.mass)
        _finite_positive("inertia", self.inertia)
        limit = self.mass * self.radius**2
        if self.inertia > limit:
            raise ValueError(
                f"inertia: must lie in (0, m r^2] = (0, {limit:.6g}] kg m^2, got {self.inertia!r}")

    @property
    def zeta(self) -> float:
        """zeta = m_B / (m_B + I_B / r_B^2): the share of gravity that accelerates a rolling ball."""
        return self.mass / (self.mass + self.inertia / self.radius**2)


@dataclass(frozen=True)
class PlateParams:
    """The plate: flat or rounded (convex, radius r_P), pivot depth and half-size.

    Attributes
    ----------
    shape : ``"flat"`` or ``"rounded"``.
    radius : r_P in m for a rounded plate (must exceed the ball's radius); ``None`` when flat.
    pivot_depth : distance (m) of the robot's rotation point below the centre of the top surface
        (the rig: about 0.02 m, thesis ch. 6); 0 puts it on the surface as the thesis assumes.
    half_size : half the side of the square plate (m): the ball is off the plate beyond it.
    """

    shape: str = "flat"
    radius: float | None = None
    pivot_depth: float = 0.0
    half_size: float = 0.3

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"shape: must be one of {', '.join(SHAPES)}, got {self.shape!r}")
        if self.shape == "rounded":
            if self.radius is None:
                raise ValueError("radius: a rounded plate needs its radius r_P (m)")
            _finite_positive("radius", self.radius)
        elif self.radius is not None:
            raise ValueError("radius: a flat plate has no radius; set shape: rounded or drop radius")
        if not (math.isfinite(self.pivot_depth) and self.pivot_depth >= 0):
            raise ValueError(f"pivot_depth: must be finite and >= 0, got {self.pivot_depth!r}")
        _finite_positive("half_size", self.half_size)


@dataclass(frozen=True)
class PlantDisturbance:
    """Forces on the ball that a simulated or virtual-rig plant may carry and the controller's
    (design, estimator) model normally does not. All act on the ball's centre, parallel to the
    plate; v = [dx_B, dy_B] is the ball's velocity relative to the plate, in P.

    Attributes
    ----------
    force : (2,) constant force [F_x, F_y] in N, in the plate frame P (a draught; a plate mounted
        with a tilt delta is the force m_B g sin(delta) down the slope).
    viscous_damping : c in N s/m, the force -c v.
    rolling_resistance : c_rr (dimensionless, in [0, 1]): a force of magnitude c_rr m_B g opposing
        v, smoothed near rest (see ``ball.ROLLING_SPEED_SCALE``).
    """

    force: tuple[float, float] = (0.0, 0.0)
    viscous_damping: float = 0.0
    rolling_resistance: float = 0.0

    def __post_init__(self) -> None:
        try:
            force = tuple(float(f) for f in self.force)
        except (TypeError, ValueError):
            force = ()
        if len(force) != 2 or not all(math.isfinite(f) for f in force):
            raise ValueError(f"force: must be two finite numbers [F_x, F_y] in N, got {self.force!r}")
        object.__setattr__(self, "force", force)
        if not (math.isfinite(self.viscous_damping) and self.viscous_damping >= 0):
            raise ValueError(
                f"viscous_damping: must be finite and >= 0 N s/m, got {self.viscous_damping!r}")
        if not (math.isfinite(self.rolling_resistance) and 0 <= self.rolling_resistance <= 1):
            raise ValueError(
                f"rolling_resistance: must lie in [0, 1], got {self.rolling_resistance!r}")

    @property
    def is_zero(self) -> bool:
        """True when none of the terms acts (the plant is the undisturbed model)."""
        return (self.force == (0.0, 0.0) and self.viscous_damping == 0
                and self.rolling_resistance == 0)


def _default_poles() -> tuple[tuple[float, ...], ...]:
    return tuple((-20.0, -20.0, -20.0) for _ in range(5))


@dataclass(frozen=True)
class ModelParams:
    """Everything the plant f(x, u) depends on.

    Attributes
    ----------
    ball, plate : see ``BallParams``, ``PlateParams``.
    variant : ``"physical"`` (default, Newton-Euler with the spin as a state) or ``"thesis"``.
    robot_poles : (5, 3) closed-loop poles (rad/s) of the robot inner loop per axis
        x_P, y_P, z_P, alpha_x, alpha_y.
    gravity : g in m/s^2.
    disturbance : forces only the plant feels (see ``PlantDisturbance``); none by default, and
        normally none in the model the controller and the estimator are designed with.
    """

    ball: BallParams
    plate: PlateParams = field(default_factory=PlateParams)
    variant: str = "physical"
    robot_poles: tuple[tuple[float, ...], ...] = field(default_factory=_default_poles)
    gravity: float = GRAVITY
    disturbance: PlantDisturbance = field(default_factory=PlantDisturbance)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.plate.shape == "rounded" and self.plate.radius <= self.ball.radius:
            raise ValueError(f"plate: the rounded plate's radius {self.plate.radius} m must exceed the "
                             f"ball's radius {self.ball.radius} m")
        poles = np.asarray(self.robot_poles, dtype=float)
        if poles.shape != (5, 3):
            raise ValueError(f"robot_poles: must be 5 axes x 3 poles, got shape {poles.shape}")
        if not np.all(np.isfinite(poles)) or np.any(poles >= 0):
            raise ValueError("robot_poles: must be finite and < 0 (stable, real) rad/s")
        if not (math.isfinite(self.gravity) and self.gravity >= 0):
            raise ValueError(f"gravity: must be finite and >= 0, got {self.gravity!r}")
        if not isinstance(self.disturbance, PlantDisturbance):
            raise ValueError(f"disturbance: must be a PlantDisturbance, got {self.disturbance!r}")

    @property
    def has_spin(self) -> bool:
        """True when the ball's spin about the normal is a state (``physical``)."""
        return self.variant == "physical"

    @property
    def n_states(self) -> int:
        """19 (``thesis``) or 20 (``physical``)."""
        return n_states(self.has_spin)

    @property
    def robot_gains(self) -> np.ndarray:
        """(5, 3) inner-loop gains [k_0, k_1, k_2] per axis."""
        return robot.gains(np.asarray(self.robot_poles, dtype=float))

    @property
    def model_code(self) -> int:
        """Integer code of (variant, shape) for compiled code: 0..3."""
        return 2 * VARIANTS.index(self.variant) + SHAPES.index(self.plate.shape)

    @property
    def vector(self) -> np.ndarray:
        """(10,) [r_B, m_B, I_B, g, pivot depth, r_P, F_x, F_y, c, c_rr] for compiled code.

        Units m, kg, kg m^2, m/s^2, m, m, N, N, N s/m, 1; r_P = inf when flat. The generated
        model reads entries 0-5; ``ball`` adds the plant-only terms 6-9 (``disturbance``).
        """
        r_p = self.plate.radius if self.plate.radius is not None else math.inf
        d = self.disturbance
        return np.array([self.ball.radius, self.ball.mass, self.ball.inertia, self.gravity,
                         self.plate.pivot_depth, r_p, d.force[0], d.force[1], d.viscous_damping,
                         d.rolling_resistance])
