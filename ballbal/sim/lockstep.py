"""Many runs of the linear closed loop at once, vectorised over runs: the fast Monte Carlo.

For ``simulation.plant: linear`` with ``estimator.kind: steady_state`` every run of a batch
follows the same schedule -- the same frames, delays and replay window -- and differs only in
its numbers: its measurement errors, its dropouts, what its ball gate rejects. This kernel
therefore advances all runs of a block together, frame by frame, with the runs as the innermost
(contiguous) axis of every array, so each step of the loop is a short loop over runs that the
compiler vectorises, and the loop's bookkeeping is paid once per frame instead of once per run.

It computes what ``sim.loop_kernel.run_loop`` (plant ``integrator`` 2) with
``estimation.replay_kernel.estimator_step`` in its steady-state mode computes for each run,
step for step (a test compares them run by run):

- the plant ``x_{k+1} = A_d x_k + B_d u_k`` (exact zero-order hold of the linearisation);
- at frame k the robot pose ``x[:5] + robot error`` and, unless dropped, the ball
  ``x_B, y_B + camera error``; they reach the estimator ``robot_delay`` / ``ball_delay`` frames
  later;
- the estimator's replay (thesis 2.6.1): from its anchor (the estimate at the newest frame whose
  measurements have all arrived) it predicts frame by frame to the present with the linear model
  over a frame and fuses what has arrived with the constant gain of the measurement pattern; a
  ball measurement is gated when it arrives (the jump test ``d_max`` against the last accepted
  one, the thesis', or against the prediction, ``estimator.jump_reference``; then the
  innovation gate on the constant innovation covariance; after ``max_consecutive`` rejections
  in a row one is accepted);
- the command ``u_k = r_k - K (x_hat_k - x_ref,k) - K_i z_k`` with the integrated ball error z;
- a run stops (and its arrays keep NaN from there) when its ball passes ``stop_bound`` or its
  state stops being finite.

Array layout: the states frame first, run last (``xs (F, n, R)``); the measurement errors run
first, as each run's are drawn (``ball_noise (R, F, 2)``).
"""

from __future__ import annotations

import math

from ballbal._numba import numba
import numpy as np

from ballbal.estimation.replay_kernel import ABSENT, FUSED, NON_FINITE, TOO_OLD, gate_ball
from ballbal.model.stack import stack_buffer


@numba.njit(cache=True)
def _sparse_rows(row_start, column, value, x, u, out, n):
    """out (n, R) <- [A | B] [x; u] for x (n, R), u (5, R) (``model.sparse_step`` packing)."""
    runs = x.shape[1]
    for i in range(n):
        for r in range(runs):
            out[i, r] = 0.0
        for p in range(row_start[i], row_start[i + 1]):
            c, v = column[p], value[p]
            if c < n:
                for r in range(runs):
                    out[i, r] += v * x[c, r]
            else:
                for r in range(runs):
                    out[i, r] += v * u[c - n, r]


