"""The compiled closed loop: plant between control instants, delayed measurements, EKF, LQR.

One numba function, :func:`run_loop`, runs a whole simulation so that no Python code sits in the
50 Hz loop. It reuses the compiled pieces of the model and the estimator, never a copy of their
equations: ``plant.rhs`` (the plant, integrated by ``sim.integrator.dopri5_hold`` or by
``plant.rk4_inplace``) and ``estimation.replay_kernel.estimator_step`` (the EKF with delay
compensation and the ball gate). Nothing in the loop allocates memory per frame.

Timing (frame k at t_k = k T): the camera image and the robot pose are taken at t_k; they
reach the estimator at frames k + ball_delay and k + robot_delay; the estimator's step k uses
the command held over (t_{k-1}, t_k) and what arrived, and returns the estimate at t_k; the
controller then computes u_k = r_k - K (x_hat_k - x_ref,k) - K_i z_k, the target of the
frame.

Command limits (``simulation.command_limits``): the robot does not get u_k itself but what the
FRI session makes of it over the frame's 2 ms cycles (``sim.command_limits.shape_frame``: the
rig's velocity, acceleration, workspace and tilt bounds, from a limiter state carried from frame
to frame), held over (t_k, t_{k+1}) as the mean of those cycles; the estimator predicts with that
held command, as the rig's does. Without them the held command is u_k. The linearised twin is
never limited (it is the linear reference).

With the disturbance observer (``controller.disturbance_observer``,
``control.disturbance_observer``) the estimator's step k is followed by the observer's: a fused
ball measurement's innovation updates a_hat, which becomes the force in the estimator
transition's parameters (``targs[4][6:8]``, used from step k + 1 on), and the observer's
correction of the ball (its second stage); x_hat_k is the corrected estimate, and r_k, x_ref,k
get the compensation tilt of a_hat before the command. The linearised twin has neither: its plant
carries no force (the disturbances are the nonlinear plant's) and its filter predicts with its
fixed linear model.
"""

from __future__ import annotations

from typing import NamedTuple

from ballbal._numba import numba
import numpy as np

from ballbal.control.disturbance_observer import compensate_into, corrected_into, observer_step
from ballbal.estimation.replay_kernel import (ESTIMATOR, FUSED, MANEUVER_COUNT, MANEUVER_INTS,
                                             run_time)
from ballbal.model.plant import affine_into, ball_on_plate, rhs
from ballbal.sim.command_limits import SHAPING_BITS, held_command
from ballbal.sim.integrator import advance_sample

_jit = numba.njit(cache=True)

#: ``estimator_step`` called by name (``replay_kernel.ESTIMATOR``), so ``run_loop`` holds a call
#: to it, not a second copy to optimise; when it is not in the cache, a child process compiles
#: it from now on while this one compiles ``run_loop`` (:func:`run` waits for it).
ESTIMATOR.start()
_estimator_step = ESTIMATOR.call


#: ``integrator`` codes of ``run_loop``: the nonlinear plant by RK4 or Dormand-Prince, or the
#: linearised plant stepped exactly over each sample (``simulation.plant: linear``).
INTEGRATORS = {"rk4": 0, "dopri5": 1, "linear": 2}
_BITS = np.array([bit for _, bit in SHAPING_BITS], dtype=np.int64)


class LoopPlant(NamedTuple):
    """The plant and its integration, fixed for a run (N = ``n_frames``, n states).

    period : T (s). samples_per_frame : output samples per period. substeps_per_sample : RK4
    steps between samples (``integrator`` 0, ``INTEGRATORS``); ``tol`` : the tolerance of
    ``dopri5`` (1). gains, code, prm : the compiled plant. stop_bound : stop when |x_B| or
    |y_B| exceeds it (m) or the state is not finite. linear_twin : run the linearised loop too.
    ad_sample, bd_sample : the linearised plant's ZOH model over one sample interval (the
    twin's plant, and the plant for ``integrator`` 2); ad_frame, bd_frame : over one period
    (the twin's Kalman filter).
    """

    n_frames: int
    period: float
    samples_per_frame: int
    substeps_per_sample: int
    integrator: int
    tol: float
    gains: np.ndarray
    code: int
    prm: np.ndarray
    stop_bound: float
    linear_twin: bool
    ad_sample: np.ndarray
    bd_sample: np.ndarray
    ad_frame: np.ndarray
    bd_frame: np.ndarray


