"""An independent reference for the ball on the plate: a MuJoCo model built in code.

The ball is a sphere with a free joint and the inertia ``I`` about its centre (set directly, so a
thin shell such as the basketball is right). The plate is a box (flat) or a big sphere of radius
r_P (rounded, convex) whose body frame is ballbal's plate frame P (origin at the centre of its top
surface); it carries three slide joints (x, y, z in W) and two hinges (y, then x), so its rotation
plate -> world is ``R = R_y(alpha_y) R_x(alpha_x)`` about the origin of P, exactly as ballbal's
plate pose ``q = [x_P, y_P, z_P, alpha_x, alpha_y]``. With a pivot depth d the prescribed pose is
that of the pivot, d below the top surface, and the plate body is driven at ``q[:3] + d R e_z``.

The plate is driven kinematically: before every step its joint positions and velocities are
overwritten with the prescribed motion, and a joint force ``armature * ddq`` makes the contact
solver see the prescribed acceleration (the plate's joints carry a huge armature, its body is
nearly massless and gravity-compensated, so the ball cannot push it). A mocap body would not do:
MuJoCo treats mocap bodies as static in the dynamics (a moving mocap plate's body velocity reads
zero, and a ball resting on it stays where it is while the plate slides away underneath).

Contact: ``condim=3`` (sliding friction only: no torsional or rolling friction, the ball's spin
about the normal is free), elliptic cones with a high ``impratio`` and friction coefficient, the
no-slip post-solver and a stiff ``solref``: the ball rolls without slip.

MuJoCo integrates with semi-implicit Euler, whose positions are second-order accurate only if the
velocities start half a step back; the simulation therefore starts with the velocities
``v(0) - dt/2 * a(0)`` (a leapfrog start), without which positions carry a first-order bias
``dt/2 * v``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

#: Prescribed plate motion: ``t -> (q (5,), dq (5,), ddq (5,))`` in ballbal's plate-pose order.
PlateMotion = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]

G = 9.81
_PLATE_ARMATURE = 1e9  # kg or kg m^2 on each plate joint: the ball cannot move the plate
_PLATE_HALF_SIZE = (2.0, 2.0, 0.01)  # m; large, so the ball never reaches an edge
# MuJoCo finds no contact at exactly zero distance: under load the ball starts pressed this far
# into the plate (m), so that its first acceleration is the supported one; without gravity it
# starts just touching, as there is no load and any penetration would push it off.
_INITIAL_PENETRATION = 1e-9
_FRICTION = 2.0
_IMPRATIO = 100.0
_NOSLIP_ITERATIONS = 50
_PLATE_JOINTS = ("x_P", "y_P", "z_P", "alpha_y", "alpha_x")  # MuJoCo order (hinge y before x)
_POSE_FROM_MJ = np.array([0, 1, 2, 4, 3])  # ballbal pose index of each MuJoCo plate joint


def world_from_plate_rotation(q: np.ndarray) -> np.ndarray:
    """``R = R_y(alpha_y) R_x(alpha_x)`` of plate poses ``q`` (..., 5), shape (..., 3, 3)."""
    cx, sx = np.cos(q[..., 3]), np.sin(q[..., 3])
    cy, sy = np.cos(q[..., 4]), np.sin(q[..., 4])
    if np.ndim(cx) == 0:  # one pose: the fast path
        return np.array([[cy, sy * sx, sy * cx], [0.0, cx, -sx], [-sy, cy * sx, cy * cx]])
    zero = np.zeros_like(cx)
    rows = [[cy, sy * sx, sy * cx], [zero, cx, -sx], [-sy, cy * sx, cy * cx]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def plate_angular_velocity_world(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Plate angular velocity in W, shape (..., 3): ``dalpha_y e_y + dalpha_x R_y(alpha_y) e_x``."""
    cy, sy = np.cos(q[..., 4]), np.sin(q[..., 4])
    return np.stack([dq[..., 3] * cy, dq[..., 4], -dq[..., 3] * sy], axis=-1)


