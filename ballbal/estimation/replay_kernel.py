"""The compiled delay-compensating estimator: thesis 2.6.1's FIFO replay over fixed arrays.

:func:`estimator_step` is one camera frame of :class:`ballbal.estimation.filter.BallPlateEstimator`
with ``FifoReplay`` (thesis 2.6.1) and ``BallGate``, rewritten over fixed arrays so that compiled
loops (the closed-loop simulation) call it without Python in between, and the wrapper itself runs
it for the plant model. The equations are those of :mod:`ballbal.estimation.ekf` (predict
``F P F^T + Q``; Joseph-form update with the gain from a Cholesky solve), specialised to what the
plant's filter has: H selects state rows (the plate pose and the ball position; the updates are
in :mod:`ballbal.estimation.row_update`), and F is sparse
(the robot inner loop's rows couple each axis' three states only). The products skip F's zero
entries and the update indexes rows instead of multiplying by H; nothing is allocated per frame
(the scratch arrays live in the estimator state). Tests feed the same measurements to
``BallPlateEstimator`` on the generic path (``ekf.predict``/``ekf.update``) and check both agree.

Estimator state (a tuple, see :func:`new_estimator`): anchor x (n,) and P (n, n); ring buffers of
the frames after the anchor: inputs (B, 5), measurements (B, 7, NaN absent), "ball not yet
gated" flags (B,); integers [frames in buffer, gate has reference, gate reference frame,
consecutive rejections, present covariance wanted, steady-state gains, cached prior valid, its
frame]; the gate reference (2,); counters (as ``STATUS_NAMES``); the last ball
report [innovation x, innovation y, NIS] (3,) (NaN unless the measurement reached the gate); then
scratch arrays (see :func:`new_estimator`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ballbal.estimation.row_update import (ball_nis, constant_gain_update, propagate,
                                          selection_update)
from ballbal.estimation.steady_state import steady_state_filter
from ballbal.estimation.transition import plant_step_into, transition_scratch
from ballbal.model import plant
from ballbal.model.sparse_step import sparse_affine, sparse_affine_step
from ballbal.model.stack import stack_buffer

_jit = numba.njit(cache=True)


#: Ball measurement status per frame (what happened to the ball measurement that arrived).
STATUS_NAMES = ("absent", "fused", "too_old", "jump", "innovation", "non_finite")
ABSENT, FUSED, TOO_OLD, JUMP, INNOVATION, NON_FINITE = range(6)
#: Counter slots of an estimator, as ``STATUS_NAMES``.
N_COUNTERS = len(STATUS_NAMES)
#: Outputs of the filter: the plate pose (5) and the ball position (2).
_M = 7


def new_estimator(x0: np.ndarray, P0: np.ndarray, max_delay: int,
                  present_covariance: bool = True,
                  steady_state: tuple[np.ndarray, ...] | None = None,
                  jump_from_prediction: bool = False) -> tuple:
    """Fresh estimator state for initial estimate x0 (n,) and covariance P0 (n, n).

    ``present_covariance=False`` lets a step skip the covariance (and the Jacobian) of the present
    frame when nothing is fused in it: the step then returns the covariance of the frame before.
    The estimates are the same; a closed loop that only feeds back x uses it.

    ``steady_state = (A_d (n, n), B_d (n, 5), P, gains)``, the linear model over a frame and
    :func:`ballbal.estimation.steady_state.steady_state_filter` of it, makes it the constant-gain
    filter: every step then predicts with that linear model (whatever transition it is given),
    fuses with the gain of the measurement pattern and keeps P.

    ``jump_from_prediction`` makes the jump test compare a ball measurement with the predicted
    ball position (``gating.BallGate``'s ``jump_reference='prediction'``), not the last accepted
    measurement.

    After the documented entries come the scratch arrays of one frame: x (n,), P (n, n), F (n, n),
    A (n, n), the gain K^T (7, n), the Cholesky factor (7, 7), the innovation and its whitened
    form (2, 7), and (3, 7) integers: the state rows and the outputs present, and the state row
    of each output; the scratch of ``transition.plant_step_into``; the steady-state gains
    (3, n, 7) and linear model (``model.sparse_step.sparse_affine``; zero for the EKF); last the
    cached prior x (n,), P (n, n) of the frame after the anchor (see ``estimator_step``).
    """
    b = max_delay + 1
    x0 = np.array(x0, dtype=float)
    n = x0.shape[0]
    gains, ad, bd = np.zeros((3, n, _M)), np.zeros((n, n)), np.zeros((n, 5))
    if steady_state is not None:
        ad, bd, P0, gains = steady_state
    return (x0, np.array(P0, dtype=float), np.zeros((b, 5)), np.full((b, _M), np.nan),
            np.zeros(b, dtype=np.bool_),
            np.array([0, 0, 0, 0, int(present_covariance), int(steady_state is not None), 0, 0,
                      int(jump_from_prediction)]),
            np.zeros(2),
            np.zeros(N_COUNTERS, dtype=np.int64), np.full(3, np.nan),
            np.zeros(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros((_M, n)),
            np.zeros((_M, _M)), np.zeros((2, _M)), _integer_scratch(),
            transition_scratch(n), np.ascontiguousarray(gains, dtype=float),
            *sparse_affine(ad, bd), np.zeros(n), np.zeros((n, n)))


def _integer_scratch() -> np.ndarray:
    """(3, 7) rows present, outputs present, state row of each output (-1: H not read yet)."""
    ints = np.zeros((3, _M), dtype=np.int64)
    ints[2] = -1
    return ints


@_jit
def _state_rows(H, state_row):
    """The state row each output of a selection H (m, n) reads; raises if H is not one."""
    for r in range(H.shape[0]):
        found = -1
        for c in range(H.shape[1]):
            if H[r, c] == 1.0 and found < 0:
                found = c
            elif H[r, c] != 0.0:
                found = -2
        if found < 0:
            raise ValueError("the compiled estimator needs H to select state rows")
        state_row[r] = found


@_jit
def _transition_into(x, u, linear, ad, bd, targs, F, scratch):
    """x (n,) <- the state one frame on; F (n, n) <- its Jacobian (``transition.plant_step_into``,
    or the linear model ad (n, n), bd (n, 5))."""
    if linear:
        _linear_step(x, u, ad, bd)
        F[:, :] = ad
    else:
        before = stack_buffer(20)[:x.shape[0]]
        before[:] = x
        plant_step_into(before, u, *targs, x, F, scratch)


@_jit
def _linear_step(x, u, ad, bd):
    """x (n,) <- ad x + bd u in place, allocation-free."""
    n = x.shape[0]
    before = stack_buffer(20)[:n]
    before[:] = x
    plant.affine_into(ad, before, bd, u, x)


@_jit
def _state_only(x, u, linear, ad, bd, targs):
    """x (n,) <- the state one frame on, in place, without its Jacobian."""
    if linear:
        _linear_step(x, u, ad, bd)
    else:
        plant.rk4_inplace(x, u, targs[0] / targs[1], targs[1], targs[2], targs[3], targs[4])


@_jit
def gate_ball(z, innovation, frame, nis, ints, last, d_max, nis_max, max_consecutive):
    """``gating.BallGate.check`` for the ball measurement z (2,) of ``frame`` with its innovation
    (2,) and NIS: 0 accepted, JUMP or INNOVATION. The gate's state lives in the estimator's
    integers ``ints`` (has a reference [1], its frame [2], rejections in a row [3], jump test
    against the prediction [8]) and ``last`` (2,), the last accepted measurement."""
    reason = 0
    if d_max > 0 and ints[8] == 1:
        if max(abs(innovation[0]), abs(innovation[1])) > d_max:
            reason = JUMP
    elif d_max > 0 and ints[1] == 1:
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
    """One camera frame ``now`` (>= 1) of the replay estimator; returns (x (n,), P, status).

    x and P are the estimator's scratch arrays: valid until its next step (copy to keep).
    """
    ax, aP, bu, bz, bunj, ints, last, counts, report = est[:9]
    x, P, F, A, Kt, L, yw, ints_m = est[9:17]
    tscratch, gains, row_start, column, value, cached_x, cached_P = est[17:24]
    steady = ints[5] == 1
    rows, out, state_row = ints_m[0], ints_m[1], ints_m[2]
    nb = bu.shape[0]
    if state_row[0] < 0:  # first step: read H once
        _state_rows(H, state_row)
    max_delay = max(robot_delay, ball_delay)
    slot = now % nb
    bu[slot, :] = u
    bz[slot, :] = np.nan
    bunj[slot] = False
    ints[0] += 1
    oldest = now - ints[0] + 1
    status = ABSENT
    report[:] = np.nan
    if has_robot:
        if now - robot_delay >= oldest:
            bz[(now - robot_delay) % nb, :5] = z_robot
    if has_ball:
        if now - ball_delay <= 0 or now - ball_delay < oldest:
            status = TOO_OLD
        elif not (np.isfinite(z_ball[0]) and np.isfinite(z_ball[1])):
            status = NON_FINITE
            ints[3] += 1
        else:
            s = (now - ball_delay) % nb
            bz[s, 5], bz[s, 6] = z_ball[0], z_ball[1]
            bunj[s] = True
    complete = now - max_delay
    x[:] = ax
    if steady:
        P = aP  # constant: read, never written
    else:
        P[:, :] = aP
    count = ints[0]
    scratch = (A, Kt, L, yw, out)
    # The frame after the anchor is predicted from the anchor alone: the first prediction of
    # the next step repeats it exactly (same anchor, same input), so it is kept (ints[6], [7]).
    anchored = False
    for i in range(count):
        time = oldest + i
        s = time % nb
        z = bz[s]
        if (time == now and time > complete and ints[4] == 0 and not steady and not bunj[s]
                and not np.any(np.isfinite(z))):
            _state_only(x, bu[s], linear, ad, bd, targs)
            break
        if steady:
            sparse_affine_step(x, bu[s], row_start, column, value)
        elif i == 0 and ints[6] == 1 and ints[7] == time:
            x[:] = cached_x  # predicted from the same anchor with the same input last step
            P[:, :] = cached_P
        else:
            _transition_into(x, bu[s], linear, ad, bd, targs, F, tscratch)
            propagate(F, P, Q)
            if anchored:
                cached_x[:] = x
                cached_P[:, :] = P
                ints[6], ints[7] = 1, time
        anchored = False
        if bunj[s]:
            report[0] = z[5] - x[state_row[5]]
            report[1] = z[6] - x[state_row[6]]
            report[2] = ball_nis(P, report, state_row[5:7], R_ball)
            reason = gate_ball(z[5:7], report, time, report[2], ints, last, d_max, nis_max,
                               max_consecutive)
            if reason == 0:
                status = FUSED
            else:
                status = reason
                z[5] = np.nan
                z[6] = np.nan
            bunj[s] = False
        k = 0
        for r in range(_M):
            if np.isfinite(z[r]):
                rows[k] = state_row[r]
                out[k] = r
                k += 1
        if steady:
            constant_gain_update(x, z, state_row, gains, yw[0])
        elif k > 0:
            selection_update(x, P, z, rows, k, R, scratch)
        if time <= complete:
            ax[:] = x
            if not steady:
                aP[:, :] = P
            ints[0] -= 1
            anchored = True
    counts[status] += 1
    return x, P, status


class CompiledReplay:
    """:func:`estimator_step` behind a Python interface, for ``BallPlateEstimator``.

    Parameters
    ----------
    targs : ``PlantTransition.kernel_args``. Q (n, n), H (7, n) (a selection of state rows),
        R (7, 7) : the filter model. x0 (n,), P0 (n, n) : the initial estimate.
    robot_delay, ball_delay : frames the estimator compensates (0, 0 for ``'none'``).
    d_max : jump test threshold (m) or None. nis_max : innovation gate bound (NIS) or None.
    max_consecutive : rejections in a row after which a measurement is accepted.
    steady_state : (A_d (n, n), B_d (n, 5)) of the linearised plant over a frame to run the
        steady-state filter (:mod:`ballbal.estimation.steady_state`), or None for the EKF.
    jump_from_prediction : the jump test against the prediction (see ``new_estimator``).
    """

    def __init__(self, targs: tuple, Q: np.ndarray, H: np.ndarray, R: np.ndarray,
                 x0: np.ndarray, P0: np.ndarray, robot_delay: int, ball_delay: int,
                 d_max: float | None, nis_max: float | None, max_consecutive: int,
                 steady_state: tuple[np.ndarray, np.ndarray] | None = None,
                 jump_from_prediction: bool = False) -> None:
        n = Q.shape[0]
        linear = steady_state is not None
        ad, bd = (steady_state[0], steady_state[1]) if linear else (np.zeros((n, n)),
                                                                    np.zeros((n, 5)))
        self._est = new_estimator(x0, P0, max(robot_delay, ball_delay), steady_state=(
            (ad, bd) + steady_state_filter(ad, Q, H, R) if linear else None),
            jump_from_prediction=jump_from_prediction)
        self._fixed = (robot_delay, ball_delay, linear, np.ascontiguousarray(ad),
                       np.ascontiguousarray(bd),
                       targs, np.ascontiguousarray(Q, dtype=float),
                       np.ascontiguousarray(H, dtype=float), np.ascontiguousarray(R, dtype=float),
                       np.ascontiguousarray(R[5:7, 5:7], dtype=float),
                       0.0 if d_max is None else float(d_max),
                       math.inf if nis_max is None else float(nis_max), int(max_consecutive))
        self._none_robot, self._none_ball = np.zeros(5), np.zeros(2)
        self.frame = 0

    def step(self, u: np.ndarray, z_robot: np.ndarray | None, z_ball: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray, str, np.ndarray, float]:
        """One frame: (x (n,), P (n, n), ball status name, ball innovation (2,) or (0,), NIS)."""
        self.frame += 1
        has_robot, has_ball = z_robot is not None, z_ball is not None
        zr = np.ascontiguousarray(z_robot, dtype=float) if has_robot else self._none_robot
        zb = np.ascontiguousarray(z_ball, dtype=float) if has_ball else self._none_ball
        x, P, status = estimator_step(self._est, np.ascontiguousarray(u, dtype=float), zr,
                                      has_robot, zb, has_ball, self.frame, *self._fixed)
        report = self._est[8]
        reached = not math.isnan(report[2])
        return (x.copy(), P.copy(), STATUS_NAMES[status], report[:2].copy() if reached
                else _NO_INNOVATION, float(report[2]))


_NO_INNOVATION = np.zeros(0)
_NO_INNOVATION.flags.writeable = False
