"""The compiled closed loop: plant between control instants, delayed measurements, EKF, LQR.

One numba function, :func:`run_loop`, runs a whole simulation so that no Python code sits in the
50 Hz loop. It reuses the compiled pieces of the model and the estimator, never a copy of their
equations: ``plant.rk4`` (the plant), ``filter.plant_step_kernel`` (the EKF's transition and Jacobian),
``ekf.propagate_covariance_kernel``, ``ekf.innovation_kernel`` and ``ekf.masked_update_kernel`` (the EKF
steps). What lives here is the bookkeeping of :class:`ballbal.estimation.filter.BallPlateEstimator`
with ``FifoReplay`` (thesis 2.6.1) and ``BallGate``, rewritten over fixed arrays so it compiles;
a test feeds the recorded measurements of a run to ``BallPlateEstimator`` and checks that both give
the same estimates.

Timing (frame k at t_k = k T): the camera image and the robot pose are taken at t_k; they
reach the estimator at frames k + ball_delay and k + robot_delay; the estimator's step k uses
the command held over (t_{k-1}, t_k) and what arrived, and returns the estimate at t_k; the
controller then computes u_k = r_k - K (x_hat_k - x_ref,k) - K_i z_k, held until t_{k+1}.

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
from ballbal.model.plant import rhs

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
def _rk4_inplace(x, u, h, steps, gains, code, prm, k1, k2, k3, k4, y):
    """``plant.rk4`` for ``steps`` steps of ``h`` s each (not in total), updating x (n,) in place
    with the caller's stage buffers (each (n,)): the same arithmetic, no allocation per stage."""
    n = x.shape[0]
    for _ in range(steps):
        rhs(x, u, gains, code, prm, k1)
        for i in range(n):
            y[i] = x[i] + 0.5 * h * k1[i]
        rhs(y, u, gains, code, prm, k2)
        for i in range(n):
            y[i] = x[i] + 0.5 * h * k2[i]
        rhs(y, u, gains, code, prm, k3)
        for i in range(n):
            y[i] = x[i] + h * k3[i]
        rhs(y, u, gains, code, prm, k4)
        for i in range(n):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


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


