"""The compiled core of ``ballbal.gym``: one control frame of many environments in one call.

A frame of one environment is what a frame of ``simulate``'s loop does to the plant
(``sim.loop_kernel``), with the agent's command in place of the LQR's: the FRI session's
shaping of the command (``sim.command_limits.shape_frame``, when the experiment's
``simulation.command_limits`` is on), the plant held over the frame in its output samples by
the experiment's integrator (``plant.rk4_inplace`` or ``sim.integrator.dopri5_hold``, the
compiled functions themselves, never a copy of their equations), and the stop when the ball's
centre passes the plate's edge at a sample. Then the measurements of the new frame: the camera
and robot readings taken now go into delay lines, those that arrive now update the
observation, and the reward is computed (``env.RewardWeights``).

The kernels take their inputs as two records: :class:`Loop` (the same for every environment,
derived once from the experiment) and :class:`Runs` (each environment's state, one row per
environment). Both loops over environments run on all cores (``numba.prange``); nothing is
allocated per environment and frame (scratch on the stack, ``model.stack``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ballbal._numba import numba
from ballbal.model.plant import ball_on_plate, rhs
from ballbal.model.stack import stack_buffer
from ballbal.sim.command_limits import held_command
from ballbal.sim.integrator import advance_sample

_jit = numba.njit(cache=True)

#: ``Loop.integrator`` codes (those of ``sim.loop_kernel.INTEGRATORS`` for the nonlinear plant).
INTEGRATORS = {"rk4": 0, "dopri5": 1}

#: Camera observation layout: ball (2), fresh flag (1), plate pose (5), ball reference (2).
CAMERA_OBS = 10


class Loop(NamedTuple):
    """What every environment of a batch shares (shapes: n states, F frames).

    gains (5, 3), code, prm : the true plant (``plant.CompiledModel``).
    period : T (s). samples_per_frame, substeps_per_sample : the integration grid of
    ``simulate``. integrator : ``INTEGRATORS``. tolerance : ``dopri5``'s.
    stop_bound : m, the plate's half size (the episode ends when |x_B| or |y_B| exceeds it).
    limit_cycles : FRI cycles per frame (0: no command limits), limit_dt (s), half_extent,
    max_velocity, max_acceleration (5,), groups (5,) int64 : ``command_limits.arrays``.
    x_ref (F + 1, n), r_ref (F + 1, 5) : the reference at each frame.
    weights (4,) : reward weights [ball, tilt, command, alive] (``env.RewardWeights``).
    state_obs : observe the true state (else the camera and the robot).
    """

    gains: np.ndarray
    code: int
    prm: np.ndarray
    period: float
    samples_per_frame: int
    substeps_per_sample: int
    integrator: int
    tolerance: float
    stop_bound: float
    limit_cycles: int
    limit_dt: float
    half_extent: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    groups: np.ndarray
    x_ref: np.ndarray
    r_ref: np.ndarray
    weights: np.ndarray
    state_obs: bool


class Runs(NamedTuple):
    """Each environment's state, one row per environment (N environments, n states).

    x (N, n) : the plant. frame (N,) int64 : the frame k (t = k T). held (N, 5) : the command
    the robot got over the last frame. limiter (N, 2, 5), origin (N, 5) : the command limiter
    and the start pose its coordinates are relative to. step_size (N,), steps (N, 2) int64,
    k1 (N, n) : ``dopri5``'s next step, its counts and first stage. on_plate (N,) bool.
    ball_ring (N, Db + 1, 2), ball_ok (N, Db + 1) bool : camera readings of the last Db + 1
    frames (Db the ball delay, frames), slot k % (Db + 1). robot_ring (N, Dr + 1, 5) : the
    robot's. last_ball (N, 2), last_pose (N, 5) : the readings that arrived last. fresh (N,) :
    1.0 when a camera reading arrived at this frame. obs (N, d) : the observations.
    reward (N,) : the last step's reward.
    """

    x: np.ndarray
    frame: np.ndarray
    held: np.ndarray
    limiter: np.ndarray
    origin: np.ndarray
    step_size: np.ndarray
    steps: np.ndarray
    k1: np.ndarray
    on_plate: np.ndarray
    ball_ring: np.ndarray
    ball_ok: np.ndarray
    robot_ring: np.ndarray
    last_ball: np.ndarray
    last_pose: np.ndarray
    fresh: np.ndarray
    obs: np.ndarray
    reward: np.ndarray


@_jit
def _advance_one(i, u, lp, runs):
    """Environment i over one frame with the command u (5,)."""
    held = runs.held[i]
    held_command(u, lp.limit_cycles, lp.limit_dt, lp.half_extent, lp.max_velocity,
                 lp.max_acceleration, lp.groups, runs.limiter[i], runs.origin[i],
                 stack_buffer(5), held)
    x = runs.x[i]
    h_sample = lp.period / lp.samples_per_frame
    if lp.integrator == 1:  # the input jumped: the first stage afresh
        rhs(x, held, lp.gains, lp.code, lp.prm, runs.k1[i])
    for _ in range(lp.samples_per_frame):
        advance_sample(x, held, h_sample, lp.integrator, lp.substeps_per_sample, lp.tolerance,
                       runs.step_size[i:i + 1], lp.gains, lp.code, lp.prm, runs.k1[i],
                       runs.steps[i])
        if not ball_on_plate(x, lp.stop_bound):
            runs.on_plate[i] = False
            break
    runs.frame[i] += 1


@_jit
def compose(i, lp, runs):
    """Write environment i's observation into ``runs.obs[i]`` from its state and readings."""
    obs, x = runs.obs[i], runs.x[i]
    k = min(runs.frame[i], lp.x_ref.shape[0] - 1)
    if lp.state_obs:
        n = x.shape[0]
        for j in range(n):
            obs[j] = x[j]
    else:
        n = 8
        obs[0], obs[1], obs[2] = runs.last_ball[i, 0], runs.last_ball[i, 1], runs.fresh[i]
        for j in range(5):
            obs[3 + j] = runs.last_pose[i, j]
    obs[n] = lp.x_ref[k, 15]
    obs[n + 1] = lp.x_ref[k, 16]


