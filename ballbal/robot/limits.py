"""Limits every outgoing Cartesian command passes (pure): workspace, tilt, velocity, acceleration.

Coordinates. A command frame (3, 4) is described relative to the *start frame* (the commanded
pose when command mode was first entered) by six numbers

    c = [dx, dy, dz, alpha_x, alpha_y, alpha_z]  (m, m, m, rad, rad, rad),

with ``p = p_start + c[:3]`` and ``R = R_z(alpha_z) R_y(alpha_y) R_x(alpha_x) R_start`` (a
rotation applied in base coordinates; with ``R_start = I`` and alpha_z = 0 this is the plate
convention of ``model/state.py``, R = R_y(alpha_y) R_x(alpha_x)). The limits act per coordinate:

* workspace: ``|c[0:3]| <= workspace_half_extent`` (a box about the start pose);
* tilt: ``|alpha_x|, |alpha_y| <= max_tilt``; yaw: ``|alpha_z| <= max_yaw`` (0 keeps it fixed);
* velocity: ``|c_k - c_{k-1}| <= v_max dt``;
* acceleration: ``|(c_k - c_{k-1}) - (c_{k-1} - c_{k-2})| <= a_max dt^2``.

:func:`limit_step` moves the command one cycle towards a target and satisfies all four by
construction: the target is clipped into the box, and the step is bounded so that the command
can always still brake (at ``a_max``) before a wall. With a displacement ``u`` per step and
``eps = a_max dt^2``, braking from ``u`` travels at most ``u^2 / (2 eps)`` further, so
``u + u^2 / (2 eps) <= D`` (distance ``D`` to the wall) gives ``u <= -eps + sqrt(eps^2 + 2 eps D)``;
the same rule towards the target makes the command arrive without overshoot. If the previous
step was feasible, braking by ``eps`` keeps the next one feasible, so the bounds never conflict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag
from functools import cached_property

import numpy as np


class Violation(IntFlag):
    """Which bound shaped a command (from :func:`limit_step`) or was broken (:func:`check_step`)."""

    NONE = 0
    WORKSPACE = 1
    TILT = 2
    YAW = 4
    VELOCITY = 8
    ACCELERATION = 16


_GROUPS = ((Violation.WORKSPACE, slice(0, 3)), (Violation.TILT, slice(3, 5)),
           (Violation.YAW, slice(5, 6)))


@dataclass(frozen=True)
class CartesianLimits:
    """Bounds on the commanded plate frame, SI units, relative to the start frame.

    Attributes
    ----------
    workspace_half_extent : (3,) half sides of the box about the start position, m.
    max_tilt : bound on each of alpha_x, alpha_y, rad.
    max_yaw : bound on alpha_z, rad (0 keeps the start yaw).
    max_linear_velocity : per axis, m/s.
    max_angular_velocity : per axis, rad/s.
    max_linear_acceleration : per axis, m/s^2.
    max_angular_acceleration : per axis, rad/s^2.
    """

    workspace_half_extent: tuple[float, float, float] = (0.15, 0.15, 0.10)
    max_tilt: float = math.radians(15.0)
    max_yaw: float = 0.0
    max_linear_velocity: float = 0.5
    max_angular_velocity: float = 2.0
    max_linear_acceleration: float = 10.0
    max_angular_acceleration: float = 60.0

    def __post_init__(self) -> None:
        extent = tuple(float(v) for v in self.workspace_half_extent)
        if len(extent) != 3 or not all(math.isfinite(v) and v > 0 for v in extent):
            raise ValueError(f"workspace_half_extent must be 3 positive lengths in m, got "
                             f"{self.workspace_half_extent!r}")
        object.__setattr__(self, "workspace_half_extent", extent)
        for name in ("max_tilt", "max_linear_velocity", "max_angular_velocity",
                     "max_linear_acceleration", "max_angular_acceleration", "max_yaw"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0 or (value == 0 and name != "max_yaw"):
                allowed = ">= 0" if name == "max_yaw" else "> 0"
                raise ValueError(f"{name} must be finite and {allowed}, got {value!r}")
            object.__setattr__(self, name, value)
        if self.max_tilt >= math.pi / 2:
            raise ValueError(f"max_tilt must be below pi/2 rad, got {self.max_tilt!r}")

    @cached_property
    def half_extent(self) -> np.ndarray:
        """(6,) bound on |c| per coordinate (read-only)."""
        return _frozen([*self.workspace_half_extent, self.max_tilt, self.max_tilt, self.max_yaw])

    @cached_property
    def max_velocity(self) -> np.ndarray:
        """(6,) velocity bound per coordinate (read-only)."""
        return _frozen(np.repeat([self.max_linear_velocity, self.max_angular_velocity], 3))

    @cached_property
    def max_acceleration(self) -> np.ndarray:
        """(6,) acceleration bound per coordinate (read-only)."""
        return _frozen(np.repeat([self.max_linear_acceleration, self.max_angular_acceleration],
                                 3))


    @cached_property
    def half_extent_list(self) -> tuple[float, ...]:
        """``half_extent`` as plain floats."""
        return tuple(self.half_extent.tolist())

    @cached_property
    def max_velocity_list(self) -> tuple[float, ...]:
        """``max_velocity`` as plain floats."""
        return tuple(self.max_velocity.tolist())

    @cached_property
    def max_acceleration_list(self) -> tuple[float, ...]:
        """``max_acceleration`` as plain floats."""
        return tuple(self.max_acceleration.tolist())


def _frozen(values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def rotation_zyx(alpha_x: float, alpha_y: float, alpha_z: float = 0.0) -> np.ndarray:
    """(3, 3) ``R_z(alpha_z) R_y(alpha_y) R_x(alpha_x)``."""
    cx, sx = math.cos(alpha_x), math.sin(alpha_x)
    cy, sy = math.cos(alpha_y), math.sin(alpha_y)
    cz, sz = math.cos(alpha_z), math.sin(alpha_z)
    return np.array([
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ])


def euler_zyx(rotation: np.ndarray) -> tuple[float, float, float]:
    """(alpha_x, alpha_y, alpha_z) of a (3, 3) rotation, inverse of :func:`rotation_zyx`."""
    r = rotation
    alpha_x = math.atan2(r[2, 1], r[2, 2])
    alpha_y = math.atan2(-r[2, 0], math.hypot(r[2, 1], r[2, 2]))
    alpha_z = math.atan2(r[1, 0], r[0, 0])
    return alpha_x, alpha_y, alpha_z


def frame_from_pose(pose: np.ndarray) -> np.ndarray:
    """(3, 4) frame of a plate pose (5,) ``[x, y, z, alpha_x, alpha_y]``, R = R_y R_x."""
    frame = np.empty((3, 4))
    frame[:, :3] = rotation_zyx(pose[3], pose[4])
    frame[:, 3] = pose[:3]
    return frame


def pose_from_frame(frame: np.ndarray) -> np.ndarray:
    """(5,) plate pose of a (3, 4) frame (its alpha_z is dropped)."""
    alpha_x, alpha_y, _ = euler_zyx(frame[:, :3])
    return np.array([frame[0, 3], frame[1, 3], frame[2, 3], alpha_x, alpha_y])


def orthonormalize(rotation: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) nearest to ``rotation`` (SVD), against float drift."""
    u, _, vt = np.linalg.svd(rotation)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def is_rigid_frame(frame: np.ndarray, tolerance: float = 1e-3) -> bool:
    """True if the (3, 4) frame's rotation is orthonormal with det +1 within ``tolerance``.

    Plain floats (nine numbers, checked on every command the simulated KRC takes)."""
    rows = [row[:3] for row in np.asarray(frame, dtype=float).tolist()]
    for i in range(3):
        for j in range(i, 3):
            dot = rows[i][0] * rows[j][0] + rows[i][1] * rows[j][1] + rows[i][2] * rows[j][2]
            if not abs(dot - (1.0 if i == j else 0.0)) < tolerance:  # NaN fails too
                return False
    (a, b, c), (d, e, f), (g, h, k) = rows
    det = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    return abs(det - 1.0) < tolerance


