"""Reference trajectories: analytic derivatives, exact geometry, time scaling, superposition,
and the tilt feed-forward against the linearised flat-plate model."""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.control.trajectory import (CircleSpec, CurveSpec, FeedforwardSpec, HeartSpec,
                                        RectangleSpec, Reference, StepSpec, feedforward_plate,
                                        smoothstep)
from ballbal.model.state import state_index

ZETA_BASKETBALL = 0.6007
R_BASKETBALL = 0.122
G = 9.81


def _lissajous(s):
    return np.stack([0.1 * np.sin(s), 0.05 * np.sin(2 * s + 0.3)], axis=1)


SPECS = {
    "step": StepSpec("y_P", ((2.0, 0.2), (2.5, -0.1)), initial=0.05, transition_time=1.0),
    "circle": CircleSpec(0.1, period=4.0, phase=0.4, centre=(0.02, -0.01), ramp_time=1.5,
                         time_scale=1.3, start_time=0.5),
    "circle_speed_cw": CircleSpec(0.05, speed=0.2, clockwise=True, coordinates=("x_P", "z_P")),
    "heart": HeartSpec(0.25, period=8.0, centre=(0.01, 0.0), ramp_time=2.0, time_scale=0.7),
    "rectangle": RectangleSpec(0.2, 0.12, speed=0.1, corner_radius=0.03, ramp_time=1.0),
    "rectangle_cw": RectangleSpec(0.2, 0.12, speed=0.1, corner_radius=0.03, clockwise=True),
    "curve_numeric": CurveSpec(_lissajous, ramp_time=1.0, time_scale=2.0),
    "curve_analytic": CurveSpec(
        lambda s: np.sin(s)[:, None], coordinates=("alpha_x",),
        derivative=lambda s: np.cos(s)[:, None],
        second_derivative=lambda s: -np.sin(s)[:, None]),
}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_analytic_derivatives_match_finite_differences(name):
    spec = SPECS[name]
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 12.0, 400))
    h = 1e-5
    mid = spec.evaluate(t)
    plus, minus = spec.evaluate(t + h), spec.evaluate(t - h)
    fd_vel = (plus.position - minus.position) / (2 * h)
    fd_acc = (plus.velocity - minus.velocity) / (2 * h)
    k = len(spec.coordinates)
    assert mid.position.shape == mid.velocity.shape == mid.acceleration.shape == (len(t), k)
    scale_v = np.abs(mid.velocity).max() + 1e-12
    scale_a = np.abs(mid.acceleration).max() + 1e-12
    # The rounded rectangle's acceleration jumps where an arc meets an edge: skip those instants.
    keep = np.all(np.abs(fd_acc - mid.acceleration) < 1e-4 * scale_a, axis=1)
    assert np.mean(keep) > 0.98
    np.testing.assert_allclose(fd_vel, mid.velocity, atol=1e-5 * scale_v)
    if "rectangle" not in name:
        assert keep.all()


def test_circle_radius_period_and_speed_are_exact():
    spec = CircleSpec(0.15, period=5.0, centre=(0.1, -0.2), phase=0.3)
    t = np.linspace(0.0, 20.0, 1001)
    s = spec.evaluate(t)
    np.testing.assert_allclose(np.linalg.norm(s.position - [0.1, -0.2], axis=1), 0.15, rtol=1e-12)
    np.testing.assert_allclose(spec.evaluate(t + 5.0).position, s.position, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.velocity, axis=1), 2 * np.pi * 0.15 / 5.0)
    np.testing.assert_allclose(np.linalg.norm(s.acceleration, axis=1),
                               0.15 * (2 * np.pi / 5.0) ** 2)
    np.testing.assert_allclose(s.position[0], [0.1 + 0.15 * np.cos(0.3), -0.2 + 0.15 * np.sin(0.3)])
    by_speed = CircleSpec(0.15, speed=0.3)
    assert by_speed.lap_time == pytest.approx(2 * np.pi * 0.15 / 0.3)
    np.testing.assert_allclose(np.linalg.norm(by_speed.evaluate(t).velocity, axis=1), 0.3)
    # counter-clockwise: the angular momentum about the centre is positive; clockwise negative
    for clockwise, sign in ((False, 1), (True, -1)):
        c = CircleSpec(0.1, period=2.0, clockwise=clockwise).evaluate(t)
        cross = c.position[:, 0] * c.velocity[:, 1] - c.position[:, 1] * c.velocity[:, 0]
        assert np.all(sign * cross > 0)


