"""The ball on the plate: accelerations (compiled from the sympy derivation), geometry, energy.

The equations are derived once in ``derive.py``; this module dispatches to the generated code
(compiled by numba) for the model variant and plate shape, and adds the geometry a user needs:
where the ball is in W, how fast it spins, its energy.

Ball state ``b`` (5,): [x_B, y_B, dx_B, dy_B, sigma] (sigma ignored by the ``thesis`` model);
plate state ``pl`` (15,): [q, dq, ddq] as in ``state.py``; parameters ``prm`` (10,):
``ModelParams.vector``.

Plant-only disturbance terms (``PlantDisturbance``, prm[6:10]) are forces F on the ball's centre,
parallel to the plate, in P: a constant force, viscous damping -c v and a rolling resistance
-c_rr m_B g v / sqrt(|v|^2 + v_s^2) (v = [dx_B, dy_B], v_s = ``ROLLING_SPEED_SCALE``). A ball
rolling without slip answers such a force with the extra acceleration F / (m_B + I_B / r_B^2)
(= zeta F / m_B) and an unchanged spin about the normal: exact on the flat plate for both
models (Newton-Euler: the contact torque r_B n x F; Lagrange: the generalised force F), the
small-angle approximation (n ~ e_z) on the rounded plate. The rolling resistance's normal force
is taken as m_B g (level, unaccelerated plate). The terms are added to the rigid-body solution,
and skipped when all four parameters are zero, so an undisturbed model is bit for bit the
generated one.
"""

from __future__ import annotations

from typing import Any

from ballbal._numba import numba
import numpy as np

from ballbal.model import _generated as gen
from ballbal.model.native import SharedTable
from ballbal.model.params import ModelParams
from ballbal.model.stack import stack_buffer

_jit = numba.njit(cache=True, error_model="numpy")

#: The generated functions by ``ModelParams.model_code`` (physical, thesis x flat, rounded),
#: compiled when a variant is first used (``ensure_variant``) and called through a table
#: (``native``): the kernels below link no copy of them.
_NAMES = tuple(f"{v}_{s}" for v in ("physical", "thesis") for s in ("flat", "rounded"))
_SYSTEMS = SharedTable("ball_system", tuple(getattr(gen, f"{n}_system") for n in _NAMES))
_JACOBIANS = SharedTable("ball_jac", tuple(getattr(gen, f"{n}_jac") for n in _NAMES))
_system_at, _jacobian_at = _SYSTEMS.call, _JACOBIANS.call


def ensure_variant(params: ModelParams) -> int:
    """``params.model_code``, with the generated functions of that variant compiled (or loaded
    from the cache): every code handed to the kernels comes from here."""
    code = params.model_code
    _SYSTEMS.ensure(code)
    _JACOBIANS.ensure(code)
    return code


#: Arguments of the generated Jacobians, as indices into the combined state (spin: 19).
JACOBIAN_STATE_INDEX = np.array([15, 16, 17, 18, 19, 3, 4, 8, 9, 13, 14, 5, 6, 7, 10, 11, 12])
N_JACOBIAN_COLUMNS = len(JACOBIAN_STATE_INDEX)

#: Speed v_s (m/s) that smooths the rolling resistance at rest: its force is
#: -c_rr m_B g v / sqrt(|v|^2 + v_s^2), the full c_rr m_B g for |v| >> v_s, a linear damping
#: c_rr m_B g / v_s near rest, so an integrator sees a smooth right-hand side.
ROLLING_SPEED_SCALE = 1e-3


@_jit
def _system(code, b, pl, prm, a, out):
    _system_at(code, b, pl, prm, a, out)


@_jit
def _residual_jacobian(code, b, pl, prm, a, out):
    _jacobian_at(code, b, pl, prm, a, out)


