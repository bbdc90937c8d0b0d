"""The combined plant over one camera frame as the EKF's transition: the state and its Jacobian.

:class:`PlantTransition` is the ``(x, u) -> (x_next, F)`` callable of the generic EKF steps;
:func:`plant_step_into` is the same computation writing into the caller's arrays, for compiled
loops (``replay_kernel``) that must not allocate per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

from ballbal._numba import numba
import numpy as np

from ballbal.estimation import ekf
from ballbal.model import plant, state
from ballbal.model.params import ModelParams


@numba.njit(cache=True)
def plant_step_kernel(x, u, dt, substeps, gains, code, prm, T_robot, F_robot):  # pragma: no cover
    """(x_next (n,), F (n, n)) of ``PlantTransition``: see :func:`plant_step_into`."""
    n = x.shape[0]
    x_next = np.empty(n)
    F = np.empty((n, n))
    plant_step_into(x, u, dt, substeps, gains, code, prm, T_robot, F_robot, x_next, F,
                    transition_scratch(n))
    return x_next, F


@numba.njit(cache=True)
def transition_scratch(n):  # pragma: no cover - compiled
    """Scratch arrays of :func:`plant_step_into` for n states."""
    r = n - state.N_ROBOT
    return np.empty((n, n)), np.empty((n, 5)), np.empty(n), np.empty((2, r, n))


@numba.njit(cache=True)
def _times_plant_jacobian(X, A, gains, out):  # pragma: no cover - compiled
    """out (k, n) <- X (k, n) @ A for the plant's A = df/dx (``plant.jacobians_into``).

    A's rows are known but for the ball accelerations: the robot chain (pose' = rate,
    rate' = acceleration, acceleration' = -k0 pose - k1 rate - k2 acceleration per axis, ``gains``
    (5, 3)), the ball position' = its velocity, then dense rows from ``BALL_VEL`` on.
    """
    n = A.shape[0]
    p, v, a = state.POSE.start, state.RATE.start, state.ACCEL.start
    ball, ball_vel = state.BALL_POS.start, state.BALL_VEL.start
    for i in range(X.shape[0]):
        x = X[i]
        o = out[i]
        for c in range(n):
            o[c] = 0.0
        for axis in range(state.N_AXES):
            o[v + axis] += x[p + axis]
            o[a + axis] += x[v + axis]
            w = x[a + axis]
            o[p + axis] -= gains[axis, 0] * w
            o[v + axis] -= gains[axis, 1] * w
            o[a + axis] -= gains[axis, 2] * w
        o[ball_vel] += x[ball]
        o[ball_vel + 1] += x[ball + 1]
        for j in range(ball_vel, n):  # no test for zeros: a branch here stops vectorisation
            w = x[j]
            row = A[j]
            for c in range(n):
                o[c] += w * row[c]


@numba.njit(cache=True)
def plant_step_into(x, u, dt, substeps, gains, code, prm, T_robot, F_robot, x_next, F,
                    scratch):  # pragma: no cover - compiled
    """Write the plant's RK4 step over the frame into x_next (n,) and its Jacobian into F (n, n).

    ``scratch`` is ``transition_scratch(n)``; nothing else is allocated for ``substeps == 1``.
    """
    A, B, mid, terms = scratch
    n = x.shape[0]
    r = T_robot.shape[0]
    x_next[:] = x
    plant.rk4_inplace(x_next, u, dt / substeps, substeps, gains, code, prm)
    for i in range(n):
        mid[i] = 0.5 * (x[i] + x_next[i])
    plant.jacobians_into(mid, gains, code, prm, A, B)
    # One RK4 step of the linearised system is T = sum_k (A h)^k / k!, k <= 4. The robot rows of
    # T are constant (T_robot); the ball rows follow from rows_B(A^k) = rows_B(A^(k-1)) A.
    h = dt / substeps
    term, following = terms[0], terms[1]
    nb = n - r
    for i in range(nb):
        for c in range(n):
            term[i, c] = A[r + i, c] * h
            F[r + i, c] = term[i, c]
        F[r + i, r + i] += 1.0
    for k in range(2, 5):
        _times_plant_jacobian(term, A, gains, following)
        scale = h / k
        for i in range(nb):
            for c in range(n):
                following[i, c] *= scale
                F[r + i, c] += following[i, c]
        term, following = following, term
    if substeps > 1:
        T = np.zeros((n, n))
        T[:r, :r] = T_robot
        T[r:] = F[r:]
        F_ball = np.ascontiguousarray(F[r:])
        for _ in range(substeps - 1):
            F_ball = F_ball @ T
        F[r:] = F_ball
    F[:r, :r] = F_robot
    F[:r, r:] = 0.0


@numba.njit(cache=True)
def _plant_frame(x, P, u, z, Q, H, R, dt, substeps, gains, code, prm, T_robot,
                 F_robot):  # pragma: no cover - compiled
    x_pred, F = plant_step_kernel(x, u, dt, substeps, gains, code, prm, T_robot, F_robot)
    P_pred = ekf.propagate_covariance_kernel(F, P, Q)
    x_post, P_post, _, _, _, ok = ekf.masked_update_kernel(x_pred, P_pred, z, H @ x_pred, H, R,
                                                           np.isfinite(z))
    if not ok:
        return x_pred, P_pred
    return x_post, P_post


@dataclass(frozen=True)
class PlantTransition:
    """The combined plant over one frame as an EKF transition ``(x, u) -> (x_next, F)``.

    ``x_next`` is the plant's RK4 step (``plant.rk4``, ``substeps`` steps per frame, zero-order
    hold; one step of 20 ms follows a 0.1 m pose step within 0.05 mm, far below the pose noise).
    ``F`` is the Jacobian of that RK4 map with the analytic ``A = df/dx`` frozen at the frame's
    midpoint ``(x + x_next) / 2``: exact for the robot rows (the inner loop is linear, they are
    constant), and for the ball rows up to the change of A within the frame (second order).

    Attributes
    ----------
    params : plant parameters. dt : frame time (s). substeps : RK4 steps per frame.
    """

    params: ModelParams
    dt: float
    substeps: int = 1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0 s, got {self.dt!r}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps!r}")
        c = plant.compiled(self.params)
        a_robot, _ = plant.robot_matrices(self.params)
        h = self.dt / self.substeps
        stage = np.eye(state.N_ROBOT)
        t_robot = np.eye(state.N_ROBOT)
        for k in range(1, 5):
            stage = stage @ a_robot * (h / k)
            t_robot = t_robot + stage
        object.__setattr__(self, "kernel_args", (float(self.dt), int(self.substeps), c.gains, c.code,
                                           c.vector, t_robot,
                                           np.linalg.matrix_power(t_robot, self.substeps)))

    def __call__(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_next (n,), F (n, n)) for state x (n,) and input u (5,) held over the frame."""
        return plant_step_kernel(x, u, *self.kernel_args)

    def fused(self, Q: np.ndarray, H: np.ndarray, R: np.ndarray):
        """``(x, P, u, z) -> (x, P)``: ``ekf.predict`` with this transition, then ``ekf.update``
        with the linear output ``H`` (m, n), in one compiled call (NaN rows of z absent)."""
        args = self.kernel_args

        def predict_update(x, P, u, z):
            return _plant_frame(x, P, u, z, Q, H, R, *args)
        return predict_update
