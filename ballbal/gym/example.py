"""The experiment's LQR through ``BallPlate-v0``, against the same closed loop without it.

``simulate`` cannot close its loop on the true state (its controller always acts on the EKF's
estimate; ``simulation.estimator_start: truth`` only starts the filter there), so the
environment is compared with an independent loop: ballbal's plant integrated frame by frame
from Python (``plant.rk4_inplace`` or ``sim.integrator.dopri5_hold`` on the experiment's grid,
``command_limits.FrameLimiter`` for the FRI session's shaping, ``scenario.apply_event`` for the
pushes and placements), with the LQR (``control.design.command``, integral action included) on
the true state. Both give the plant state at every frame; they agree to round-off.

    python -m ballbal.gym.example [EXPERIMENT]      # prints the largest difference
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from ballbal.control.design import command, design_experiment
from ballbal.gym.core import load
from ballbal.gym.env import BallPlateEnv
from ballbal.model import plant
from ballbal.model.state import BALL_POS, POSE
from ballbal.sim import command_limits
from ballbal.sim.integrator import dopri5_hold
from ballbal.sim.scenario import apply_event, initial_state, sample_grid, schedule


class _Lqr:
    """The design's control law with its integrator state z (2,)."""

    def __init__(self, experiment: Any) -> None:
        self.design = design_experiment(experiment)
        self.z = np.zeros(2)

    def __call__(self, x: np.ndarray, x_ref: np.ndarray, r_ref: np.ndarray) -> np.ndarray:
        u = command(self.design, x, x_ref, r_ref, self.z)
        self.z += self.design.sample_time * (x[BALL_POS] - x_ref[BALL_POS])
        return u


def lqr_through_env(experiment: Any = None) -> np.ndarray:
    """(K + 1, n) the true state at every frame of the LQR run through the environment
    (full-state observation; K frames until the truncation or the ball's fall)."""
    env = BallPlateEnv(experiment, observation="state")
    lqr, loop, n = _Lqr(env.batch.experiment), env.batch.loop, env.batch.n_states
    obs, _ = env.reset(seed=0)
    states = [obs[:n]]
    for k in range(env.batch.n_frames):
        obs, _, terminated, truncated, _ = env.step(lqr(obs[:n], loop.x_ref[k], loop.r_ref[k]))
        states.append(obs[:n])
        if terminated or truncated:
            break
    return np.array(states)


def lqr_reference_loop(experiment: Any = None) -> np.ndarray:
    """(K + 1, n) the same closed loop integrated without the environment (module docstring)."""
    experiment = load(experiment)
    sim, period = experiment.simulation, experiment.controller.sample_time
    n_frames = int(round(sim.duration / period))
    model = plant.compiled(experiment.plant_params)
    spf, sub = sample_grid(sim, period)
    frame_t = np.arange(n_frames + 1) * period
    x_ref = experiment.reference.states(frame_t, experiment.model_params.has_spin)
    r_ref = experiment.reference.command(frame_t)
    events = schedule(experiment.disturbances, period, n_frames)
    lqr = _Lqr(experiment)
    x = initial_state(experiment)
    origin = np.zeros(6)
    origin[:3] = x[:3]
    limiter = command_limits.FrameLimiter(experiment.rig.limits, period)
    start = np.zeros(6)
    start[:5] = x[POSE] - origin[:5]
    limiter.reset(start)
    step_size, counts, k1 = np.array([period / spf]), np.zeros(2, dtype=np.int64), np.empty(len(x))
    states = []
    for k in range(n_frames + 1):
        for scheduled in events:
            if scheduled.frame == k:
                apply_event(x, scheduled.event)
        states.append(x.copy())
        if k == n_frames:
            break
        u = lqr(x, x_ref[k], r_ref[k])
        if sim.command_limits:
            target = np.zeros(6)
            target[:5] = u - origin[:5]
            u = limiter.frame(target)[0][:5] + origin[:5]
        if sim.integrator == "dopri5":
            plant.rhs(x, u, model.gains, model.code, model.vector, k1)
        for _ in range(spf):
            if sim.integrator == "dopri5":
                step_size[0] = dopri5_hold(x, u, period / spf, step_size[0], model.gains,
                                           model.code, model.vector, sim.tolerance, k1, counts)
            else:
                plant.rk4_inplace(x, u, period / spf / sub, sub, model.gains, model.code,
                                  model.vector)
            if not (np.isfinite(x).all()
                    and np.abs(x[BALL_POS]).max() <= experiment.plate.half_size):
                return np.array(states + [x.copy()])
    return np.array(states)


def main(argv: list[str]) -> None:
    experiment = load(argv[0] if argv else None)
    through_env, reference = lqr_through_env(experiment), lqr_reference_loop(experiment)
    if through_env.shape != reference.shape:
        raise SystemExit(f"{experiment.name}: {len(through_env)} frames through the "
                         f"environment, {len(reference)} in the reference loop")
    print(f"{experiment.name}: {len(reference) - 1} frames of {experiment.controller.sample_time:g}"
          f" s; largest state difference {np.abs(through_env - reference).max():.3g}; final "
          f"ball position {reference[-1, BALL_POS].round(5).tolist()} m")


if __name__ == "__main__":
    main(sys.argv[1:])