def relative_coordinates(frame: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(6,) coordinates ``c`` of a (3, 4) frame relative to the (3, 4) start frame."""
    c = np.empty(6)
    c[:3] = frame[:, 3] - start[:, 3]
    c[3:] = euler_zyx(frame[:, :3] @ start[:, :3].T)
    return c


def frame_from_relative(c: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(3, 4) frame of coordinates ``c`` (6,) relative to the (3, 4) start frame."""
    frame = np.empty((3, 4))
    frame[:, :3] = rotation_zyx(c[3], c[4], c[5]) @ start[:, :3]
    frame[:, 3] = start[:, 3] + c[:3]
    return frame


#: The bound group of each coordinate, for the ``shaped`` flags (plain ints: enum arithmetic
#: is slow on the hot path).
_AXIS_GROUP = (int(Violation.WORKSPACE),) * 3 + (int(Violation.TILT),) * 2 + (int(Violation.YAW),)
_VELOCITY, _ACCELERATION = int(Violation.VELOCITY), int(Violation.ACCELERATION)


def axis_step(c: float, u_last: float, target: float, half_extent: float, v_step: float,
              eps: float, group: int) -> tuple[float, int]:
    """One coordinate's step of :func:`limit_step` (plain floats): ``(u, shaped)``.

    ``c`` the last command, ``u_last`` its step, ``target`` where the controller wants it,
    ``half_extent`` the bound on ``|c|``, ``v_step = v_max dt`` (velocity scale included) and
    ``eps = a_max dt^2`` the bounds on the step and on its change, ``group`` the ``Violation``
    bit of a target outside the bound. ``shaped`` holds the bits of the bounds that were active.
    Also compiled by numba (``sim.command_limits``: the frame-level model of the FRI session's
    shaping): keep it to scalar arithmetic and ``math``.
    """
    shaped = 0
    t = target
    if t > half_extent or t < -half_extent:
        shaped |= group
        t = half_extent if t > half_extent else -half_extent
    wanted = t - c
    if abs(wanted) > v_step:
        shaped |= _VELOCITY
        wanted_step = v_step if wanted > 0 else -v_step
    else:
        wanted_step = wanted
    if abs(wanted_step - u_last) > eps:
        shaped |= _ACCELERATION
    # arrive at the target without overshoot, then respect walls, velocity, acceleration;
    # the largest step u that can still brake within D: sqrt(eps^2 + 2 eps D) - eps
    e2 = eps * eps
    approach = math.copysign(math.sqrt(e2 + 2.0 * eps * abs(wanted)) - eps, wanted)
    wall_high = math.sqrt(e2 + 2.0 * eps * (half_extent - c if c < half_extent else 0.0)) - eps
    wall_low = math.sqrt(e2 + 2.0 * eps * (half_extent + c if c > -half_extent else 0.0)) - eps
    high = min(v_step, wall_high, u_last + eps)
    low = max(-v_step, -wall_low, u_last - eps)
    if high < low:
        high = low
    return (low if approach < low else high if approach > high else approach), shaped


def limit_step(c_prev: np.ndarray, u_prev: np.ndarray, target: np.ndarray, dt: float,
               limits: CartesianLimits, velocity_scale: float = 1.0
               ) -> tuple[np.ndarray, np.ndarray, Violation]:
    """One command cycle: move ``c_prev`` towards ``target`` within every bound.

    Parameters
    ----------
    c_prev : (6,) the last command's coordinates.
    u_prev : (6,) the last command's step ``c_prev - c_{prev-1}``.
    target : (6,) where the controller wants the command.
    dt : command period, s.
    limits : the bounds.
    velocity_scale : in (0, 1], scales the velocity bound (ramps after entering command mode).

    Returns
    -------
    c : (6,) the new command, u : (6,) its step, shaped : which bounds were active
        (the target outside the box, or a step the velocity / acceleration bound cut).

    Each coordinate is a 1-D problem (:func:`axis_step`), solved with plain floats (six of
    them: faster than numpy on the FRI thread's hot path).
    """
    shaped = 0
    steps = []
    dt2 = dt * dt
    for h, v_max, a_max, c, u_last, t, group in zip(
            limits.half_extent_list, limits.max_velocity_list, limits.max_acceleration_list,
            c_prev.tolist(), u_prev.tolist(), target.tolist(), _AXIS_GROUP):
        step, bits = axis_step(c, u_last, t, h, v_max * dt * velocity_scale, a_max * dt2, group)
        shaped |= bits
        steps.append(step)
    u = np.array(steps)
    return c_prev + u, u, Violation(shaped)


def check_step(c_prev: np.ndarray, u_prev: np.ndarray, c: np.ndarray, dt: float,
               limits: CartesianLimits, tolerance: float = 1e-6) -> Violation:
    """The bounds a command ``c`` (6,) breaks after ``c_prev`` (6,) and its step ``u_prev`` (6,).

    ``tolerance`` (m or rad) absorbs float32 rounding on the wire. Returns ``Violation.NONE``
    for a command that passes.
    """
    broken = Violation.NONE
    h = limits.half_extent
    for flag, group in _GROUPS:
        if np.any(np.abs(c[group]) > h[group] + tolerance):
            broken |= flag
    u = c - c_prev
    if np.any(np.abs(u) > limits.max_velocity * dt + tolerance):
        broken |= Violation.VELOCITY
    if np.any(np.abs(u - u_prev) > limits.max_acceleration * dt * dt + tolerance):
        broken |= Violation.ACCELERATION
    return broken