def plate_angular_acceleration_world(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """Plate angular acceleration in W, shape (3,): the time derivative of the angular velocity."""
    cy, sy = np.cos(q[4]), np.sin(q[4])
    return np.array([ddq[3] * cy - dq[3] * dq[4] * sy, ddq[4], -ddq[3] * sy - dq[3] * dq[4] * cy])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True)
class PlateGeometry:
    """The plate's surface and pivot.

    Attributes
    ----------
    radius : float or None
        r_P (m) of a rounded (convex) plate; ``None`` for a flat plate.
    pivot_depth : float
        Depth (m) below the top surface's centre of the point whose pose the motion prescribes.
    """

    radius: float | None = None
    pivot_depth: float = 0.0

    def ball_centre_and_normal(self, x_b: float, y_b: float,
                               ball_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) in P of a ball touching the surface at in-plane (x_b, y_b); the normal (3,)."""
        if self.radius is None:
            return np.array([x_b, y_b, ball_radius]), np.array([0.0, 0.0, 1.0])
        rho = ball_radius + self.radius
        z_from_centre = np.sqrt(rho**2 - x_b**2 - y_b**2)
        return (np.array([x_b, y_b, z_from_centre - self.radius]),
                np.array([x_b, y_b, z_from_centre]) / rho)

    def surface_motion(self, plate_motion: PlateMotion) -> PlateMotion:
        """The motion of P's origin (the top surface's centre) from that of the pivot."""
        depth = self.pivot_depth
        if depth == 0.0:
            return plate_motion

        def motion(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            q, dq, ddq = (np.array(v, dtype=float) for v in plate_motion(t))
            arm = depth * world_from_plate_rotation(q)[:, 2]
            omega = plate_angular_velocity_world(q, dq)
            d_arm = cross3(omega, arm)
            dd_arm = cross3(plate_angular_acceleration_world(q, dq, ddq), arm) + cross3(omega, d_arm)
            q[:3] += arm
            dq[:3] += d_arm
            ddq[:3] += dd_arm
            return q, dq, ddq

        return motion


def zeta(radius: float, mass: float, inertia: float) -> float:
    """Rolling factor ``m / (m + I / r^2)``."""
    return mass / (mass + inertia / radius**2)


@dataclass(frozen=True)
class SineMotion:
    """Plate motion as sums of sines per axis: ``q_i(t) = offset_i + sum_k A_ik sin(w_ik t + p_ik)``.

    Parameters
    ----------
    offset : np.ndarray
        Constant part of the pose, shape (5,).
    amplitude, omega, phase : np.ndarray
        Amplitudes (m or rad), angular frequencies (rad/s) and phases (rad), shape (5, n_terms).
    """

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose, rate and acceleration at time ``t``, each shape (5,)."""
        arg = self.omega * t + self.phase
        sin, cos = np.sin(arg), np.cos(arg)
        q = self.offset + (self.amplitude * sin).sum(axis=1)
        dq = (self.amplitude * self.omega * cos).sum(axis=1)
        ddq = -(self.amplitude * self.omega**2 * sin).sum(axis=1)
        return q, dq, ddq


def constant_acceleration_motion(q0: np.ndarray, ddq: np.ndarray) -> PlateMotion:
    """Plate motion from rest with constant acceleration: ``q(t) = q0 + ddq t^2 / 2``, shapes (5,)."""
    q0, ddq = np.asarray(q0, float), np.asarray(ddq, float)
    return lambda t: (q0 + 0.5 * ddq * t**2, ddq * t, ddq.copy())


