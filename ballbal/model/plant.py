"""The combined plant: robot inner loop + ball on the plate, one function for every use.

``f(x, u, params)`` is the plant of the simulation, the linearisation, the EKF and the virtual
rig; ``h(x)`` its output. The compiled kernels (``rhs``, ``rk4``, ``jacobians_into``) take the
packed arguments of ``CompiledModel`` so hot loops call them without Python overhead.

The kernels allocate nothing (scratch arrays on the stack, ``stack.py``) and follow numpy's
floating-point rules: a singular state (a ball past the rim of a rounded plate) gives NaN or
inf, never an exception, so an integrator can stop on it.

Shapes: x (n,) with n = params.n_states (19 or 20, see ``state.py``); u (5,); y (7,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from ballbal._numba import numba
import numpy as np
import scipy.linalg

from ballbal.model import robot
from ballbal.model.ball import (JACOBIAN_STATE_INDEX, _accelerations, acceleration_jacobian,
                                ensure_variant)
from ballbal.model.params import ModelParams
from ballbal.model.stack import stack_buffer
from ballbal.model.state import ACCEL, BALL_POS, N_INPUTS, N_OUTPUTS, OUT_BALL, OUT_POSE, POSE

_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _ball_state(x, buffer):
    """The ball part of x as the (5,) [x_B, y_B, dx_B, dy_B, sigma] of ``ball``: a view of x
    with the spin, else ``buffer`` (5,) filled (sigma 0)."""
    if x.shape[0] > 19:
        return x[15:20]
    for i in range(4):
        buffer[i] = x[15 + i]
    buffer[4] = 0.0
    return buffer


@_jit
def rhs(x, u, gains, code, prm, out):
    """Write dx/dt (n,) into ``out`` for state x (n,), input u (5,), robot gains (5, 3).

    Allocation-free (scratch on the stack); ``out`` must not be ``x``."""
    b = _ball_state(x, stack_buffer(5))
    acc0, acc1, acc2 = _accelerations(code, b, x[:15], prm, stack_buffer(12))
    for i in range(5):
        out[i] = x[5 + i]
        out[5 + i] = x[10 + i]
        out[10 + i] = gains[i, 0] * (u[i] - x[i]) - gains[i, 1] * x[5 + i] - gains[i, 2] * x[10 + i]
    out[15] = x[17]
    out[16] = x[18]
    out[17] = acc0
    out[18] = acc1
    if x.shape[0] > 19:
        out[19] = acc2


@_jit
def rk4_inplace(x, u, h, steps, gains, code, prm):
    """Advance x (n,) in place by ``steps`` RK4 steps of ``h`` s each with u (5,) held.

    Allocation-free: the stages live on the stack (n <= 20)."""
    n = x.shape[0]
    k1, k2 = stack_buffer(20)[:n], stack_buffer(20)[:n]
    k3, k4, y = stack_buffer(20)[:n], stack_buffer(20)[:n], stack_buffer(20)[:n]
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
def rk4(x, u, dt, substeps, gains, code, prm):
    """State (n,) after ``dt`` seconds of constant input u (zero-order hold), by RK4 in
    ``substeps`` steps (a new array; x is unchanged)."""
    y = x.copy()
    rk4_inplace(y, u, dt / substeps, substeps, gains, code, prm)
    return y


@_jit
def jacobians_into(x, gains, code, prm, a_out, b_out):
    """Write df/dx into a_out (n, n) and df/du into b_out (n, 5). Allocation-free."""
    n = x.shape[0]
    a_out[:, :] = 0.0
    b_out[:, :] = 0.0
    for i in range(5):
        a_out[i, 5 + i] = 1.0
        a_out[5 + i, 10 + i] = 1.0
        a_out[10 + i, i] = -gains[i, 0]
        a_out[10 + i, 5 + i] = -gains[i, 1]
        a_out[10 + i, 10 + i] = -gains[i, 2]
        b_out[10 + i, i] = gains[i, 0]
    a_out[15, 17] = 1.0
    a_out[16, 18] = 1.0
    b = _ball_state(x, stack_buffer(5))
    jac = stack_buffer(3 * 17).reshape((3, 17))
    acceleration_jacobian(code, b, x[:15], prm, jac)
    rows = 3 if n > 19 else 2
    for r in range(rows):
        for j in range(17):
            col = JACOBIAN_STATE_INDEX[j]
            if col < n:
                a_out[17 + r, col] += jac[r, j]


@_jit
def affine_into(a, x, b, u, out):
    """out (n,) <- a x + b u for a (n, n), x (n,), b (n, m), u (m,): a discrete linear model's
    step, allocation-free; out must not be x. Each row is summed in column order, x's columns
    then u's (as ``sparse_step.sparse_affine_step``: the zeros it skips add nothing)."""
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[i, j] * x[j]
        for j in range(u.shape[0]):
            acc += b[i, j] * u[j]
        out[i] = acc


