"""The ball-and-plate estimator: settings, noise matrices and a thin stateful wrapper.

:class:`BallPlateEstimator` combines the pure EKF steps (:mod:`ballbal.estimation.ekf`), the delay
strategies (:mod:`ballbal.estimation.delay`) and the ball gate (:mod:`ballbal.estimation.gating`).
Each call of :meth:`BallPlateEstimator.step` is one camera frame: the input held during the frame
that just ended, the robot pose and ball position that arrived (either may be None), and it
returns the estimate at the present frame.

Noise numbers are read as **standard deviations** in SI units. The defaults are chosen by
measurement (``experiments/push.yaml``, ``measurement-noise.yaml``, ``rolling-in.yaml``): the
camera noise the thesis saw (1.5 cm; the virtual rig's triangulation is far better, ~0.5 mm),
a ball process noise small enough for a standstill near 1 mm, and maneuver detection with
re-fusion for what the model does not know. The thesis' own numbers (sect. 2.6: process noise
ball 0.02 / robot 0.001, measurement noise ball 0.05 / robot 0.001) are the ``thesis`` preset
(``estimator: {preset: thesis}``, :mod:`ballbal.estimation.presets`).

- ``measurement_noise_ball`` (m): std of each camera coordinate x_B, y_B (the thesis' cameras
  show 1-2 cm).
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

A constant process noise cannot serve both a still ball and a pushed one: small enough for a
standstill within 1 mm at the thesis' camera noise, it leaves the estimate lagging by cm for
seconds after a push (a velocity step the model does not know), and the innovation gate then
rejects the true measurements. ``maneuver_window`` > 0 adds maneuver detection with covariance
inflation (Bar-Shalom's adjustable process noise, for an impulsive disturbance): when the NIS
of the last ``maneuver_window`` ball measurements sum beyond their chi-square quantile, the
covariance at the measurement's frame gets that of a velocity step of std
``maneuver_velocity_std`` taken ``maneuver_window`` frames earlier, and the measurement is gated
again with it, without the jump test against the prediction
(:mod:`ballbal.estimation.replay_kernel`; ``Counters.maneuvers`` counts them). That estimate
starts over from one noisy measurement. ``maneuver_refusion_frames`` > 0 re-fuses the window
instead: the estimator goes back ``maneuver_refusion_frames`` frames, spreads the velocity
step's variance over the frames it may have happened in (all of them, or
``maneuver_onset_frames`` around the onset the innovations suggest) and replays every frame
since with its measurements judged again, so that the whole window's information is used.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from ballbal.estimation import ekf
from ballbal.estimation.delay import Augmented, Channel, FifoReplay, FilterModel, Frame
from ballbal.estimation.gating import BallGate, Reason, chi2_threshold, maneuver_onset
from ballbal.estimation.replay_kernel import NO_MANEUVER, CompiledReplay
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.transition import PlantTransition
from ballbal.model import plant, state
from ballbal.model.params import ModelParams

logger = logging.getLogger(__name__)


def _compilable(model: FilterModel, settings: EstimatorSettings, robot_rows: slice,
                ball_rows: slice) -> bool:
    """Whether ``model`` is the plant's filter model in the layout the compiled kernel runs."""
    H = model.H
    return (settings.delay_compensation in ("replay", "none")
            and isinstance(model.transition, PlantTransition) and model.h is None
            and isinstance(H, np.ndarray) and H.shape == (state.N_OUTPUTS, model.n_states)
            and np.array_equal(H, plant.output_matrix(model.n_states))
            and robot_rows == state.OUT_POSE and ball_rows == state.OUT_BALL)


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


