"""Adaptive integration of the plant between control instants: Dormand-Prince 5(4).

The command is held between control instants (zero-order hold), so the plant is smooth there
and jumps only at an instant (the plate's jerk follows the command). The simulation therefore
restarts the integrator at every instant (a fresh first stage, the last step size as the
guess) and, within a frame, chains the steps with the method's first-same-as-last stage.
Steps are clipped to end exactly on the output samples, so a sample is a solution point,
never an interpolation.

Error control: the 4th-order embedded solution estimates each step's local error e; a step is
accepted when ``rms_i(e_i / (tol * max(1, |x_i|, |x_i'|))) <= 1`` (x in SI units: a local
error of ``tol`` m, rad, m/s, ... for states of magnitude below 1), and the next step is
``h * clip(0.9 err^(-1/5), 0.2, 5)`` (no growth right after a rejection). A step shorter than
``MIN_STEP`` s is accepted as it is, so a diverging state (a ball falling off the plate) ends
in a non-finite value for the caller to detect instead of an endless loop.

Shapes: x (n,) with n <= 20, u (5,); the robot gains, model code and parameters are the packed
arguments of ``plant.CompiledModel``.
"""

from __future__ import annotations

import math

from ballbal._numba import numba

from ballbal.model.plant import rhs, rk4_inplace
from ballbal.model.stack import stack_buffer

_jit = numba.njit(cache=True, error_model="numpy")

#: Shortest step (s) the error control may ask for before it accepts a step regardless.
MIN_STEP = 1e-9

# Dormand-Prince 5(4) tableau (Dormand & Prince 1980; Hairer, Norsett & Wanner, table II.5.2)
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# error weights: 5th-order minus embedded 4th-order weights (the 7th stage is f at the new x)
_E1, _E3, _E4 = 71 / 57600, -71 / 16695, 71 / 1920
_E5, _E6, _E7 = -17253 / 339200, 22 / 525, -1 / 40


@_jit
def advance_sample(x, u, h, integrator, substeps, tol, step_size, gains, code, prm, k1, counts):
    """Advance x (n,) in place over one output sample of ``h`` s with u (5,) held: by RK4 in
    ``substeps`` steps (``integrator`` 0) or by :func:`dopri5_hold` (1; ``step_size`` (1,) the
    next step to try, updated, ``k1`` f(x, u) on entry and on return, ``counts`` its steps)."""
    if integrator == 1:
        step_size[0] = dopri5_hold(x, u, h, step_size[0], gains, code, prm, tol, k1, counts)
    else:
        rk4_inplace(x, u, h / substeps, substeps, gains, code, prm)


@_jit
def dopri5_hold(x, u, duration, h, gains, code, prm, tol, k1, counts):
    """Advance x (n,) in place by ``duration`` s with u (5,) held; returns the next step's size.

    ``k1`` (n,) must hold f(x, u) on entry (evaluate it after the input changed) and holds
    f(x, u) at the new x on return, so consecutive calls with the same u chain without an
    extra evaluation. ``h`` is the first step to try (clipped to ``duration``). ``counts``
    (int64 (2,)) is incremented by the accepted and the rejected steps.
    """
    n = x.shape[0]
    k2, k3, k4 = stack_buffer(20)[:n], stack_buffer(20)[:n], stack_buffer(20)[:n]
    k5, k6, k7 = stack_buffer(20)[:n], stack_buffer(20)[:n], stack_buffer(20)[:n]
    y = stack_buffer(20)[:n]
    remaining = duration
    rejected = False
    while remaining > 0.0:
        clipped = h >= remaining * (1.0 - 1e-12)
        step = remaining if clipped else h
        for i in range(n):
            y[i] = x[i] + step * _A21 * k1[i]
        rhs(y, u, gains, code, prm, k2)
        for i in range(n):
            y[i] = x[i] + step * (_A31 * k1[i] + _A32 * k2[i])
        rhs(y, u, gains, code, prm, k3)
        for i in range(n):
            y[i] = x[i] + step * (_A41 * k1[i] + _A42 * k2[i] + _A43 * k3[i])
        rhs(y, u, gains, code, prm, k4)
        for i in range(n):
            y[i] = x[i] + step * (_A51 * k1[i] + _A52 * k2[i] + _A53 * k3[i] + _A54 * k4[i])
        rhs(y, u, gains, code, prm, k5)
        for i in range(n):
            y[i] = x[i] + step * (_A61 * k1[i] + _A62 * k2[i] + _A63 * k3[i] + _A64 * k4[i]
                                  + _A65 * k5[i])
        rhs(y, u, gains, code, prm, k6)
        for i in range(n):
            y[i] = x[i] + step * (_B1 * k1[i] + _B3 * k3[i] + _B4 * k4[i] + _B5 * k5[i]
                                  + _B6 * k6[i])
        rhs(y, u, gains, code, prm, k7)
        err = 0.0
        for i in range(n):
            e = step * (_E1 * k1[i] + _E3 * k3[i] + _E4 * k4[i] + _E5 * k5[i] + _E6 * k6[i]
                        + _E7 * k7[i])
            scale = tol * max(1.0, abs(x[i]), abs(y[i]))
            err += (e / scale) ** 2
        err = math.sqrt(err / n)
        if err <= 1.0 or step <= MIN_STEP:
            for i in range(n):
                x[i] = y[i]
                k1[i] = k7[i]
            remaining = 0.0 if clipped else remaining - step
            counts[0] += 1
            if not math.isfinite(err):  # the state diverged: leave it to the caller
                return step
            factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            if rejected:
                factor = min(factor, 1.0)
            # a step shortened to meet the end says nothing against the longer one tried
            h = max(step * factor, h) if clipped and factor >= 1.0 else step * factor
            rejected = False
        else:
            counts[1] += 1
            factor = max(0.2, 0.9 * err ** -0.2) if math.isfinite(err) else 0.2
            h = step * factor
            rejected = True
    return h
