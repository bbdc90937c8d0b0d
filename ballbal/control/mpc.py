"""Constrained model predictive control on the linearised plant (the thesis' future work, 3.3).

At each controller instant it solves, for deviations from the reference (x - x_ref, u - r),

    min  sum_{k<N} (x_k^T Q x_k + u_k^T R u_k) + x_N^T S x_N
    s.t. x_{k+1} = A_d x_k + B_d u_k,   x_0 = current estimate,
         |r_alpha + u_k[alpha]| <= max_tilt        (commanded tilt, absolute)
         |alpha_ref + x_k[alpha]| <= max_tilt      (plate tilt, k >= 1)
         |x_k[ddx_P, ddy_P, ddz_P]| <= max_acceleration   (plate acceleration, k >= 1)

with S the discrete LQR's Riccati solution, so that without active constraints the first move
equals the LQR's (a test checks it). The QP is sparse (states and inputs as variables) and is
solved by OSQP with warm starts; only the bounds change from one instant to the next. State
constraints start at k = 1 so the problem stays feasible whatever the current state; if OSQP
still fails, or the solve misses its :class:`SolveDeadline`, the LQR move clipped to the tilt
bound is returned and the failure counted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sparse

from ballbal.model.state import ACCEL, POSE

_TILT = np.array([3, 4])  # alpha_x, alpha_y within the pose / input vector
_LINEAR_ACCEL = np.arange(ACCEL.start, ACCEL.start + 3)
_TILT_STATES = np.arange(POSE.start + 3, POSE.start + 5)


@dataclass(frozen=True)
class MpcSettings:
    """Horizon (steps) and the bounds (SI): tilt (rad), plate linear acceleration (m/s^2)."""

    horizon: int = 25
    max_tilt: float = 0.15
    max_acceleration: float = 5.0

    def __post_init__(self) -> None:
        if not 1 <= self.horizon <= 500:
            raise ValueError(f"horizon: must lie in [1, 500] steps, got {self.horizon!r}")
        if not self.max_tilt > 0:
            raise ValueError(f"max_tilt: must be > 0 rad, got {self.max_tilt!r}")
        if not self.max_acceleration > 0:
            raise ValueError(f"max_acceleration: must be > 0 m/s^2, got {self.max_acceleration!r}")


@dataclass(frozen=True)
class SolveDeadline:
    """How long one solve may take: ``seconds`` on ``clock`` (s, monotonic).

    On the wall clock (``time.monotonic``, the default) OSQP itself stops iterating at the
    deadline: a real-time loop never waits longer. On another clock, a simulated rig's that
    stands still while the loop computes, the solve runs to its end and is late only if
    ``clock`` advanced by more than ``seconds`` meanwhile, so that how busy the machine is
    never decides a move.
    """

    seconds: float
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"seconds: must be > 0, got {self.seconds!r}")

    @property
    def on_wall_clock(self) -> bool:
        return self.clock is time.monotonic


class ModelPredictiveController:
    """Sparse MPC solved by OSQP; ``move`` returns the input deviation for one instant.

    Parameters
    ----------
    a_d, b_d : (n, n), (n, m) discrete model (ZOH) of the deviations.
    q, r : (n, n), (m, m) stage weights; s : (n, n) terminal weight (the DARE solution).
    gain : (m, n) the LQR gain, for the fallback.
    settings : horizon and bounds.
    deadline : how long a solve may take (None: no limit); a solve cut short or late counts as
        a failure and gives the fallback move (a real-time loop's deadline).
    tolerance : OSQP's absolute and relative tolerance.
    """

    def __init__(self, a_d: np.ndarray, b_d: np.ndarray, q: np.ndarray, r: np.ndarray,
                 s: np.ndarray, gain: np.ndarray, settings: MpcSettings,
                 deadline: SolveDeadline | None = None, tolerance: float = 1e-6) -> None:
        import osqp  # imported here: configs name MpcSettings without needing the solver

        n, m = b_d.shape
        horizon = settings.horizon
        self.n, self.m, self.horizon, self.settings = n, m, horizon, settings
        self.gain = gain
        self.failures = 0
        self.deadline = deadline
        n_x, n_u = n * (horizon + 1), m * horizon
        cost = sparse.block_diag([sparse.kron(sparse.eye(horizon), q), s,
                                  sparse.kron(sparse.eye(horizon), r)], format="csc")
        dynamics_x = (sparse.kron(sparse.eye(horizon + 1), -sparse.eye(n))
                      + sparse.kron(sparse.eye(horizon + 1, k=-1), a_d))
        dynamics_u = sparse.kron(sparse.vstack([sparse.csc_matrix((1, horizon)), sparse.eye(horizon)]), b_d)
        equality = sparse.hstack([dynamics_x, dynamics_u])
        rows = []
        # commanded tilt on every input
        select_u = sparse.csc_matrix((np.ones(2), (np.arange(2), _TILT)), shape=(2, m))
        rows.append(sparse.hstack([sparse.csc_matrix((2 * horizon, n_x)),
                                   sparse.kron(sparse.eye(horizon), select_u)]))
        # plate tilt and linear acceleration on states 1..N
        picked = np.concatenate([_TILT_STATES, _LINEAR_ACCEL])
        select_x = sparse.csc_matrix((np.ones(len(picked)), (np.arange(len(picked)), picked)), shape=(len(picked), n))
        shift = sparse.hstack([sparse.csc_matrix((horizon, 1)), sparse.eye(horizon)])
        rows.append(sparse.hstack([sparse.kron(shift, select_x), sparse.csc_matrix((len(picked) * horizon, n_u))]))
        constraints = sparse.vstack([equality, *rows], format="csc")
        self._n_eq = equality.shape[0]
        self._picked = len(picked)
        lower, upper = self._bounds(np.zeros(n), np.zeros(m), np.zeros(2))
        self._solver = osqp.OSQP()
        self._solver.setup(cost, np.zeros(n_x + n_u), constraints, lower, upper, warm_starting=True,
                           verbose=False, eps_abs=tolerance, eps_rel=tolerance, max_iter=4000,
                           polishing=False, **({"time_limit": deadline.seconds}
                                               if deadline is not None and deadline.on_wall_clock
                                               else {}))
        self._n_x = n_x

    def _bounds(self, x0: np.ndarray, r: np.ndarray, tilt_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        settings, horizon = self.settings, self.horizon
        eq = np.zeros(self._n_eq)
        eq[: self.n] = -x0
        tilt_u_low = np.tile(-settings.max_tilt - r[_TILT], horizon)
        tilt_u_high = np.tile(settings.max_tilt - r[_TILT], horizon)
        state_low = np.tile(np.concatenate([-settings.max_tilt - tilt_ref, np.full(3, -settings.max_acceleration)]), horizon)
        state_high = np.tile(np.concatenate([settings.max_tilt - tilt_ref, np.full(3, settings.max_acceleration)]), horizon)
        return (np.concatenate([eq, tilt_u_low, state_low]), np.concatenate([eq, tilt_u_high, state_high]))

    def move(self, x_dev: np.ndarray, r: np.ndarray, tilt_ref: np.ndarray | None = None) -> np.ndarray:
        """Input deviation u_0 (m,) for the state deviation x_dev (n,) and reference command r (5,).

        ``tilt_ref`` (2,) is the reference plate tilt (default: the commanded tilt in ``r``).
        The commanded tilt r + u_0 is clipped to the bound (the solver meets it only to its
        tolerance); a failed solve gives the LQR move, clipped the same way.
        """
        tilt_ref = r[_TILT] if tilt_ref is None else tilt_ref
        lower, upper = self._bounds(x_dev, r, tilt_ref)
        self._solver.update(l=lower, u=upper)
        started = self.deadline.clock() if self.deadline is not None else None
        result = self._solver.solve(raise_error=False)
        late = started is not None and self.deadline.clock() - started > self.deadline.seconds
        if result.info.status_val in (1, 2) and not late:  # solved, solved inaccurate
            move = np.array(result.x[self._n_x: self._n_x + self.m])
        else:
            self.failures += 1
            move = -self.gain @ x_dev
        bound = self.settings.max_tilt
        move[_TILT] = np.clip(move[_TILT] + r[_TILT], -bound, bound) - r[_TILT]
        return move


def mpc_command(mpc: ModelPredictiveController, x: np.ndarray, x_ref: np.ndarray,
                r: np.ndarray) -> np.ndarray:
    """Plate pose command u (5,) = r + the MPC's move, for the estimate ``x`` and reference
    state ``x_ref`` (each (n,) in ``model/state.py`` order; the design's states first) and the
    reference command ``r`` (5,); the reference tilt is the reference state's."""
    n = mpc.n
    return r + mpc.move(x[:n] - x_ref[:n], r, x_ref[_TILT_STATES])


def mpc_for_design(params, design, settings: MpcSettings,
                   deadline: SolveDeadline | None = None,
                   tolerance: float = 1e-6) -> ModelPredictiveController:
    """The MPC with the stage weights, rate and terminal cost of an LQR ``design``.

    Parameters
    ----------
    params : ModelParams of the plant the design was made for.
    design : a discrete or continuous ``Design`` (its Q, R and sample time are used).
    deadline, tolerance : see :class:`ModelPredictiveController`.
    """
    from ballbal.control import lqr
    from ballbal.control.design import weight_matrices
    from ballbal.model import plant

    a, b, _, _ = plant.linearize(params)
    n = lqr.N_DESIGN_STATES
    a_d, b_d = plant.discretize(a[:n, :n], b[:n], design.sample_time)
    q, r = weight_matrices(design.state_weights, design.input_weights)
    gain, s, _ = lqr.dlqr(a_d, b_d, q, r)
    return ModelPredictiveController(a_d, b_d, q, r, s, gain, settings, deadline, tolerance)
