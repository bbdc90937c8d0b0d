"""A simulated run's scenario: where the plant starts, the grid it is integrated on, the
disturbance events at the control instants, and where the estimator starts.

The plant starts at the experiment's ``initial:`` state (:func:`initial_state`). Between two
control instants it is integrated in ``samples_per_frame`` output samples (at least
``simulation.sample_rate_hz``), each in ``substeps_per_sample`` RK4 steps of at most
``simulation.dt`` (:func:`sample_grid`; ``dopri5`` chooses its own steps inside a sample).

Events (``disturbances.pushes``, ``disturbances.placements``) act at the first control instant
at or after their time (frame ``ceil(t / T)``), on the plant's state before that frame's
measurement is taken:

- a push adds its ``dv`` to the ball's velocity [dx_B, dy_B] in P (the spin about the normal
  is unchanged: the finger's impulse goes through the centre);
- a placement sets the ball's position and velocity relative to the plate, and (``physical``)
  its spin to the plate's own about the normal: the ball is put down without spinning.

The estimator's start (``simulation.estimator_start``):

- ``measurement`` (the default, as on the rig): the plate pose as the robot reports it
  (the frame-0 robot error added) at rest, and the ball where the first camera measurement
  that reaches the estimator saw it -- its position one vision delay before the start (back
  along its initial velocity) plus a camera error of its own -- at rest, with the initial
  covariance of ``estimator``; the estimator learns the velocity from the frames that follow.
- ``truth``: the true initial state, for studies of the controller alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ballbal.disturbances import Disturbances, Placement, Push
from ballbal.model import ball as ball_model
from ballbal.model.state import BALL_POS, BALL_VEL, POSE, SPIN, state_names


def initial_state(experiment: Any) -> np.ndarray:
    """(n,) the experiment's initial state (``initial:`` by state name, zero elsewhere)."""
    names = state_names(experiment.model_params.has_spin)
    x0 = np.zeros(len(names))
    for name, value in experiment.initial.items():
        x0[names.index(name)] = value
    return x0


def sample_grid(simulation: Any, period: float) -> tuple[int, int]:
    """(samples_per_frame, substeps_per_sample) of a control period ``period`` (s) for the
    ``simulation`` settings (see the module docstring)."""
    spf = max(1, math.ceil(simulation.sample_rate_hz * period - 1e-9))
    return spf, max(1, math.ceil(period / spf / simulation.dt - 1e-9))


@dataclass(frozen=True)
class ScheduledEvent:
    """An event at control instant ``frame`` (t = frame T); ``event`` is what the file says."""

    frame: int
    event: Push | Placement

    @property
    def kind(self) -> str:
        """``push`` or ``placement``."""
        return "push" if isinstance(self.event, Push) else "placement"


def schedule(disturbances: Disturbances, period: float, n_frames: int) -> tuple[ScheduledEvent, ...]:
    """The events that fall inside a run of ``n_frames`` periods of ``period`` s, in order."""
    out = []
    for event in disturbances.events:
        frame = max(0, math.ceil(event.time / period - 1e-9))
        if frame < n_frames:
            out.append(ScheduledEvent(frame, event))
    return tuple(out)


def apply_event(x: np.ndarray, event: Push | Placement) -> None:
    """Apply one event to the plant state x (n,) in place (see the module docstring)."""
    if isinstance(event, Push):
        x[BALL_VEL] += event.dv
        return
    x[BALL_POS] = event.position
    x[BALL_VEL] = event.velocity
    if x.shape[0] > SPIN:
        x[SPIN] = ball_model.plate_angular_velocity(x[3], x[4], x[8], x[9])[2]


def estimator_start(x0: np.ndarray, robot_error: np.ndarray, camera_error: np.ndarray,
                    ball_delay: int, period: float) -> np.ndarray:
    """(n,) the ``measurement`` start of the estimator for the true initial state x0 (n,).

    Parameters
    ----------
    robot_error : (5,) error of the robot's first reported pose (m, rad).
    camera_error : (2,) error of the first ball measurement (m).
    ball_delay : frames from taking a ball image to its arrival. period : T (s).
    """
    xhat = np.zeros_like(x0)
    xhat[POSE] = x0[POSE] + robot_error
    seen_at = -ball_delay * period
    xhat[BALL_POS] = x0[BALL_POS] + seen_at * x0[BALL_VEL] + camera_error
    return xhat
