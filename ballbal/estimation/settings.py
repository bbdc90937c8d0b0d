"""The estimator's settings (the experiment's ``estimator:`` section), validated: plain data,
apart from the filters that use them (:mod:`ballbal.estimation.filter`), so that reading an
experiment loads no compiled kernel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Where the jump test compares a ball measurement: the last accepted one, or the prediction.
JUMP_REFERENCES = ("measurement", "prediction")
DELAY_MODES = ("replay", "augmented", "none")
KINDS = ("ekf", "steady_state")
#: The longest maneuver window (frames) the settings accept.
MAX_MANEUVER_WINDOW = 50
#: The longest re-fusion (frames back) the settings accept.
MAX_REFUSION_FRAMES = 100


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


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
    maneuver_window : maneuver detection with covariance inflation (see the module docstring):
        the number of recent ball NIS values (squared Mahalanobis distances of the ball
        measurements that reached the gate, accepted or rejected; absent frames do not enter)
        whose sum is tested; 0 (the default here; an experiment's estimator has it on,
        ``presets.EXPERIMENT_DEFAULTS``) turns it off, else 2..50 frames. Runs with
        ``kind: ekf`` and delay compensation ``'replay'`` or ``'none'``; with the steady-state
        filter (its covariance is constant: nothing to inflate) or ``'augmented'`` the
        detection is off (its three settings read 0, 0 and None).
    maneuver_probability : a maneuver is declared when the window's sum exceeds the chi-square
        quantile of this probability with 2 x ``maneuver_window`` degrees of freedom, in (0, 1);
        the window is tested at every ball measurement once full, so a consistent filter raises
        about ``1 - maneuver_probability`` false alarms per ball measurement.
    maneuver_velocity_std : std (m/s) of the unknown velocity step per axis assumed when a
        maneuver is declared: the covariance of the measurement's frame gets, on each axis'
        (position, velocity) of the ball, ``std^2 [[(N T)^2, N T], [N T, 1]]``, a step taken
        N = ``maneuver_window`` frames (T s each) earlier. With ``maneuver_refusion_frames``
        it is the variance of the step spread over the frames it may have happened in.
    maneuver_refusion_frames : 0 (default): the inflation above, at the detecting
        measurement's frame. L in ``maneuver_window`` .. 100: re-fusion of the window (see
        the module docstring and :mod:`ballbal.estimation.replay_kernel`): on a detection at
        the ball measurement of frame d the velocity step is taken to have happened in one of
        the frames d - L + 1 .. d, each of whose predicted velocity variance gets its share of
        ``maneuver_velocity_std^2``; the estimator goes back to its estimate before the first
        of them and replays every frame since, the ball measurements judged again by the gate
        (a detection costs a replay of up to L + the delay frames; the ring buffer holds L more
        frames). Needs ``maneuver_window`` > 0.
    maneuver_onset_frames : with the re-fusion, None (default) spreads the step over all L
        frames (its onset anywhere among them); k in 0 .. 100 over the 2 k + 1 frames (within
        the L) around the onset that fits the L frames' innovations best (an offset plus a
        ramp from the onset, least squares: ``gating.maneuver_onset``).
    """

    kind: str = "ekf"
    process_noise_ball: float = 0.0001
    process_noise_robot: float = 0.001
    process_noise_spin: float = 0.1
    measurement_noise_ball: float = 0.015
    measurement_noise_robot: float = 0.001
    delay_compensation: str = "replay"
    ball_delay_frames: int = 3
    robot_delay_frames: int = 1
    d_max: float | None = 0.1
    jump_reference: str = "measurement"
    mahalanobis_gate: float | None = 0.999
    max_consecutive_rejections: int = 25
    initial_std_robot: float = 0.01
    initial_std_ball_position: float = 0.05
    initial_std_ball_velocity: float = 0.1
    initial_std_spin: float = 1.0
    maneuver_window: int = 0
    maneuver_probability: float = 0.99999
    maneuver_velocity_std: float = 0.3
    maneuver_refusion_frames: int = 0
    maneuver_onset_frames: int | None = None

    def __post_init__(self) -> None:
        for name in ("process_noise_ball", "process_noise_robot", "process_noise_spin",
                     "measurement_noise_ball", "measurement_noise_robot", "initial_std_robot",
                     "initial_std_ball_position", "initial_std_ball_velocity",
                     "initial_std_spin", "maneuver_velocity_std"):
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
        window = self.maneuver_window
        if not (isinstance(window, int) and not isinstance(window, bool)
                and (window == 0 or 2 <= window <= MAX_MANEUVER_WINDOW)):
            raise ValueError(f"maneuver_window must be 0 (off) or a whole number of frames in "
                             f"2..{MAX_MANEUVER_WINDOW}, got {window!r}")
        if not (_is_number(self.maneuver_probability) and 0.0 < self.maneuver_probability < 1.0):
            raise ValueError(f"maneuver_probability must be a probability in (0, 1), got "
                             f"{self.maneuver_probability!r}")
        if window > 0 and (self.kind == "steady_state"
                           or self.delay_compensation == "augmented"):
            # the steady-state filter keeps its covariance constant (nothing to inflate) and
            # the augmented state has no replay: maneuver detection is off for them
            for name, off in (("maneuver_window", 0), ("maneuver_refusion_frames", 0),
                              ("maneuver_onset_frames", None)):
                object.__setattr__(self, name, off)
            window = 0
        refusion = self.maneuver_refusion_frames
        if not (isinstance(refusion, int) and not isinstance(refusion, bool)
                and (refusion == 0 or (window > 0 and window <= refusion
                                       <= MAX_REFUSION_FRAMES))):
            raise ValueError(f"maneuver_refusion_frames must be 0 (off) or, with "
                             f"maneuver_window > 0, a whole number of frames in "
                             f"maneuver_window ({window})..{MAX_REFUSION_FRAMES}, got "
                             f"{refusion!r}")
        onset = self.maneuver_onset_frames
        if onset is not None and not (isinstance(onset, int) and not isinstance(onset, bool)
                                      and 0 <= onset <= MAX_REFUSION_FRAMES and refusion > 0):
            raise ValueError(f"maneuver_onset_frames must be None or, with "
                             f"maneuver_refusion_frames > 0, a whole number of frames in "
                             f"0..{MAX_REFUSION_FRAMES}, got {onset!r}")