@_jit
def _solve3(m, r0, r1, r2):
    """M^-1 r as a tuple (3 floats) for M (9,) row-major, by Cramer's rule (M is well
    conditioned here)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]
    c0 = a4 * a8 - a5 * a7
    c1 = a5 * a6 - a3 * a8
    c2 = a3 * a7 - a4 * a6
    inv_det = 1.0 / (a0 * c0 + a1 * c1 + a2 * c2)
    return ((c0 * r0 + (a2 * a7 - a1 * a8) * r1 + (a1 * a5 - a2 * a4) * r2) * inv_det,
            (c1 * r0 + (a0 * a8 - a2 * a6) * r1 + (a2 * a3 - a0 * a5) * r2) * inv_det,
            (c2 * r0 + (a1 * a6 - a0 * a7) * r1 + (a0 * a4 - a1 * a3) * r2) * inv_det)


@_jit
def _rigid_accelerations(code, b, pl, prm, system):
    """[ddx_B, ddy_B, dsigma] of the generated model alone (no disturbance) as a tuple, with M
    and c of the residual left in system (12,)."""
    # the residual's M and c do not depend on the accelerations: any (3,) array stands for them
    _system(code, b, pl, prm, system, system)
    return _solve3(system, -system[9], -system[10], -system[11])


@_jit
def _disturbed(prm):
    """True when any plant-only term (prm[6:10]) acts."""
    return prm[6] != 0.0 or prm[7] != 0.0 or prm[8] != 0.0 or prm[9] != 0.0


@_jit
def _disturbance(b, prm):
    """Extra accelerations of the plant-only forces and their derivatives w.r.t. the velocity.

    Returns
    -------
    (a_x, a_y, da_x/dv_x, da_x/dv_y, da_y/dv_x, da_y/dv_y) in m/s^2 and 1/s: F / (m + I / r^2)
    for F = [F_x, F_y] - c v - c_rr m g v / s, s = sqrt(|v|^2 + v_s^2), v = b[2:4].
    """
    r, m, inertia, g = prm[0], prm[1], prm[2], prm[3]
    fx, fy, damping, resistance = prm[6], prm[7], prm[8], prm[9]
    vx, vy = b[2], b[3]
    inv_mass = 1.0 / (m + inertia / (r * r))
    # rolling resistance k v / s with k = c_rr m g: d(k v_i / s)/dv_j = k (delta_ij s^2 - v_i v_j) / s^3
    k = resistance * m * g
    s2 = vx * vx + vy * vy + ROLLING_SPEED_SCALE * ROLLING_SPEED_SCALE
    k_s = k / np.sqrt(s2)
    k_s3 = k_s / s2
    drag = damping + k_s
    return ((fx - drag * vx) * inv_mass, (fy - drag * vy) * inv_mass,
            -(drag - k_s3 * vx * vx) * inv_mass, k_s3 * vx * vy * inv_mass,
            k_s3 * vx * vy * inv_mass, -(drag - k_s3 * vy * vy) * inv_mass)


@_jit
def _accelerations(code, b, pl, prm, system):
    """[ddx_B, ddy_B, dsigma] as a tuple, with M and c of the residual left in system (12,).

    The generated model's accelerations plus the plant-only terms (module docstring)."""
    a0, a1, a2 = _rigid_accelerations(code, b, pl, prm, system)
    if _disturbed(prm):
        d0, d1, _, _, _, _ = _disturbance(b, prm)
        a0 += d0
        a1 += d1
    return a0, a1, a2


@_jit
def accelerations(code, b, pl, prm, out):
    """Write [ddx_B, ddy_B, dsigma] into ``out`` (3,) for model ``code`` (see ModelParams).

    Allocation-free: the residual lives on the stack."""
    out[0], out[1], out[2] = _accelerations(code, b, pl, prm, stack_buffer(12))


@_jit
def acceleration_jacobian(code, b, pl, prm, out):
    """Accelerations (returned, (3,) tuple) and their Jacobian written into ``out`` (3, 17).

    Columns follow ``JACOBIAN_STATE_INDEX``; by implicit differentiation da/dz = -M^-1 de/dz
    for the generated model (at its own accelerations), plus the plant-only terms' derivatives
    w.r.t. dx_B, dy_B (columns 2, 3).
    """
    system = stack_buffer(12)
    acc = stack_buffer(3)
    acc[0], acc[1], acc[2] = _rigid_accelerations(code, b, pl, prm, system)
    de = stack_buffer(3 * 17)
    _residual_jacobian(code, b, pl, prm, acc, de)
    for j in range(17):
        out[0, j], out[1, j], out[2, j] = _solve3(system, -de[j], -de[17 + j], -de[34 + j])
    if _disturbed(prm):
        d0, d1, dxx, dxy, dyx, dyy = _disturbance(b, prm)
        acc[0] += d0
        acc[1] += d1
        out[0, 2] += dxx
        out[0, 3] += dxy
        out[1, 2] += dyx
        out[1, 3] += dyy
    return acc[0], acc[1], acc[2]


def _ball5(ball_state: np.ndarray) -> np.ndarray:
    b = np.zeros(5)
    b[: len(ball_state)] = ball_state
    return b


def ball_derivative(ball_state: np.ndarray, plate_state: np.ndarray, params: ModelParams) -> np.ndarray:
    """Time derivative of the ball state driven by a given plate motion.

    Parameters
    ----------
    ball_state : (5,) [x_B, y_B, dx_B, dy_B, sigma] (``physical``) or (4,) (``thesis``).
    plate_state : (15,) plate pose, rate and acceleration [q, dq, ddq].
    params : the model.

    Returns
    -------
    Same shape as ``ball_state``: [dx_B, dy_B, ddx_B, ddy_B(, dsigma)].
    """
    ball_state = np.asarray(ball_state, dtype=float)
    acc = np.empty(3)
    accelerations(ensure_variant(params), _ball5(ball_state), np.asarray(plate_state, dtype=float),
                  params.vector, acc)
    out = np.array([ball_state[2], ball_state[3], acc[0], acc[1], acc[2]])
    return out[: len(ball_state)]


