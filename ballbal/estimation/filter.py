"""The ball-and-plate estimator: settings, noise matrices and a thin stateful wrapper.

:class:`BallPlateEstimator` combines the pure EKF steps (:mod:`ballbal.estimation.ekf`), the delay
strategies (:mod:`ballbal.estimation.delay`) and the ball gate (:mod:`ballbal.estimation.gating`).
Each call of :meth:`BallPlateEstimator.step` is one camera frame: the input held during the frame
that just ended, the robot pose and ball position that arrived (either may be None), and it
returns the estimate at the present frame.

Noise numbers (thesis sect. 2.6: process noise ball 0.02 / robot 0.001, measurement noise ball
0.05 / robot 0.001) are read as **standard deviations** in SI units:

- ``measurement_noise_ball`` (m): std of each camera coordinate x_B, y_B. The thesis' cameras show
  1-2 cm, so 5 cm is a cautious setting that trusts the model more than the images.
- ``measurement_noise_robot`` (m, rad): std of each measured plate pose coordinate.
- ``process_noise_ball`` (m/s^2): std of a random acceleration of the ball in P, held over one
  frame (the discrete white-noise acceleration model: per axis ``Q = s^2 g g^T``,
  ``g = [dt^2/2, dt]`` on (position, velocity)). It stands for the ball's imperfections (not
  round, off-centre mass).
- ``process_noise_robot`` (m/s^3, rad/s^3): std of a random jerk of each plate axis held over one
  frame (``g = [dt^3/6, dt^2/2, dt]`` on (pose, rate, acceleration)).
- ``process_noise_spin`` (rad/s^2): std of a random angular acceleration of the ball's spin
  (``physical`` model only).

Read as variances instead, 0.05 would be a 22 cm camera noise; every number is overridable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ballbal.estimation import ekf
from ballbal.estimation.delay import Augmented, Channel, FifoReplay, FilterModel, Frame
from ballbal.estimation.gating import JUMP_REFERENCES, BallGate, Reason, chi2_threshold
from ballbal.estimation.replay_kernel import CompiledReplay
from ballbal.estimation.transition import PlantTransition
from ballbal.model import plant, state
from ballbal.model.params import ModelParams

DELAY_MODES = ("replay", "augmented", "none")
KINDS = ("ekf", "steady_state")

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EstimatorSettings:
    """Estimator parameters (the experiment's ``estimator:`` section); SI units, stds.

    Attributes
    ----------
    kind : ``'ekf'`` (default), or ``'steady_state'``: the constant-gain Kalman filter of the
        plant linearised at rest (:mod:`ballbal.estimation.steady_state`; fast, for Monte Carlo;
        replay or no delay compensation).
    process_noise_ball : std of the ball's random acceleration (m/s^2).
    process_noise_robot : std of each plate axis' random jerk (m/s^3, rad/s^3).
    process_noise_spin : std of the spin's random angular acceleration (rad/s^2).
    measurement_noise_ball : std of a camera ball coordinate (m).
    measurement_noise_robot : std of a measured plate pose coordinate (m, rad).
    delay_compensation : ``'replay'`` (thesis 2.6.1), ``'augmented'`` or ``'none'``.
    ball_delay_frames : frames from taking a ball image to its measurement arriving.
    robot_delay_frames : frames from measuring a robot pose to it arriving.
    d_max : jump test threshold (m); None disables it.
    jump_reference : what the jump test compares a ball measurement with: ``'measurement'``
        (default; the thesis: the last accepted one, ``d_max`` per frame between them) or
        ``'prediction'`` (the filter's predicted ball position at the measurement's time).
    mahalanobis_gate : innovation gate probability in (0, 1); None disables it.
    max_consecutive_rejections : rejections in a row after which a ball measurement is
        accepted regardless (re-acquisition).
    initial_std_robot : initial std of every robot state (m, rad and their rates/accelerations).
    initial_std_ball_position : initial std of x_B, y_B (m).
    initial_std_ball_velocity : initial std of dx_B, dy_B (m/s).
    initial_std_spin : initial std of the spin (rad/s).
    """

    kind: str = "ekf"
    process_noise_ball: float = 0.02
    process_noise_robot: float = 0.001
    process_noise_spin: float = 0.1
    measurement_noise_ball: float = 0.05
    measurement_noise_robot: float = 0.001
    delay_compensation: str = "replay"
    ball_delay_frames: int = 3
    robot_delay_frames: int = 1
    d_max: float | None = 0.04
    jump_reference: str = "measurement"
    mahalanobis_gate: float | None = 0.999
    max_consecutive_rejections: int = 25
    initial_std_robot: float = 0.01
    initial_std_ball_position: float = 0.05
    initial_std_ball_velocity: float = 0.1
    initial_std_spin: float = 1.0

    def __post_init__(self) -> None:
        for name in ("process_noise_ball", "process_noise_robot", "process_noise_spin",
                     "measurement_noise_ball", "measurement_noise_robot", "initial_std_robot",
                     "initial_std_ball_position", "initial_std_ball_velocity",
                     "initial_std_spin"):
            value = getattr(self, name)
            if not (_is_number(value) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "steady_state" and self.delay_compensation == "augmented":
            raise ValueError("kind steady_state compensates the delay by replay (or none), "
                             "not 'augmented'")
        if self.delay_compensation not in DELAY_MODES:
            raise ValueError(f"delay_compensation must be one of {', '.join(DELAY_MODES)}, "
                             f"got {self.delay_compensation!r}")
        for name in ("ball_delay_frames", "robot_delay_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name} must be a whole number of frames >= 0, got {value!r}")
        if self.d_max is not None and not (_is_number(self.d_max) and np.isfinite(self.d_max)
                                           and self.d_max > 0):
            raise ValueError(f"d_max must be a positive distance in m, got {self.d_max!r}")
        if self.jump_reference not in JUMP_REFERENCES:
            raise ValueError(f"jump_reference must be one of {', '.join(JUMP_REFERENCES)}, got "
                             f"{self.jump_reference!r}")
        if self.mahalanobis_gate is not None and not (_is_number(self.mahalanobis_gate)
                                                      and 0.0 < self.mahalanobis_gate < 1.0):
            raise ValueError(f"mahalanobis_gate must be a probability in (0, 1), got "
                             f"{self.mahalanobis_gate!r}")
        if not (isinstance(self.max_consecutive_rejections, int)
                and self.max_consecutive_rejections >= 1):
            raise ValueError("max_consecutive_rejections must be >= 1, got "
                             f"{self.max_consecutive_rejections!r}")


def _compilable(model: FilterModel, settings: EstimatorSettings, robot_rows: slice,
                ball_rows: slice) -> bool:
    """Whether ``model`` is the plant's filter model in the layout the compiled kernel runs."""
    H = model.H
    return (settings.delay_compensation in ("replay", "none")
            and isinstance(model.transition, PlantTransition) and model.h is None
            and isinstance(H, np.ndarray) and H.shape == (state.N_OUTPUTS, model.n_states)
            and np.array_equal(H, plant.output_matrix(model.n_states))
            and robot_rows == state.OUT_POSE and ball_rows == state.OUT_BALL)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def process_noise(settings: EstimatorSettings, dt: float, spin: bool) -> np.ndarray:
    """Process noise covariance Q (n, n) over one frame of ``dt`` s for the plant state layout."""
    n = state.n_states(spin)
    Q = np.zeros((n, n))
    jerk = np.array([dt**3 / 6, dt**2 / 2, dt])
    for axis in range(state.N_AXES):
        idx = [state.POSE.start + axis, state.RATE.start + axis, state.ACCEL.start + axis]
        Q[np.ix_(idx, idx)] += settings.process_noise_robot**2 * np.outer(jerk, jerk)
    accel = np.array([dt**2 / 2, dt])
    for axis in range(2):
        idx = [state.BALL_POS.start + axis, state.BALL_VEL.start + axis]
        Q[np.ix_(idx, idx)] += settings.process_noise_ball**2 * np.outer(accel, accel)
    if spin:
        Q[state.SPIN, state.SPIN] = (settings.process_noise_spin * dt) ** 2
    return Q


def measurement_noise(settings: EstimatorSettings) -> np.ndarray:
    """Measurement noise covariance R (7, 7): plate pose (5) then ball position (2)."""
    std = np.empty(state.N_OUTPUTS)
    std[state.OUT_POSE] = settings.measurement_noise_robot
    std[state.OUT_BALL] = settings.measurement_noise_ball
    return np.diag(std**2)


def initial_covariance(settings: EstimatorSettings, spin: bool) -> np.ndarray:
    """Initial covariance P0 (n, n), diagonal, from the settings' initial stds."""
    std = np.empty(state.n_states(spin))
    std[state.ROBOT] = settings.initial_std_robot
    std[state.BALL_POS] = settings.initial_std_ball_position
    std[state.BALL_VEL] = settings.initial_std_ball_velocity
    if spin:
        std[state.SPIN] = settings.initial_std_spin
    return np.diag(std**2)


def linear_frame_model(params: ModelParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_d (n, n), B_d (n, 5)): the plant linearised at rest, zero-order hold over ``dt`` s."""
    a, b, _, _ = plant.linearize(params)
    return plant.discretize(a, b, dt)


def plant_model(params: ModelParams, settings: EstimatorSettings, dt: float,
                substeps: int = 1) -> FilterModel:
    """The filter model of the combined plant at frame time ``dt`` (s) with the settings' noise."""
    transition = PlantTransition(params, dt, substeps)
    H = plant.output_matrix(params.n_states)
    Q = process_noise(settings, dt, params.has_spin)
    R = measurement_noise(settings)
    return FilterModel(transition, None, H, Q, R, transition.fused(Q, H, R))


@dataclass(frozen=True, slots=True)
class Estimate:
    """The estimator's answer for one frame.

    Attributes
    ----------
    x : (n,) state estimate at the present frame.
    P : (n, n) its covariance.
    ball : what happened to the ball measurement that arrived: ``'fused'``, ``'absent'``,
        ``'too_old'`` (measured before the start) or a rejection reason (``'jump'``,
        ``'innovation'``, ``'non_finite'``).
    ball_innovation : (2,) its innovation (m), empty unless it reached the gate.
    ball_nis : its squared Mahalanobis distance; NaN unless it reached the gate.
    """

    x: np.ndarray
    P: np.ndarray
    ball: str
    ball_innovation: np.ndarray
    ball_nis: float


@dataclass
class Counters:
    """Running counts of one estimator: frames, and what became of the ball measurements."""

    frames: int = 0
    ball_fused: int = 0
    ball_absent: int = 0
    too_old: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in Reason})

    def count(self, status: str) -> None:
        """Count one frame whose ball measurement ended as ``status`` (see ``Estimate.ball``)."""
        self.frames += 1
        if status == "fused":
            self.ball_fused += 1
        elif status == "absent":
            self.ball_absent += 1
        elif status == "too_old":
            self.too_old += 1
        else:
            self.rejected[status] += 1


