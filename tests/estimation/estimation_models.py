"""Small models with known answers for the estimator tests."""

from __future__ import annotations

import numpy as np

from ballbal.estimation.delay import FilterModel

DT = 0.02


def constant_velocity(dt: float = DT, q: float = 0.5, r: float = 0.05) -> FilterModel:
    """2-D constant-velocity target [x, y, vx, vy] with position measurements.

    Process noise: white acceleration of spectral density q^2 (exact discretisation).
    Measurement rows: [x, y] (robot-like channel 0) and [x + y, x - y] (channel 1).
    """
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    G = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q = np.zeros((4, 4))
    for axis in range(2):
        idx = np.ix_([axis, axis + 2], [axis, axis + 2])
        Q[idx] = q**2 * G
    H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [1.0, 1.0, 0, 0], [1.0, -1.0, 0, 0]])
    B = np.array([[0.0, 0], [0, 0], [dt, 0], [0, dt]])

    def transition(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return F @ x + B @ u, F

    return FilterModel(transition, None, H, Q, r**2 * np.eye(4))


def pendulum(dt: float = DT, q: float = 0.05, r: float = 0.02) -> FilterModel:
    """Damped pendulum [theta, omega], torque input, measured [sin theta, cos theta]."""
    g_over_l, damping = 9.81, 0.2

    def transition(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta, omega = x
        x_next = np.array([theta + dt * omega,
                           omega + dt * (-g_over_l * np.sin(theta) - damping * omega + u[0])])
        F = np.array([[1.0, dt], [-dt * g_over_l * np.cos(theta), 1.0 - dt * damping]])
        return x_next, F

    def h(x: np.ndarray) -> np.ndarray:
        return np.array([np.sin(x[0]), np.cos(x[0])])

    def H(x: np.ndarray) -> np.ndarray:
        return np.array([[np.cos(x[0]), 0.0], [-np.sin(x[0]), 0.0]])

    Q = np.diag([1e-8, (q * dt) ** 2])
    return FilterModel(transition, h, H, Q, r**2 * np.eye(2))


def matrix_sqrt(C: np.ndarray) -> np.ndarray:
    """L with L L^T = C for a symmetric positive semi-definite C (n, n)."""
    w, V = np.linalg.eigh(C)
    return V * np.sqrt(np.clip(w, 0.0, None))


def simulate(model: FilterModel, x0: np.ndarray, inputs: np.ndarray,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Truth (k, n) and measurements (k, m) of ``model`` with its own noise, frames 1..k."""
    n, m = model.n_states, model.n_outputs
    Lq, Lr = matrix_sqrt(model.Q), matrix_sqrt(model.R)
    x = np.array(x0, dtype=float)
    xs, zs = [], []
    for u in inputs:
        x = model.transition(x, u)[0] + Lq @ rng.standard_normal(n)
        xs.append(x)
        zs.append(model.output(x) + Lr @ rng.standard_normal(m))
    return np.array(xs), np.array(zs)