@numba.njit(cache=True, nogil=True)
def run_lockstep(x0, xhat0, ball_noise, ball_present, robot_noise, plant_rows, frame_rows, gains,
                 state_row, s_ball, K, Ki, x_ref, r_ref, period, robot_delay, ball_delay,
                 d_max, jump_from_prediction, nis_max, max_consecutive, stop_bound,
                 xs, xhat, us, status, counts, done):
    """Simulate R runs of F - 1 periods together, writing the outputs in place.

    Parameters (F frames, n states, R runs)
    ----------
    x0 : (n, R) initial states. xhat0 : (n, R) initial estimates.
    ball_noise : (R, F, 2) camera errors. ball_present : (R, F) False for a dropped frame.
    robot_noise : (R, F, 5) robot pose errors (the measurement errors are per run, as drawn).
    plant_rows, frame_rows : ``sparse_affine`` packings (row_start, column, value) of the
        plant's and the estimator's linear model over one period.
    gains : (3, n, 7) steady-state gains per measurement pattern. state_row : (7,) the state row
        each output reads. s_ball : (2, 2) the ball's innovation covariance.
    K (5, n), Ki (5, 2) : controller. x_ref (F, n), r_ref (F, 5) : references per frame.
    period : T (s). robot_delay, ball_delay : frames from taking a measurement to its arrival
        (also the delays compensated). d_max (m, <= 0 disables), jump_from_prediction (the
        jump test against the predicted position, not the last accepted measurement), nis_max,
        max_consecutive : the ball gate. stop_bound : m.

    Outputs (``status``/``counts`` pre-filled with 0; the others are written everywhere, NaN
    after a run stopped): xs (F, n, R) plant states;
    xhat (F, 2, R) estimated ball position; us (F, 5, R) commands; status (F, R) ball status;
    counts (6, R) status counts; done (R,) periods completed (F - 1 unless stopped).
    """
    frames, n, runs = xs.shape
    max_delay = max(robot_delay, ball_delay)
    nb = max_delay + 1
    anchor, work, spare = np.empty((n, runs)), np.empty((n, runs)), np.empty((n, runs))
    fused = np.zeros((nb, runs), dtype=np.bool_)
    # each run's gate state, laid out as the estimator's (``replay_kernel.gate_ball``)
    gate_ints = np.zeros((runs, 9), dtype=np.int64)
    gate_ints[:, 8] = int(jump_from_prediction)
    gate_last = np.zeros((runs, 2))
    innovation = np.zeros((7, runs))
    integ = np.zeros((2, runs))
    active = np.ones(runs, dtype=np.bool_)
    # the innovation covariance is constant: its Cholesky factor once
    l00 = math.sqrt(s_ball[0, 0])
    l10 = 0.5 * (s_ball[1, 0] + s_ball[0, 1]) / l00
    chol = (l00, l10, math.sqrt(s_ball[1, 1] - l10 * l10))
    rb0, rb1 = state_row[5], state_row[6]
    anchor[:, :] = xhat0
    xs[0] = x0
    for r in range(runs):
        done[r] = frames - 1
    for k in range(frames):
        work[:, :] = anchor
        if k > 0:  # frame 0 has only the initial estimate
            first = max(1, k - max_delay)
            kb = k - ball_delay
            for t in range(first, k + 1):
                _sparse_rows(frame_rows[0], frame_rows[1], frame_rows[2], work, us[t - 1],
                             spare, n)
                work, spare = spare, work
                robot = t <= k - robot_delay
                ball_arrives = t == kb
                for r in range(runs if ball_arrives else 0):
                    fused[t % nb, r] = False
                    if ball_present[r, t]:
                        z0 = xs[t, 15, r] + ball_noise[r, t, 0]
                        z1 = xs[t, 16, r] + ball_noise[r, t, 1]
                        status[k, r] = _judge(r, t, z0, z1, work[rb0, r], work[rb1, r], chol,
                                              gate_ints, gate_last, d_max, nis_max,
                                              max_consecutive)
                        fused[t % nb, r] = status[k, r] == FUSED
                _fuse(work, t, robot, t <= kb, fused[t % nb], xs, robot_noise, ball_noise, gains,
                      state_row, innovation)
                if t <= k - max_delay:
                    anchor[:, :] = work
            for r in range(runs if kb == 0 else 0):  # taken at frame 0: before the filter
                if ball_present[r, 0]:
                    status[k, r] = TOO_OLD
        for r in range(runs):
            if active[r]:
                if k > 0:
                    counts[status[k, r], r] += 1
                xhat[k, 0, r], xhat[k, 1, r] = work[15, r], work[16, r]
        # the command, held over the period (a stopped run's is overwritten at the end)
        for i in range(5):
            for r in range(runs):
                us[k, i, r] = r_ref[k, i] - Ki[i, 0] * integ[0, r] - Ki[i, 1] * integ[1, r]
            for j in range(n):
                for r in range(runs):
                    us[k, i, r] -= K[i, j] * (work[j, r] - x_ref[k, j])
        for i in range(2):
            for r in range(runs):
                integ[i, r] += period * (work[15 + i, r] - x_ref[k, 15 + i])
        if k == frames - 1:
            break
        _sparse_rows(plant_rows[0], plant_rows[1], plant_rows[2], xs[k], us[k], xs[k + 1], n)
        for r in range(runs):
            if not active[r]:
                for i in range(n):
                    xs[k + 1, i, r] = np.nan
                continue
            kept = abs(xs[k + 1, 15, r]) <= stop_bound and abs(xs[k + 1, 16, r]) <= stop_bound
            for i in range(n):
                kept = kept and math.isfinite(xs[k + 1, i, r])
            if not kept:
                active[r] = False
                done[r] = k + 1
    for r in range(runs):  # a stopped run's outputs end before the frame it did not reach
        for k in range(done[r] if done[r] < frames - 1 else frames, frames):
            for i in range(5):
                us[k, i, r] = np.nan
            xhat[k, 0, r], xhat[k, 1, r] = np.nan, np.nan
            status[k, r] = ABSENT


