"""The sections of an experiment (everything but the ball, plate, estimator, metrics and rig,
whose dataclasses live with the code that uses them): frozen, validated on construction, with
``ValueError("field: message")`` so the loader reports the key path."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ballbal.control.mpc import MpcSettings
from ballbal.model.state import INPUT_NAMES, POSE_NAMES, state_names


#: Default LQR state weights (by state name); a file's ``controller.q`` overrides entries.
DEFAULT_Q = {
    "x_P": 1.0, "y_P": 1.0, "z_P": 1.0, "alpha_x": 1.0, "alpha_y": 1.0,
    "dx_P": 1.0, "dy_P": 1.0, "dz_P": 0.1, "dalpha_x": 0.1, "dalpha_y": 0.1,
    "ddx_P": 0.01, "ddy_P": 0.01, "ddz_P": 0.001, "ddalpha_x": 0.001, "ddalpha_y": 0.001,
    "x_B": 50.0, "y_B": 50.0, "dx_B": 5.0, "dy_B": 5.0,
}


@dataclass(frozen=True)
class ModelSection:
    """``model:`` the variant of the ball model (``physical`` or ``thesis``)."""

    variant: str = "physical"


@dataclass(frozen=True)
class RobotSection:
    """``robot:`` inner-loop poles (rad/s): ``poles`` for every axis, ``axis_poles`` per axis."""

    poles: tuple[float, float, float] = (-20.0, -20.0, -20.0)
    axis_poles: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in self.axis_poles:
            if name not in POSE_NAMES:
                raise ValueError(f"axis_poles.{name}: unknown axis; allowed: {', '.join(POSE_NAMES)}")

    @property
    def table(self) -> tuple[tuple[float, ...], ...]:
        """(5, 3) poles per axis."""
        return tuple(tuple(self.axis_poles.get(name, self.poles)) for name in POSE_NAMES)


#: ``controller.kind`` choices.
CONTROLLER_KINDS = ("lqr", "mpc")


@dataclass(frozen=True)
class ControllerSettings:
    """``controller:`` LQR at ``rate_hz``; ``design`` discrete (default) or continuous (thesis).

    ``q`` maps state names to weights (defaults ``DEFAULT_Q``); ``r`` is the input weight, one
    number for all five inputs or a mapping by input name (thesis: 0.3). ``integral`` adds
    integral action on the ball position with weight ``integral_weight``.

    ``kind``: ``lqr`` (default), or ``mpc``: the constrained model predictive controller of
    ``control.mpc`` with the same weights and rate, the LQR's Riccati solution as terminal cost
    and the bounds of ``mpc`` (horizon in steps, |tilt| <= max_tilt rad, |plate acceleration|
    <= max_acceleration m/s^2) -- the thesis' future work (3.3); in ``simulate``, ``batch``
    and ``run``.

    ``disturbance_observer``: estimate the ball's acceleration that the model does not know
    (a constant force on the ball, e.g. a plate mounted off level) and give it to the
    estimator's model and compensate it by the tilt that holds the ball still against it
    (``control.disturbance_observer``; in ``simulate``, ``batch`` and ``run``; needs
    ``estimator.kind: ekf``). ``process_noise_disturbance`` (m/s^2 per sqrt(s), > 0): the std of
    that acceleration's random walk, which sets the observer's gain (larger learns faster and
    follows the camera noise more).
    """

    rate_hz: float = 50.0
    design: str = "discrete"
    q: dict[str, float] = field(default_factory=dict)
    r: float | dict[str, float] = 0.3
    integral: bool = False
    integral_weight: float = 10.0
    kind: str = "lqr"
    mpc: MpcSettings = field(default_factory=MpcSettings)
    disturbance_observer: bool = False
    process_noise_disturbance: float = 0.01

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {self.rate_hz!r}")
        if self.design not in ("discrete", "continuous"):
            raise ValueError(f"design: must be discrete or continuous, got {self.design!r}")
        allowed = state_names(False)
        for name, weight in self.q.items():
            if name not in allowed:
                raise ValueError(f"q.{name}: unknown state; allowed: {', '.join(allowed)}")
            if weight < 0:
                raise ValueError(f"q.{name}: a weight must be >= 0, got {weight!r}")
        weights = self.r.items() if isinstance(self.r, dict) else [("", self.r)]
        for name, weight in weights:
            key = f"r.{name}" if name else "r"
            if name and name not in INPUT_NAMES:
                raise ValueError(f"{key}: unknown input; allowed: {', '.join(INPUT_NAMES)}")
            if not weight > 0:
                raise ValueError(f"{key}: an input weight must be > 0, got {weight!r}")
        if not self.integral_weight >= 0:
            raise ValueError(f"integral_weight: must be >= 0, got {self.integral_weight!r}")
        if self.kind not in CONTROLLER_KINDS:
            raise ValueError(f"kind: must be {' or '.join(CONTROLLER_KINDS)}, got {self.kind!r}")
        if self.kind == "mpc" and self.integral:
            raise ValueError("integral: integral action is the LQR's; the MPC has none")
        if not isinstance(self.disturbance_observer, bool):
            raise ValueError(f"disturbance_observer: must be true or false, got "
                             f"{self.disturbance_observer!r}")
        noise = self.process_noise_disturbance
        if not (isinstance(noise, (int, float)) and not isinstance(noise, bool)
                and math.isfinite(noise) and noise > 0):
            raise ValueError(f"process_noise_disturbance: must be a finite std > 0 (m/s^2 per "
                             f"sqrt(s)), got {noise!r}")

    @property
    def sample_time(self) -> float:
        """Controller period (s)."""
        return 1.0 / self.rate_hz

    @property
    def state_weights(self) -> dict[str, float]:
        """All 19 state weights, defaults filled in."""
        return {**DEFAULT_Q, **self.q}

    @property
    def input_weights(self) -> dict[str, float]:
        """All 5 input weights."""
        if isinstance(self.r, dict):
            return {name: self.r.get(name, 0.3) for name in INPUT_NAMES}
        return {name: self.r for name in INPUT_NAMES}


@dataclass(frozen=True)
class NoiseSettings:
    """``noise:`` simulated measurement errors (SI): Gaussian stds, outliers, dropouts."""

    ball_std: float = 0.015
    robot_std: float = 0.0001
    outlier_rate: float = 0.0
    outlier_magnitude: float = 0.15
    dropout_rate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("ball_std", "robot_std", "outlier_magnitude"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        for name in ("outlier_rate", "dropout_rate"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: a rate must lie in [0, 1], got {getattr(self, name)!r}")


@dataclass(frozen=True)
class DelaySettings:
    """``delay:`` measurement delays in controller frames (thesis: ball 3, robot 1)."""

    ball_frames: int = 3
    robot_frames: int = 1

    def __post_init__(self) -> None:
        for name in ("ball_frames", "robot_frames"):
            if not 0 <= getattr(self, name) <= 50:
                raise ValueError(f"{name}: must lie in [0, 50] frames, got {getattr(self, name)!r}")


#: ``simulation.integrator`` choices (see ``SimulationSettings``).
INTEGRATORS = ("dopri5", "rk4")
#: ``simulation.plant`` choices (see ``SimulationSettings``).
PLANTS = ("nonlinear", "linear")
#: ``simulation.estimator_start`` choices (see ``SimulationSettings``, ``sim.scenario``).
ESTIMATOR_STARTS = ("measurement", "truth")


@dataclass(frozen=True)
class SimulationSettings:
    """``simulation:`` length (s), plant, its integrator, seed, output rate, linear twin.

    ``plant``: ``nonlinear`` (default) simulates the model's equations of motion; ``linear`` the
    plant linearised at rest, stepped exactly (zero-order hold) -- thesis ch. 4's linear model,
    fast enough for large Monte Carlo studies. ``linear: true`` runs the linearised loop beside
    the nonlinear one (ignored with ``plant: linear``). ``integrator``: ``dopri5`` (default) integrates the plant adaptively between control
    instants (Dormand-Prince 5(4)) to a local error of ``tolerance`` per step, relative to
    max(1, |x_i|) of each state in SI units; ``rk4`` uses fixed steps of ``dt`` (s).
    ``command_limits: true`` (default) gives the nonlinear plant the command as the rig's FRI
    session shapes it (``rig.limits``: velocity, acceleration, workspace, tilt;
    ``sim.command_limits``), and the estimator predicts with it; ``false`` gives the controller's
    command unlimited (for studies of the controller alone). ``plant: linear`` is the linear loop,
    unlimited either way.
    """

    duration: float = 20.0
    plant: str = "nonlinear"
    integrator: str = "dopri5"
    tolerance: float = 1e-6
    dt: float = 0.001
    seed: int = 0
    sample_rate_hz: float = 100.0
    linear: bool = True
    estimator_start: str = "measurement"
    command_limits: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.duration <= 3600:
            raise ValueError(f"duration: must lie in (0, 3600] s, got {self.duration!r}")
        if self.plant not in PLANTS:
            raise ValueError(f"plant: must be {' or '.join(PLANTS)}, got {self.plant!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator: must be {' or '.join(INTEGRATORS)}, got "
                             f"{self.integrator!r}")
        if not 1e-12 <= self.tolerance <= 1e-3:
            raise ValueError(f"tolerance: must lie in [1e-12, 1e-3], got {self.tolerance!r}")
        if not 0 < self.dt <= 0.005:
            raise ValueError(f"dt: must lie in (0, 0.005] s (>= 200 Hz), got {self.dt!r}")
        if not self.sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz: must be > 0, got {self.sample_rate_hz!r}")
        if self.estimator_start not in ESTIMATOR_STARTS:
            raise ValueError(f"estimator_start: must be {' or '.join(ESTIMATOR_STARTS)}, got "
                             f"{self.estimator_start!r}")
        if not isinstance(self.command_limits, bool):
            raise ValueError(f"command_limits: must be true or false, got "
                             f"{self.command_limits!r}")


@dataclass(frozen=True)
class VisionSection:
    """``vision:`` ``colour_model``: the ball's colour model file (from ``ballbal train-ball``),
    relative to the experiment file; None: ``balls/<ball>.colour.yaml`` beside the ball preset."""

    colour_model: str | None = None

    def __post_init__(self) -> None:
        if self.colour_model is not None and not self.colour_model.strip():
            raise ValueError("colour_model: must be a file path, got an empty string")


@dataclass(frozen=True)
class TrajectorySection:
    """``trajectory:`` reference specs for the ball (in P) and the plate (in W), superimposed."""

    ball: tuple[Any, ...] = ()
    plate: tuple[Any, ...] = ()
    feedforward: bool = False
