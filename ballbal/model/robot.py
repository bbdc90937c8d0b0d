"""The robot inner loop of the thesis (eq. 2.4-2.8): per axis a triple integrator with state
feedback, so that the plate pose q follows the commanded pose r with unit static gain.

Per axis i, with closed-loop poles p_1, p_2, p_3 (rad/s, real part < 0):

    dddq_i = -k_0 q_i - k_1 dq_i - k_2 ddq_i + k_0 r_i,

where s^3 + k_2 s^2 + k_1 s + k_0 = (s - p_1)(s - p_2)(s - p_3). In the thesis' notation
A_R = A - B K and B_R = B K N with N chosen for unit static gain.
"""

from __future__ import annotations

import numpy as np

from ballbal.model.state import ACCEL, N_AXES, N_ROBOT, POSE, RATE


def axis_gains(poles: np.ndarray) -> np.ndarray:
    """Feedback gains ``[k_0, k_1, k_2]`` of one axis from its three closed-loop poles.

    Parameters
    ----------
    poles : (3,) real or complex-conjugate poles in rad/s, all with negative real part.

    Returns
    -------
    (3,) gains on position, velocity and acceleration.
    """
    poles = np.asarray(poles)
    if poles.shape != (3,):
        raise ValueError(f"an axis needs 3 poles, got shape {poles.shape}")
    coefficients = np.real_if_close(np.poly(poles))  # [1, k_2, k_1, k_0]
    if np.iscomplexobj(coefficients):
        raise ValueError("complex poles must come in conjugate pairs")
    return np.array([coefficients[3], coefficients[2], coefficients[1]], dtype=float)


def gains(poles_per_axis: np.ndarray) -> np.ndarray:
    """Gains of all five axes, shape (5, 3), from poles of shape (5, 3)."""
    poles_per_axis = np.asarray(poles_per_axis)
    if poles_per_axis.shape != (N_AXES, 3):
        raise ValueError(f"poles must have shape (5, 3), got {poles_per_axis.shape}")
    return np.stack([axis_gains(p) for p in poles_per_axis])


def inner_loop_matrices(axis_gain_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The linear robot model ``dq_R = A_R q_R + B_R r`` (eq. 2.7).

    Parameters
    ----------
    axis_gain_table : (5, 3) gains ``[k_0, k_1, k_2]`` per axis.

    Returns
    -------
    A_R : (15, 15), B_R : (15, 5)
    """
    k = np.asarray(axis_gain_table, dtype=float)
    a = np.zeros((N_ROBOT, N_ROBOT))
    b = np.zeros((N_ROBOT, N_AXES))
    eye = np.eye(N_AXES)
    a[POSE, RATE] = eye
    a[RATE, ACCEL] = eye
    a[ACCEL, POSE] = -np.diag(k[:, 0])
    a[ACCEL, RATE] = -np.diag(k[:, 1])
    a[ACCEL, ACCEL] = -np.diag(k[:, 2])
    b[ACCEL, :] = np.diag(k[:, 0])
    return a, b


def jerk(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, r: np.ndarray,
         axis_gain_table: np.ndarray) -> np.ndarray:
    """Plate jerk dddq (5,) of the inner loop for pose, rate, acceleration and command (each (5,))."""
    k = axis_gain_table
    return k[:, 0] * (r - q) - k[:, 1] * dq - k[:, 2] * ddq