@_jit
def ball_on_plate(x, bound):
    """True while the state x (n,) is finite and the ball's centre lies within +-bound (m) in
    x_B and y_B: the stop of ``simulate``'s loop and of ``ballbal.gym``."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return abs(x[15]) <= bound and abs(x[16]) <= bound  # x_B, y_B (``state.BALL_POS``)


@numba.njit(cache=True, parallel=True)
def rhs_batch(xs, us, gains, code, prm, out):
    """Row-wise ``rhs`` for a batch: xs (k, n), us (k, 5) -> out (k, n), on all cores."""
    for i in numba.prange(xs.shape[0]):
        rhs(xs[i], us[i], gains, code, prm, out[i])


@dataclass(frozen=True)
class CompiledModel:
    """The packed arguments of the compiled kernels for one ``ModelParams``."""

    params: ModelParams

    @cached_property
    def gains(self) -> np.ndarray:
        """(5, 3) robot inner-loop gains."""
        return self.params.robot_gains

    @cached_property
    def vector(self) -> np.ndarray:
        """(10,) packed physical parameters and plant-only terms (``ModelParams.vector``)."""
        return self.params.vector

    @property
    def code(self) -> int:
        """Model variant and plate shape as an integer (its generated code compiled)."""
        return ensure_variant(self.params)

    @property
    def n_states(self) -> int:
        return self.params.n_states


def compiled(params: ModelParams) -> CompiledModel:
    """Packed kernel arguments for ``params``."""
    return CompiledModel(params)


def f(x: np.ndarray, u: np.ndarray, params: ModelParams | CompiledModel) -> np.ndarray:
    """The plant dx/dt = f(x, u).

    Parameters
    ----------
    x : (n,) state, or (k, n) for a batch of states.
    u : (5,) commanded plate pose, or (k, 5).
    params : model parameters (or their ``CompiledModel``, faster in loops).

    Returns
    -------
    dx/dt of the shape of ``x``.
    """
    model = params if isinstance(params, CompiledModel) else CompiledModel(params)
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    _check_state(x, model.n_states)
    out = np.empty_like(x)
    if x.ndim == 1:
        rhs(x, u, model.gains, model.code, model.vector, out)
    else:
        rhs_batch(x, np.broadcast_to(u, (x.shape[0], N_INPUTS)).copy(), model.gains, model.code,
                  model.vector, out)
    return out


def h(x: np.ndarray) -> np.ndarray:
    """Output y (7,): the plate pose q (5) and the ball position [x_B, y_B] (2) in P."""
    x = np.asarray(x, dtype=float)
    y = np.empty(x.shape[:-1] + (N_OUTPUTS,))
    y[..., OUT_POSE] = x[..., POSE]
    y[..., OUT_BALL] = x[..., BALL_POS]
    return y


def output_matrix(n_states: int) -> np.ndarray:
    """C (7, n) with y = C x (h is linear)."""
    c = np.zeros((N_OUTPUTS, n_states))
    c[OUT_POSE, POSE] = np.eye(5)
    c[OUT_BALL, BALL_POS] = np.eye(2)
    return c


def jacobians(x: np.ndarray, u: np.ndarray, params: ModelParams | CompiledModel) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians A = df/dx (n, n) and B = df/du (n, 5) at (x, u)."""
    model = params if isinstance(params, CompiledModel) else CompiledModel(params)
    x = np.asarray(x, dtype=float)
    _check_state(x, model.n_states)
    a = np.empty((model.n_states, model.n_states))
    b = np.empty((model.n_states, N_INPUTS))
    jacobians_into(x, model.gains, model.code, model.vector, a, b)
    return a, b


def step(x: np.ndarray, u: np.ndarray, dt: float, params: ModelParams | CompiledModel,
         substeps: int = 4) -> np.ndarray:
    """State (n,) after ``dt`` s with the input held constant (zero-order hold), RK4."""
    model = params if isinstance(params, CompiledModel) else CompiledModel(params)
    x = np.asarray(x, dtype=float)
    _check_state(x, model.n_states)
    return rk4(x, np.asarray(u, dtype=float), float(dt), int(substeps), model.gains, model.code,
               model.vector)


def equilibrium(params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """The rest point of the linearisation: everything zero (plate level at the origin)."""
    return np.zeros(params.n_states), np.zeros(N_INPUTS)


def linearize(params: ModelParams, x0: np.ndarray | None = None, u0: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous linear model (A, B, C, D) of f and h about (x0, u0), default the rest point."""
    xe, ue = equilibrium(params)
    x0 = xe if x0 is None else np.asarray(x0, dtype=float)
    u0 = ue if u0 is None else np.asarray(u0, dtype=float)
    a, b = jacobians(x0, u0, params)
    return a, b, output_matrix(params.n_states), np.zeros((N_OUTPUTS, N_INPUTS))


def discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: (A_d (n, n), B_d (n, m)) for sample time dt (s)."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a * dt
    block[:n, n:] = b * dt
    phi = scipy.linalg.expm(block)
    return np.ascontiguousarray(phi[:n, :n]), np.ascontiguousarray(phi[:n, n:])


def robot_matrices(params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """(A_R (15, 15), B_R (15, 5)) of the robot inner loop alone."""
    return robot.inner_loop_matrices(params.robot_gains)


def _check_state(x: np.ndarray, n: int) -> None:
    if x.shape[-1] != n:
        raise ValueError(f"state must have {n} entries for this model, got shape {x.shape}")


__all__ = ["f", "h", "jacobians", "step", "linearize", "discretize", "output_matrix",
           "equilibrium", "compiled", "CompiledModel", "rhs", "rk4", "rk4_inplace", "jacobians_into",
           "rhs_batch", "affine_into", "robot_matrices", "ACCEL"]
