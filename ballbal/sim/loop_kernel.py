"""The compiled closed loop: plant between control instants, delayed measurements, EKF, LQR.

One numba function, :func:`run_loop`, runs a whole simulation so that no Python code sits in the
50 Hz loop. It reuses the compiled pieces of the model and the estimator, never a copy of their
equations: ``plant.rhs`` (the plant) and ``estimation.replay_kernel.estimator_step`` (the EKF
with delay compensation and the ball gate).

Timing (frame k at t_k = k T): the camera image and the robot pose are taken at t_k; they
reach the estimator at frames k + ball_delay and k + robot_delay; the estimator's step k uses
the command held over (t_{k-1}, t_k) and what arrived, and returns the estimate at t_k; the
controller then computes u_k = r_k - K (x_hat_k - x_ref,k) - K_i z_k, held until t_{k+1}.
"""

from __future__ import annotations

import numba
import numpy as np

from ballbal.estimation.replay_kernel import estimator_step
from ballbal.model.plant import rhs

_jit = numba.njit(cache=True)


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