class LoopControl(NamedTuple):
    """The controller, fixed for a run. K : (5, n) LQR gain. Ki : (5, 2) integral gain (zeros
    without integral action). x_ref : (N + 1, n) reference state at each frame. r_ref : (N + 1,
    5) plate pose command. obs_prm : the disturbance observer's parameters
    (``control.disturbance_observer.observer_parameters``; all zero: off). limit_cycles,
    limit_dt, limits : the command limits (``_hold_command``): FRI cycles per frame (0: none)
    of limit_dt (s), and the bounds (``command_limits.arrays``)."""

    K: np.ndarray
    Ki: np.ndarray
    x_ref: np.ndarray
    r_ref: np.ndarray
    obs_prm: np.ndarray
    limit_cycles: int
    limit_dt: float
    limits: tuple


class LoopFilter(NamedTuple):
    """The estimator's settings, fixed for a run. robot_delay, ball_delay : frames from taking a
    measurement to its arrival. comp_robot, comp_ball : the delays the estimator compensates (0
    for ``'none'``). Q (n, n), H (7, n), R (7, 7), R_ball (2, 2) : filter matrices. d_max (m,
    <= 0 disables), nis_max (inf disables), max_consecutive : the ball gate."""

    robot_delay: int
    ball_delay: int
    comp_robot: int
    comp_ball: int
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray
    R_ball: np.ndarray
    d_max: float
    nis_max: float
    max_consecutive: int


class LoopErrors(NamedTuple):
    """A run's measurement errors: ball_noise (N + 1, 2) the camera error at each frame (noise
    and outliers), ball_present (N + 1,) False for a dropped frame, robot_noise (N + 1, 5) the
    robot pose error."""

    ball_noise: np.ndarray
    ball_present: np.ndarray
    robot_noise: np.ndarray


class LoopCarry(NamedTuple):
    """What a run carries from one call of :func:`run_loop` to the next (each run its own).

    est, est_lin : estimator states (``new_estimator``) of the nonlinear loop and the twin.
    targs : the arguments of the EKF transition (``estimation.transition.PlantTransition
    .kernel_args``; the disturbance observer writes the estimated force into ``targs[4]``).
    integ : (4,) integrated ball position errors of the loop and the twin. step_size : (1,)
    the next ``dopri5`` step (s); steps : int64 (2,) its accepted and rejected steps. obs : the
    disturbance observer's state (``new_state``). limiter : the command limiter's state (2, 5);
    origin : the start pose (5,) its coordinates are relative to; shaping : int64 (6,) the
    frames it shaped.
    """

    est: tuple
    est_lin: tuple
    targs: tuple
    integ: np.ndarray
    step_size: np.ndarray
    steps: np.ndarray
    obs: np.ndarray
    limiter: np.ndarray
    origin: np.ndarray
    shaping: np.ndarray


class LoopOutputs(NamedTuple):
    """What :func:`run_loop` writes (S = N * samples_per_frame + 1 samples): xs, xls (S, n) true
    states of the nonlinear plant and the twin; meas (N + 1, 7) measurements taken at each
    frame (NaN when dropped); xhat, xhat_lin (N + 1, n) estimates; us, us_lin (N + 1, 5)
    commands (the controllers' targets); held (N + 1, 5) the command held over each frame (the
    robot's; written before the plant's period); status (N + 1,) ball measurement status; ahat
    (N + 1, 2) the observer's a_hat (m/s^2) after each frame's estimate (written only when it
    is on)."""

    xs: np.ndarray
    xls: np.ndarray
    meas: np.ndarray
    xhat: np.ndarray
    xhat_lin: np.ndarray
    us: np.ndarray
    held: np.ndarray
    us_lin: np.ndarray
    status: np.ndarray
    ahat: np.ndarray


@_jit
def _command(r, K, xh, x_ref, Ki, integ, out):
    """out (5,) = r - K (xh - x_ref) - Ki integ, allocation-free (K (5, n), Ki (5, 2))."""
    n = xh.shape[0]
    for i in range(5):
        acc = r[i] - Ki[i, 0] * integ[0] - Ki[i, 1] * integ[1]
        for j in range(n):
            acc -= K[i, j] * (xh[j] - x_ref[j])
        out[i] = acc