def build_model(radius: float, mass: float, inertia: float, dt: float, gravity: float = G,
                plate_radius: float | None = None) -> mujoco.MjModel:
    """The MuJoCo model of the ball on the plate (MJCF written here), with time step ``dt`` (s).

    The plate is a box, or a sphere of radius ``plate_radius`` (m) whose top is P's origin.
    """
    if plate_radius is None:
        half = " ".join(f"{h:g}" for h in _PLATE_HALF_SIZE)
        surface = f'type="box" size="{half}" pos="0 0 {-_PLATE_HALF_SIZE[2]:g}"'
    else:
        surface = f'type="sphere" size="{plate_radius:.12g}" pos="0 0 {-plate_radius:.12g}"'
    joints = "\n".join(
        f'<joint name="{name}" type="{"slide" if i < 3 else "hinge"}" pos="0 0 0" '
        f'axis="{ {0: "1 0 0", 1: "0 1 0", 2: "0 0 1", 3: "0 1 0", 4: "1 0 0"}[i] }" '
        f'armature="{_PLATE_ARMATURE:g}" limited="false" damping="0"/>'
        for i, name in enumerate(_PLATE_JOINTS))
    solref = f"{2.0 * dt:.6g} 1"
    xml = f"""
<mujoco model="ball_on_plate">
  <option timestep="{dt:.9g}" gravity="0 0 {-gravity:.9g}" integrator="Euler" cone="elliptic"
          impratio="{_IMPRATIO:g}" noslip_iterations="{_NOSLIP_ITERATIONS}" noslip_tolerance="1e-12"
          solver="Newton" iterations="100" tolerance="1e-12">
    <flag energy="enable"/>
  </option>
  <worldbody>
    <body name="plate" gravcomp="1">
      {joints}
      <inertial pos="0 0 0" mass="1e-6" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="plate" {surface}
            condim="3" friction="{_FRICTION:g} 0 0" solref="{solref}" solimp="0.99 0.999 0.0001"/>
    </body>
    <body name="ball" pos="0 0 1">
      <freejoint name="ball"/>
      <inertial pos="0 0 0" mass="{mass:.12g}" diaginertia="{' '.join([f'{inertia:.12g}'] * 3)}"/>
      <geom name="ball" type="sphere" size="{radius:.12g}" condim="3" friction="{_FRICTION:g} 0 0"
            solref="{solref}" solimp="0.99 0.999 0.0001"/>
    </body>
  </worldbody>
</mujoco>
"""
    return mujoco.MjModel.from_xml_string(xml)


@dataclass(frozen=True)
class MujocoRun:
    """A MuJoCo trajectory, sampled at every step (``n = n_steps + 1`` samples).

    Attributes
    ----------
    t : np.ndarray
        Time (s), shape (n,).
    ball_in_plate : np.ndarray
        Ball centre in P: x, y, z (m), shape (n, 3) (z less the contact penetration).
    ball_pos_world, ball_vel_world, ball_omega_world : np.ndarray
        Ball centre position (m), velocity (m/s) and angular velocity (rad/s) in W, shape (n, 3).
    slip_velocity : np.ndarray
        Velocity of the ball's contact point relative to the plate's, in W (m/s), shape (n, 3).
    """

    t: np.ndarray
    ball_in_plate: np.ndarray
    ball_pos_world: np.ndarray
    ball_vel_world: np.ndarray
    ball_omega_world: np.ndarray
    slip_velocity: np.ndarray

    def energy(self, mass: float, inertia: float, gravity: float = G) -> np.ndarray:
        """Ball energy ``m g z + m v^2 / 2 + I w^2 / 2`` in W (J), shape (n,)."""
        return (mass * gravity * self.ball_pos_world[:, 2]
                + 0.5 * mass * np.sum(self.ball_vel_world**2, axis=1)
                + 0.5 * inertia * np.sum(self.ball_omega_world**2, axis=1))