_NO_INNOVATION = np.zeros(0)
_NO_INNOVATION.flags.writeable = False
_ROBOT, _BALL = 0, 1  # channel indices


class BallPlateEstimator:
    """Stateful EKF with delay compensation and a ball gate, one call per camera frame.

    Parameters
    ----------
    model : the plant's filter model (transition over one frame, h, H, Q, R).
    settings : estimator settings (delay mode and frames, gate).
    x0 : (n,) initial estimate at frame 0. P0 : (n, n) its covariance.
    robot_rows, ball_rows : slices of the measurement vector holding the robot pose and the
        ball position (default: the plant's output layout, pose 0-4, ball 5-6).
    compiled : run the replay (and ``'none'``) in the compiled kernel
        (:mod:`ballbal.estimation.replay_kernel`, the same equations without Python per frame)
        when the model is the plant's (``plant_model``); None (default) does so where it can,
        False always runs the generic steps of :mod:`ballbal.estimation.ekf`.
    """

    def __init__(self, model: FilterModel, settings: EstimatorSettings, x0: np.ndarray,
                 P0: np.ndarray, robot_rows: slice = state.OUT_POSE,
                 ball_rows: slice = state.OUT_BALL, compiled: bool | None = None) -> None:
        self.settings = settings
        compensate = settings.delay_compensation != "none"
        self.compiled = compiled is not False and _compilable(model, settings, robot_rows,
                                                              ball_rows)
        if settings.kind == "steady_state" and not self.compiled:
            raise ValueError("the steady-state filter runs in the compiled estimator only: it "
                             "needs the plant's filter model (plant_model)")
        if compiled and not self.compiled:
            raise ValueError("the compiled estimator needs the plant's filter model "
                             "(plant_model) and delay compensation 'replay' or 'none'")
        self._channels = (
            Channel(robot_rows, settings.robot_delay_frames if compensate else 0),
            Channel(ball_rows, settings.ball_delay_frames if compensate else 0))
        strategy = Augmented if settings.delay_compensation == "augmented" else FifoReplay
        self._strategy = strategy(model, np.asarray(x0, dtype=float),
                                  np.asarray(P0, dtype=float), self._channels)
        # the generic path's gate; the compiled kernel keeps its own (``counters`` counts both)
        self._gate = BallGate(settings.d_max, settings.mahalanobis_gate,
                              settings.max_consecutive_rejections, settings.jump_reference)
        self.counters = Counters()
        self._ball = ball_rows
        self._R_ball = np.ascontiguousarray(model.R[ball_rows, ball_rows])
        self._no_measurement = np.full(model.n_outputs, np.nan)
        self._report: tuple[str, np.ndarray, float] = ("absent", _NO_INNOVATION, np.nan)
        self.x, self.P = self._strategy.present_state()
        self._kernel = None
        if self.compiled:
            nis_max = (None if settings.mahalanobis_gate is None
                       else chi2_threshold(settings.mahalanobis_gate, 2))
            self._kernel = CompiledReplay(
                model.transition.kernel_args, model.Q, model.H, model.R, self.x, self.P,
                self._channels[_ROBOT].delay, self._channels[_BALL].delay, settings.d_max,
                nis_max, settings.max_consecutive_rejections,
                linear_frame_model(model.transition.params, model.transition.dt)
                if settings.kind == "steady_state" else None,
                jump_from_prediction=settings.jump_reference == "prediction")

    def step(self, u: np.ndarray, z_robot: np.ndarray | None,
             z_ball: np.ndarray | None) -> Estimate:
        """Advance one frame.

        Parameters
        ----------
        u : (5,) input held during the frame that just ended.
        z_robot : (5,) plate pose that arrived this frame (measured ``robot_delay_frames`` ago),
            or None.
        z_ball : (2,) ball position in P that arrived (measured ``ball_delay_frames`` ago), or None.

        Returns
        -------
        Estimate at the present frame.
        """
        if self._kernel is not None:
            self.x, self.P, status, innovation, nis = self._kernel.step(u, z_robot, z_ball)
            self.counters.count(status)
            return Estimate(self.x, self.P, status, innovation, nis)
        self._report = ("absent", _NO_INNOVATION, np.nan)
        frame = self.counters.frames + 1
        if z_ball is not None:
            z_ball = np.ascontiguousarray(z_ball, dtype=float)
            if frame - self._channels[_BALL].delay <= 0:
                self._report = ("too_old", _NO_INNOVATION, np.nan)
            elif not np.isfinite(z_ball).all():
                self._report = (self._gate.check(z_ball, frame).value, _NO_INNOVATION, np.nan)
                z_ball = None
        if z_robot is not None:
            z_robot = np.ascontiguousarray(z_robot, dtype=float)
        self._strategy.step(np.ascontiguousarray(u, dtype=float), (z_robot, z_ball),
                            self._advance)
        self.x, self.P = self._strategy.present_state()
        self.counters.count(self._report[0])
        return Estimate(self.x, self.P, *self._report)

    def _advance(self, model: FilterModel, x: np.ndarray, P: np.ndarray,
                 frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """Predict over the frame, gate a newly arrived ball measurement, fuse what is left."""
        frame.unjudged[_ROBOT] = False
        fused = model.predict_update
        if not frame.unjudged[_BALL] and fused is not None:
            return fused(x, P, frame.u, frame.z)
        if fused is not None:
            x, P = fused(x, P, frame.u, self._no_measurement)
        else:
            x, P = ekf.predict(x, P, frame.u, model.transition, model.Q)
        if frame.unjudged[_BALL]:
            self._judge_ball(model, x, P, frame)
            frame.unjudged[_BALL] = False
        result = ekf.update(x, P, frame.z, model.h, model.H, model.R)
        return result.x, result.P

    def _judge_ball(self, model: FilterModel, x: np.ndarray, P: np.ndarray,
                    frame: Frame) -> None:
        ball = self._ball
        z_ball = frame.z[ball]
        H = model.jacobian(x)[ball]
        predicted = model.output(x)[ball]
        innovation, _, nis = ekf.innovation(P, z_ball, predicted, H, self._R_ball)
        reason = self._gate.check(z_ball, frame.time, nis, predicted)
        if reason is not None:
            frame.z[ball] = np.nan
            logger.debug("ball measurement of frame %d rejected (%s): z=%s, nis=%.3g",
                         frame.time, reason.value, z_ball, nis)
        self._report = ("fused" if reason is None else reason.value, innovation, nis)