@_jit
def _measure_one(i, ball_error, ball_seen, robot_error, lp, runs):
    """Environment i's readings taken at its frame, and those that arrive then."""
    k, x = runs.frame[i], runs.x[i]
    lb, lr = runs.ball_ring.shape[1], runs.robot_ring.shape[1]
    slot = k % lb
    runs.ball_ring[i, slot, 0] = x[15] + ball_error[i, 0]
    runs.ball_ring[i, slot, 1] = x[16] + ball_error[i, 1]
    runs.ball_ok[i, slot] = ball_seen[i]
    for j in range(5):
        runs.robot_ring[i, k % lr, j] = x[j] + robot_error[i, j]
    kb, kr = k - (lb - 1), k - (lr - 1)
    runs.fresh[i] = 0.0
    if kb >= 0 and runs.ball_ok[i, kb % lb]:
        runs.last_ball[i, 0] = runs.ball_ring[i, kb % lb, 0]
        runs.last_ball[i, 1] = runs.ball_ring[i, kb % lb, 1]
        runs.fresh[i] = 1.0
    if kr >= 0:
        for j in range(5):
            runs.last_pose[i, j] = runs.robot_ring[i, kr % lr, j]


@_jit
def _reward(i, u, lp, runs):
    """The reward of environment i's last step with command u (5,) (``env.RewardWeights``)."""
    x, k = runs.x[i], runs.frame[i]
    kx = min(k, lp.x_ref.shape[0] - 1)
    e0, e1 = x[15] - lp.x_ref[kx, 15], x[16] - lp.x_ref[kx, 16]
    effort = 0.0
    for j in range(5):
        d = u[j] - lp.r_ref[k - 1, j]
        effort += d * d
    cost = (lp.weights[0] * (e0 * e0 + e1 * e1) + lp.weights[1] * (x[3] * x[3] + x[4] * x[4])
            + lp.weights[2] * effort)
    return (lp.weights[3] if runs.on_plate[i] else 0.0) - cost


@_jit
def _observe_one(i, u, ball_error, ball_seen, robot_error, lp, runs):
    """Environment i's readings, observation and reward after its step with command u (5,).
    (The writes into ``runs`` happen in a function, not in the body of the ``prange`` loop:
    there, numba 0.68 lost a write through a record's array field.)"""
    _measure_one(i, ball_error, ball_seen, robot_error, lp, runs)
    compose(i, lp, runs)
    runs.reward[i] = _reward(i, u, lp, runs)


def _step(active, commands, lp, runs):
    """One frame of every active environment (``active`` (N,) bool) with ``commands`` (N, 5),
    up to the measurements: the plant is advanced, ``runs.frame`` incremented."""
    for i in numba.prange(commands.shape[0]):
        if active[i]:
            _advance_one(i, commands[i], lp, runs)


def _observe(active, commands, ball_error, ball_seen, robot_error, lp, runs):
    """After ``step_batch`` (and the frame's events on ``runs.x``): each active environment's
    readings of its new frame (errors ball_error (N, 2), ball_seen (N,) bool, robot_error
    (N, 5)), its observation and the reward of its step."""
    for i in numba.prange(commands.shape[0]):
        if active[i]:
            _observe_one(i, commands[i], ball_error, ball_seen, robot_error, lp, runs)


#: Batches from this size on run on all cores; smaller ones (one environment) in the calling
#: thread, where waking the worker threads would cost more than the work (on a busy host
#: up to milliseconds a step).
PARALLEL_FROM = 32

step_batch = numba.njit(cache=True, parallel=True)(_step)
observe_batch = numba.njit(cache=True, parallel=True)(_observe)
step_serial = numba.njit(cache=True)(_step)
observe_serial = numba.njit(cache=True)(_observe)


@numba.njit(cache=True)
def compose_batch(active, lp, runs):
    """The observation of every active environment (after a reset)."""
    for i in range(active.shape[0]):
        if active[i]:
            compose(i, lp, runs)
