"""``BallPlate-v0``: one ball-on-plate environment on ballbal's compiled plant.

One step is one control frame of the experiment (T = 1 / ``controller.rate_hz``, 20 ms at
50 Hz): the agent's command is held over the frame, as ``simulate`` holds the LQR's.

Action (``action=``; a float64 ``Box``, SI; values outside are clipped to it):

- ``'pose'`` (default): u = [r_x_P, r_y_P, r_z_P, r_alpha_x, r_alpha_y] (5,), m and rad, the
  plate pose command, bounded by the rig's limits (``rig.limits``: the workspace box about the
  start position, the tilt bound). With ``simulation.command_limits`` (the default) the robot
  gets the command as the FRI session shapes it (velocity and acceleration bounds), as in
  ``simulate``.
- ``'tilt'``: [r_alpha_x, r_alpha_y] (2,), rad; the position commands follow the experiment's
  reference plate pose.

Observation (``observation=``; float64 ``Box``):

- ``'camera'`` (default), (10,): [x_B, y_B, fresh, x_P, y_P, z_P, alpha_x, alpha_y, x_B,ref,
  y_B,ref] -- the last camera reading of the ball in P (m) that has arrived (taken
  ``delay.ball_frames`` frames earlier, with ``noise.ball_std``, outliers and dropouts), fresh =
  1 when one arrived at this frame (0: dropped, the reading is the last one's), the plate pose
  the robot reported ``delay.robot_frames`` frames earlier (with ``noise.robot_std``), and the
  ball's reference now. The first observation is what ``simulate``'s estimator starts from.
- ``'state'``, (n + 2,): the true plant state x (n = 19, 20 with the spin, ordered as
  ``ballbal.model.state``) and the ball's reference [x_B,ref, y_B,ref].

Reward (``reward=``, ``RewardWeights``; defaults ball 100 /m^2, tilt 10 /rad^2, command 1,
alive 1)::

    r = alive [ball on the plate] - ball |p_B - p_B,ref|^2 - tilt (alpha_x^2 + alpha_y^2)
        - command |u - r_ref|^2

on the true state at the end of the step (p_B = [x_B, y_B] in P, m; alpha in rad) and the
step's command u against the reference plate pose r_ref (m, rad).

Termination: the ball's centre leaves the plate (|x_B| or |y_B| > ``plate.half_size`` at an
integration sample, or a non-finite state), the stop of ``simulate``. Truncation: at the
experiment's ``simulation.duration``.

Configuration (``experiment=``): an experiment YAML path (or a shipped experiment's name), an
``Experiment``, or None for ``simulate``'s embedded default -- the ball, the plate, the model,
the robot's poles, the integrator, noise, delays and disturbances (pushes and placements at
their frames, the mismatch and added forces in the plant). ``ball_spread`` (m) draws the initial
ball position uniformly about the experiment's. ``reset(options={"state": x0})`` starts from the
state x0 (n,).

Seeding: ``reset(seed=...)`` seeds Gymnasium's ``np_random``, the only source of randomness
(initial spread, measurement errors); a seed gives the same episode bit for bit.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ballbal.gym.core import Batch, RewardWeights


def observation_space(batch: Batch) -> spaces.Box:
    """The single environment's observation ``Box`` (see the module docstring)."""
    low, high = np.full(batch.obs_dim, -np.inf), np.full(batch.obs_dim, np.inf)
    if batch.observation == "camera":
        low[2], high[2] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float64)


def action_space(batch: Batch) -> spaces.Box:
    """The single environment's action ``Box`` (see the module docstring)."""
    return spaces.Box(batch.action_low, batch.action_high, dtype=np.float64)


class BallPlateEnv(gymnasium.Env):
    """The ball on the plate (the module docstring: spaces, reward, options)."""

    metadata = {"render_modes": []}

    def __init__(self, experiment: Any = None, action: str = "pose", observation: str = "camera",
                 reward: RewardWeights | None = None, ball_spread: float = 0.0,
                 render_mode: str | None = None) -> None:
        self.batch = Batch(experiment, 1, action, observation, reward, ball_spread)
        self.observation_space = observation_space(self.batch)
        self.action_space = action_space(self.batch)
        self.render_mode = render_mode

    @property
    def state(self) -> np.ndarray:
        """(n,) the true plant state now (a copy)."""
        return self.batch.runs.x[0].copy()

    @property
    def time(self) -> float:
        """The time of the present frame, s."""
        return float(self.batch.runs.frame[0] * self.batch.period)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        states = (options or {}).get("state")
        self.batch.reset(np.zeros(1, dtype=np.int64), self.np_random,
                         None if states is None else np.asarray(states, dtype=float)[None])
        return self.batch.runs.obs[0].copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        terminated, truncated = self.batch.step(np.asarray(action, dtype=float)[None],
                                                self.np_random)
        runs = self.batch.runs
        return (runs.obs[0].copy(), float(runs.reward[0]), bool(terminated[0]),
                bool(truncated[0]), {})
