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
scratch arrays (see :func:`new_estimator`); last the maneuver detector and its re-fusion
(appended so that the indices before them stay valid; see :func:`new_estimator` and
``MANEUVER_*``).

Maneuver detection with covariance inflation (Bar-Shalom's adjustable process noise, for an
impulsive disturbance: a push changes the ball's velocity by a step the model does not know):
the NIS of the last ``window`` ball measurements that reached the gate (accepted or rejected;
absent frames do not enter) sum to a chi-square variable of ``2 window`` degrees of freedom for
a consistent filter. When the window is full and the sum exceeds ``threshold`` (its quantile of
the chosen probability), a maneuver is declared at the frame d of the measurement being gated;
the window is cleared and the detection counted. Then, one of:

- *Inflation at the detecting frame* (``refusion_frames`` 0): d's predicted covariance gets the
  covariance of an unknown velocity step of variance ``velocity_var`` per axis taken ``window``
  frames earlier, ``velocity_var [[(N T)^2, N T], [N T, 1]]`` on each axis' (position, velocity)
  (N = window, T = ``period``), and the measurement is gated again with it (and without the jump
  test against the prediction, which ignores the covariance). The estimate starts over from
  that one measurement: the window's measurements were fused (or rejected) under the old model.
- *Re-fusion of the window* (``refusion_frames`` L > 0): the step happened in one of the frames
  d - L + 1 .. d, and the measurements since then all carry its information. The step's
  variance is spread over those frames (``velocity_var / count`` added to the velocity's
  prediction variance of each; their sum is the covariance of a step at an unknown frame among
  them), or, with ``onset_frames`` k >= 0, over the 2 k + 1 frames around the onset that fits
  the window's innovations best (:func:`maneuver_onset`). The step goes back to the posterior
  of the frame before the first inflated one (kept for the last L anchors), restores the gate's
  state from before the first ball measurement since, and replays every frame to the present
  with its inputs and measurements as they arrived, the ball measurements judged again (gate
  and jump test as usual, against the inflated covariance; they do not enter the window again).
  The replay costs up to L + max_delay frames once per detection; a normal step only copies the
  anchor into the history. A single velocity step at the window's first frame instead (a hinge)
  fits a push that came later in the window with a biased, over-confident velocity.

Either way the inflated frames keep a flag and their inflation, so every later replay of them
adds the same after their prediction. The steady-state filter keeps P constant: there is
nothing to inflate, and :func:`new_estimator` refuses the combination.
"""

from __future__ import annotations

import math

from ballbal._numba import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from ballbal.estimation.row_update import (ball_nis, constant_gain_update, propagate,
                                          selection_update)
from ballbal.estimation.steady_state import steady_state_filter
from ballbal.estimation.transition import plant_step_into, transition_scratch
from ballbal.model import plant, state
from ballbal.model.native import KernelByName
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
#: Indices of the maneuver detector's entries at the end of the estimator state: the settings
#: [threshold, velocity variance (m^2/s^2), frame period (s)] (3,); integers [window, NIS values
#: in it, next slot, detections, state rows of the ball's x and y velocity, re-fusion frames L
#: (0: off), onset half-width k (-1: spread over all L frames)] (8,); the window of NIS values
#: (max(window, 1),); per buffered frame, "its prediction is inflated" (B,).
MANEUVER_SETTINGS, MANEUVER_INTS, MANEUVER_NIS, MANEUVER_FLAGS = 24, 25, 26, 27
#: The slot of the detection count in the maneuver integers.
MANEUVER_COUNT = 3
#: ``new_estimator``'s ``maneuver`` argument that leaves the detection off.
NO_MANEUVER = (0, math.inf, 0.0, 0.0)
#: The entries after ``NO_MANEUVER``'s four in ``new_estimator``'s ``maneuver`` argument that
#: leave the re-fusion off (the inflation at the detecting frame): ``(refusion_frames,
#: onset_frames)``.
NO_REFUSION = (0, -1)
#: Indices of the re-fusion's entries after the maneuver detector's: per buffered frame the
#: inflation [pp, pv, vv] added to each axis' ball (position, velocity) block after its
#: prediction (B, 3); the posteriors of the last anchors (H, n) and (H, n, n) at frame % H
#: (H = L + 1); per buffered frame the ball measurement as it arrived (B, 2; NaN: none), the
#: gate's state before the measurement was last judged, the last accepted measurement (B, 2)
#: and [has reference, its frame, rejections in a row] (B, 3), and its innovation when first
#: judged (B, 2; NaN: none); last an innovation scratch (3,).
(MANEUVER_INFLATION, MANEUVER_HISTORY_X, MANEUVER_HISTORY_P, MANEUVER_RAW, MANEUVER_GATE,
 MANEUVER_GATE_INTS, MANEUVER_INNOVATIONS, MANEUVER_SCRATCH) = range(28, 36)


def new_estimator(x0: np.ndarray, P0: np.ndarray, max_delay: int,
                  present_covariance: bool = True,
                  steady_state: tuple[np.ndarray, ...] | None = None,
                  jump_from_prediction: bool = False,
                  maneuver: tuple | None = None) -> tuple:
    """Fresh estimator state for initial estimate x0 (n,) and covariance P0 (n, n).

    ``present_covariance=False`` lets a step skip the covariance (and the Jacobian) of the present
    frame when nothing is fused in it, and then the update of the covariance of the frame before
    unless that is the new anchor (no frame after it needs it): the step returns the covariance
    of the frame before (predicted, or the anchor's posterior). The estimates are the same; a closed loop that only feeds back x uses it.

    ``steady_state = (A_d (n, n), B_d (n, 5), P, gains)``, the linear model over a frame and
    :func:`ballbal.estimation.steady_state.steady_state_filter` of it, makes it the constant-gain
    filter: every step then predicts with that linear model (whatever transition it is given),
    fuses with the gain of the measurement pattern and keeps P.

    ``jump_from_prediction`` makes the jump test compare a ball measurement with the predicted
    ball position (``gating.BallGate``'s ``jump_reference='prediction'``), not the last accepted
    measurement.

    ``maneuver = (window, threshold, velocity_var, period)`` turns on maneuver detection with
    covariance inflation (see the module docstring): ``window`` ball NIS values (frames, >= 1;
    0 or None leaves it off, the default), the bound on their sum (``threshold``, the
    chi-square quantile of ``2 window`` degrees of freedom), the variance of the velocity step
    per axis (m^2/s^2) and the frame period (s). Two more entries ``(refusion_frames,
    onset_frames)`` choose the re-fusion of the module docstring: L = ``refusion_frames`` > 0
    frames back (0: the inflation at the detecting frame, as without them), the step's variance
    spread over the 2 k + 1 frames around the onset estimated from the innovations (k =
    ``onset_frames`` >= 0) or over all L frames (k = -1). The ring buffer then holds
    ``max_delay + 1 + L`` frames. ``filter.maneuver_parameters`` makes the tuple from the
    settings. Not with ``steady_state`` (P is constant there).

    After the documented entries come the scratch arrays of one frame: x (n,), P (n, n), F (n, n),
    A (max(n, 14), n), the gain K^T (7, n), the Cholesky factor (7, 7), the innovation and its
    whitened form (2, 7), and (3, 7) integers: the state rows and the outputs present, and the state row
    of each output; the scratch of ``transition.plant_step_into``; the steady-state gains
    (3, n, 7) and linear model (``model.sparse_step.sparse_affine``; zero for the EKF); last the
    cached prior x (n,), P (n, n) of the frame after the anchor (see ``estimator_step``); then the
    maneuver detector (``MANEUVER_SETTINGS`` ...) and the re-fusion (``MANEUVER_INFLATION`` ...).
    """
    x0 = np.array(x0, dtype=float)
    n = x0.shape[0]
    gains, ad, bd = np.zeros((3, n, _M)), np.zeros((n, n)), np.zeros((n, 5))
    if steady_state is not None:
        ad, bd, P0, gains = steady_state
    entries = tuple(NO_MANEUVER if maneuver is None else maneuver)
    if len(entries) not in (4, 6):
        raise ValueError(f"maneuver has 4 or 6 entries, got {maneuver!r}")
    window, threshold, velocity_var, period = entries[:4]
    refusion, onset = entries[4:] if len(entries) == 6 else NO_REFUSION
    if not (isinstance(window, (int, np.integer)) and not isinstance(window, bool)
            and window >= 0):
        raise ValueError(f"the maneuver window is a whole number of frames >= 0, got {window!r}")
    if not (isinstance(refusion, (int, np.integer)) and not isinstance(refusion, bool)
            and refusion >= 0 and isinstance(onset, (int, np.integer))
            and not isinstance(onset, bool) and onset >= -1):
        raise ValueError("the maneuver's refusion_frames is a whole number >= 0 and its "
                         f"onset_frames one >= -1, got {maneuver!r}")
    if window > 0:
        if steady_state is not None:
            raise ValueError("maneuver detection needs the EKF: the steady-state filter keeps P "
                             "constant, so there is no covariance to inflate")
        if not (threshold > 0 and velocity_var > 0 and math.isfinite(velocity_var)
                and period > 0 and math.isfinite(period)):
            raise ValueError("maneuver needs threshold > 0, velocity_var > 0 and period > 0, "
                             f"got {maneuver!r}")
    else:
        refusion = 0
    b = max_delay + 1 + refusion
    hx, hP = np.zeros((refusion + 1, n)), np.zeros((refusion + 1, n, n))
    hx[0], hP[0] = x0, P0  # frame 0's estimate, for a re-fusion back to it
    return (x0, np.array(P0, dtype=float), np.zeros((b, 5)), np.full((b, _M), np.nan),
            np.zeros(b, dtype=np.bool_),
            np.array([0, 0, 0, 0, int(present_covariance), int(steady_state is not None), 0, 0,
                      int(jump_from_prediction)]),
            np.zeros(2),
            np.zeros(N_COUNTERS, dtype=np.int64), np.full(3, np.nan),
            np.zeros(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros((max(n, 2 * _M), n)),
            np.zeros((_M, n)),
            np.zeros((_M, _M)), np.zeros((2, _M)), _integer_scratch(),
            transition_scratch(n), np.ascontiguousarray(gains, dtype=float),
            *sparse_affine(ad, bd), np.zeros(n), np.zeros((n, n)),
            np.array([threshold, velocity_var, period], dtype=float),
            np.array([window, 0, 0, 0, state.BALL_VEL.start, state.BALL_VEL.start + 1,
                      refusion, onset], dtype=np.int64),
            np.zeros(max(int(window), 1)), np.zeros(b, dtype=np.bool_),
            np.zeros((b, 3)), hx, hP, np.full((b, 2), np.nan), np.zeros((b, 2)),
            np.zeros((b, 3), dtype=np.int64), np.full((b, 2), np.nan), np.full(3, np.nan))


def maneuvers(est: tuple) -> int:
    """Maneuvers the estimator ``est`` (:func:`new_estimator`) has declared so far."""
    return int(est[MANEUVER_INTS][MANEUVER_COUNT])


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


@intrinsic
def run_time(typingctx, value):
    """``value`` typed as what it is at run time (``True`` a boolean, not the literal ``True``).

    A kernel called with a constant is compiled once per constant value: ``estimator_step``'s
    ``linear`` passed as ``run_time(False)`` and ``run_time(True)`` compiles it (and what it
    calls) once for both."""
    def codegen(context, builder, signature, args):
        return context.cast(builder, args[0], signature.args[0], signature.return_type)
    return types.unliteral(value)(value), codegen


@_jit
def _state_only_frame(frame, now, complete, ints, steady, unjudged, z):
    """Whether ``frame`` is predicted without its covariance: the present frame, nothing fused
    in it (no measurement z (7,) finite, no ball measurement to judge: ``unjudged``) and the
    present covariance not wanted (``ints[4]``)."""
    if frame != now or frame <= complete or ints[4] != 0 or steady or unjudged:
        return False
    for v in z:  # (np.isfinite(z) would allocate an array)
        if np.isfinite(v):
            return False
    return True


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
def maneuver_detected(nis, settings, ints, window):
    """Enter a ball NIS into the sliding ``window`` (ints: [size, filled, next slot,
    detections, ...]); True (window cleared, detection counted) when it is full and its sum
    exceeds ``settings[0]``. The sum runs over the slots in index order (the reference,
    ``gating.BallGate.maneuver``, adds in the same order)."""
    size = ints[0]
    window[ints[2]] = nis
    ints[2] = (ints[2] + 1) % size
    if ints[1] < size:
        ints[1] += 1
    if ints[1] < size:
        return False
    total = 0.0
    for i in range(size):
        total += window[i]
    if not total > settings[0]:
        return False
    ints[1], ints[2] = 0, 0
    ints[3] += 1
    return True


@_jit
def maneuver_entries(var, lag_time, out):
    """out (3,) += the covariance entries [position, position-velocity, velocity] on each axis
    of a velocity step of variance ``var`` taken ``lag_time`` s before: ``var [[t^2, t], [t,
    1]]``."""
    out[0] += var * lag_time * lag_time
    out[1] += var * lag_time
    out[2] += var


@_jit
def inflate_with(P, position_rows, velocity_rows, entries):
    """P (n, n) += ``entries`` [pp, pv, vv] on each axis' (position, velocity) block."""
    for a in range(2):
        p, v = position_rows[a], velocity_rows[a]
        P[p, p] += entries[0]
        P[p, v] += entries[1]
        P[v, p] += entries[1]
        P[v, v] += entries[2]


@_jit
def maneuver_onset(innovations, first, last, nb):
    """The frame after which a velocity step most likely happened, from the ball innovations
    (B, 2; NaN: none) of frames ``first`` .. ``last`` in a ring of ``nb`` slots: for each
    candidate j in ``first - 1`` .. ``last - 1`` the least-squares fit, per axis, of an offset
    plus a ramp ``max(f - j - 1, 0)`` (a velocity step in the prediction of frame j + 1), and the
    j whose fit explains most (the first of equals; ``first - 1`` when no fit is determined).
    The sums run in frame order (``gating.maneuver_onset`` adds in the same order)."""
    best, best_j = -1.0, first - 1
    for j in range(first - 1, last):
        sa, sg, sgg, ex, ey, gx, gy = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for f in range(first, last + 1):
            s = f % nb
            if not np.isnan(innovations[s, 0]):
                g = float(max(f - j - 1, 0))
                sa += 1.0
                sg += g
                sgg += g * g
                ex += innovations[s, 0]
                ey += innovations[s, 1]
                gx += g * innovations[s, 0]
                gy += g * innovations[s, 1]
        det = sa * sgg - sg * sg
        if det > 0.0:
            explained = ((sgg * ex * ex - 2.0 * sg * ex * gx + sa * gx * gx)
                         + (sgg * ey * ey - 2.0 * sg * ey * gy + sa * gy * gy)) / det
            if explained > best:
                best, best_j = explained, j
    return best_j


@_jit
def _declare_refusion(time, anchor_time, nb, m_settings, m_ints, m_flags, m_infl, raw, g_last,
                      g_ints, innovations, bz, bunj, ints, last):
    """A maneuver declared at the ball measurement of frame ``time``: inflate the predictions
    of the frames the velocity step is spread over, make the ball measurements since the frame
    replayed from unjudged again with the gate's state from before the first of them; returns
    that frame (the estimate to replay from is its posterior)."""
    refusion, half = m_ints[6], m_ints[7]
    first = max(time - refusion, 0) + 1  # the oldest frame the step may have happened in
    lo, hi = first, time
    if half >= 0:
        centre = maneuver_onset(innovations, first, time, nb) + 1
        lo, hi = max(centre - half, first), min(centre + half, time)
    share = m_settings[1] / (hi - lo + 1)
    for f in range(lo, hi + 1):
        s = f % nb
        m_flags[s] = True
        maneuver_entries(share, 0.0, m_infl[s])
    start = min(lo - 1, anchor_time)
    restored = False
    for f in range(start + 1, time + 1):
        s = f % nb
        if not np.isnan(raw[s, 0]):
            if not restored:  # the gate as it was before the first of them
                last[0], last[1] = g_last[s, 0], g_last[s, 1]
                ints[1], ints[2], ints[3] = g_ints[s, 0], g_ints[s, 1], g_ints[s, 2]
                restored = True
            bz[s, 5], bz[s, 6] = raw[s, 0], raw[s, 1]
            bunj[s] = True
    return start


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
    m_settings, m_ints, m_window, m_flags = est[24:28]
    m_infl, hx, hP, raw, g_last, g_ints, innov, rejudged = est[28:36]
    steady = ints[5] == 1
    detect = m_ints[0] > 0 and not steady
    refuse = detect and m_ints[6] > 0  # the re-fusion (else the inflation at the frame)
    rows, out, state_row = ints_m[0], ints_m[1], ints_m[2]
    nb = bu.shape[0]
    nh = hx.shape[0]
    if state_row[0] < 0:  # first step: read H once
        _state_rows(H, state_row)
    max_delay = max(robot_delay, ball_delay)
    slot = now % nb
    bu[slot, :] = u
    bz[slot, :] = np.nan
    bunj[slot] = False
    m_flags[slot] = False
    if detect:
        m_infl[slot, :] = 0.0
        raw[slot, :] = np.nan
        innov[slot, :] = np.nan
    ints[0] += 1
    oldest = now - ints[0] + 1
    status = ABSENT
    report[:] = np.nan
    arrival = -1  # the frame of the ball measurement that arrived now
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
            arrival = now - ball_delay
            s = arrival % nb
            bz[s, 5], bz[s, 6] = z_ball[0], z_ball[1]
            bunj[s] = True
            if refuse:
                raw[s, 0], raw[s, 1] = z_ball[0], z_ball[1]
    complete = now - max_delay
    x[:] = ax
    if steady:
        P = aP  # constant: read, never written
    else:
        P[:, :] = aP
    scratch = (A, Kt, L, yw, out)
    # The frame after the anchor is predicted from the anchor alone: the first prediction of
    # the next step repeats it exactly (same anchor, same input), so it is kept (ints[6], [7]).
    anchored = False
    anchor_time = oldest - 1
    rejudge_until = -1  # after a re-fusion: the frames whose ball measurements are judged again
    time = oldest
    while time <= now:
        s = time % nb
        z = bz[s]
        if _state_only_frame(time, now, complete, ints, steady, bunj[s], z):
            _state_only(x, bu[s], linear, ad, bd, targs)
            break
        if steady:
            sparse_affine_step(x, bu[s], row_start, column, value)
        elif time == anchor_time + 1 and ints[6] == 1 and ints[7] == time:
            x[:] = cached_x  # predicted from the same anchor with the same input last step
            P[:, :] = cached_P
        else:
            _transition_into(x, bu[s], linear, ad, bd, targs, F, tscratch)
            propagate(F, P, Q, A, Kt[0])
            if anchored:
                cached_x[:] = x
                cached_P[:, :] = P
                ints[6], ints[7] = 1, time
        anchored = False
        if detect and m_flags[s]:  # a maneuver's inflation of this frame's prediction
            inflate_with(P, state_row[5:7], m_ints[4:6], m_infl[s])
        if bunj[s]:
            # the report is of the measurement that arrived; one judged again uses the scratch
            innovation = report if time == arrival else rejudged
            innovation[0] = z[5] - x[state_row[5]]
            innovation[1] = z[6] - x[state_row[6]]
            innovation[2] = ball_nis(P, innovation, state_row[5:7], R_ball)
            jump_bound = d_max
            first_judgement = time > rejudge_until
            if refuse:  # kept for a re-fusion: the gate before it, its first innovation
                g_last[s, 0], g_last[s, 1] = last[0], last[1]
                g_ints[s, 0], g_ints[s, 1], g_ints[s, 2] = ints[1], ints[2], ints[3]
                if first_judgement:
                    innov[s, 0], innov[s, 1] = innovation[0], innovation[1]
            if (detect and first_judgement
                    and maneuver_detected(innovation[2], m_settings, m_ints, m_window)):
                if refuse:
                    # Re-fusion: back to the estimate of the frame before the step's frames,
                    # their predictions inflated, every frame since replayed with its ball
                    # measurement judged again (without entering the window again).
                    start = _declare_refusion(time, anchor_time, nb, m_settings, m_ints,
                                              m_flags, m_infl, raw, g_last, g_ints, innov, bz,
                                              bunj, ints, last)
                    x[:] = hx[start % nh]
                    P[:, :] = hP[start % nh]
                    anchor_time = start
                    ints[6] = 0  # the cached prior was predicted from another anchor
                    rejudge_until = time
                    time = start + 1
                    continue
                # Inflate, then gate with the inflated covariance: the NIS is evaluated again
                # (the window got the NIS under the model, which is what detects the maneuver);
                # a gate on the old covariance would reject exactly the measurements that
                # showed the maneuver. The report carries the NIS the gate used. The jump test
                # against the prediction (a bound on the innovation that ignores P) is skipped
                # for this measurement for the same reason; the thesis' test against the last
                # accepted measurement does not depend on the estimate and stays.
                m_flags[s] = True
                maneuver_entries(m_settings[1], m_ints[0] * m_settings[2], m_infl[s])
                inflate_with(P, state_row[5:7], m_ints[4:6], m_infl[s])
                innovation[2] = ball_nis(P, innovation, state_row[5:7], R_ball)
                if ints[8] == 1:
                    jump_bound = 0.0
            reason = gate_ball(z[5:7], innovation, time, innovation[2], ints, last, jump_bound,
                               nis_max, max_consecutive)
            if time == arrival:
                status = FUSED if reason == 0 else reason
            if reason != 0:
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
            # the posterior covariance is not needed when the frame is not a new anchor and the
            # next one is predicted without it
            following = (time + 1) % nb
            wanted = time <= complete or not _state_only_frame(
                time + 1, now, complete, ints, steady, bunj[following], bz[following])
            selection_update(x, P, z, rows, run_time(k), R, scratch, wanted)
        if time <= complete:
            ax[:] = x
            if not steady:
                aP[:, :] = P
            if refuse:
                hx[time % nh] = x
                hP[time % nh] = P
            anchor_time = time
            anchored = True
        time += 1
    ints[0] = now - anchor_time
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
    maneuver : ``(window, threshold, velocity_var, period[, refusion_frames, onset_frames])`` of
        the maneuver detection (see ``new_estimator``), or None (off).
    """

    def __init__(self, targs: tuple, Q: np.ndarray, H: np.ndarray, R: np.ndarray,
                 x0: np.ndarray, P0: np.ndarray, robot_delay: int, ball_delay: int,
                 d_max: float | None, nis_max: float | None, max_consecutive: int,
                 steady_state: tuple[np.ndarray, np.ndarray] | None = None,
                 jump_from_prediction: bool = False,
                 maneuver: tuple | None = None) -> None:
        n = Q.shape[0]
        linear = steady_state is not None
        ad, bd = (steady_state[0], steady_state[1]) if linear else (np.zeros((n, n)),
                                                                    np.zeros((n, 5)))
        self._est = new_estimator(x0, P0, max(robot_delay, ball_delay), steady_state=(
            (ad, bd) + steady_state_filter(ad, Q, H, R) if linear else None),
            jump_from_prediction=jump_from_prediction, maneuver=maneuver)
        self._fixed = (robot_delay, ball_delay, linear, np.ascontiguousarray(ad),
                       np.ascontiguousarray(bd),
                       targs, np.ascontiguousarray(Q, dtype=float),
                       np.ascontiguousarray(H, dtype=float), np.ascontiguousarray(R, dtype=float),
                       np.ascontiguousarray(R[5:7, 5:7], dtype=float),
                       0.0 if d_max is None else float(d_max),
                       math.inf if nis_max is None else float(nis_max), int(max_consecutive))
        self._none_robot, self._none_ball = np.zeros(5), np.zeros(2)
        self.frame = 0
        ESTIMATOR.start()

    def step(self, u: np.ndarray, z_robot: np.ndarray | None, z_ball: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray, str, np.ndarray, float]:
        """One frame: (x (n,), P (n, n), ball status name, ball innovation (2,) or (0,), NIS)."""
        self.frame += 1
        if not ESTIMATOR.ready:
            ESTIMATOR.ensure()  # compiled by a neighbour or here, once (the same signature)
        has_robot, has_ball = z_robot is not None, z_ball is not None
        zr = np.ascontiguousarray(z_robot, dtype=float) if has_robot else self._none_robot
        zb = np.ascontiguousarray(z_ball, dtype=float) if has_ball else self._none_ball
        x, P, status = estimator_step(self._est, np.ascontiguousarray(u, dtype=float), zr,
                                      has_robot, zb, has_ball, self.frame, *self._fixed)
        report = self._est[8]
        reached = not math.isnan(report[2])
        return (x.copy(), P.copy(), STATUS_NAMES[status], report[:2].copy() if reached
                else _NO_INNOVATION, float(report[2]))

    @property
    def maneuvers(self) -> int:
        """Maneuvers declared so far."""
        return maneuvers(self._est)


_NO_INNOVATION = np.zeros(0)
_NO_INNOVATION.flags.writeable = False


def step_types() -> tuple:
    """(argument types, return type) of :func:`estimator_step` as the compiled loops call it
    (an estimator of :func:`new_estimator`, C-contiguous float arrays, the transition's
    arguments of ``transition.PlantTransition``, scalars as int64, float64 and booleans; it
    returns x (n,), P (n, n) and the ball status), for ``model.native.KernelByName``."""
    from ballbal.estimation.transition import PlantTransition
    from ballbal.model.params import BallParams, ModelParams

    params = ModelParams(ball=BallParams(name="sample", radius=0.1, mass=1.0, inertia=0.004))
    n = state.n_states(True)
    vector, matrix, square = np.zeros(5), np.zeros((n, 5)), np.zeros((n, n))
    sample = (new_estimator(np.zeros(n), np.eye(n), 1), vector, vector, True, np.zeros(2), True,
              1, 1, 1, False, square, matrix, PlantTransition(params, 0.02).kernel_args,
              square, np.zeros((_M, n)), np.zeros((_M, _M)), np.zeros((2, 2)), 0.1, 1.0, 1)
    returns = types.Tuple((types.float64[::1], types.float64[:, ::1], types.int64))
    return tuple(numba.typeof(value) for value in sample), returns


#: :func:`estimator_step` compiled once for :func:`step_types` and called by name from the
#: compiled loops (``model.native.KernelByName``); :class:`CompiledReplay` waits for the same
#: compilation, so a process and its neighbours on one cache compile the estimator once.
ESTIMATOR = KernelByName(estimator_step, step_types)
