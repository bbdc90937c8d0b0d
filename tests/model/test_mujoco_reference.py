"""The MuJoCo reference model checked against closed forms, before it is trusted as a reference."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mujoco_reference import (
    G,
    PlateGeometry,
    SineMotion,
    build_model,
    constant_acceleration_motion,
    cross3,
    plate_angular_velocity_world,
    run_mujoco,
    world_from_plate_rotation,
    zeta,
)


BALLS = {  # radius (m), mass (kg), inertia (kg m^2), zeta to 4 decimals (thesis 5.1)
    "basketball": (0.122, 0.94, 0.0093, 0.6007),
    "gymnastic": (0.085, 0.417, 0.0012, 0.7152),
}
BASKETBALL = BALLS["basketball"][:3]


def test_plate_body_follows_ballbal_pose_convention():
    """The plate body's frame is P: origin q[:3], rotation R_y(alpha_y) R_x(alpha_x), ballbal's rate."""
    model = build_model(*BASKETBALL, dt=5e-4)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq = rng.uniform(-0.5, 0.5, 5), rng.uniform(-2.0, 2.0, 5)
        data.qpos[:5] = q[[0, 1, 2, 4, 3]]
        data.qvel[:5] = dq[[0, 1, 2, 4, 3]]
        mujoco.mj_forward(model, data)
        plate = model.body("plate").id
        np.testing.assert_allclose(data.xpos[plate], q[:3], atol=1e-12)
        np.testing.assert_allclose(data.xmat[plate].reshape(3, 3), world_from_plate_rotation(q),
                                   atol=1e-12)
        velocity = np.empty(6)  # [angular, linear] of the plate origin, in W
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, plate, velocity, 0)
        np.testing.assert_allclose(velocity[:3], plate_angular_velocity_world(q, dq), atol=1e-12)
        np.testing.assert_allclose(velocity[3:], dq[:3], atol=1e-12)
    # alpha_y > 0 lowers the +x edge; alpha_x > 0 raises the +y edge.
    assert world_from_plate_rotation(np.array([0, 0, 0, 0, 0.1]))[2, 0] < 0
    assert world_from_plate_rotation(np.array([0, 0, 0, 0.1, 0]))[2, 1] > 0


@pytest.mark.parametrize("ball", BALLS)
@pytest.mark.parametrize("axis", ["alpha_x", "alpha_y"])
def test_fixed_tilt_rolls_with_zeta_g_sin_alpha(ball, axis):
    """x_B(t) = x0 + zeta g sin(alpha) t^2 / 2 for alpha_y (to +x); the mirror image for alpha_x (-y)."""
    radius, mass, inertia, zeta_thesis = BALLS[ball]
    assert zeta(radius, mass, inertia) == pytest.approx(zeta_thesis, abs=5e-5)
    alpha = np.deg2rad(5.0)
    q0 = np.zeros(5)
    q0[3 if axis == "alpha_x" else 4] = alpha
    ball0 = np.array([0.01, -0.02, 0.0, 0.0])
    run = run_mujoco(constant_acceleration_motion(q0, np.zeros(5)), radius, mass, inertia, ball0, 1.0)
    travel = 0.5 * zeta(radius, mass, inertia) * G * np.sin(alpha) * run.t**2
    expected = ball0[:2] + np.outer(travel, [1.0, 0.0] if axis == "alpha_y" else [0.0, -1.0])
    assert np.abs(run.ball_in_plate[:, :2] - expected).max() < 1e-4
    assert np.abs(run.ball_in_plate[:, :2] - expected).max() < 1e-6  # what it achieves
    assert travel[-1] > 0.2


def test_translating_tilted_plate_closed_form():
    """A plate translating with constant acceleration a_P: in P the ball rolls with zeta (g - a_P)_t."""
    radius, mass, inertia = BASKETBALL
    q0 = np.array([0.1, -0.2, 0.3, np.deg2rad(-2.0), np.deg2rad(3.0)])
    ddq = np.array([0.8, -0.5, 1.5, 0.0, 0.0])
    ball0 = np.array([0.02, 0.01, 0.05, -0.03])
    run = run_mujoco(constant_acceleration_motion(q0, ddq), radius, mass, inertia, ball0, 1.0)
    accel_in_plate = world_from_plate_rotation(q0).T @ (np.array([0.0, 0.0, -G]) - ddq[:3])
    expected = (ball0[:2] + np.outer(run.t, ball0[2:])
                + 0.5 * zeta(radius, mass, inertia) * np.outer(run.t**2, accel_in_plate[:2]))
    assert np.abs(run.ball_in_plate[:, :2] - expected).max() < 1e-4


# On the curved plate MuJoCo's time stepping loses energy at first order in dt (8e-6 of the
# energy exchanged at dt = 0.25 ms, half that at half the step); on the flat plate 1e-7.
@pytest.mark.parametrize(("plate", "rel_tol"), [(PlateGeometry(), 1e-6),
                                                (PlateGeometry(radius=5.0, pivot_depth=0.02), 2e-5)],
                         ids=["flat", "rounded"])
def test_energy_is_conserved_on_a_still_tilted_plate(plate, rel_tol):
    """No slip, no rolling or torsional friction: m g z + m v^2/2 + I w^2/2 stays constant."""
    radius, mass, inertia = BASKETBALL
    q0 = np.array([0.0, 0.0, 0.1, np.deg2rad(4.0), np.deg2rad(-3.0)])
    run = run_mujoco(constant_acceleration_motion(q0, np.zeros(5)), radius, mass, inertia,
                     np.array([0.0, 0.0, 0.4, 0.3]), 1.5, spin0=3.0, plate=plate)
    energy = run.energy(mass, inertia)
    kinetic_change = 0.5 * mass * np.ptp(np.sum(run.ball_vel_world**2, axis=1))
    assert kinetic_change > 0.05  # the ball did speed up and slow down
    assert np.ptp(energy[10:]) < rel_tol * kinetic_change  # after the contact settles (~2 ms)


def test_ball_rolls_off_a_rounded_plate_as_off_a_sphere():
    """On a still level convex plate the centre moves on a sphere of radius rho = r_B + r_P:
    rho theta'' = zeta g sin(theta), and x_B = rho sin(theta)."""
    radius, mass, inertia = BASKETBALL
    plate = PlateGeometry(radius=2.0)
    rho = radius + plate.radius
    run = run_mujoco(constant_acceleration_motion(np.zeros(5), np.zeros(5)), radius, mass, inertia,
                     np.array([0.01, 0.0, 0.0, 0.0]), 2.0, plate=plate)
    rate = zeta(radius, mass, inertia) * G / rho
    theta = solve_ivp(lambda t, y: [y[1], rate * np.sin(y[0])], (0.0, 2.0), [np.arcsin(0.01 / rho), 0.0],
                      t_eval=run.t, method="DOP853", rtol=1e-12, atol=1e-14).y[0]
    assert rho * np.sin(theta[-1]) > 0.1  # it did roll off (unstable: +zeta g x / rho)
    assert np.abs(run.ball_in_plate[:, 0] - rho * np.sin(theta)).max() < 1e-5
    assert np.abs(run.ball_in_plate[:, 2] - (rho * np.cos(theta) - plate.radius)).max() < 1e-5


def test_pivot_motion_derivatives():
    """The plate surface's rate and acceleration derived from the pivot's match finite differences."""
    motion = PlateGeometry(pivot_depth=0.02).surface_motion(
        _sines(5, np.array([0.03, 0.03, 0.03, np.deg2rad(10.0), np.deg2rad(10.0)])))
    step = 1e-6
    for t in (0.0, 0.37, 1.3):
        q, dq, ddq = motion(t)
        (q_plus, dq_plus, _), (q_minus, dq_minus, _) = motion(t + step), motion(t - step)
        np.testing.assert_allclose(dq, (q_plus - q_minus) / (2 * step), atol=1e-8)
        np.testing.assert_allclose(ddq, (dq_plus - dq_minus) / (2 * step), atol=1e-7)
        pivot = _sines(5, np.array([0.03, 0.03, 0.03, np.deg2rad(10.0), np.deg2rad(10.0)]))(t)[0]
        np.testing.assert_allclose(q[:3] - pivot[:3], 0.02 * world_from_plate_rotation(q)[:, 2])


def test_spin_about_the_normal_is_free():
    """condim 3: no torsional friction, so a spinning ball on a still level plate keeps its spin."""
    radius, mass, inertia = BASKETBALL
    run = run_mujoco(constant_acceleration_motion(np.zeros(5), np.zeros(5)), radius, mass, inertia,
                     np.zeros(4), 1.0, spin0=10.0)
    np.testing.assert_allclose(run.ball_omega_world[:, 2], 10.0, rtol=1e-9)
    assert np.abs(run.ball_in_plate[:, :2]).max() < 1e-9


def _sines(seed: int, amplitude: np.ndarray, n_terms: int = 3) -> SineMotion:
    rng = np.random.default_rng(seed)
    return SineMotion(offset=np.zeros(5),
                      amplitude=amplitude[:, None] * rng.uniform(0.3, 1.0, (5, n_terms)) / n_terms,
                      omega=2 * np.pi * rng.uniform(0.3, 1.5, (5, n_terms)),
                      phase=rng.uniform(0, 2 * np.pi, (5, n_terms)))


def _plate_rolling_on_still_ball(tilt: SineMotion, centre: np.ndarray, radius: float, duration: float):
    """Plate motion that rolls the plate without slip on a ball held still at ``centre`` (W).

    With the contact point s = [s_x, s_y, 0] in P, the plate rotating with rates w (in P) must move it
    by ds/dt = r [-w_y, w_x, 0]; the plate origin is then centre - R (r e_z + s).
    Returns the plate motion and s(0), ds/dt(0).
    """
    def s_dot(a, da):
        return np.array([-radius * da[4] * np.cos(a[3]), radius * da[3]])

    s_x = solve_ivp(lambda t, y: s_dot(*tilt(t)[:2])[:1], (0.0, duration + 0.01), [0.0], method="DOP853",
                    rtol=1e-12, atol=1e-15, dense_output=True).sol
    alpha_x0 = tilt(0.0)[0][3]

    def motion(t):
        a, da, dda = tilt(t)
        s = np.array([s_x(t)[0], radius * (a[3] - alpha_x0)])
        ds = s_dot(a, da)
        dds = np.array([-radius * (dda[4] * np.cos(a[3]) - da[4] * da[3] * np.sin(a[3])),
                        radius * dda[3]])
        rotation = world_from_plate_rotation(a)
        omega = plate_angular_velocity_world(a, da)
        cy, sy = np.cos(a[4]), np.sin(a[4])
        domega = np.array([dda[3] * cy - da[3] * da[4] * sy, dda[4], -dda[3] * sy - da[3] * da[4] * cy])
        u = rotation @ np.array([s[0], s[1], radius])
        du = rotation @ np.array([ds[0], ds[1], 0.0])
        ddu = rotation @ np.array([dds[0], dds[1], 0.0])
        q = a.copy()
        q[:3] = centre - u
        dq = da.copy()
        dq[:3] = -cross3(omega, u) - du
        ddq = dda.copy()
        ddq[:3] = (-cross3(domega, u) - cross3(omega, cross3(omega, u))
                   - 2 * cross3(omega, du) - ddu)
        return q, dq, ddq

    return motion, np.array([0.0, 0.0, *s_dot(*tilt(0.0)[:2])])


def test_rotating_the_plate_about_the_contact_point_leaves_a_resting_ball_still():
    """g = 0: the plate rolls on the ball (rotating about the contact point); the ball stays put in W.

    Without gravity the contact carries no load, so this checks the plate drive: the plate stays
    tangent to the ball (neither pressing into it nor leaving it) and never pushes it.
    """
    radius, mass, inertia = BASKETBALL
    tilt = _sines(7, np.array([0, 0, 0, np.deg2rad(8.0), np.deg2rad(8.0)]))
    centre = np.array([0.05, -0.03, 0.3])
    motion, ball0 = _plate_rolling_on_still_ball(tilt, centre, radius, 2.0)
    q0, dq0, _ = motion(0.0)
    np.testing.assert_allclose(q0[:3] + world_from_plate_rotation(q0) @ [0, 0, radius], centre)
    run = run_mujoco(motion, radius, mass, inertia, ball0, 2.0, gravity=0.0, spin0=0.0)
    assert np.ptp(run.ball_in_plate[:, 0]) > 0.01  # the ball did move across the plate
    assert np.abs(run.ball_in_plate[:, 2] - radius).max() < 1e-9
    assert np.abs(run.ball_pos_world - centre).max() < 1e-6
    assert np.abs(run.ball_omega_world).max() < 1e-6


def test_the_ball_does_not_slip_on_a_moving_plate():
    """The contact point of the ball moves with the plate's (tangentially; normally up to settling)."""
    radius, mass, inertia = BASKETBALL
    motion = _sines(11, np.array([0.03, 0.03, 0.03, np.deg2rad(3.0), np.deg2rad(3.0)]))
    run = run_mujoco(motion, radius, mass, inertia, np.array([0.0, 0.0, 0.05, 0.0]), 2.0)
    normal = world_from_plate_rotation(np.array([motion(t)[0] for t in run.t]))[:, :, 2]
    slip_normal = np.sum(run.slip_velocity * normal, axis=1)
    slip_tangential = run.slip_velocity - slip_normal[:, None] * normal
    speed = np.linalg.norm(run.ball_vel_world, axis=1)
    assert speed.max() > 0.05
    assert np.linalg.norm(slip_tangential, axis=1).max() < 1e-5 * speed.max()
    assert np.abs(slip_normal[20:]).max() < 1e-5 * speed.max()
