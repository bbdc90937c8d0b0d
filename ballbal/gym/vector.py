"""``BallPlate-v0`` vectorised: N environments stepped in one compiled call over the batch.

The spaces, reward and options are those of ``env.BallPlateEnv`` per environment
(``single_observation_space``, ``single_action_space``); observations are (N, d), rewards,
terminations and truncations (N,). Autoreset is Gymnasium's next-step mode: the step after an
environment ended resets it (its reward 0, not terminated, not truncated) and returns its first
observation. All N environments draw from the one generator seeded by ``reset(seed=...)``.
``reset(options={"state": x0})`` takes x0 (n,) or (N, n).

Measured (``benchmarks/bench_gym.py``): see the README's ``ballbal.gym`` section.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ballbal.gym.core import Batch, RewardWeights
from ballbal.gym.env import action_space, observation_space


class BallPlateVectorEnv(VectorEnv):
    """``num_envs`` ball-on-plate environments of one experiment (see the module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, experiment: Any = None, action: str = "pose",
                 observation: str = "camera", reward: RewardWeights | None = None,
                 ball_spread: float = 0.0, render_mode: str | None = None) -> None:
        self.batch = Batch(experiment, num_envs, action, observation, reward, ball_spread)
        self.num_envs = num_envs
        self.single_observation_space = observation_space(self.batch)
        self.single_action_space = action_space(self.batch)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = render_mode
        self._ended = np.zeros(num_envs, dtype=bool)
        self._all = np.arange(num_envs)

    @property
    def states(self) -> np.ndarray:
        """(N, n) the true plant states now (a copy)."""
        return self.batch.runs.x.copy()

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list):  # one generator for the batch: its first seed
            seed = seed[0]
        super().reset(seed=seed)
        states = (options or {}).get("state")
        self.batch.reset(self._all, self.np_random, states)
        self._ended[:] = False
        return self.batch.runs.obs.copy(), {}

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        ended = np.flatnonzero(self._ended)
        active = ~self._ended
        terminated, truncated = self.batch.step(actions, self.np_random, active)
        if len(ended):
            self.batch.reset(ended, self.np_random)
            terminated[ended] = truncated[ended] = False
        self._ended = terminated | truncated
        runs = self.batch.runs
        return runs.obs.copy(), runs.reward.copy(), terminated, truncated, {}
