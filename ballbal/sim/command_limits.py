"""The FRI session's command shaping over one control frame: the command the robot gets.

On the rig the loop hands the FRI session a target once per frame (period T, 20 ms at 50 Hz);
the session moves its command towards it every FRI cycle (dt, 2 ms) through
:func:`ballbal.robot.limits.limit_step` -- workspace box, tilt bound, velocity and acceleration
per coordinate -- so a target that jumps is followed by a ramp, not a step. :func:`shape_frame`
runs the T / dt cycles of one frame from a carried limiter state with the same per-coordinate
step (:func:`~ballbal.robot.limits.axis_step`, compiled here by numba from its Python source,
not a second copy of its formulas) and returns the frame's command summarised for a zero-order
hold: the mean of its cycle commands (the hold with the same integral over the frame, what a
plant or a filter model that holds one input per frame can take). ``simulate`` puts it between
the controller and the plant, and its estimator predicts with it; the rig loop's estimator
predicts with it too (:class:`FrameLimiter`).

Coordinates are the limits' (``robot.limits``): relative to the start pose, the plate pose when
commanding began. For a level start pose they are the pose coordinates minus the start pose's
position, the tilt angles as they are (``simulate`` uses the first five: its plate has no yaw).
The limiter state is ``(2, m)``: the last cycle's command ``c`` and its step ``u``.
"""

from __future__ import annotations

import numpy as np

from ballbal._numba import numba
from ballbal.robot import limits as lim

#: s, the FRI command cycle of the KRC (``intf.desired_cmd_sample_time``, the virtual KRC's).
FRI_CYCLE_TIME = 0.002

_axis_step = numba.njit(cache=True)(lim.axis_step)


@numba.njit(cache=True)
def shape_frame(state, target, cycles, dt, half_extent, max_velocity, max_acceleration, groups,
                cycles_done, ramp_time, mean):
    """``cycles`` FRI cycles of ``dt`` (s) towards ``target`` (m,) from ``state`` (2, m).

    ``half_extent``, ``max_velocity``, ``max_acceleration`` (m,) the bounds per coordinate,
    ``groups`` (m,) int64 their ``Violation`` bit of a target outside the bound (``arrays``).
    ``cycles_done``: cycles since commanding began and ``ramp_time`` (s) the session's velocity
    ramp (scale ``min(1, cycle dt / ramp_time)``; ``ramp_time <= 0``: none). Writes the new state
    in place and the mean of the cycles' commands into ``mean`` (m,); returns the bits of the
    bounds that were active in any cycle (``Violation``; 0: the command was not shaped).
    Allocation-free.
    """
    shaped = 0
    dt2 = dt * dt
    for i in range(target.shape[0]):
        c, u = state[0, i], state[1, i]
        eps = max_acceleration[i] * dt2
        total = 0.0
        for j in range(cycles):
            scale = 1.0 if ramp_time <= 0.0 else min(1.0, (cycles_done + j + 1) * dt / ramp_time)
            u, bits = _axis_step(c, u, target[i], half_extent[i], max_velocity[i] * dt * scale,
                                 eps, groups[i])
            c = c + u
            shaped |= bits
            total += c
        state[0, i], state[1, i] = c, u
        mean[i] = total / cycles
    return shaped


@numba.njit(cache=True)
def held_command(u, cycles, dt, half_extent, max_velocity, max_acceleration, groups, limiter,
                 origin, target, out):
    """out (5,) <- the command held over a frame for the controller's u (5,) in pose
    coordinates: u itself when ``cycles`` is 0, else the mean of the frame's ``cycles`` FRI
    cycles (:func:`shape_frame` from ``limiter`` (2, 5), in coordinates relative to ``origin``
    (5,)). Returns the ``Violation`` bits that shaped it (0 when none did). target (5,) is
    scratch. What ``simulate``'s loop and ``ballbal.gym`` hold over each frame."""
    if cycles <= 0:
        out[:] = u
        return 0
    for i in range(5):
        target[i] = u[i] - origin[i]
    bits = shape_frame(limiter, target, cycles, dt, half_extent, max_velocity, max_acceleration,
                       groups, 0, 0.0, out)
    for i in range(5):
        out[i] += origin[i]
    return bits


def arrays(limits: lim.CartesianLimits, coordinates: int = 6
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(half_extent, max_velocity, max_acceleration, groups) of the first ``coordinates`` limit
    coordinates, as :func:`shape_frame` takes them."""
    groups = np.array([int(lim.Violation.WORKSPACE)] * 3 + [int(lim.Violation.TILT)] * 2
                      + [int(lim.Violation.YAW)], dtype=np.int64)
    return (np.array(limits.half_extent[:coordinates]),
            np.array(limits.max_velocity[:coordinates]),
            np.array(limits.max_acceleration[:coordinates]), groups[:coordinates].copy())


def cycles_per_frame(period: float, dt: float = FRI_CYCLE_TIME) -> int:
    """FRI cycles in a control period (the nearest whole number, at least 1)."""
    return max(1, int(round(period / dt)))


#: ``Violation`` bits counted in a run's command shaping, by name.
SHAPING_BITS = tuple((flag.name.lower(), int(flag)) for flag in (
    lim.Violation.WORKSPACE, lim.Violation.TILT, lim.Violation.YAW, lim.Violation.VELOCITY,
    lim.Violation.ACCELERATION))


def shaping_counts(counts: np.ndarray) -> dict[str, int]:
    """The named frame counts of a counter array (``1 + len(SHAPING_BITS)``,): ``frames`` in
    which the command was shaped, then the frames in which each bound was active."""
    names = ("frames",) + tuple(name for name, _ in SHAPING_BITS)
    return {name: int(n) for name, n in zip(names, counts)}


class FrameLimiter:
    """The FRI session's command in limit coordinates, advanced one control frame at a time.

    Parameters
    ----------
    limits : the session's bounds.
    period : the control period T, s.
    ramp_time : the session's velocity ramp after entering command mode, s (0: none).
    dt : the FRI cycle, s.
    """

    def __init__(self, limits: lim.CartesianLimits, period: float, ramp_time: float = 0.0,
                 dt: float = FRI_CYCLE_TIME) -> None:
        self._arrays = arrays(limits)
        self._cycles = cycles_per_frame(period, dt)
        self._dt, self._ramp_time = dt, ramp_time
        self.state = np.zeros((2, 6))
        self.cycles_done = 0

    def reset(self, c: np.ndarray) -> None:
        """Commanding begins (again) at the coordinates ``c`` (6,), at rest, the ramp afresh."""
        self.state[0], self.state[1] = c, 0.0
        self.cycles_done = 0

    def frame(self, target: np.ndarray) -> tuple[np.ndarray, lim.Violation]:
        """One frame towards ``target`` (6,): (the mean command (6,), the bounds active)."""
        mean = np.empty(6)
        shaped = shape_frame(self.state, np.asarray(target, dtype=float), self._cycles,
                             self._dt, *self._arrays, self.cycles_done, self._ramp_time, mean)
        self.cycles_done += self._cycles
        return mean, lim.Violation(shaped)

