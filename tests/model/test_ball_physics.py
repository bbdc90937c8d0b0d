"""The ball model against physics: closed forms, energy, the rotating-plate check, symmetry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ballbal.model.ball import ball_derivative, ball_energy, ball_world_position
from ballbal.model.params import BallParams, ModelParams, PlateParams

BASKETBALL = BallParams("basketball", 0.122, 0.94, 0.0093)
GYMNASTIC = BallParams("gymnastic", 0.085, 0.417, 0.0012)
FLAT = PlateParams()
ROUNDED = PlateParams("rounded", 0.4)


def model(variant="physical", plate=FLAT, ball=BASKETBALL, gravity=9.81):
    return ModelParams(ball=ball, plate=plate, variant=variant, gravity=gravity)


def ball_state(params, *values):
    state = np.zeros(5)
    state[: len(values)] = values
    return state if params.has_spin else state[:4]


def integrate_with_plate(params, b0, plate_motion, duration, rtol=1e-10):
    """Integrate the ball driven by plate_motion(t) -> (15,) plate state."""
    def rhs(t, b):
        return ball_derivative(b, plate_motion(t), params)
    return solve_ivp(rhs, (0, duration), b0, rtol=rtol, atol=1e-12, dense_output=True,
                     method="DOP853")


def test_zeta_of_both_balls():
    assert BASKETBALL.zeta == pytest.approx(0.6007, abs=5e-5)
    assert GYMNASTIC.zeta == pytest.approx(0.7152, abs=5e-5)


@pytest.mark.parametrize("variant", ["physical", "thesis"])
@pytest.mark.parametrize("ball", [BASKETBALL, GYMNASTIC], ids=["basketball", "gymnastic"])
def test_fixed_tilt_gives_zeta_g_sin_alpha(variant, ball):
    params = model(variant, ball=ball)
    alpha = 0.2
    plate = np.zeros(15)
    plate[4] = alpha  # alpha_y > 0: the ball rolls to +x
    acc = ball_derivative(ball_state(params), plate, params)
    assert acc[2] == pytest.approx(ball.zeta * 9.81 * np.sin(alpha), rel=1e-12)
    assert acc[3] == pytest.approx(0.0, abs=1e-14)
    plate = np.zeros(15)
    plate[3] = alpha  # alpha_x > 0: the ball rolls to -y
    acc = ball_derivative(ball_state(params), plate, params)
    assert acc[3] == pytest.approx(-ball.zeta * 9.81 * np.sin(alpha), rel=1e-12)
    # a ball away from the centre on a tilted plate: still zeta g sin(alpha) along the slope
    plate = np.zeros(15)
    plate[4] = alpha
    acc = ball_derivative(ball_state(params, 0.1, -0.05), plate, params)
    assert acc[2] == pytest.approx(ball.zeta * 9.81 * np.sin(alpha), rel=1e-12)


@pytest.mark.parametrize("variant", ["physical", "thesis"])
@pytest.mark.parametrize("plate", [FLAT, ROUNDED, PlateParams(pivot_depth=0.02)],
                         ids=["flat", "rounded", "pivot"])
def test_energy_is_conserved_on_a_still_tilted_plate(variant, plate):
    params = model(variant, plate)
    pose = np.zeros(15)
    pose[2], pose[3], pose[4] = 0.5, 0.05, -0.08
    duration = 0.5 if plate.shape == "rounded" else 1.5  # the dome throws the ball off
    b0 = ball_state(params, 0.05, -0.02, 0.2, 0.1, 2.0)
    solution = integrate_with_plate(params, b0, lambda t: pose, duration)
    energies = [ball_energy(b, pose, params) for b in solution.y.T]
    assert np.ptp(solution.y[0]) > 0.05  # the ball really moved
    assert np.ptp(energies) < 1e-8 * abs(energies[0]) + 1e-9


def test_spin_is_conserved_on_a_still_flat_plate():
    params = model()
    pose = np.zeros(15)
    pose[4] = 0.1
    b0 = ball_state(params, 0.0, 0.0, 0.1, 0.2, 3.0)
    solution = integrate_with_plate(params, b0, lambda t: pose, 1.0)
    assert np.allclose(solution.y[4], 3.0, atol=1e-10)


def rotation_about_contact(t, amplitude):
    """Plate turning about the contact point of a ball resting at the plate's centre; it starts
    at rest (alpha = a (1 - cos w t)), so the resting ball is at rest in W too."""
    plate = np.zeros(15)
    for index, (scale, w) in zip((3, 4), ((1.0, 2 * np.pi), (1.5, 2.6 * np.pi))):
        a = amplitude * scale
        plate[index], plate[index + 5], plate[index + 10] = (
            a * (1 - np.cos(w * t)), a * w * np.sin(w * t), a * w**2 * np.cos(w * t))
    return plate


def world_acceleration(params, plate):
    """Ball centre acceleration in W for a ball at rest at the centre, plate at rest and level."""
    acc = ball_derivative(ball_state(params), plate, params)
    # c_W = p + R s with s = [x_B, y_B, r]: at rest and level, c'' = [x'' + r a_y'', y'' - r a_x'', .]
    r = params.ball.radius
    return np.array([acc[2] + r * plate[14], acc[3] - r * plate[13]])


def world_drift(variant, amplitude):
    params = model(variant, gravity=0.0)
    motion = lambda t: rotation_about_contact(t, amplitude)  # noqa: E731
    solution = integrate_with_plate(params, ball_state(params), motion, 1.0)
    start = ball_world_position(solution.y[:, 0], motion(0)[:5], params)
    return max(np.linalg.norm(ball_world_position(b, motion(t)[:5], params) - start)
               for t, b in zip(solution.t, solution.y.T))


def test_rotating_the_plate_about_the_contact_point_leaves_the_ball_still_in_w():
    plate = np.zeros(15)
    plate[13], plate[14] = 3.0, -2.0  # angular accelerations about the contact point
    assert np.allclose(world_acceleration(model("physical"), plate), 0.0, atol=1e-12)
    # the thesis' Lagrangian leaves the plate's rotation out of the ball's rotational energy:
    # the plate's angular acceleration drags the ball along, (1 - zeta) r alpha''
    thesis = world_acceleration(model("thesis"), plate)
    expected = (1 - BASKETBALL.zeta) * BASKETBALL.radius * np.array([-2.0, -3.0])
    assert np.allclose(thesis, expected, rtol=1e-9)
    # over a finite rotation the physical ball drifts only to second order in the angle
    physical_drift = [world_drift("physical", a) for a in (0.01, 0.005)]
    thesis_drift = world_drift("thesis", 0.005)
    assert physical_drift[0] / physical_drift[1] == pytest.approx(4.0, rel=0.15)
    assert thesis_drift > 20 * physical_drift[1]


def single_axis_motion(t, axis):
    """Plate moving along one axis (x_P with alpha_y) or its 90-degree image (y_P with -alpha_x)."""
    plate = np.zeros(15)
    pos, vel, acc = 0.03 * np.sin(3 * t), 0.09 * np.cos(3 * t), -0.27 * np.sin(3 * t)
    ang, dang, ddang = 0.05 * np.sin(5 * t), 0.25 * np.cos(5 * t), -1.25 * np.sin(5 * t)
    if axis == "x":
        plate[[0, 5, 10]] = pos, vel, acc
        plate[[4, 9, 14]] = ang, dang, ddang
    else:  # rotate the world by +90 degrees about z: x -> y, alpha_y -> -alpha_x
        plate[[1, 6, 11]] = pos, vel, acc
        plate[[3, 8, 13]] = -ang, -dang, -ddang
    return plate


@pytest.mark.parametrize("variant", ["physical", "thesis"])
@pytest.mark.parametrize("plate", [FLAT, ROUNDED], ids=["flat", "rounded"])
def test_x_y_symmetry(variant, plate):
    params = model(variant, plate)
    duration = 0.6 if plate.shape == "rounded" else 2.0  # the dome throws the ball off
    along_x = integrate_with_plate(params, ball_state(params, 0.05, 0.0, 0.1, 0.0),
                                   lambda t: single_axis_motion(t, "x"), duration)
    along_y = integrate_with_plate(params, ball_state(params, 0.0, 0.05, 0.0, 0.1),
                                   lambda t: single_axis_motion(t, "y"), duration)
    t = np.linspace(0, duration, 50)
    x_run, y_run = along_x.sol(t), along_y.sol(t)
    assert np.allclose(x_run[0], y_run[1], atol=1e-9)
    assert np.allclose(x_run[1], 0.0, atol=1e-9) and np.allclose(y_run[0], 0.0, atol=1e-9)


def test_pivot_offset_changes_the_tilt_acceleration_coupling():
    depth = 0.02
    params = model(plate=PlateParams(pivot_depth=depth))
    plate = np.zeros(15)
    plate[14] = 1.0  # angular acceleration about y
    acc = ball_derivative(ball_state(params), plate, params)
    r, zeta = BASKETBALL.radius, BASKETBALL.zeta
    assert acc[2] == pytest.approx(-(r + zeta * depth), rel=1e-12)


def test_rounded_plate_pushes_the_ball_outwards():
    params = model(plate=ROUNDED)
    acc = ball_derivative(ball_state(params, 0.01, 0.0), np.zeros(15), params)
    expected = 9.81 * BASKETBALL.zeta * 0.01 / (BASKETBALL.radius + 0.4)
    assert acc[2] == pytest.approx(expected, rel=1e-3)  # linear for small x_B


def test_parameters_reject_non_physical_values():
    with pytest.raises(ValueError, match="inertia"):
        dataclasses.replace(BASKETBALL, inertia=1.0)
    with pytest.raises(ValueError, match="radius"):
        dataclasses.replace(BASKETBALL, radius=-0.1)
    with pytest.raises(ValueError, match="plate"):
        ModelParams(ball=BASKETBALL, plate=PlateParams("rounded", 0.1))
