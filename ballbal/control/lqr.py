"""LQR design on the linearised plant: continuous (as the thesis) or discrete at the controller
rate, with a controllability check that names what cannot be controlled, and optional integral
action on the ball position (the thesis' future work, ch. 6).

The cost minimised is

    J = integral (x^T Q x + u^T R u) dt          (continuous)
    J = sum_k (x_k^T Q x_k + u_k^T R u_k)        (discrete, ZOH at the controller rate)

and the control law is u = r - K (x - x_ref) (plus -K_i z for the integral states z).
Solvers: scipy's Riccati solvers (``solve_continuous_are`` / ``solve_discrete_are``), the ones
python-control's ``lqr`` / ``dlqr`` call when slycot is absent, with the same gain and poles
(``tests/control/test_lqr.py`` compares the two). Called directly, they spare every command
that designs (``design``, ``simulate``, ``batch``, ``run``) python-control's import, which
brings scipy.signal and matplotlib.pyplot: 2-3 s of a 10 s ``simulate``'s start here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ballbal.model.state import BALL_POS, state_names

#: The states the controller acts on: the spin sigma is left out (see ``design_states``).
N_DESIGN_STATES = 19


def lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous LQR: gain K (m, n), Riccati solution S (n, n), closed-loop poles E (n,).
    K = R^-1 B^T S with S the stabilising solution of the continuous algebraic Riccati equation;
    E the eigenvalues of A - B K."""
    a, b, q, r = (np.asarray(m, dtype=float) for m in (a, b, q, r))
    s = scipy.linalg.solve_continuous_are(a, b, q, r)
    k = np.linalg.solve(r, b.T @ s)
    return k, s, np.linalg.eigvals(a - b @ k)


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete LQR: gain K (m, n), Riccati solution S (n, n), closed-loop poles E (n,).
    K = (R + B^T S B)^-1 B^T S A with S the stabilising solution of the discrete algebraic
    Riccati equation; E the eigenvalues of A - B K."""
    a, b, q, r = (np.asarray(m, dtype=float) for m in (a, b, q, r))
    s = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = np.linalg.solve(r + b.T @ s @ b, b.T @ s @ a)
    return k, s, np.linalg.eigvals(a - b @ k)


@dataclass(frozen=True)
class UncontrollableMode:
    """An eigenvalue of A that B cannot move, and the states that make up its direction."""

    eigenvalue: complex
    direction: np.ndarray
    states: tuple[str, ...]


def uncontrollable_modes(a: np.ndarray, b: np.ndarray, names: tuple[str, ...],
                         tolerance: float = 1e-9) -> list[UncontrollableMode]:
    """Popov-Belevitch-Hautus test: the eigenvalues lambda with rank [A - lambda I, B] < n.

    Returns each such mode with its left null direction w (w^T [A - lambda I, B] = 0) and the
    names of the states where w has weight (|w_i| > 0.1 max |w|).
    """
    n = a.shape[0]
    modes = []
    scale = max(np.linalg.norm(a, 2), np.linalg.norm(b, 2), 1.0)
    for lam in np.unique(np.round(np.linalg.eigvals(a), 9)):
        pencil = np.hstack([a - lam * np.eye(n), b])
        u, sv, _ = np.linalg.svd(pencil)
        small = np.flatnonzero(sv < tolerance * scale)
        for index in small:
            w = u[:, index]
            weight = np.abs(w)
            states = tuple(names[i] for i in np.flatnonzero(weight > 0.1 * weight.max()))
            modes.append(UncontrollableMode(complex(lam), w, states))
    return modes


def pole_table(poles: np.ndarray, sample_time: float | None = None) -> list[dict[str, float]]:
    """Frequency (rad/s and Hz), damping and time constant of each pole (discrete if ``sample_time``)."""
    rows = []
    for pole in np.asarray(poles, dtype=complex):
        s = np.log(pole) / sample_time if sample_time else pole
        magnitude = abs(s)
        rows.append({
            "real": float(np.real(pole)), "imag": float(np.imag(pole)),
            "frequency_rad_s": float(magnitude), "frequency_hz": float(magnitude / (2 * np.pi)),
            "damping": float(-np.real(s) / magnitude) if magnitude > 0 else 1.0,
            "time_constant_s": float(-1.0 / np.real(s)) if np.real(s) != 0 else float("inf"),
        })
    return rows


def integral_augmentation(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plant augmented with z = integral of the ball position [x_B, y_B]: (n+2, n+2), (n+2, m)."""
    n, m = b.shape
    a_aug = np.zeros((n + 2, n + 2))
    a_aug[:n, :n] = a
    a_aug[n:, :n][:, BALL_POS] = np.eye(2)
    b_aug = np.zeros((n + 2, m))
    b_aug[:n] = b
    return a_aug, b_aug


def design_state_names() -> tuple[str, ...]:
    """Names of the states the gain acts on (the 19 without the spin)."""
    return state_names(False)