@numba.njit(cache=True)
def _judge(r, t, z0, z1, x0, x1, chol, gate_ints, gate_last, d_max, nis_max, max_consecutive):
    """Run r's ball measurement (z0, z1) of frame t against the prediction (x0, x1): the status
    FUSED, JUMP, INNOVATION or NON_FINITE, from ``replay_kernel.gate_ball`` with the run's gate
    state (``gate_ints[r]``, ``gate_last[r]``); ``chol`` = (l00, l10, l11), the Cholesky factor
    of the (constant) innovation covariance."""
    if not (math.isfinite(z0) and math.isfinite(z1)):
        gate_ints[r, 3] += 1
        return NON_FINITE
    z, y = stack_buffer(2), stack_buffer(2)
    z[0], z[1] = z0, z1
    y[0], y[1] = z0 - x0, z1 - x1
    w0 = y[0] / chol[0]
    w1 = (y[1] - chol[1] * w0) / chol[2]
    reason = gate_ball(z, y, t, w0 * w0 + w1 * w1, gate_ints[r], gate_last[r], d_max, nis_max,
                       max_consecutive)
    return FUSED if reason == 0 else reason


@numba.njit(cache=True)
def _fuse(work, t, robot, ball_arrived, fused, xs, robot_noise, ball_noise, gains, state_row,
          innovation):
    """The estimates (n, R) at frame t += the constant gain of each run's measurement pattern
    times its innovation (measured minus estimated plate pose and ball position). The robot
    pose is present for all runs or none (``robot``); a run's ball when it has arrived
    (``ball_arrived``) and its gate accepted it (``fused`` (R,)). Summed in the order of
    ``row_update.constant_gain_update``, so each run's numbers are the same."""
    n, runs = work.shape
    if robot:
        for i in range(5):
            for r in range(runs):
                innovation[i, r] = xs[t, i, r] + robot_noise[r, t, i] - work[state_row[i], r]
    if ball_arrived:
        for i in range(2):
            for r in range(runs):
                innovation[5 + i, r] = (xs[t, 15 + i, r] + ball_noise[r, t, i]
                                        - work[state_row[5 + i], r])
    # with the ball: pattern 3 (robot too) or 2; without: 1 (robot) or nothing
    with_ball, without = (gains[2], gains[0]) if robot else (gains[1], gains[0])
    first = 0 if robot else 5
    for i in range(n):
        for r in range(runs):
            if ball_arrived and fused[r]:
                v = 0.0
                for c in range(first, 7):
                    v += with_ball[i, c] * innovation[c, r]
                work[i, r] += v
            elif robot:
                v = 0.0
                for c in range(5):
                    v += without[i, c] * innovation[c, r]
                work[i, r] += v
