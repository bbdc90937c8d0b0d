"""The compiled delay-compensating estimator: thesis 2.6.1's FIFO replay over fixed arrays.

:func:`estimator_step` is one camera frame of :class:`ballbal.estimation.filter.BallPlateEstimator`
with ``FifoReplay`` (thesis 2.6.1) and ``BallGate``, rewritten over fixed arrays so that compiled
loops (the closed-loop simulation) call it without Python in between. It reuses the compiled EKF
pieces (``filter.plant_step_kernel``, ``ekf.propagate_covariance_kernel``,
``ekf.innovation_kernel``, ``ekf.masked_update_kernel``); a test feeds the same measurements to
``BallPlateEstimator`` and checks that both give the same estimates.

Estimator state (a tuple, see :func:`new_estimator`): anchor x (n,) and P (n, n); ring buffers of
the frames after the anchor: inputs (B, 5), measurements (B, 7, NaN absent), "ball not yet
gated" flags (B,); integers [frames in buffer, gate has reference, gate reference frame,
consecutive rejections]; the gate reference (2,); counters [fused,
absent, too_old, jump, innovation].
"""

from __future__ import annotations

import numba
import numpy as np

from ballbal.estimation.ekf import innovation_kernel, masked_update_kernel, propagate_covariance_kernel
from ballbal.estimation.filter import plant_step_kernel

_jit = numba.njit(cache=True)


#: Ball measurement status per frame (what happened to the ball measurement that arrived).
STATUS_NAMES = ("absent", "fused", "too_old", "jump", "innovation")
ABSENT, FUSED, TOO_OLD, JUMP, INNOVATION = range(5)
#: Counter slots of an estimator, as ``STATUS_NAMES``.
N_COUNTERS = 5


def new_estimator(x0: np.ndarray, P0: np.ndarray, max_delay: int) -> tuple:
    """Fresh estimator state for initial estimate x0 (n,) and covariance P0 (n, n)."""
    b = max_delay + 1
    return (np.array(x0, dtype=float), np.array(P0, dtype=float), np.zeros((b, 5)),
            np.full((b, 7), np.nan), np.zeros(b, dtype=np.bool_), np.zeros(4, dtype=np.int64),
            np.zeros(2), np.zeros(N_COUNTERS, dtype=np.int64))


@_jit
def _transition(x, u, linear, ad, bd, targs):
    if linear:
        return ad @ x + bd @ u, ad
    return plant_step_kernel(x, u, *targs)


@_jit
def _gate(z, frame, nis, ints, last, d_max, nis_max, max_consecutive):
    """BallGate.check: 0 accepted, JUMP or INNOVATION (and the gate's state updated)."""
    reason = 0
    if d_max > 0 and ints[1] == 1:
        elapsed = max(frame - ints[2], 1)
        if max(abs(z[0] - last[0]), abs(z[1] - last[1])) > d_max * elapsed:
            reason = JUMP
    if reason == 0 and nis > nis_max:
        reason = INNOVATION
    if reason != 0 and ints[3] >= max_consecutive:
        reason = 0
    if reason == 0:
        last[0], last[1] = z[0], z[1]
        ints[1], ints[2], ints[3] = 1, frame, 0
    else:
        ints[3] += 1
    return reason


@_jit
def estimator_step(est, u, z_robot, has_robot, z_ball, has_ball, now, robot_delay, ball_delay,
                   linear, ad, bd, targs, Q, H, R, R_ball,
                   d_max, nis_max, max_consecutive):
    """One camera frame ``now`` (>= 1) of the replay estimator; returns (x (n,), P, status)."""
    ax, aP, bu, bz, bunj, ints, last, counts = est
    nb = bu.shape[0]
    max_delay = max(robot_delay, ball_delay)
    slot = now % nb
    bu[slot, :] = u
    bz[slot, :] = np.nan
    bunj[slot] = False
    ints[0] += 1
    oldest = now - ints[0] + 1
    status = ABSENT
    if has_robot:
        if now - robot_delay >= oldest:
            bz[(now - robot_delay) % nb, :5] = z_robot
    if has_ball:
        if now - ball_delay <= 0 or now - ball_delay < oldest:
            status = TOO_OLD
        else:
            s = (now - ball_delay) % nb
            bz[s, 5], bz[s, 6] = z_ball[0], z_ball[1]
            bunj[s] = True
    complete = now - max_delay
    x, P = ax, aP
    count = ints[0]
    for i in range(count):
        time = oldest + i
        s = time % nb
        x, F = _transition(x, bu[s], linear, ad, bd, targs)
        P = propagate_covariance_kernel(F, P, Q)
        if bunj[s]:
            zb = bz[s, 5:7].copy()
            y = zb - x[15:17]
            nis = innovation_kernel(P, y, np.ascontiguousarray(H[5:7]), R_ball)[1]
            reason = _gate(zb, time, nis, ints, last, d_max, nis_max, max_consecutive)
            if reason == 0:
                status = FUSED
            else:
                status = reason
                bz[s, 5] = np.nan
                bz[s, 6] = np.nan
            bunj[s] = False
        z = bz[s]
        present = np.isfinite(z)
        fused = masked_update_kernel(x, P, z, H @ x, H, R, present)
        x, P = fused[0], fused[1]
        if time <= complete:
            ax[:] = x
            aP[:, :] = P
            ints[0] -= 1
    counts[status] += 1
    return x, P, status