def test_ramp_starts_at_the_centre_and_reaches_full_radius():
    spec = CircleSpec(0.1, period=4.0, centre=(0.05, 0.0), start_time=1.0, ramp_time=2.0)
    s = spec.evaluate(np.array([0.0, 1.0, 3.0, 7.0]))
    np.testing.assert_allclose(s.position[:2], [[0.05, 0.0], [0.05, 0.0]], atol=1e-15)
    np.testing.assert_allclose(s.velocity[:2], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(s.position[2:] - [0.05, 0.0], axis=1), 0.1)
    value, d, dd = smoothstep(np.array([0.0, 1.0, 2.0, 3.0]), 1.0, 2.0)
    np.testing.assert_allclose(value, [0.0, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(d[[0, 1, 3]], 0.0)
    np.testing.assert_allclose(dd, 0.0, atol=1e-15)  # no jump in acceleration at either end


def test_rectangle_corners_and_path_length():
    sharp = RectangleSpec(0.3, 0.2, speed=0.1)
    assert sharp.path_length == pytest.approx(1.0)
    # starting at the lower edge's middle, counter-clockwise: corners after 0.15, 0.35, 0.65, 0.85 m
    corners = sharp.evaluate(np.array([1.5, 3.5, 6.5, 8.5, 10.0])).position
    np.testing.assert_allclose(corners, [[0.15, -0.1], [0.15, 0.1], [-0.15, 0.1], [-0.15, -0.1],
                                         [0.0, -0.1]], atol=1e-12)
    cw = RectangleSpec(0.3, 0.2, speed=0.1, clockwise=True).evaluate(np.array([1.5])).position
    np.testing.assert_allclose(cw, [[-0.15, -0.1]], atol=1e-12)

    rho = 0.04
    rounded = RectangleSpec(0.3, 0.2, speed=0.1, corner_radius=rho, centre=(0.01, 0.02))
    assert rounded.path_length == pytest.approx(1.0 - (8 - 2 * np.pi) * rho)
    t = np.linspace(0.0, rounded.lap_time, 200001)
    s = rounded.evaluate(t)
    length = np.sum(np.linalg.norm(np.diff(s.position, axis=0), axis=1))
    assert length == pytest.approx(rounded.path_length, rel=1e-8)
    np.testing.assert_allclose(s.position[-1], s.position[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.velocity, axis=1), 0.1)
    acc = np.linalg.norm(s.acceleration, axis=1)
    assert set(np.round(acc, 9)) == {0.0, round(0.1**2 / rho, 9)}
    # the arcs take (2 pi rho) / speed of each lap
    assert np.mean(acc > 0) == pytest.approx(2 * np.pi * rho / rounded.path_length, abs=1e-4)
    rel = s.position - [0.01, 0.02]
    assert rel[:, 0].max() == pytest.approx(0.15) and rel[:, 0].min() == pytest.approx(-0.15)
    assert rel[:, 1].max() == pytest.approx(0.10) and rel[:, 1].min() == pytest.approx(-0.10)
    # on a rounded corner the path keeps the corner radius from the arc's centre
    corner = rel[(rel[:, 0] > 0.15 - rho) & (rel[:, 1] > 0.1 - rho)]
    np.testing.assert_allclose(np.linalg.norm(corner - [0.15 - rho, 0.1 - rho], axis=1), rho)


def test_heart_is_closed_and_sized():
    spec = HeartSpec(0.3, period=6.0, centre=(0.02, -0.03))
    t = np.linspace(0.0, 6.0, 60001)
    s = spec.evaluate(t)
    for part in (s.position, s.velocity, s.acceleration):
        np.testing.assert_allclose(part[-1], part[0], atol=1e-12)
    rel = s.position - [0.02, -0.03]
    assert rel[:, 0].max() - rel[:, 0].min() == pytest.approx(0.3, rel=1e-9)
    assert rel[:, 0].max() + rel[:, 0].min() == pytest.approx(0.0, abs=1e-12)
    assert rel[:, 1].max() + rel[:, 1].min() == pytest.approx(0.0, abs=1e-6)
    # the cusps (top dip at the start, bottom tip at half period) are passed at zero speed
    np.testing.assert_allclose(spec.evaluate(np.array([0.0, 3.0])).velocity, 0.0, atol=1e-12)
    assert spec.evaluate(np.array([3.0])).position[0, 1] == pytest.approx(rel[:, 1].min() - 0.03)


@pytest.mark.parametrize("make", [
    lambda k: CircleSpec(0.1, period=4.0, phase=0.2, time_scale=k),
    lambda k: HeartSpec(0.2, period=10.0, time_scale=k),
    lambda k: RectangleSpec(0.2, 0.1, speed=0.05, corner_radius=0.02, time_scale=k),
    lambda k: CurveSpec(_lissajous, time_scale=k),
])
def test_time_scale_doubles_velocity_and_quadruples_acceleration(make):
    t = np.linspace(0.0, 10.0, 301)
    slow, fast = make(1.0).evaluate(t), make(2.0).evaluate(t / 2)
    np.testing.assert_allclose(fast.position, slow.position, atol=1e-12)
    np.testing.assert_allclose(fast.velocity, 2 * slow.velocity, atol=1e-9)
    np.testing.assert_allclose(fast.acceleration, 4 * slow.acceleration, atol=1e-6)


def test_step_of_the_thesis_set_point_experiment():
    step = StepSpec("y_P", ((2.0, 0.2),))
    s = step.evaluate(np.array([0.0, 1.999, 2.0, 5.0]))
    np.testing.assert_allclose(s.position[:, 0], [0.0, 0.0, 0.2, 0.2])
    np.testing.assert_allclose(s.velocity, 0.0)
    smooth = StepSpec("y_P", ((2.0, 0.2),), transition_time=0.5)
    t = np.linspace(0.0, 4.0, 40001)
    v = smooth.evaluate(t).velocity[:, 0]
    assert np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) == pytest.approx(0.2, rel=1e-6)
    assert smooth.evaluate(np.array([2.25])).position[0, 0] == pytest.approx(0.1)


def test_reference_superposes_and_orders_states_like_the_model():
    plate_circle = CircleSpec(0.05, period=3.0, coordinates=("x_P", "y_P"))
    plate_step = StepSpec("y_P", ((2.0, 0.2),), transition_time=1.0)
    ball_heart = HeartSpec(0.2, period=10.0)
    ball_offset = StepSpec("x_B", initial=0.03)
    ref = Reference(ball=(ball_heart, ball_offset), plate=(plate_circle, plate_step))
    t = np.linspace(0.0, 6.0, 61)
    for spin, n in ((False, 19), (True, 20)):
        x = ref.states(t, spin=spin)
        assert x.shape == (61, n)
    x = ref.states(t, spin=True)
    c, st, h = plate_circle.evaluate(t), plate_step.evaluate(t), ball_heart.evaluate(t)
    col = lambda name: x[:, state_index(name)]  # noqa: E731
    np.testing.assert_allclose(col("x_P"), c.position[:, 0])
    np.testing.assert_allclose(col("y_P"), c.position[:, 1] + st.position[:, 0])
    np.testing.assert_allclose(col("dy_P"), c.velocity[:, 1] + st.velocity[:, 0])
    np.testing.assert_allclose(col("ddx_P"), c.acceleration[:, 0])
    np.testing.assert_allclose(col("x_B"), h.position[:, 0] + 0.03)
    np.testing.assert_allclose(col("dy_B"), h.velocity[:, 1])
    for name in ("z_P", "alpha_x", "dalpha_y", "ddz_P", "sigma"):
        np.testing.assert_array_equal(col(name), 0.0)
    command = ref.command(t)
    assert command.shape == (61, 5)
    np.testing.assert_allclose(command, x[:, :5])


def _linear_ball_acceleration(alpha, ddalpha, plate_acc, zeta, r_b):
    """The linearised flat-plate model (DESIGN.md 4, ``physical``): [ddx_B, ddy_B], (n, 2)."""
    ddx = zeta * (G * alpha[:, 1] - plate_acc[:, 0]) - r_b * ddalpha[:, 1]
    ddy = zeta * (-G * alpha[:, 0] - plate_acc[:, 1]) + r_b * ddalpha[:, 0]
    return np.stack([ddx, ddy], axis=1)


def test_feedforward_tilt_produces_the_ball_acceleration_in_the_linear_model():
    t = np.linspace(0.0, 10.0, 501)
    ball = CircleSpec(0.1, period=5.0, ramp_time=2.0)
    plate = CircleSpec(0.08, period=4.0, coordinates=("x_P", "y_P"), ramp_time=2.0)
    ref = Reference(ball=(ball,), plate=(plate,), feedforward=FeedforwardSpec(ZETA_BASKETBALL))
    want = ball.evaluate(t).acceleration
    plate_acc = plate.evaluate(t).acceleration
    tilt = feedforward_plate(want, ZETA_BASKETBALL, G, plate_acc)
    plate_ref = ref.plate_samples(t)
    np.testing.assert_allclose(plate_ref.position[:, 3:], tilt)
    ddtilt = plate_ref.acceleration[:, 3:]
    # a point-mass ball (r_B = 0) follows exactly ...
    got = _linear_ball_acceleration(tilt, ddtilt, plate_acc, ZETA_BASKETBALL, 0.0)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # ... a basketball, on a steady circle, up to the neglected r_B ddalpha term, whose relative
    # size is r_B omega^2 / (zeta g) (3.3 % for a 5 s circle)
    steady = Reference(ball=(CircleSpec(0.1, period=5.0),),
                       feedforward=FeedforwardSpec(ZETA_BASKETBALL))
    circle = steady.ball_samples(t).acceleration
    samples = steady.plate_samples(t)
    got = _linear_ball_acceleration(samples.position[:, 3:], samples.acceleration[:, 3:],
                                    np.zeros_like(circle), ZETA_BASKETBALL, R_BASKETBALL)
    error = np.linalg.norm(got - circle, axis=1) / np.linalg.norm(circle, axis=1)
    omega = 2 * np.pi / 5.0
    # (not t = 0: without a ramp the circle jumps in there, an impulse in the tilt's acceleration)
    expected = R_BASKETBALL * omega**2 / (ZETA_BASKETBALL * G)
    np.testing.assert_allclose(error[1:], expected, rtol=1e-4)
    # the tilt's rate and acceleration are the time derivatives of the tilt
    h = 1e-4
    fd = (ref.plate_samples(t + h).position - ref.plate_samples(t - h).position)[:, 3:] / (2 * h)
    np.testing.assert_allclose(plate_ref.velocity[:, 3:], fd, atol=1e-4 * np.abs(fd).max())
    # sign convention: alpha_y > 0 rolls the ball to +x, alpha_x > 0 to -y
    assert feedforward_plate(np.array([[1.0, 0.0]]), 0.5)[0, 1] > 0
    assert feedforward_plate(np.array([[0.0, 1.0]]), 0.5)[0, 0] < 0


@pytest.mark.parametrize("make, field", [
    (lambda: CircleSpec(-0.1, period=1.0), "radius"),
    (lambda: CircleSpec(0.1), "period"),
    (lambda: CircleSpec(0.1, period=1.0, speed=1.0), "period"),
    (lambda: CircleSpec(0.1, period=0.0), "period"),
    (lambda: CircleSpec(0.1, speed=-1.0), "speed"),
    (lambda: CircleSpec(0.1, period=1.0, time_scale=0.0), "time_scale"),
    (lambda: CircleSpec(0.1, period=1.0, ramp_time=-1.0), "ramp_time"),
    (lambda: CircleSpec(0.1, period=1.0, coordinates=("x_B", "q")), "coordinates"),
    (lambda: HeartSpec(0.0, period=1.0), "size"),
    (lambda: HeartSpec(0.1, period=float("nan")), "period"),
    (lambda: RectangleSpec(0.2, 0.1, speed=0.1, corner_radius=0.06), "corner_radius"),
    (lambda: RectangleSpec(0.2, -0.1, speed=0.1), "height"),
    (lambda: StepSpec("y_P", ((2.0, 0.1), (1.0, 0.0))), "steps"),
    (lambda: StepSpec("w_P"), "coordinate"),
    (lambda: StepSpec("y_P", ((2.0,),)), "steps"),
    (lambda: CircleSpec(0.1, period=1.0, centre=(0.0, 0.0, 1.0)), "centre"),
    (lambda: CurveSpec(3.0), "function"),
    (lambda: Reference(ball=(StepSpec("y_P"),)), r"ball\[0\].coordinates"),
    (lambda: FeedforwardSpec(zeta=1.5), "zeta"),
])
def test_invalid_specs_name_the_field(make, field):
    with pytest.raises(ValueError, match=f"^{field}: "):
        make()


def test_curve_with_wrong_width_is_rejected():
    spec = CurveSpec(lambda s: np.zeros((len(s), 3)))
    with pytest.raises(ValueError, match="3 columns for 2 coordinates"):
        spec.evaluate(np.zeros(4))


def test_lists_from_a_config_become_tuples():
    spec = CircleSpec(0.1, period=2.0, centre=[0.1, 0], coordinates=["x_P", "y_P"])
    assert spec.centre == (0.1, 0.0) and spec.coordinates == ("x_P", "y_P")
    assert hash(spec) == hash(CircleSpec(0.1, period=2.0, centre=(0.1, 0.0),
                                         coordinates=("x_P", "y_P")))
    assert StepSpec("y_P", [[2.0, 0.2]]).steps == ((2.0, 0.2),)
