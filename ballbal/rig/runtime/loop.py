"""The rig loop: camera frames -> ball -> plate frame -> EKF -> LQR -> supervisor -> limits -> FRI.

Threads. The FRI session (``robot/fri_client.py``) answers every KRC packet in a thread of its
own; this loop runs in the caller's thread, one :meth:`RigLoop.step` per stereo frame (50 Hz),
and only hands the session a new target pose. Between them sits :class:`FriTap`, a transport
wrapper in the FRI thread that stamps every answer (receive and send time) and keeps its
``cartPos`` in a preallocated ring; the loop drains the ring into ``fri.csv`` once per frame, so
every command the KRC received is journaled and both latencies of ``run`` are measured, not
assumed: FRI answer turnaround (receive -> send) and frame arrival -> first FRI answer carrying
the new target.

Time. One monotonic clock (``time.monotonic`` unless injected) stamps everything: frame capture
and publication (the camera link uses the same clock), frame arrival, FRI feedback, commands.

One step, for a frame captured at ``t_c`` that arrives at ``t``:

1. ball finding in both images (:func:`~ballbal.vision.detect.find_ball`), in a region of
   interest around the predicted ball (the last sighting plus its last frame-to-frame motion;
   the whole image when lost), then :func:`~ballbal.vision.triangulate.triangulate`;
2. into the plate frame with the plate pose measured by the robot at ``t_c`` (interpolated in
   the history of FRI feedback) -- the ball is seen where the plate was, not where it is;
3. the EKF (:class:`~ballbal.estimation.filter.BallPlateEstimator`, delay compensation by
   replay): the ball measurement counts as ``delay.ball_frames`` old, the robot pose is taken
   from ``delay.robot_frames`` frames before ``t``; over frames that never reached the loop
   (a gap in the cameras' frame index) it predicts, so that its clock stays the cameras';
4. the LQR of the design file (or, with ``controller.kind: mpc``, the constrained MPC with
   its weights and the experiment's bounds, :mod:`ballbal.control.mpc`) plus the
   experiment's trajectory, whose time starts when the supervisor enters BALANCE; with
   ``controller.disturbance_observer`` the observer of :mod:`ballbal.control.disturbance_observer`
   (the simulation's, the same compiled helpers) learns the ball's unmodelled acceleration from
   the fused ball measurements' innovations while the supervisor balances, writes it as a force
   into the estimator model's parameters (the filter model is built once: an estimator restart
   keeps it, and the observer's a_hat, a property of the plate, stays), corrects the estimate's
   ball (its second stage) and adds its compensation tilt to the reference;
5. the supervisor (:mod:`ballbal.rig.runtime.supervisor`), which may replace the command (it hears
   of an FRI quality below OK once it has lasted ``rig.fri_quality_persistence``); the step is
   checked against the Cartesian limits at the frame rate (violations go to the supervisor);
   the FRI session then shapes every 2 ms step with the same limits;
6. one journal row.

Coordinates. The robot commands poses in its base frame W; the model's plate pose is relative to
the home pose (translation only; the home is level), so ``u_model = u_robot - home``.

The estimator's command. In command mode the robot does not get the loop's target but what the
FRI session makes of it, cycle by cycle, within the limits; the estimator predicts with that:
the session's shaping over the frame (:class:`~ballbal.sim.command_limits.FrameLimiter`, the
mean of its cycles, as ``simulate``'s plant gets it), from the session's command when command
mode began (its ramp counted from the loop's first step in command mode), advanced once per
frame, skipped frames included. The supervisor's own moves (hold, levelling) are targets like
the controller's and pass the session's limits too. Outside command mode the estimator takes the
target itself.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ballbal.control import disturbance_observer as dob
from ballbal.control.design import Design, command
from ballbal.control.mpc import SolveDeadline, mpc_command, mpc_for_design
from ballbal.estimation.filter import BallPlateEstimator, initial_covariance, plant_model
from ballbal.model.state import BALL_POS, POSE, POSE_NAMES, state_names
from ballbal.rig.runtime.pose_history import PoseHistory
from ballbal.rig.runtime.settings import RigSettings
from ballbal.rig.runtime.supervisor import FRI_QUALITY_OK, Observation, State, Supervisor
from ballbal.robot import limits as lim
from ballbal.robot.krl_handshake import KrcFault
from ballbal.sim.command_limits import FrameLimiter
from ballbal.vision.triangulate import Quality, to_plate

if TYPE_CHECKING:
    from ballbal.rig.runtime.vision_stage import Vision

_MAX_CATCH_UP = 25  # frames the estimator predicts over at most (0.5 s)
#: Share of the frame period an MPC solve may take (5 ms at 50 Hz) on the loop's clock; a solve
#: cut short gives the LQR move clipped to the tilt bound, counted in ``mpc_fallbacks``.
MPC_DEADLINE = 0.25
#: OSQP's tolerance on the rig: commands within ~1e-4 (rad, m) of the exact optimum, far below
#: the camera's noise, in half the time of ``simulate``'s 1e-6.
MPC_TOLERANCE = 1e-4


class StereoFrameLike(Protocol):
    """What the loop reads from a frame (``rig/virtual/camera_link.StereoFrame``):
    ``left``/``right`` are frames with an ``image`` ((h, w) raw Bayer) or None (that camera
    dropped the frame)."""

    left: Any
    right: Any
    capture_time: float
    publish_time: float


class FrameReader(Protocol):
    """A source of stereo frames (``rig/virtual/camera_link.CameraLinkReader``)."""

    def read(self, timeout: float | None) -> StereoFrameLike | None: ...

    def latest(self) -> StereoFrameLike | None: ...


def warm_up(experiment: Any, period: float) -> None:
    """A few steps of a throwaway estimator, so that loading (or compiling) the estimator's
    kernels happens now and not in the first step of the real-time loop (a compile holds the
    interpreter lock for seconds, which would starve the FRI thread); the disturbance
    observer's helpers too. Raises ``ConfigError`` for an observer the estimator cannot feed."""
    dob.require_supported(experiment)
    if experiment.controller.disturbance_observer:
        dob.warm_up()
    settings = experiment.estimator
    spin = experiment.model_params.has_spin
    x0 = np.zeros(len(state_names(spin)))
    spare = BallPlateEstimator(plant_model(experiment.model_params, settings, period), settings,
                               x0, initial_covariance(settings, spin))
    for _ in range(experiment.delay.ball_frames + 2):
        spare.step(np.zeros(5), np.zeros(5), np.zeros(2))
    spare.step(np.zeros(5), np.zeros(5), None)  # and the steps without a ball or a pose
    spare.step(np.zeros(5), None, None)