def rolling_ball_velocity(q: np.ndarray, dq: np.ndarray, ball0: np.ndarray, radius: float,
                          spin: float | None = None, penetration: float = 0.0,
                          plate: PlateGeometry = PlateGeometry(),
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ball centre position, velocity and angular velocity in W, each (3,), rolling on the plate.

    ``q, dq`` (5,) are the pose and rate of P (the top surface's centre). ``ball0 = [x_B, y_B,
    dx_B, dy_B]`` (in P, velocities relative to the plate). The relative angular velocity is
    ``(1/r) n x v_rel`` plus ``spin`` about the normal; ``spin=None`` gives the ball the plate's
    own angular velocity about the normal (zero relative spin).
    """
    rotation = world_from_plate_rotation(q)
    centre_in_plate, normal_in_plate = plate.ball_centre_and_normal(ball0[0], ball0[1], radius)
    centre_in_plate = centre_in_plate - penetration * normal_in_plate
    normal = rotation @ normal_in_plate
    omega_plate = plate_angular_velocity_world(q, dq)
    centre = q[:3] + rotation @ centre_in_plate
    v_in_plate = np.array([ball0[2], ball0[3], 0.0])
    v_in_plate[2] = -(v_in_plate[:2] @ normal_in_plate[:2]) / normal_in_plate[2]  # tangent
    v_rel = rotation @ v_in_plate
    velocity = dq[:3] + np.cross(omega_plate, rotation @ centre_in_plate) + v_rel
    omega = omega_plate + np.cross(normal, v_rel) / radius
    if spin is not None:
        omega += (spin - omega_plate @ normal) * normal
    return centre, velocity, omega


def _set_plate(data: mujoco.MjData, plate_qpos: np.ndarray,
               motion: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    q, dq, ddq = motion
    data.qpos[plate_qpos] = q[_POSE_FROM_MJ]
    data.qvel[plate_qpos] = dq[_POSE_FROM_MJ]
    data.qfrc_applied[plate_qpos] = _PLATE_ARMATURE * ddq[_POSE_FROM_MJ]


def run_mujoco(plate_motion: PlateMotion, radius: float, mass: float, inertia: float,
               ball0: np.ndarray, duration: float, dt: float = 2.5e-4, gravity: float = G,
               spin0: float | None = None, plate: PlateGeometry = PlateGeometry()) -> MujocoRun:
    """Simulate the ball on the prescribed plate motion; see :class:`MujocoRun` for the outputs.

    ``plate_motion`` prescribes the pivot's pose (P's origin when ``plate.pivot_depth`` is 0).
    ``ball0 = [x_B, y_B, dx_B, dy_B]`` (in P); ``spin0`` the ball's angular velocity about the
    normal in W (default: the plate's, i.e. zero relative spin).
    """
    plate_motion = plate.surface_motion(plate_motion)
    model = build_model(radius, mass, inertia, dt, gravity, plate.radius)
    data = mujoco.MjData(model)
    plate_qpos = np.array([model.jnt_qposadr[model.joint(name).id] for name in _PLATE_JOINTS])
    ball_joint = model.joint("ball")
    ball_qpos = model.jnt_qposadr[ball_joint.id]
    ball_dof = model.jnt_dofadr[ball_joint.id]
    assert np.array_equal(plate_qpos, np.arange(5)) and np.array_equal(
        [model.jnt_dofadr[model.joint(n).id] for n in _PLATE_JOINTS], np.arange(5))

    q, dq, ddq = plate_motion(0.0)
    centre, velocity, omega = rolling_ball_velocity(
        q, dq, np.asarray(ball0, float), radius, spin0, _INITIAL_PENETRATION if gravity else 0.0, plate)
    data.qpos[ball_qpos:ball_qpos + 3] = centre
    data.qpos[ball_qpos + 3:ball_qpos + 7] = [1.0, 0.0, 0.0, 0.0]
    # Leapfrog start: velocities half a step back (the ball's from its acceleration at t = 0).
    _set_plate(data, plate_qpos, (q, dq, ddq))
    data.qvel[ball_dof:ball_dof + 3] = velocity
    data.qvel[ball_dof + 3:ball_dof + 6] = omega
    mujoco.mj_forward(model, data)
    data.qvel[ball_dof:ball_dof + 6] -= 0.5 * dt * data.qacc[ball_dof:ball_dof + 6]

    n_steps = int(round(duration / dt))
    t = np.arange(n_steps + 1) * dt
    plate_samples = np.empty((n_steps + 1, 2, 5))  # q, dq at each sample
    ball = np.empty((n_steps + 1, 19))  # centre (3), quaternion (4), qvel (6), qacc (6)
    for k, t_k in enumerate(t):
        q, dq, ddq = plate_motion(t_k)
        plate_samples[k] = q, dq
        # MuJoCo's velocities at step k are those of the half step before t_k.
        _set_plate(data, plate_qpos, (q, dq - 0.5 * dt * ddq, ddq))
        ball[k, :7] = data.qpos[ball_qpos:ball_qpos + 7]
        ball[k, 7:13] = data.qvel[ball_dof:ball_dof + 6]
        if k < n_steps:
            mujoco.mj_step(model, data)  # leaves the acceleration at t_k in qacc
        else:
            mujoco.mj_forward(model, data)
        ball[k, 13:] = data.qacc[ball_dof:ball_dof + 6]
    q, dq = plate_samples[:, 0], plate_samples[:, 1]
    centre = ball[:, :3]
    # The velocities at t_k: the half-step velocity plus half a step of acceleration.
    vel = ball[:, 7:13] + 0.5 * dt * ball[:, 13:]
    ball_rot = np.empty((n_steps + 1, 9))
    for k in range(n_steps + 1):
        mujoco.mju_quat2Mat(ball_rot[k], ball[k, 3:7])
    omega_ball = np.einsum("kij,kj->ki", ball_rot.reshape(-1, 3, 3), vel[:, 3:])
    rotation = world_from_plate_rotation(q)
    ball_in_plate = np.einsum("kji,kj->ki", rotation, centre - q[:, :3])
    if plate.radius is None:
        normal = rotation[:, :, 2]
    else:  # from the centre of the plate's sphere to the ball's
        from_centre = ball_in_plate + np.array([0.0, 0.0, plate.radius])
        normal = np.einsum("kij,kj->ki", rotation, from_centre / np.linalg.norm(
            from_centre, axis=1, keepdims=True))
    to_contact = -radius * normal
    out = {
        "ball_in_plate": ball_in_plate,
        "ball_pos_world": centre,
        "ball_vel_world": vel[:, :3],
        "ball_omega_world": omega_ball,
        "slip_velocity": (vel[:, :3] + np.cross(omega_ball, to_contact) - dq[:, :3]
                          - np.cross(plate_angular_velocity_world(q, dq),
                                     centre + to_contact - q[:, :3])),
    }
    return MujocoRun(t=t, **out)


def simulate_mujoco(plate_motion: PlateMotion, radius: float, mass: float, inertia: float,
                    ball0: np.ndarray, duration: float, dt: float = 2.5e-4,
                    gravity: float = G, plate: PlateGeometry = PlateGeometry(),
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Ball centre's x, y in P along the prescribed plate motion: ``(t (n,), ball_in_plate (n, 2))``.

    Parameters
    ----------
    plate_motion : PlateMotion
        ``t -> (q, dq, ddq)``, each (5,), ballbal's plate pose order.
    radius, mass, inertia : float
        Ball radius (m), mass (kg) and inertia about its centre (kg m^2).
    ball0 : np.ndarray
        ``[x_B, y_B, dx_B, dy_B]`` at t = 0, in P (velocities relative to the plate), shape (4,).
        The ball starts rolling with zero spin relative to the plate.
    duration, dt : float
        Simulated time and MuJoCo time step (s).
    gravity : float
        g (m/s^2).
    plate : PlateGeometry
        Flat or rounded, and the pivot depth below the surface of the pose ``plate_motion`` gives.
    """
    run = run_mujoco(plate_motion, radius, mass, inertia, ball0, duration, dt, gravity, plate=plate)
    return run.t, run.ball_in_plate[:, :2]
