"""N environments of one experiment: their arrays, reset and step, without Gymnasium.

``env.BallPlateEnv`` (one environment) and ``vector.BallPlateVectorEnv`` (many) are thin
Gymnasium faces of :class:`Batch`; the physics of a step is one call of the compiled kernels
(``gym.kernel``) over the whole batch. The experiment is the ``Experiment`` of ``simulate``
(``ballbal.config``): the true plant (``plant_params``: the ball, the robot's poles, the
disturbances' mismatch and added terms), its integrator and grid, the command limits, the
camera and robot noise, the true delays, the pushes and placements, the reference trajectory,
the plate's edge and the duration.

Randomness: every draw comes from the generator the caller passes (Gymnasium's ``np_random``),
per step the measurement errors of all N environments in one call of ``sim.measurements
.draw_errors`` (the camera noise, outliers and dropouts of ``simulate``), so a seed gives the
same episodes bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.errors import UserError
from ballbal.gym import kernel
from ballbal.model import plant
from ballbal.model.state import BALL_POS, POSE
from ballbal.sim import command_limits
from ballbal.sim.measurements import draw_errors
from ballbal.sim.scenario import apply_event, estimator_start, initial_state, sample_grid, schedule

#: ``action`` choices: the plate pose command (5,), or its tilt only (2,).
ACTIONS = ("pose", "tilt")
#: ``observation`` choices: the delayed noisy camera and robot readings, or the true state.
OBSERVATIONS = ("camera", "state")


@dataclass(frozen=True)
class RewardWeights:
    """The reward of a step from frame k to k + 1 (SI units)::

        r = alive [ball on the plate at k + 1]
            - ball ((x_B - x_B,ref)^2 + (y_B - y_B,ref)^2)     (true ball at k + 1, m)
            - tilt (alpha_x^2 + alpha_y^2)                       (true plate tilt at k + 1, rad)
            - command |u_k - r_k|^2                              (command against the reference
                                                                  plate pose r_k, m and rad)

    Attributes: ``ball`` (1/m^2), ``tilt`` (1/rad^2), ``command`` (1/m^2 and 1/rad^2),
    ``alive`` (per step); all finite and >= 0.
    """

    ball: float = 100.0
    tilt: float = 10.0
    command: float = 1.0
    alive: float = 1.0

    def __post_init__(self) -> None:
        for name in ("ball", "tilt", "command", "alive"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UserError(f"reward weight {name}: must be a finite number >= 0, got "
                                f"{value!r}")

    @property
    def vector(self) -> np.ndarray:
        """(4,) [ball, tilt, command, alive], as the kernel takes them."""
        return np.array([self.ball, self.tilt, self.command, self.alive], dtype=float)


def load(experiment: Any) -> Any:
    """An ``Experiment`` from a YAML path (or a shipped experiment's name), None (the embedded
    default of ``simulate``) or an ``Experiment`` itself; a bad file is a ``ConfigError``."""
    if experiment is None or isinstance(experiment, (str, Path)):
        from ballbal.cli_core import load_experiment_or_default

        return load_experiment_or_default(None if experiment is None else Path(experiment), None,
                                          demo=True)
    return experiment


class Batch:
    """``num_envs`` environments of one experiment.

    Parameters
    ----------
    experiment : an ``Experiment``, a YAML path, or None (``load``).
    num_envs : N.
    action : ``'pose'`` (u (5,) the plate pose command, m and rad) or ``'tilt'`` ([alpha_x,
        alpha_y] (2,), rad; the position commands follow the reference plate pose).
    observation : ``'camera'`` or ``'state'`` (``env.BallPlateEnv``).
    reward : the weights (``RewardWeights``; None: the defaults).
    ball_spread : m; each reset adds a uniform offset in [-spread, spread] to the initial x_B
        and y_B (0: the experiment's initial state exactly).
    """

    def __init__(self, experiment: Any = None, num_envs: int = 1, action: str = "pose",
                 observation: str = "camera", reward: RewardWeights | None = None,
                 ball_spread: float = 0.0) -> None:
        self.experiment = experiment = load(experiment)
        if action not in ACTIONS:
            raise UserError(f"action: must be {' or '.join(ACTIONS)}, got {action!r}")
        if observation not in OBSERVATIONS:
            raise UserError(f"observation: must be {' or '.join(OBSERVATIONS)}, got "
                            f"{observation!r}")
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise UserError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        sim = experiment.simulation
        if sim.plant != "nonlinear":
            raise UserError(f"{experiment.source}: simulation.plant: the environment runs the "
                            f"nonlinear plant, got {sim.plant!r}")
        half = experiment.plate.half_size
        if not (math.isfinite(ball_spread) and 0 <= ball_spread < half):
            raise UserError(f"ball_spread: must lie in [0, {half:g}) m (the plate's half size), "
                            f"got {ball_spread!r}")
        self.action, self.observation, self.ball_spread = action, observation, float(ball_spread)
        self.reward_weights = reward if reward is not None else RewardWeights()
        self.num_envs = num_envs
        period = experiment.controller.sample_time
        self.period = period
        self.n_frames = int(round(sim.duration / period))
        self.x0 = initial_state(experiment)
        self.events = schedule(experiment.disturbances, period, self.n_frames)
        self.loop = self._loop()
        origin = np.zeros(5)
        origin[:3] = self.x0[:3]
        half_extent = np.asarray(experiment.rig.limits.half_extent[:5], dtype=float)
        low, high = origin - half_extent, origin + half_extent
        self.action_low, self.action_high = (low, high) if action == "pose" else (low[3:], high[3:])
        n = len(self.x0)
        mismatch = experiment.disturbances.mismatch
        self.ball_delay = experiment.delay.ball_frames + mismatch.ball_delay_frames
        self.robot_delay = experiment.delay.robot_frames + mismatch.robot_delay_frames
        self.obs_dim = (n if observation == "state" else 8) + 2
        self.runs = kernel.Runs(
            x=np.zeros((num_envs, n)), frame=np.zeros(num_envs, dtype=np.int64),
            held=np.zeros((num_envs, 5)), limiter=np.zeros((num_envs, 2, 5)),
            origin=np.zeros((num_envs, 5)), step_size=np.zeros(num_envs),
            steps=np.zeros((num_envs, 2), dtype=np.int64), k1=np.zeros((num_envs, n)),
            on_plate=np.ones(num_envs, dtype=bool),
            ball_ring=np.zeros((num_envs, self.ball_delay + 1, 2)),
            ball_ok=np.zeros((num_envs, self.ball_delay + 1), dtype=bool),
            robot_ring=np.zeros((num_envs, self.robot_delay + 1, 5)),
            last_ball=np.zeros((num_envs, 2)), last_pose=np.zeros((num_envs, 5)),
            fresh=np.zeros(num_envs), obs=np.zeros((num_envs, self.obs_dim)),
            reward=np.zeros(num_envs))
        self._commands = np.zeros((num_envs, 5))
        parallel = num_envs >= kernel.PARALLEL_FROM
        self._step = kernel.step_batch if parallel else kernel.step_serial
        self._observe = kernel.observe_batch if parallel else kernel.observe_serial
        self._all = np.ones(num_envs, dtype=bool)

    def _loop(self) -> kernel.Loop:
        experiment, period = self.experiment, self.period
        sim = experiment.simulation
        model = plant.compiled(experiment.plant_params)
        spf, sub = sample_grid(sim, period)
        frame_t = np.arange(self.n_frames + 1) * period
        reference = experiment.reference
        limits = command_limits.arrays(experiment.rig.limits, 5)
        return kernel.Loop(
            gains=model.gains, code=model.code, prm=model.vector, period=float(period),
            samples_per_frame=spf, substeps_per_sample=sub,
            integrator=kernel.INTEGRATORS[sim.integrator], tolerance=float(sim.tolerance),
            stop_bound=float(experiment.plate.half_size),
            limit_cycles=command_limits.cycles_per_frame(period) if sim.command_limits else 0,
            limit_dt=command_limits.FRI_CYCLE_TIME, half_extent=limits[0],
            max_velocity=limits[1], max_acceleration=limits[2], groups=limits[3],
            x_ref=np.ascontiguousarray(reference.states(frame_t, experiment.model_params.has_spin)),
            r_ref=np.ascontiguousarray(reference.command(frame_t)),
            weights=self.reward_weights.vector, state_obs=self.observation == "state")

    @property
    def n_states(self) -> int:
        return len(self.x0)

    def reset(self, index: np.ndarray, rng: np.random.Generator,
              states: np.ndarray | None = None) -> None:
        """Start the environments ``index`` (m,) afresh: from ``states`` (m, n) or the
        experiment's initial state (plus ``ball_spread``), the events of frame 0 applied, the
        frame-0 readings taken; the first observation is what ``simulate``'s estimator starts
        from (``scenario.estimator_start``: the robot's pose and the ball one vision delay
        before the start, each with its reading error)."""
        index = np.asarray(index, dtype=np.int64)
        m, runs = len(index), self.runs
        if states is None:
            x0 = np.tile(self.x0, (m, 1))
            if self.ball_spread > 0:
                x0[:, BALL_POS] += rng.uniform(-self.ball_spread, self.ball_spread, (m, 2))
        else:
            states = np.asarray(states, dtype=float)
            if states.shape not in ((self.n_states,), (1, self.n_states), (m, self.n_states)):
                raise UserError(f"reset option state: expected ({self.n_states},) or "
                                f"({m}, {self.n_states}) values, got shape {states.shape}")
            x0 = np.array(np.broadcast_to(states, (m, self.n_states)))
        for scheduled in self.events:
            if scheduled.frame == 0:
                for x in x0:
                    apply_event(x, scheduled.event)
        errors = draw_errors(self.experiment.noise, m, rng)
        start_ball = rng.normal(0.0, self.experiment.noise.ball_std, (m, 2))
        runs.x[index] = x0
        runs.frame[index] = 0
        runs.on_plate[index] = True
        runs.origin[index] = 0.0
        runs.origin[index, :3] = x0[:, :3]
        runs.limiter[index] = 0.0
        runs.limiter[index, 0] = x0[:, POSE] - runs.origin[index]
        runs.held[index] = x0[:, POSE]
        runs.step_size[index] = self.period / self.loop.samples_per_frame
        runs.steps[index] = 0
        runs.ball_ok[index] = False
        runs.ball_ring[index, 0] = x0[:, BALL_POS] + errors.ball
        runs.ball_ok[index, 0] = ~errors.dropout
        runs.robot_ring[index, 0] = x0[:, POSE] + errors.robot
        for j, i in enumerate(index):
            start = estimator_start(x0[j], errors.robot[j], start_ball[j], self.ball_delay,
                                    self.period)
            runs.last_pose[i], runs.last_ball[i] = start[POSE], start[BALL_POS]
        runs.fresh[index] = 1.0
        runs.reward[index] = 0.0
        active = np.zeros(self.num_envs, dtype=bool)
        active[index] = True
        kernel.compose_batch(active, self.loop, runs)

    def step(self, actions: np.ndarray, rng: np.random.Generator,
             active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One frame of the ``active`` environments (all: None) with ``actions`` (N, 5) or
        (N, 2), clipped to the action box. Returns (terminated, truncated) (N,) bool; the
        observations and rewards are in ``runs.obs`` and ``runs.reward``."""
        active = self._all if active is None else active
        runs, commands = self.runs, self._commands
        actions = np.clip(np.asarray(actions, dtype=float), self.action_low, self.action_high)
        if self.action == "pose":
            commands[:] = actions
        else:
            commands[:, :3] = self.loop.r_ref[np.minimum(runs.frame, self.n_frames), :3]
            commands[:, 3:] = actions
        self._step(active, commands, self.loop, runs)
        for scheduled in self.events:
            hit = np.flatnonzero(active & runs.on_plate & (runs.frame == scheduled.frame))
            for i in hit:
                apply_event(runs.x[i], scheduled.event)
        errors = draw_errors(self.experiment.noise, self.num_envs, rng)
        self._observe(active, commands, errors.ball, ~errors.dropout, errors.robot,
                      self.loop, runs)
        terminated = ~runs.on_plate
        truncated = runs.on_plate & (runs.frame >= self.n_frames)
        return terminated, truncated