def journal_columns(spin: bool) -> tuple[str, ...]:
    """Columns of the step journal (``journal.csv``)."""
    names = state_names(spin)
    return (("t", "t_capture", "t_publish", "frame_ok", "seen_left", "seen_right",
             "u_left_px", "v_left_px", "u_right_px", "v_right_px", "r_left_px", "r_right_px",
             "p_world_x", "p_world_y", "p_world_z", "quality", "mahalanobis2",
             "meas_x_B", "meas_y_B", "meas_z_B", "ball_status")
            + tuple("hat_" + n for n in names) + ("ref_x_B", "ref_y_B")
            + tuple("ref_" + n for n in POSE_NAMES) + tuple("ctrl_" + n for n in POSE_NAMES)
            + tuple("cmd_" + n for n in POSE_NAMES) + tuple("msr_" + n for n in POSE_NAMES)
            + ("state", "fri_quality", "commanding", "limit_violations", "t_ref",
               "true_x_B", "true_y_B", "t_vision", "t_command", "cpu_step",
               "dob_a_x", "dob_a_y"))


class RigLoop:
    """One :meth:`step` per stereo frame; see the module docstring.

    Parameters
    ----------
    experiment : the validated experiment (model, estimator, delays, trajectory, metrics).
    design : the controller (its ``sample_time`` is the frame period).
    vision : cameras, colour model and ball radius.
    fri : the FRI session (``set_target_pose``, ``feedback``).
    settings : the rig settings (supervisor, limits, home pose).
    journal : where each step's row goes (columns :func:`journal_columns`), or None.
    events : the event log (transitions, notes), or None.
    clock : the monotonic clock, s; also the MPC's solve deadline's (a simulated rig's clock
        stands still while a step computes: its solves are never late).
    shadow : never command: the KRC stays in monitor mode and the session is never handed a
        target; everything else runs and is journaled, the commands it would have sent
        included. The FRI quality is judged as the KRC reports it, and the estimator's input
        is the pose the KRC itself commands (the session mirrors it), not the loop's.
    """

    def __init__(self, experiment: Any, design: Design, vision: Vision, fri: Any,
                 settings: RigSettings, journal: Any = None, events: Any = None,
                 clock: Callable[[], float] = time.monotonic, shadow: bool = False) -> None:
        self.experiment, self.design, self.vision, self.fri = experiment, design, vision, fri
        self.shadow = shadow
        self.settings, self.journal, self.events, self._clock = settings, journal, events, clock
        self.period = design.sample_time
        self.spin = experiment.model_params.has_spin
        dob.require_supported(experiment)
        self._model = plant_model(experiment.model_params, experiment.estimator, self.period)
        #: the disturbance observer (off unless ``controller.disturbance_observer``); it writes
        #: the estimated force into the filter model's parameters (the EKF transition's own)
        self.observer = dob.DisturbanceObserver(experiment, self.period)
        self._model_prm = self._model.transition.kernel_args[4]
        self._reference = experiment.reference
        self.history = PoseHistory()
        feedback = fri.feedback()
        if feedback is None:
            raise RuntimeError("no FRI feedback yet: start the FRI client and wait for a packet")
        start = np.asarray(feedback.msr_pose, dtype=float)
        home = np.array(settings.home_pose if settings.home_pose is not None else start)
        home[3:] = 0.0
        self.home = home
        moved = np.abs(start - home).max() > 1e-4
        self.supervisor = Supervisor(settings.supervisor, home, start if moved else None)
        self.history.add(feedback.time, start)
        self._u_model = start - home  # the command held so far, model coordinates
        self._start_frame = lim.frame_from_pose(home)  # the limit coordinates' origin
        self._sent = start.copy()
        self._sent_c = self._coordinates(start)  # limit coordinates of the last command
        self._sent_step = np.zeros(6)
        #: the FRI session's shaping of the targets, for the estimator's command
        self._limiter = FrameLimiter(settings.limits, self.period, settings.fri.ramp_time)
        self._limiter.frame(np.zeros(6))  # its kernel loaded now, off the clock (reset later)
        self._limiter_start = self._start_frame  # the session's start frame, once commanding
        self._integral = np.zeros(2)
        self._balance_since: float | None = None
        self._last_seen: list[np.ndarray] = []  # recent sightings in W, for the ROI
        self._lost = 0
        self._restart_estimator(start - home, np.zeros(2))
        warm_up(experiment, self.period)
        self._mpc = None  # the constrained controller, when the experiment asks for it
        if experiment.controller.kind == "mpc":  # a solve past the deadline: the bounded LQR
            deadline = SolveDeadline(MPC_DEADLINE * self.period, clock)
            self._mpc = mpc_for_design(experiment.model_params, design, experiment.controller.mpc,
                                       deadline, MPC_TOLERANCE)
            self._mpc.move(np.zeros(self._mpc.n), np.zeros(5))  # the first solve, off the clock
        if events is not None:
            events.note(clock(), "loop start", home=home, start_pose=start,
                        period=self.period)
        self.steps = 0
        self.counts = {"frames": 0, "missing_frames": 0, "late_frames": 0, "skipped_frames": 0,
                       "seen": 0,
                       "rejected": 0, "limit_violations": 0, "estimator_restarts": 0}
        if self._mpc is not None:
            self.counts["mpc_fallbacks"] = 0  # instants the QP failed: the bounded LQR move
        self._late = (experiment.delay.ball_frames + 1.0) * self.period
        self._frame_index: int | None = None  # camera index of the last frame processed
        self._quality_ok_at = -math.inf  # when the FRI quality was last OK or better
        self._was_commanding = False
        #: Why the KRC left command mode under the loop (None while it commands or never did):
        #: the robot then holds its pose on its own, and ``drive`` ends the run.
        self.command_lost: str | None = None
        self.last: dict[str, Any] = {}

    # -- pieces ---------------------------------------------------------------------------------

    def _restart_estimator(self, pose_model: np.ndarray, ball: np.ndarray) -> None:
        x0 = np.zeros(len(state_names(self.spin)))
        x0[POSE], x0[BALL_POS] = pose_model, ball
        P0 = initial_covariance(self.experiment.estimator, self.spin)
        self.estimator = BallPlateEstimator(self._model, self.experiment.estimator, x0, P0)

    def _predicted_world(self) -> np.ndarray | None:
        if not self._last_seen or self._lost > 2:
            return None
        if len(self._last_seen) == 2 and self._lost == 0:
            return 2 * self._last_seen[1] - self._last_seen[0]
        return self._last_seen[-1]

    def _catch_up(self, frame: StereoFrameLike | None) -> None:
        """Predict over camera frames that never reached the loop (a gap in the frames'
        ``index``: the cameras or the loop fell behind), so that the estimator's clock stays
        the cameras' clock. Steps without a frame (``None``) count as one frame each."""
        index = getattr(frame, "index", None) if frame is not None else None
        if frame is None:
            if self._frame_index is not None:
                self._frame_index += 1
            return
        if index is None:
            return
        gap = 0 if self._frame_index is None else int(index) - self._frame_index - 1
        self._frame_index = int(index) if self._frame_index is None else max(
            self._frame_index, int(index))
        for _ in range(min(max(gap, 0), _MAX_CATCH_UP)):
            self.estimator.step(self._u_model, None, None)
            self._hold(self._sent)  # the session went on towards the last target
            self.counts["skipped_frames"] += 1

    def _begin_commanding(self, feedback: Any) -> None:
        """Command mode began: the session starts from its command then, at rest."""
        start = getattr(self.fri, "start_frame", None)
        self._limiter_start = self._start_frame if start is None else np.asarray(start)
        self._limiter.reset(lim.relative_coordinates(np.asarray(feedback.sent_frame, dtype=float),
                                                     self._limiter_start))

    def _hold(self, target: np.ndarray) -> None:
        """The command held over the coming frame for the target pose (5,), model coordinates
        (module docstring); a shadow run keeps the KRC's own command."""
        if self.shadow:
            return
        if not self._was_commanding:
            self._u_model = target - self.home
            return
        mean, _ = self._limiter.frame(lim.relative_coordinates(lim.frame_from_pose(target),
                                                               self._limiter_start))
        self._u_model = lim.pose_from_frame(lim.frame_from_relative(mean, self._limiter_start)
                                            ) - self.home

    def _coordinates(self, pose: np.ndarray) -> np.ndarray:
        """(6,) limit coordinates of a plate pose (5,), relative to the home pose."""
        return lim.relative_coordinates(lim.frame_from_pose(pose), self._start_frame)

    def _limit_violations(self, target: np.ndarray) -> int:
        """How many position bounds (workspace, tilt, yaw) the controller's ``target`` breaks.

        Rate bounds are not counted: a target further than one frame's worth of speed is
        legitimate (the FRI session shapes every 2 ms step to the velocity and acceleration
        bounds); a controller that keeps asking for poses outside the box is not.
        """
        broken = lim.check_step(self._sent_c, self._sent_step, self._coordinates(target),
                                self.period, self.settings.limits)
        broken &= lim.Violation.WORKSPACE | lim.Violation.TILT | lim.Violation.YAW
        return bin(int(broken)).count("1")

    def _lose_command_mode(self, t: float, feedback: Any) -> None:
        fault = getattr(feedback, "fault", 0) if feedback is not None else 0
        try:
            name = KrcFault(fault).name
        except ValueError:
            name = str(fault)
        reported = f"fault {name}" if fault else "no fault reported"
        self.command_lost = f"the KRC left command mode ({reported}); the robot holds its pose"
        if self.events is not None:
            self.events.note(t, "command mode lost", fault=name,
                             quality=int(feedback.quality) if feedback is not None else None)

    # -- one step -------------------------------------------------------------------------------

    def step(self, frame: StereoFrameLike | None, t: float | None = None) -> State:
        """Process one frame (None: none arrived in time) that arrived at ``t`` (default: now)."""
        t = self._clock() if t is None else t
        cpu = time.thread_time()
        feedback = self.fri.feedback()
        commanding = bool(feedback is not None and feedback.commanding)
        judged = commanding or (self.shadow and feedback is not None)  # its quality counts
        quality = int(feedback.quality) if judged else 0
        if self._was_commanding and not commanding and self.command_lost is None:
            self._lose_command_mode(t, feedback)
        if commanding and not self._was_commanding:
            self._begin_commanding(feedback)
        self._was_commanding = commanding
        if quality >= FRI_QUALITY_OK:
            self._quality_ok_at = t
        dip = judged and t - self._quality_ok_at < self.settings.fri_quality_persistence
        supervised_quality = FRI_QUALITY_OK if quality < FRI_QUALITY_OK and dip else quality
        if feedback is not None:
            self.history.add(feedback.time, np.asarray(feedback.msr_pose, dtype=float))
            if self.shadow:  # the plate does what the KRC commands, not what this loop would
                self._u_model = lim.pose_from_frame(feedback.sent_frame) - self.home
        self.counts["frames" if frame is not None else "missing_frames"] += 1
        left = right = measurement = p_plate = None
        z_ball = None
        if frame is not None:
            if t - frame.capture_time > self._late:  # older than the EKF assumes, by a frame
                self.counts["late_frames"] += 1
            left, right, measurement = self.vision.see(frame, self._predicted_world())
            plate_pose = self.history.at(frame.capture_time)
            if measurement.quality is Quality.OK and plate_pose is not None:
                p_plate, _ = to_plate(measurement, _homogeneous(plate_pose))
                z_ball = p_plate[:2]
        seen = z_ball is not None
        if seen:
            self._last_seen = (self._last_seen + [measurement.p_world])[-2:]
            self.counts["seen"] += 1
        t_vision = self._clock()
        state = self.supervisor.state
        if seen and state is State.WAIT and self._lost > self.settings.supervisor.max_lost_frames:
            self._restart_estimator(self.estimator.x[POSE], z_ball)  # a ball put (back) on
            self.observer.estimator_restarted()
            self.counts["estimator_restarts"] += 1
        self._lost = 0 if seen else self._lost + 1
        self._catch_up(frame)
        robot_delay = self.experiment.delay.robot_frames * self.period
        z_robot = self.history.at(t - robot_delay)
        estimate = self.estimator.step(self._u_model, None if z_robot is None
                                       else z_robot - self.home, z_ball)
        if estimate.ball not in ("fused", "absent", "too_old"):
            self.counts["rejected"] += 1
        if self.observer.on:  # learns while balancing; counts maneuvers, writes the force always
            self.observer.step(estimate.ball == "fused" and state is State.BALANCE,
                               estimate.ball_innovation, self.estimator.counters.maneuvers,
                               self._model_prm)
            if state is not State.BALANCE:
                self.observer.forget_correction()
            # the ball of the observer's 3-state filter: what the controller, the supervisor
            # and the journal's hat_* columns see
            estimate = dataclasses.replace(estimate, x=self.observer.corrected(estimate.x))
        t_ref = 0.0 if self._balance_since is None else t - self._balance_since
        x_ref = self._reference.states(np.array([t_ref]), self.spin)[0]
        r = x_ref[POSE].copy()  # = reference.command(t): the plate pose reference
        if self.observer.on:  # the tilt that holds the ball against a_hat
            x_ref, r = self.observer.compensated(x_ref, r)
        if self._mpc is None:
            u_ctrl = command(self.design, estimate.x, x_ref, r, self._integral) + self.home
        else:
            u_ctrl = mpc_command(self._mpc, estimate.x, x_ref, r) + self.home
            self.counts["mpc_fallbacks"] = self._mpc.failures
        violations = self._limit_violations(u_ctrl) if state is State.BALANCE else 0
        self.counts["limit_violations"] += violations
        finite = bool(np.isfinite(estimate.x).all())
        decision = self.supervisor.step(t, Observation(
            seen, estimate.x[BALL_POS], supervised_quality, finite,
            u_ctrl if np.isfinite(u_ctrl).all() else np.full(5, np.nan), violations))
        if not self.shadow:
            self.fri.set_target_pose(decision.command)
        t_command = self._clock()
        for transition in decision.transitions:
            if self.events is not None:
                self.events.write(transition.as_event())
        if decision.state is State.BALANCE:
            if self._balance_since is None:
                self._balance_since = t
            self._integral += self.period * (estimate.x[BALL_POS] - x_ref[BALL_POS])
        else:
            self._balance_since, self._integral = None, np.zeros(2)
        sent_c = self._coordinates(decision.command)
        self._sent_step, self._sent_c = sent_c - self._sent_c, sent_c
        self._sent = decision.command
        self._hold(decision.command)
        self.steps += 1
        self.last = dict(t=t, state=decision.state, ball=estimate.x[BALL_POS].copy(),
                         seen=seen, quality=quality, latency=t_command - t,
                         frame_latency=(t - frame.capture_time) if frame is not None else math.nan)
        if self.journal is not None:
            self._journal_row(t, frame, left, right, measurement, p_plate, estimate, x_ref, r,
                              u_ctrl, decision, feedback, quality, commanding, violations, t_ref,
                              t_vision, t_command, time.thread_time() - cpu)
        return decision.state

    def _journal_row(self, t, frame, left, right, measurement, p_plate, estimate, x_ref, r,
                     u_ctrl, decision, feedback, quality, commanding, violations, t_ref,
                     t_vision, t_command, cpu) -> None:
        nan3 = [math.nan] * 3
        true_ball = _true_ball(frame)
        msr = feedback.msr_pose.tolist() if feedback is not None else [math.nan] * 5
        row = [t,
               frame.capture_time if frame is not None else math.nan,
               frame.publish_time if frame is not None else math.nan,
               int(frame is not None), int(left is not None), int(right is not None),
               *(left.centre_px.tolist() if left is not None else [math.nan] * 2),
               *(right.centre_px.tolist() if right is not None else [math.nan] * 2),
               left.radius_px if left is not None else math.nan,
               right.radius_px if right is not None else math.nan,
               *(measurement.p_world.tolist() if measurement is not None
                 and measurement.p_world is not None else nan3),
               measurement.quality.value if measurement is not None else "none",
               float(measurement.mahalanobis2) if measurement is not None else math.nan,
               *(p_plate.tolist() if p_plate is not None else nan3),
               estimate.ball, *estimate.x.tolist(), *x_ref[BALL_POS].tolist(),
               *r.tolist(), *u_ctrl.tolist(), *decision.command.tolist(), *msr,
               decision.state.value, int(quality), int(commanding), int(violations),
               float(t_ref), *true_ball, t_vision, t_command, cpu,
               *self.observer.state[dob.S_A:dob.S_A + 2].tolist()]
        self.journal.append(row)


def _homogeneous(pose: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_plate of a plate pose (5,)."""
    out = np.eye(4)
    out[:3] = lim.frame_from_pose(pose)
    return out


def _true_ball(frame: Any) -> list[float]:
    """[x_B, y_B] in P of a frame's ground truth (virtual rig; journaled for the run's metrics,
    never used by the loop), NaN when there is none."""
    ball = getattr(frame, "ball_world", None)
    plate = getattr(frame, "plate_pose", None)
    if ball is None or plate is None:
        return [math.nan, math.nan]
    p_plate = lim.frame_from_pose(np.asarray(plate, dtype=float))
    rel = p_plate[:, :3].T @ (np.asarray(ball, dtype=float) - p_plate[:, 3])
    return rel[:2].tolist()