@_jit
def _hold_command(u, limit_cycles, limit_dt, limits, limiter, origin, shaping, target, out):
    """out (5,) = the command held over the frame for the controller's u (5,)
    (``command_limits.held_command``; ``limits``: ``command_limits.arrays``); counts the frame
    in ``shaping`` (frames shaped, then per bound of ``_BITS``). target (5,) is scratch."""
    bits = held_command(u, limit_cycles, limit_dt, limits[0], limits[1], limits[2], limits[3],
                        limiter, origin, target, out)
    if bits != 0:
        shaping[0] += 1
        for j in range(_BITS.shape[0]):
            if bits & _BITS[j]:
                shaping[1 + j] += 1


@_jit
def _estimate_and_command(k, x, estimate_only, plant, control, filt, errors, carry, out,
                          scratch):
    """Frame k of ``run_loop`` up to the command: the measurements taken at the plant state x
    (n,), those arriving, the estimates, the disturbance observer's step, and (unless
    ``estimate_only``, then True is returned) the commands u_k of the loop and the twin; the
    estimator predicts with the command held over the last frame (``out.held``). ``scratch``:
    zr (5,), zb (2,), empty (n, n), empty_b (n, 5), x_ref_c (n,), r_c (5,), x_c (n,)."""
    period, samples_per_frame, linear_twin = (plant.period, plant.samples_per_frame,
                                              plant.linear_twin)
    ad_frame, bd_frame = plant.ad_frame, plant.bd_frame
    K, Ki, x_ref, r_ref, obs_prm = control.K, control.Ki, control.x_ref, control.r_ref, control.obs_prm
    robot_delay, ball_delay, comp_robot, comp_ball = (filt.robot_delay, filt.ball_delay,
                                                      filt.comp_robot, filt.comp_ball)
    Q, H, R, R_ball = filt.Q, filt.H, filt.R, filt.R_ball
    d_max, nis_max, max_consecutive = filt.d_max, filt.nis_max, filt.max_consecutive
    ball_noise, ball_present, robot_noise = errors.ball_noise, errors.ball_present, errors.robot_noise
    est, est_lin, targs, integ, obs = carry.est, carry.est_lin, carry.targs, carry.integ, carry.obs
    xls, meas, xhat, xhat_lin, us = out.xls, out.meas, out.xhat, out.xhat_lin, out.us
    held, us_lin, status, ahat = out.held, out.us_lin, out.status, out.ahat
    zr, zb, empty, empty_b, x_ref_c, r_c, x_c = scratch
    # measurements taken now, and those that arrive now
    for i in range(5):
        meas[k, i] = x[i] + robot_noise[k, i]
    for i in range(2):
        meas[k, 5 + i] = x[15 + i] + ball_noise[k, i] if ball_present[k] else np.nan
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
        xh, _, st = _estimator_step(est, held[k - 1], zr, has_r, zb, has_b, k, comp_robot,
                                   comp_ball, run_time(False), empty, empty_b, targs, Q, H, R,
                                   R_ball, d_max, nis_max, max_consecutive)
        status[k] = st
        report = est[8]  # the arrived ball measurement's innovation (NaN unless gated)
        observer_step(obs, obs_prm, st == FUSED, report[0], report[1],
                      est[MANEUVER_INTS][MANEUVER_COUNT], targs[4])
        corrected_into(obs, obs_prm, xh, x_c)
        xh = x_c
        if linear_twin:
            if has_r:
                for i in range(5):
                    zr[i] = xls[kr * samples_per_frame, i] + robot_noise[kr, i]
            if has_b:
                for i in range(2):
                    zb[i] = xls[kb * samples_per_frame, 15 + i] + ball_noise[kb, i]
            xh_l, _, _ = _estimator_step(est_lin, us_lin[k - 1], zr, has_r, zb, has_b, k,
                                        comp_robot, comp_ball, run_time(True), ad_frame, bd_frame,
                                        targs, Q, H, R, R_ball, d_max, nis_max,
                                        max_consecutive)
    xhat[k] = xh
    if obs_prm[0] != 0.0:
        ahat[k, 0], ahat[k, 1] = obs[0], obs[1]
    if linear_twin:
        xhat_lin[k] = xh_l
    if estimate_only:
        return True
    compensate_into(obs, obs_prm, x_ref[k], r_ref[k], x_ref_c, r_c)
    _command(r_c, K, xh, x_ref_c, Ki, integ[:2], us[k])
    for i in range(2):
        integ[i] += period * (xh[15 + i] - x_ref[k, 15 + i])
    if linear_twin:
        _command(r_ref[k], K, xh_l, x_ref[k], Ki, integ[2:], us_lin[k])
        for i in range(2):
            integ[2 + i] += period * (xh_l[15 + i] - x_ref[k, 15 + i])
    return False


