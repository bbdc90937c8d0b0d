"""The steady-state Kalman filter of the linearised plant: constant gains for Monte Carlo speed.

At the rest point the combined plant is linear and time invariant, and so is its Kalman filter:
the covariance converges to the solution of a discrete algebraic Riccati equation and the gains
become constant. A filter that uses those gains from the start (``estimator.kind:
steady_state``) skips every covariance product: its frame costs two matrix-vector products
instead of the EKF's Jacobian, ``F P F^T`` and Joseph update. It is exact for the linearised
plant once the EKF has converged, and approximate away from the rest point (large tilts, fast
trajectories), where the EKF relinearises. It keeps the same delay replay and ball gate.

The ball's spin about the contact normal (``physical`` model) is not observable at the rest
point (it couples to the ball only through the plate's rates); it is left out of the Riccati
equation and gets no gain, so its estimate is the model's prediction.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ballbal.model import state

#: Measurement patterns with a gain: robot pose only, ball only, both (index = pattern - 1 with
#: pattern = robot present + 2 * ball present).
PATTERNS = ((True, False), (False, True), (True, True))


def steady_state_filter(ad: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted steady-state covariance and the constant gains for each measurement pattern.

    Parameters
    ----------
    ad : (n, n) discrete state matrix over one frame. Q : (n, n) process noise over a frame.
    H : (7, n) output matrix (plate pose rows 0-4, ball rows 5-6). R : (7, 7) measurement noise.

    Returns
    -------
    P : (n, n) the a-priori covariance the filter converges to (the spin's row and column are
        its prior from Q alone, the filter never shrinks it).
    gains : (3, n, 7) gain per ``PATTERNS`` entry; columns of absent outputs are zero.

    Raises
    ------
    ValueError if the Riccati equation has no stabilising solution.
    """
    n = ad.shape[0]
    keep = np.arange(min(n, state.SPIN))  # the spin (index 19) is unobservable at rest
    a, q, h = ad[np.ix_(keep, keep)], Q[np.ix_(keep, keep)], H[:, keep]
    try:
        p_kept = scipy.linalg.solve_discrete_are(a.T, h.T, q, R)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise ValueError(f"no steady-state Kalman filter for this model: {error}") from None
    P = np.array(Q, dtype=float)
    P[np.ix_(keep, keep)] = 0.5 * (p_kept + p_kept.T)
    gains = np.zeros((len(PATTERNS), n, H.shape[0]))
    robot_rows, ball_rows = np.arange(state.OUT_POSE.start, state.OUT_POSE.stop), np.arange(
        state.OUT_BALL.start, state.OUT_BALL.stop)
    for index, (robot, ball) in enumerate(PATTERNS):
        rows = np.concatenate([robot_rows] * robot + [ball_rows] * ball)
        h_s = h[rows]
        s = h_s @ p_kept @ h_s.T + R[np.ix_(rows, rows)]
        gains[index][np.ix_(keep, rows)] = np.linalg.solve(s, h_s @ p_kept).T
    return P, gains