@_jit
def run_loop(k_start, k_stop, n_frames, period, samples_per_frame, substeps_per_sample,
             gains, code, prm, K, Ki, x_ref, r_ref,
             ball_noise, ball_present, robot_noise,
             robot_delay, ball_delay, est, comp_robot, comp_ball, targs, Q, H, R, R_ball,
             d_max, nis_max, max_consecutive,
             linear_twin, ad_sample, bd_sample, ad_frame, bd_frame, est_lin,
             stop_bound, integ,
             xs, xls, meas, xhat, xhat_lin, us, us_lin, status):
    """Simulate frames ``k_start <= k < k_stop`` of ``n_frames`` periods, writing in place.

    Resumable: the plant state at frame k is ``xs[k * samples_per_frame]`` (set ``xs[0]`` and
    ``xls[0]`` to the initial state before frame 0); the integrators live in ``integ`` (4,), the
    estimators in ``est``/``est_lin``. Frame ``n_frames`` (the last) only estimates and commands.

    Parameters (shapes; N = n_frames, S = N * samples_per_frame + 1 samples, n states)
    ----------
    period : T (s). samples_per_frame : output samples per period.
    substeps_per_sample : RK4 steps between samples. gains, code, prm : the compiled plant.
    K : (5, n) LQR gain. Ki : (5, 2) integral gain (zeros without integral action).
    x_ref : (N + 1, n) reference state at each frame. r_ref : (N + 1, 5) plate pose command.
    ball_noise : (N + 1, 2) camera error at each frame (noise + outliers). ball_present :
    (N + 1,) False for a dropped frame. robot_noise : (N + 1, 5) robot pose error.
    robot_delay, ball_delay : frames from taking a measurement to its arrival.
    est, est_lin : estimator states (``new_estimator``) of the nonlinear loop and the twin.
    comp_robot, comp_ball : the delays the estimator compensates (0 for ``'none'``).
    targs : the arguments of the EKF transition ``filter.plant_step_kernel`` after (x, u).
    Q (n, n), H (7, n), R (7, 7), R_ball (2, 2) : filter matrices. d_max (m, <= 0 disables),
    nis_max (inf disables), max_consecutive : the ball gate.
    linear_twin : run the linearised loop too. ad_sample, bd_sample : its ZOH model over one
    sample interval; ad_frame, bd_frame : over one period (the twin's Kalman filter).
    stop_bound : stop when |x_B| or |y_B| exceeds it (m) or the state is not finite.
    integ : (4,) integrated ball position errors of the loop and the twin.

    Outputs: xs, xls (S, n) true states of the nonlinear plant and the twin; meas (N + 1, 7)
    measurements taken at each frame (NaN when dropped); xhat, xhat_lin (N + 1, n) estimates;
    us, us_lin (N + 1, 5) commands; status (N + 1,) ball measurement status.

    Returns -1, or the number of periods completed when the run stopped (ball off the plate).
    """
    n = xs.shape[1]
    h_sample = period / samples_per_frame
    nan7 = np.full(7, np.nan)
    zr = np.zeros(5)
    zb = np.zeros(2)
    empty = np.zeros((n, n))
    empty_b = np.zeros((n, 5))
    k1, k2, k3, k4, y = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for k in range(k_start, min(k_stop, n_frames + 1)):
        x = xs[k * samples_per_frame].copy()
        xl = xls[k * samples_per_frame].copy()
        # measurements taken now, and those that arrive now
        meas[k, :5] = x[:5] + robot_noise[k]
        if ball_present[k]:
            meas[k, 5:7] = x[15:17] + ball_noise[k]
        else:
            meas[k, 5:7] = nan7[:2]
        if k == 0:
            xh = est[0]
            xh_l = est_lin[0]
        else:
            kr, kb = k - robot_delay, k - ball_delay
            has_r = kr >= 0
            has_b = kb >= 0 and ball_present[kb]
            if has_r:
                zr[:] = meas[kr, :5]
            if has_b:
                zb[:] = meas[kb, 5:7]
            xh, _, st = estimator_step(est, us[k - 1], zr, has_r, zb, has_b, k, comp_robot,
                                       comp_ball, False, empty, empty_b, targs, Q, H, R,
                                       R_ball, d_max, nis_max, max_consecutive)
            status[k] = st
            if linear_twin:
                if has_r:
                    zr[:] = xls[kr * samples_per_frame, :5] + robot_noise[kr]
                if has_b:
                    zb[:] = xls[kb * samples_per_frame, 15:17] + ball_noise[kb]
                xh_l, _, _ = estimator_step(est_lin, us_lin[k - 1], zr, has_r, zb, has_b, k,
                                            comp_robot, comp_ball, True, ad_frame, bd_frame,
                                            targs, Q, H, R, R_ball, d_max, nis_max,
                                            max_consecutive)
        xhat[k] = xh
        us[k] = r_ref[k] - K @ (xh - x_ref[k]) - Ki @ integ[:2]
        integ[:2] += period * (xh[15:17] - x_ref[k, 15:17])
        if linear_twin:
            xhat_lin[k] = xh_l
            us_lin[k] = r_ref[k] - K @ (xh_l - x_ref[k]) - Ki @ integ[2:]
            integ[2:] += period * (xh_l[15:17] - x_ref[k, 15:17])
        if k == n_frames:
            return -1
        # the plant over the period, zero-order hold
        for j in range(samples_per_frame):
            _rk4_inplace(x, us[k], h_sample / substeps_per_sample, substeps_per_sample, gains,
                         code, prm, k1, k2, k3, k4, y)
            i = k * samples_per_frame + j + 1
            xs[i] = x
            if linear_twin:
                xl = ad_sample @ xl + bd_sample @ us_lin[k]
                xls[i] = xl
            if not (np.all(np.isfinite(x)) and abs(x[15]) <= stop_bound
                    and abs(x[16]) <= stop_bound):
                return k + 1
    return -1