def maneuver_parameters(settings: EstimatorSettings, period: float) -> tuple:
    """``replay_kernel.new_estimator``'s ``maneuver`` argument for the settings and the frame
    period (s): ``(window, threshold, velocity variance (m^2/s^2), period, refusion frames,
    onset frames (-1: None))``, the threshold the chi-square quantile of
    ``maneuver_probability`` with 2 x window degrees of freedom; ``replay_kernel.NO_MANEUVER``
    (off) for ``maneuver_window`` 0."""
    window = settings.maneuver_window
    if window == 0:
        return NO_MANEUVER
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"the frame period must be a positive time in s, got {period!r}")
    onset = settings.maneuver_onset_frames
    return (window, chi2_threshold(settings.maneuver_probability, 2 * window),
            float(settings.maneuver_velocity_std) ** 2, float(period),
            settings.maneuver_refusion_frames, -1 if onset is None else onset)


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
    #: maneuvers declared (``EstimatorSettings.maneuver_window``)
    maneuvers: int = 0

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
    ball_states : the state rows of the ball's position and velocity (slices of 2), which the
        maneuver detection's inflation acts on (default: the plant's).
    frame_period : the frame period (s) for the maneuver detection; None takes the model's
        (``model.transition.dt``, which the plant's filter model has).
    """

    def __init__(self, model: FilterModel, settings: EstimatorSettings, x0: np.ndarray,
                 P0: np.ndarray, robot_rows: slice = state.OUT_POSE,
                 ball_rows: slice = state.OUT_BALL, compiled: bool | None = None,
                 ball_states: tuple[slice, slice] = (state.BALL_POS, state.BALL_VEL),
                 frame_period: float | None = None) -> None:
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
        x0, P0 = np.asarray(x0, dtype=float), np.asarray(P0, dtype=float)
        #: the re-fusion's frames back (0: off); the replay then keeps as many folded frames
        self._refusion = settings.maneuver_refusion_frames
        if settings.delay_compensation == "augmented":
            self._strategy: FifoReplay | Augmented = Augmented(model, x0, P0, self._channels)
        else:
            self._strategy = FifoReplay(model, x0, P0, self._channels,
                                        history=self._refusion + 1 if self._refusion else 0)
        # the generic path's gate; the compiled kernel keeps its own (``counters`` counts both)
        self._gate = BallGate(settings.d_max, settings.mahalanobis_gate,
                              settings.max_consecutive_rejections, settings.jump_reference,
                              settings.maneuver_window, settings.maneuver_probability)
        maneuver = NO_MANEUVER
        if settings.maneuver_window > 0:
            period = (getattr(model.transition, "dt", None) if frame_period is None
                      else frame_period)
            if period is None:
                raise ValueError("maneuver detection needs the frame period: this model has no "
                                 "transition.dt, pass frame_period")
            maneuver = maneuver_parameters(settings, period)
            window, _, var, period = maneuver[:4]
            self._velocity_var = var
            self._onset = settings.maneuver_onset_frames
            # the inflation at the detecting frame, as ``replay_kernel.maneuver_entries``
            self._inflation = _step_entries(var, window * period)
            self._inflated_rows = tuple(zip(range(ball_states[0].start, ball_states[0].stop),
                                            range(ball_states[1].start, ball_states[1].stop)))
            if len(self._inflated_rows) != 2:
                raise ValueError("ball_states must be two slices of 2 state rows (position, "
                                 f"velocity), got {ball_states!r}")
        self.counters = Counters()
        self._ball = ball_rows
        self._R_ball = np.ascontiguousarray(model.R[ball_rows, ball_rows])
        self._no_measurement = np.full(model.n_outputs, np.nan)
        self._report: tuple[str, np.ndarray, float] = ("absent", _NO_INNOVATION, np.nan)
        self._arrival = 0  # the frame of the ball measurement arriving in this step
        self._rejudge_until = -1  # during a re-fusion: ball measurements judged again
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
                jump_from_prediction=settings.jump_reference == "prediction",
                maneuver=maneuver)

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
            self.counters.maneuvers = self._kernel.maneuvers
            return Estimate(self.x, self.P, status, innovation, nis)
        self._report = ("absent", _NO_INNOVATION, np.nan)
        frame = self.counters.frames + 1
        self._arrival = frame - self._channels[_BALL].delay
        self._rejudge_until = -1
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
        self.counters.maneuvers = self._gate.maneuvers
        return Estimate(self.x, self.P, *self._report)

    def _advance(self, model: FilterModel, x: np.ndarray, P: np.ndarray,
                 frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """Predict over the frame, gate a newly arrived ball measurement, fuse what is left."""
        frame.unjudged[_ROBOT] = False
        fused = model.predict_update
        if not frame.unjudged[_BALL] and frame.maneuver is None and fused is not None:
            return fused(x, P, frame.u, frame.z)
        if fused is not None:
            x, P = fused(x, P, frame.u, self._no_measurement)
        else:
            x, P = ekf.predict(x, P, frame.u, model.transition, model.Q)
        if frame.maneuver is not None:  # a maneuver's inflation, at every replay
            P = self._inflate(P, frame.maneuver)
        if frame.unjudged[_BALL]:
            P = self._judge_ball(model, x, P, frame)
            frame.unjudged[_BALL] = False
        result = ekf.update(x, P, frame.z, model.h, model.H, model.R)
        return result.x, result.P

    def _inflate(self, P: np.ndarray, entries: np.ndarray) -> np.ndarray:
        """P (n, n) plus ``entries`` [pp, pv, vv] on each axis' ball (position, velocity) block
        (a new array), as ``replay_kernel.inflate_with``."""
        P = np.array(P, dtype=float)
        pp, pv, vv = entries
        for p, v in self._inflated_rows:
            P[p, p] += pp
            P[p, v] += pv
            P[v, p] += pv
            P[v, v] += vv
        return P

    def _judge_ball(self, model: FilterModel, x: np.ndarray, P: np.ndarray,
                    frame: Frame) -> np.ndarray:
        """Gate the ball measurement of ``frame`` (NaN over it if rejected); returns the prior
        covariance to fuse with: P, inflated if the maneuver detection fired."""
        ball = self._ball
        z_ball = frame.z[ball].copy()
        H = model.jacobian(x)[ball]
        predicted = model.output(x)[ball]
        innovation, _, nis = ekf.innovation(P, z_ball, predicted, H, self._R_ball)
        reference = predicted
        first = frame.time > self._rejudge_until
        if self._refusion:  # kept for a re-fusion: the gate before it, its first innovation
            frame.judgement = (self._gate.state(), innovation if first else
                               frame.judgement[1])
        if first and self._gate.maneuver(nis, z_ball.shape[0]):
            if self._refusion:
                self._declare_refusion(frame.time)
                return P  # discarded: the replay starts over
            # Inflate, then gate on the inflated covariance (NIS evaluated again): the old one
            # would reject the very measurements that revealed the maneuver. The window took
            # the NIS under the model. The jump test against the prediction is skipped for this
            # measurement (it ignores P); against the last accepted measurement it stays. As
            # ``replay_kernel.estimator_step``.
            frame.maneuver = np.array(self._inflation)
            P = self._inflate(P, frame.maneuver)
            _, _, nis = ekf.innovation(P, z_ball, predicted, H, self._R_ball)
            reference = None
        reason = self._gate.check(z_ball, frame.time, nis, reference)
        if reason is not None:
            frame.z[ball] = np.nan
            logger.debug("ball measurement of frame %d rejected (%s): z=%s, nis=%.3g",
                         frame.time, reason.value, z_ball, nis)
        if first or frame.time == self._arrival:  # of the measurement that arrived
            self._report = ("fused" if reason is None else reason.value, innovation, nis)
        return P

    def _declare_refusion(self, time: int) -> None:
        """A maneuver declared at the ball measurement of frame ``time``, with re-fusion: the
        inflation of the frames the step is spread over, the gate as before the first ball
        measurement since the frame to replay from, and the rewind (as
        ``replay_kernel._declare_refusion``)."""
        strategy = self._strategy
        first = max(time - self._refusion, 0) + 1
        lo, hi = first, time
        if self._onset is not None:
            innovations = {}
            for t in range(first, time + 1):
                judgement = strategy.frame(t).judgement
                if judgement is not None:
                    innovations[t] = judgement[1]
            centre = maneuver_onset(innovations, first, time) + 1
            lo, hi = max(centre - self._onset, first), min(centre + self._onset, time)
        entries = _step_entries(self._velocity_var / (hi - lo + 1), 0.0)
        for t in range(lo, hi + 1):
            frame = strategy.frame(t)
            frame.maneuver = entries.copy() if frame.maneuver is None else (frame.maneuver
                                                                            + entries)
        start = min(lo - 1, strategy.anchor_time)
        for t in range(start + 1, time + 1):
            frame = strategy.frame(t)
            if frame.arrived[_BALL] is not None:
                self._gate.restore(frame.judgement[0])
                break
        self._rejudge_until = time
        strategy.rewind(start)


def _step_entries(var: float, lag_time: float) -> np.ndarray:
    """[pp, pv, vv] of a velocity step of variance ``var`` taken ``lag_time`` s before, as
    ``replay_kernel.maneuver_entries`` adds them to zero."""
    return np.array([0.0 + var * lag_time * lag_time, 0.0 + var * lag_time, 0.0 + var])
