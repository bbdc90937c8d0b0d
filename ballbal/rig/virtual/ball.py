"""The virtual rig's ball: the ``physical`` model integrated under the plate the KRC moves.

:class:`VirtualBall` holds the ball state in the plate frame P, ``[x_B, y_B, dx_B, dy_B,
sigma]`` (m, m/s, rad/s: the spin about the plate normal), and advances it by RK4 over each
KRC tick while the plate's pose, rate and acceleration (15,) go linearly from the tick's start
to its end. Off the plate (|x_B| or |y_B| > half size) or non-finite, the ball is gone.
"""

from __future__ import annotations

from ballbal._numba import numba
import numpy as np

from ballbal.model import ball as ball_model
from ballbal.model.params import ModelParams

__all__ = ["VirtualBall"]


@numba.njit(cache=True, nogil=True)
def _roll(code, b, pl0, pl1, prm, n, dt):
    """RK4 of the ball state b (5,) over n steps of dt, the plate (15,) linear from pl0 to pl1."""
    k = np.empty((4, 5))
    x = np.empty(5)
    pl = np.empty(15)
    acc = np.empty(3)
    for s in range(n):
        for stage in range(4):
            c = 0.0 if stage == 0 else (0.5 if stage < 3 else 1.0)
            frac = (s + c) / n
            for i in range(15):
                pl[i] = pl0[i] + frac * (pl1[i] - pl0[i])
            for i in range(5):
                x[i] = b[i] + (c * dt * k[stage - 1, i] if stage > 0 else 0.0)
            ball_model.accelerations(code, x, pl, prm, acc)
            k[stage, 0], k[stage, 1] = x[2], x[3]
            k[stage, 2], k[stage, 3], k[stage, 4] = acc[0], acc[1], acc[2]
        for i in range(5):
            b[i] += dt / 6.0 * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])


class VirtualBall:
    """The ball on the KRC's plate (``physical`` model); None-able: placed, removed, fallen.

    Parameters
    ----------
    params : model parameters (the variant is forced to ``physical``; the plant-only
        ``disturbance`` terms are kept, so the ball feels them).
    substeps : integration steps per KRC tick.
    """

    def __init__(self, params: ModelParams, substeps: int) -> None:
        self.params = ModelParams(ball=params.ball, plate=params.plate, variant="physical",
                                  robot_poles=params.robot_poles, gravity=params.gravity,
                                  disturbance=params.disturbance)
        self._code, self._prm = ball_model.ensure_variant(self.params), self.params.vector
        self.substeps = substeps
        self.state: np.ndarray | None = None  # (5,) [x_B, y_B, dx_B, dy_B, sigma]
        self.gone_reason = "not placed"
        still = np.zeros(15)  # load the compiled integrator now, not in the first KRC cycle
        _roll(self._code, np.zeros(5), still, still, self._prm, 1, 1e-3)

    def place(self, x: float, y: float, plate: np.ndarray,
              velocity: tuple[float, float] = (0.0, 0.0)) -> None:
        """Put the ball at (x, y) in P rolling at ``velocity`` (m/s) relative to the plate
        (plate (15,)), without spin relative to it about the normal."""
        w = ball_model.plate_angular_velocity(plate[3], plate[4], plate[8], plate[9])
        self.state = np.array([x, y, velocity[0], velocity[1], w[2]])

    def remove(self, reason: str) -> None:
        """The ball is gone (taken off, fell off)."""
        if self.state is not None:
            self.state, self.gone_reason = None, reason

    def push(self, dv: tuple[float, float]) -> None:
        """Change the ball's velocity in P by dv (2,) m/s."""
        if self.state is not None:
            self.state[2:4] += dv

    def step(self, plate0: np.ndarray, plate1: np.ndarray, dt: float) -> None:
        """Advance by dt while the plate state (15,) goes from plate0 to plate1."""
        if self.state is None:
            return
        _roll(self._code, self.state, plate0, plate1, self._prm, self.substeps,
              dt / self.substeps)
        half = self.params.plate.half_size
        if not (abs(self.state[0]) <= half and abs(self.state[1]) <= half):
            self.remove("fell off")
        elif not np.all(np.isfinite(self.state)):
            self.remove("non-finite state")

    def world_position(self, pose: np.ndarray) -> np.ndarray | None:
        """(3,) ball centre in W for the plate pose q (5,), or None."""
        if self.state is None:
            return None
        return ball_model.ball_world_position(self.state, pose, self.params)
