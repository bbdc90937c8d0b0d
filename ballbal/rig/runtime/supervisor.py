"""The safety supervisor of the rig loop: a pure, clock-injected state machine (no I/O).

The loop calls :meth:`Supervisor.step` once per camera frame with the time ``t`` (s, the loop's
monotonic clock) and an :class:`Observation`; it sends the returned :class:`Decision`'s
``command`` and journals its ``transitions``. Feed the *sent* command, not the proposed one, to
the estimator.

States, the command sent in each (``home`` is the level home pose, shape (5,)) and the way out:

- WAIT: ``home``. -> BALANCE once the ball is seen within ``catch_radius`` of the centre for
  ``catch_time`` (thesis 5.1).
- BALANCE: the controller's, blended in from ``home`` by a quintic ramp over the first
  ``engage_time``. -> FAULT on a fault; -> LEVEL on :meth:`stop`.
- FAULT: the last command sent, held. -> LEVEL after ``hold_time``.
- LEVEL: a quintic path from the held command to ``home``, as short as the levelling speed and
  acceleration of every axis allow. -> WAIT when home (STOPPED if ``latch_faults`` or stopping).
- STOPPED: ``home``. -> WAIT on :meth:`reset`.

The supervisor starts in WAIT or, given the plate's ``start_pose``, in LEVEL from there.

Faults (checked in BALANCE only; WAIT already commands home): vision lost for more than
``max_lost_frames`` consecutive frames, the ball outside the square plate (``|x_B|`` or ``|y_B|``
above ``plate_half_size``), FRI quality below OK (2), a non-finite estimate, ball position or
controller command, or more than ``max_limit_violations`` limit violations within the last
``violation_window`` s.

No transition makes the command jump: entering BALANCE starts the blend at ``home`` (which WAIT
sent), FAULT holds what was sent, LEVEL starts where FAULT held and reaches ``home`` with zero
rate, and WAIT/STOPPED send ``home``. Within BALANCE, after the blend, the controller's command
passes through unchanged (its own rate is bounded by ``robot/limits.py``).

After levelling from a fault the supervisor returns to WAIT by default: the catch condition (the
ball held near the centre for 0.5 s, a deliberate act) re-arms it, as at start-up. Set
``latch_faults`` to end in STOPPED instead, which needs :meth:`reset`. A :meth:`stop` request
(Ctrl-C) always ends in STOPPED, via LEVEL when the plate is not home. Requests are flags, taken
at the next :meth:`step`, so a signal handler can set them.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from ballbal.model.state import N_AXES
from ballbal.rig.runtime.quintic import quintic, quintic_duration

#: FRI quality from which commanding is allowed (0 UNACCEPTABLE, 1 BAD, 2 OK, 3 PERFECT).
FRI_QUALITY_OK = 2

_IS_TRANSLATION = np.array([True, True, True, False, False])  # x_P, y_P, z_P (m) vs tilts (rad)
# Timers compare with this slack, s, so that e.g. 25 frames of 0.02 s count as 0.5 s.
_TIME_EPS = 1e-9


class State(enum.Enum):
    """Supervisor states; the value is the name written to the journal."""

    WAIT = "WAIT"
    BALANCE = "BALANCE"
    FAULT = "FAULT"
    LEVEL = "LEVEL"
    STOPPED = "STOPPED"


@dataclass(frozen=True)
class SupervisorSettings:
    """Thresholds and rates of the supervisor (SI units).

    Parameters
    ----------
    catch_radius : distance of the ball from the plate centre, m, within which it counts as caught.
    catch_time : how long the ball must stay caught before BALANCE, s (thesis 5.1: 0.5 s; on
        a rounded plate, where the ball rolls off by itself, much less: the shipped
        ``rounded-plate`` experiment sets 0.1 s).
    max_lost_frames : consecutive frames without the ball that are tolerated; one more is a fault.
    plate_half_size : half the edge of the square plate, m; a ball beyond it is off the plate.
    hold_time : how long FAULT holds the last command before levelling, s.
    level_speed_rot, level_speed_lin : peak levelling rate of the tilt axes (rad/s) and of the
        position axes (m/s).
    level_accel_rot, level_accel_lin : peak levelling acceleration, rad/s^2 and m/s^2.
    max_limit_violations : limit violations tolerated within ``violation_window``; one more is a
        fault.
    violation_window : length of the sliding window that counts limit violations, s.
    engage_time : duration of the quintic blend from ``home`` to the controller's command on
        entering BALANCE, s (0: no blend, so the command may jump to the controller's).
    latch_faults : after levelling from a fault, stay in STOPPED (until :meth:`Supervisor.reset`)
        instead of returning to WAIT.
    """

    catch_radius: float = 0.03
    catch_time: float = 0.5
    max_lost_frames: int = 5
    plate_half_size: float = 0.25
    hold_time: float = 0.5
    level_speed_rot: float = 0.1
    level_speed_lin: float = 0.05
    level_accel_rot: float = 0.5
    level_accel_lin: float = 0.25
    max_limit_violations: int = 10
    violation_window: float = 1.0
    engage_time: float = 0.2
    latch_faults: bool = False

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if field.type == "bool":
                if not isinstance(value, bool):
                    raise ValueError(f"{field.name} must be true or false, got {value!r}")
                continue
            integer = field.type == "int"
            if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
                kind = "an integer" if integer else "a number"
                raise ValueError(f"{field.name} must be {kind}, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{field.name} must be finite and >= 0, got {value!r}")
        for name in ("catch_radius", "plate_half_size", "level_speed_rot", "level_speed_lin",
                     "level_accel_rot", "level_accel_lin", "violation_window"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.catch_radius >= self.plate_half_size:
            raise ValueError(f"catch_radius ({self.catch_radius} m) must be smaller than "
                             f"plate_half_size ({self.plate_half_size} m)")

    @property
    def level_speed(self) -> np.ndarray:
        """(5,) peak levelling rate per pose axis (m/s for x, y, z; rad/s for the tilts)."""
        return np.where(_IS_TRANSLATION, self.level_speed_lin, self.level_speed_rot)

    @property
    def level_accel(self) -> np.ndarray:
        """(5,) peak levelling acceleration per pose axis (m/s^2, rad/s^2)."""
        return np.where(_IS_TRANSLATION, self.level_accel_lin, self.level_accel_rot)


@dataclass(frozen=True)
class Observation:
    """What the loop knows at one step.

    Parameters
    ----------
    ball_seen : the ball was found in this step's frames.
    ball_position_P : (2,) ball position [x_B, y_B] in P, m, as the controller uses it (the
        estimate, or the latest measurement).
    fri_quality : FRI quality 0..3 (UNACCEPTABLE, BAD, OK, PERFECT).
    estimate_finite : every value of the state estimate is finite.
    controller_command : (5,) plate pose proposed by the balancing controller.
    limit_violations : how many limit violations the limit check reported this step.
    """

    ball_seen: bool
    ball_position_P: np.ndarray
    fri_quality: int
    estimate_finite: bool
    controller_command: np.ndarray
    limit_violations: int = 0

    def __post_init__(self) -> None:
        position = np.asarray(self.ball_position_P, dtype=float)
        command = np.asarray(self.controller_command, dtype=float)
        if position.shape != (2,):
            raise ValueError(f"ball_position_P must have shape (2,), got {position.shape}")
        if command.shape != (N_AXES,):
            raise ValueError(f"controller_command must have shape (5,), got {command.shape}")
        object.__setattr__(self, "ball_position_P", position)
        object.__setattr__(self, "controller_command", command)


@dataclass(frozen=True)
class Transition:
    """One state change: when, from, to and why (``from_state == to_state`` records a request
    taken without a change of state, e.g. a stop while levelling)."""

    t: float
    from_state: State
    to_state: State
    cause: str

    def as_event(self) -> dict:
        """JSON-ready form for the run journal's event file."""
        return {"t": self.t, "kind": "transition", "from": self.from_state.value,
                "to": self.to_state.value, "cause": self.cause}


@dataclass(frozen=True)
class Decision:
    """The supervisor's answer for one step.

    Parameters
    ----------
    state : the state after this step.
    command : (5,) plate pose to send.
    transitions : the transitions taken in this step, in order (often empty).
    """

    state: State
    command: np.ndarray
    transitions: tuple[Transition, ...]


def _pose(value: np.ndarray, name: str) -> np.ndarray:
    pose = np.array(value, dtype=float)
    if pose.shape != (N_AXES,) or not np.isfinite(pose).all():
        raise ValueError(f"{name} must be 5 finite values, got {value!r}")
    return pose


class Supervisor:
    """The safety state machine; see the module docstring for states and rules.

    Parameters
    ----------
    settings : thresholds and rates.
    home_pose : (5,) the level home pose of the plate, also the command in WAIT and STOPPED.
    start_pose : (5,) the plate's pose when commanding begins, if it may be away from home:
        the supervisor then starts in LEVEL, from there, so the first command does not jump.
    """

    def __init__(self, settings: SupervisorSettings, home_pose: np.ndarray,
                 start_pose: np.ndarray | None = None) -> None:
        home = _pose(home_pose, "home_pose")
        home.setflags(write=False)
        self.settings = settings
        self.home_pose = home
        self._state = State.WAIT
        self._command = home.copy()
        self._level_from_start = start_pose is not None
        if self._level_from_start:
            self._state = State.LEVEL
            self._command = _pose(start_pose, "start_pose")
        self._t_last: float | None = None
        self._lost_frames = 0
        self._caught_since: float | None = None
        self._entered_at = 0.0
        self._path_start = home.copy()
        self._path_duration = 0.0
        self._violations: deque[tuple[float, int]] = deque()
        self._stop_requested = False
        self._reset_requested = False
        self._stopping = False

    @property
    def state(self) -> State:
        """The current state."""
        return self._state

    def stop(self) -> None:
        """Request a stop (Ctrl-C): level the plate and end in STOPPED; taken at the next step."""
        self._stop_requested = True

    def reset(self) -> None:
        """Request STOPPED -> WAIT; taken at the next step, ignored in other states."""
        self._reset_requested = True

    def step(self, t: float, observation: Observation) -> Decision:
        """Advance to time ``t`` (s, non-decreasing) with one observation; return the decision."""
        if not math.isfinite(t) or (self._t_last is not None and t < self._t_last):
            raise ValueError(f"step time must be finite and non-decreasing, got {t} "
                             f"after {self._t_last}")
        if self._level_from_start:  # the path from the start pose begins with the first step
            self._level_from_start = False
            self._enter(State.LEVEL, t)
        self._t_last = t
        self._lost_frames = 0 if observation.ball_seen else self._lost_frames + 1
        transitions: list[Transition] = []
        self._take_requests(t, transitions)
        for _ in range(len(State) + 1):  # zero-length holds and paths pass in one step
            cause, target = self._next(t, observation)
            if target is None:
                break
            transitions.append(Transition(t, self._state, target, cause))
            self._enter(target, t)
        self._command = self._command_in_state(t, observation)
        return Decision(self._state, self._command.copy(), tuple(transitions))

    # -- transitions ----------------------------------------------------------------------------

    def _take_requests(self, t: float, transitions: list[Transition]) -> None:
        if self._stop_requested:
            self._stop_requested = False
            if self._state is not State.STOPPED and not self._stopping:
                self._stopping = True
                target = State.STOPPED if self._state is State.WAIT else State.LEVEL
                transitions.append(Transition(t, self._state, target, "stop requested"))
                if target is not self._state:
                    self._enter(target, t)
        if self._reset_requested:
            self._reset_requested = False
            if self._state is State.STOPPED:
                transitions.append(Transition(t, State.STOPPED, State.WAIT, "reset requested"))
                self._stopping = False
                self._enter(State.WAIT, t)

    def _next(self, t: float, obs: Observation) -> tuple[str, State | None]:
        s = self.settings
        if self._state is State.WAIT:
            if self._caught(t, obs):
                return (f"ball within {s.catch_radius:g} m of the centre for "
                        f"{s.catch_time:g} s"), State.BALANCE
        elif self._state is State.BALANCE:
            fault = self._fault(t, obs)
            if fault:
                return fault, State.FAULT
        elif self._state is State.FAULT:
            if t - self._entered_at >= s.hold_time - _TIME_EPS:
                return f"held {s.hold_time:g} s", State.LEVEL
        elif self._state is State.LEVEL:
            if t - self._entered_at >= self._path_duration - _TIME_EPS:
                if self._stopping:
                    return "plate home after stop", State.STOPPED
                if s.latch_faults:
                    return "plate home; faults latch", State.STOPPED
                return "plate home", State.WAIT
        return "", None

    def _enter(self, state: State, t: float) -> None:
        self._state = state
        self._entered_at = t
        if state is State.WAIT:
            self._caught_since = None
        elif state is State.BALANCE:
            self._violations.clear()
        elif state is State.LEVEL:
            self._path_start = self._command.copy()
            self._path_duration = quintic_duration(self._path_start, self.home_pose,
                                                   self.settings.level_speed,
                                                   self.settings.level_accel)

    def _caught(self, t: float, obs: Observation) -> bool:
        """The catch rule: seen within the radius since ``catch_time``; a miss of up to
        ``max_lost_frames`` frames keeps the timer, a bad or far sighting restarts it."""
        s = self.settings
        healthy = obs.fri_quality >= FRI_QUALITY_OK and obs.estimate_finite
        if not obs.ball_seen:
            if self._lost_frames > s.max_lost_frames:
                self._caught_since = None
            return False
        position = obs.ball_position_P
        near = bool(np.isfinite(position).all()) and math.hypot(*position) <= s.catch_radius
        if not (near and healthy):
            self._caught_since = None
            return False
        if self._caught_since is None:
            self._caught_since = t
        return t - self._caught_since >= s.catch_time - _TIME_EPS

    def _fault(self, t: float, obs: Observation) -> str:
        """The cause of a fault in this step, or ``""``."""
        s = self.settings
        if self._lost_frames > s.max_lost_frames:
            return f"vision lost: {self._lost_frames} frames > {s.max_lost_frames}"
        if not obs.estimate_finite:
            return "non-finite estimate"
        position = obs.ball_position_P
        if not np.isfinite(position).all():
            return "non-finite ball position"
        if not np.isfinite(obs.controller_command).all():
            return "non-finite controller command"
        if np.abs(position).max() > s.plate_half_size:
            return (f"ball off the plate at ({position[0]:.3f}, {position[1]:.3f}) m, "
                    f"half-size {s.plate_half_size:g} m")
        if obs.fri_quality < FRI_QUALITY_OK:
            return f"FRI quality {obs.fri_quality} below OK ({FRI_QUALITY_OK})"
        if obs.limit_violations:
            self._violations.append((t, int(obs.limit_violations)))
        while self._violations and self._violations[0][0] <= t - s.violation_window:
            self._violations.popleft()
        count = sum(n for _, n in self._violations)
        if count > s.max_limit_violations:
            return (f"{count} limit violations in {s.violation_window:g} s "
                    f"> {s.max_limit_violations}")
        return ""

    # -- commands -------------------------------------------------------------------------------

    def _command_in_state(self, t: float, obs: Observation) -> np.ndarray:
        state = self._state
        if state is State.BALANCE:
            elapsed = t - self._entered_at
            if elapsed >= self.settings.engage_time:
                return obs.controller_command.copy()
            weight = quintic(elapsed / self.settings.engage_time)
            return self.home_pose + weight * (obs.controller_command - self.home_pose)
        if state is State.FAULT:
            return self._command
        if state is State.LEVEL:
            if self._path_duration <= 0.0:
                return self.home_pose.copy()
            weight = quintic((t - self._entered_at) / self._path_duration)
            return self._path_start + weight * (self.home_pose - self._path_start)
        return self.home_pose.copy()