def rotation(alpha_x: Any, alpha_y: Any) -> np.ndarray:
    """Plate -> world rotation R = R_y(alpha_y) R_x(alpha_x): (3, 3), or (..., 3, 3) for arrays
    of angles."""
    cx, sx, cy, sy = np.cos(alpha_x), np.sin(alpha_x), np.cos(alpha_y), np.sin(alpha_y)
    zero = np.zeros_like(cx)
    r = np.stack([cy, sy * sx, sy * cx, zero, cx, -sx, -sy, cy * sx, cy * cx], axis=-1)
    return r.reshape(r.shape[:-1] + (3, 3))


def plate_angular_velocity(alpha_x: float, alpha_y: float, dalpha_x: float, dalpha_y: float) -> np.ndarray:
    """(3,) the plate's angular velocity in P coordinates (alpha_z = 0)."""
    return np.array([dalpha_x, dalpha_y * np.cos(alpha_x), -dalpha_y * np.sin(alpha_x)])


def centre_and_normal(x_b: Any, y_b: Any, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Ball centre relative to the pivot and the contact normal in P: both (3,), or (..., 3) for
    arrays of positions."""
    x_b, y_b = np.asarray(x_b, dtype=float), np.asarray(y_b, dtype=float)
    r_b, plate = params.ball.radius, params.plate
    if plate.shape == "rounded":
        rho = r_b + plate.radius
        z_surface = np.sqrt(rho**2 - x_b**2 - y_b**2) - plate.radius
        normal = np.stack([x_b, y_b, z_surface + plate.radius], axis=-1) / rho
    else:
        z_surface = np.full_like(x_b, r_b)
        normal = np.stack([np.zeros_like(x_b), np.zeros_like(x_b), np.ones_like(x_b)], axis=-1)
    return np.stack([x_b, y_b, z_surface + plate.pivot_depth], axis=-1), normal


def ball_world_position(ball_state: np.ndarray, pose: np.ndarray, params: ModelParams) -> np.ndarray:
    """(3,) ball centre in W for a ball state and a plate (pivot) pose q (5,)."""
    centre, _ = centre_and_normal(ball_state[0], ball_state[1], params)
    return np.asarray(pose[:3]) + rotation(pose[3], pose[4]) @ centre


def ball_velocity_in_plate(ball_state: np.ndarray, params: ModelParams) -> np.ndarray:
    """(3,) the ball centre's velocity relative to the plate, in P (tangent to the surface)."""
    x_b, y_b, dx_b, dy_b = ball_state[:4]
    centre, normal = centre_and_normal(x_b, y_b, params)
    dz = 0.0 if params.plate.shape == "flat" else -(x_b * dx_b + y_b * dy_b) / normal[2] / (
        params.ball.radius + params.plate.radius)
    return np.array([dx_b, dy_b, dz])


def ball_angular_velocity(ball_state: np.ndarray, plate_state: np.ndarray, params: ModelParams) -> np.ndarray:
    """(3,) the ball's angular velocity in P coordinates, from rolling without slip and sigma."""
    _, normal = centre_and_normal(ball_state[0], ball_state[1], params)
    w_plate = plate_angular_velocity(plate_state[3], plate_state[4], plate_state[8], plate_state[9])
    sigma = ball_state[4] if len(ball_state) > 4 else w_plate @ normal
    rolling = np.cross(normal, ball_velocity_in_plate(ball_state, params)) / params.ball.radius
    return w_plate + rolling + (sigma - w_plate @ normal) * normal


def ball_energy(ball_state: np.ndarray, plate_state: np.ndarray, params: ModelParams) -> float:
    """Kinetic plus potential energy (J) of the ball; conserved on a still plate."""
    rot = rotation(plate_state[3], plate_state[4])
    w_plate = rot @ plate_angular_velocity(plate_state[3], plate_state[4], plate_state[8], plate_state[9])
    centre, _ = centre_and_normal(ball_state[0], ball_state[1], params)
    v_world = (np.asarray(plate_state[5:8]) + np.cross(w_plate, rot @ centre)
               + rot @ ball_velocity_in_plate(ball_state, params))
    omega = ball_angular_velocity(ball_state, plate_state, params)
    height = plate_state[2] + (rot @ centre)[2]
    m, inertia = params.ball.mass, params.ball.inertia
    return 0.5 * m * v_world @ v_world + 0.5 * inertia * omega @ omega + m * params.gravity * height