@numba.njit(cache=True, nogil=True)
def run_loop(k_start, k_stop, estimate_only, command_given, plant, control, filt, errors, carry,
             out):
    """Simulate frames ``k_start <= k < k_stop`` of ``plant.n_frames`` periods, writing ``out``
    (:class:`LoopOutputs`) in place.

    Resumable: the plant state at frame k is ``out.xs[k * samples_per_frame]`` (set ``xs[0]``
    and ``xls[0]`` to the initial state before frame 0); what carries over from call to call
    is in ``carry`` (:class:`LoopCarry`). Frame ``n_frames`` (the last) only estimates and
    commands. ``plant``, ``control``, ``filt``, ``errors``: :class:`LoopPlant`,
    :class:`LoopControl`, :class:`LoopFilter`, :class:`LoopErrors`.

    ``estimate_only`` : stop after frame ``k_start``'s estimate (return -2): the caller computes
    the command (a model predictive controller) into ``out.us[k_start]`` and resumes with
    ``command_given``, which skips the measurements, the estimate and the command of frame
    ``k_start`` and holds ``us[k_start]`` over its period. With the disturbance observer on
    (``control.obs_prm``), the observer writes the estimated force into ``carry.targs[4]``.

    Returns -1, or the number of periods completed when the run stopped (ball off the plate).
    Releases the GIL: runs in Python threads (a batch) run in parallel.
    """
    n_frames, period, samples_per_frame = plant.n_frames, plant.period, plant.samples_per_frame
    substeps_per_sample, integrator, tol = plant.substeps_per_sample, plant.integrator, plant.tol
    gains, code, prm, stop_bound = plant.gains, plant.code, plant.prm, plant.stop_bound
    linear_twin, ad_sample, bd_sample = plant.linear_twin, plant.ad_sample, plant.bd_sample
    limit_cycles, limit_dt, limits = control.limit_cycles, control.limit_dt, control.limits
    step_size, steps, limiter = carry.step_size, carry.steps, carry.limiter
    origin, shaping = carry.origin, carry.shaping
    xs, xls, us, held, us_lin = out.xs, out.xls, out.us, out.held, out.us_lin
    n = xs.shape[1]
    h_sample = period / samples_per_frame
    scratch = (np.zeros(5), np.zeros(2), np.zeros((n, n)), np.zeros((n, 5)), np.empty(n),
               np.empty(5), np.empty(n))
    target, x, k1 = np.empty(5), np.empty(n), np.empty(n)
    for k in range(k_start, min(k_stop, n_frames + 1)):
        x[:] = xs[k * samples_per_frame]
        if not (command_given and k == k_start):
            stopped = _estimate_and_command(k, x, estimate_only, plant, control, filt, errors,
                                            carry, out, scratch)
            if stopped:
                return -2
        _hold_command(us[k], limit_cycles, limit_dt, limits, limiter, origin, shaping, target,
                      held[k])
        if k == n_frames:
            return -1
        # the plant over the period, zero-order hold
        u = held[k]
        if integrator == 1:  # the input jumped: the first stage afresh
            rhs(x, u, gains, code, prm, k1)
        for j in range(samples_per_frame):
            i = k * samples_per_frame + j + 1
            if integrator == 2:
                affine_into(ad_sample, x, bd_sample, u, xs[i])
                x[:] = xs[i]
            else:
                advance_sample(x, u, h_sample, integrator, substeps_per_sample, tol, step_size,
                               gains, code, prm, k1, steps)
            xs[i] = x
            if linear_twin:
                affine_into(ad_sample, xls[i - 1], bd_sample, us_lin[k], xls[i])
            if not ball_on_plate(x, stop_bound):
                return k + 1
    return -1


def run(*arguments):
    """``run_loop(*arguments)``; the first time, ``run_loop`` is compiled for the arguments'
    types (or loaded from the cache) while the estimator may still be compiling in the
    background, and the estimator is made ready before the loop runs."""
    if not ESTIMATOR.ready:
        run_loop.compile(tuple(numba.typeof(value) for value in arguments))
        ESTIMATOR.ensure()
    return run_loop(*arguments)

