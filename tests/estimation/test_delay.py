"""Delay compensation: replay and augmented state against an on-time oracle; the gain over none."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from estimation_models import constant_velocity, matrix_sqrt, pendulum, simulate

from ballbal.estimation import ekf
from ballbal.estimation.delay import Augmented, Channel, FifoReplay, FilterModel
from ballbal.estimation.filter import BallPlateEstimator
from ballbal.estimation.settings import EstimatorSettings

ROBOT, BALL = slice(0, 2), slice(2, 4)
NO_GATE = dict(d_max=None, mahalanobis_gate=None)


def _streams(steps: int, seed: int, dropout: float = 0.2):
    rng = np.random.default_rng(seed)
    inputs = rng.standard_normal((steps, 2))
    robot = [None if rng.random() < dropout else rng.standard_normal(2) for _ in range(steps)]
    ball = [None if rng.random() < dropout else rng.standard_normal(2) for _ in range(steps)]
    return inputs, robot, ball


def _oracle(model: FilterModel, x0, P0, inputs, robot, ball, k: int, d_robot: int, d_ball: int):
    """Ordinary filter over frames 1..k with every measurement filed at the frame it was taken
    (arrival frame - delay), using only what has arrived by frame k."""
    x, P = x0, P0
    for j in range(1, k + 1):
        x, P = ekf.predict(x, P, inputs[j - 1], model.transition, model.Q)
        z = np.full(model.n_outputs, np.nan)
        for rows, stream, delay in ((ROBOT, robot, d_robot), (BALL, ball, d_ball)):
            arrival = j + delay
            if arrival <= k and stream[arrival - 1] is not None:
                z[rows] = stream[arrival - 1]
        result = ekf.update(x, P, z, model.h, model.H, model.R)
        x, P = result.x, result.P
    return x, P


@pytest.mark.parametrize("mode", ["replay", "augmented"])
@pytest.mark.parametrize("delays", [(1, 3), (0, 2), (2, 2), (3, 1)])
def test_compensated_estimate_equals_the_on_time_filter_on_a_linear_model(mode, delays):
    model = constant_velocity()
    d_robot, d_ball = delays
    settings = EstimatorSettings(delay_compensation=mode, robot_delay_frames=d_robot,
                                 ball_delay_frames=d_ball, **NO_GATE)
    x0, P0 = np.array([0.1, -0.2, 0.0, 0.5]), np.eye(4)
    estimator = BallPlateEstimator(model, settings, x0, P0, robot_rows=ROBOT, ball_rows=BALL)
    inputs, robot, ball = _streams(30, seed=4)
    for k in range(1, 31):
        estimate = estimator.step(inputs[k - 1], robot[k - 1], ball[k - 1])
        x_ref, P_ref = _oracle(model, x0, P0, inputs, robot, ball, k, d_robot, d_ball)
        np.testing.assert_allclose(estimate.x, x_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(estimate.P, P_ref, rtol=0, atol=1e-10)


def test_mode_none_fuses_late_measurements_as_if_current():
    model = constant_velocity()
    settings = EstimatorSettings(delay_compensation="none", **NO_GATE)
    x0, P0 = np.zeros(4), np.eye(4)
    estimator = BallPlateEstimator(model, settings, x0, P0, robot_rows=ROBOT, ball_rows=BALL)
    inputs, robot, ball = _streams(20, seed=2)
    for k in range(1, 21):
        estimate = estimator.step(inputs[k - 1], robot[k - 1], ball[k - 1])
    x_ref, _ = _oracle(model, x0, P0, inputs, robot, ball, 20, 0, 0)
    np.testing.assert_allclose(estimate.x, x_ref, atol=1e-12)


def test_measurements_from_before_the_start_are_discarded_and_counted():
    model = constant_velocity()
    for mode in ("replay", "augmented"):
        estimator = BallPlateEstimator(model, EstimatorSettings(delay_compensation=mode),
                                       np.zeros(4), np.eye(4), robot_rows=ROBOT, ball_rows=BALL)
        statuses = [estimator.step(np.zeros(2), np.zeros(2), np.zeros(2)).ball for _ in range(5)]
        assert statuses == ["too_old"] * 3 + ["fused"] * 2
        assert estimator.counters.too_old == 3


def test_channels_are_validated():
    with pytest.raises(ValueError, match="whole number"):
        Channel(slice(0, 2), -1)
    with pytest.raises(ValueError, match="non-empty slice"):
        Channel(slice(2, 2), 1)


def _tilting_plate(dt: float):
    """Linear 1-D ball on a tilting plate: [alpha, dalpha, x_B, dx_B], command u = alpha_ref.

    Plate: alpha'' = -k (alpha - u) - c alpha' (a robot-like inner loop); ball:
    x_B'' = zeta g alpha. Exact zero-order-hold discretisation.
    """
    k, c, zeta_g = 400.0, 40.0, 0.6 * 9.81
    A = np.array([[0, 1, 0, 0], [-k, -c, 0, 0], [0, 0, 0, 1], [zeta_g, 0, 0, 0]], dtype=float)
    B = np.array([[0], [k], [0], [0]], dtype=float)
    block = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 5))]]) * dt)
    F, G = block[:4, :4], block[:4, 4:]
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    Q = np.diag([1e-10, 1e-8, 1e-8, (0.02 * dt) ** 2])
    R = np.diag([0.001**2, 0.015**2])
    return FilterModel(lambda x, u: (F @ x + G @ u, F), None, H, Q, R)


def test_delay_compensation_clearly_reduces_the_ball_position_error():
    """Thesis 2.6.1: ball 3 frames late, robot 1 frame; the plate swings the ball about."""
    dt, steps = 0.02, 500
    model = _tilting_plate(dt)
    rng = np.random.default_rng(21)
    t = dt * np.arange(1, steps + 1)
    inputs = (0.1 * np.sin(2 * np.pi * 0.5 * t))[:, None]
    x = np.zeros(4)
    truth, taken = [], []
    Lq, Lr = matrix_sqrt(model.Q), matrix_sqrt(model.R)
    for u in inputs:
        x = model.transition(x, u)[0] + Lq @ rng.standard_normal(4)
        truth.append(x)
        taken.append(model.output(x) + Lr @ rng.standard_normal(2))
    truth, taken = np.array(truth), np.array(taken)
    rms = {}
    for mode in ("replay", "augmented", "none"):
        settings = EstimatorSettings(delay_compensation=mode, ball_delay_frames=3,
                                     robot_delay_frames=1, d_max=0.04)
        est = BallPlateEstimator(model, settings, np.zeros(4), np.diag([1e-4, 1e-2, 1e-2, 1e-2]),
                                 robot_rows=slice(0, 1), ball_rows=slice(1, 2))
        errors = []
        for k in range(steps):
            z_robot = taken[k - 1, :1] if k >= 1 else None
            z_ball = taken[k - 3, 1:] if k >= 3 else None
            errors.append(est.step(inputs[k], z_robot, z_ball).x[2] - truth[k, 2])
        rms[mode] = float(np.sqrt(np.mean(np.square(errors[100:]))))
    print("ball position RMS error (m):", {m: round(v, 5) for m, v in rms.items()})
    assert rms["replay"] < 0.5 * rms["none"]
    assert rms["augmented"] == pytest.approx(rms["replay"], rel=1e-6)
    assert rms["replay"] < 0.006 < rms["none"]


def test_augmented_state_layout():
    model = constant_velocity()
    channels = (Channel(ROBOT, 1), Channel(BALL, 3))
    aug = Augmented(model, np.array([1.0, 2.0, 0.0, 0.0]), np.eye(4), channels)
    assert aug.model.n_states == 4 + 2 * 1 + 2 * 3
    np.testing.assert_allclose(aug.x[4:], [1, 2] + [3, -1] * 3)
    replay = FifoReplay(model, np.zeros(4), np.eye(4), channels)
    assert replay.present_state()[0].shape == (4,)


def test_augmented_state_with_a_nonlinear_output_tracks_like_the_replay():
    """Pendulum measured as (sin, cos), 1 and 3 frames late: first order vs exact relinearised."""
    model = pendulum()
    rng = np.random.default_rng(17)
    inputs = np.zeros((300, 1))
    truth, taken = simulate(model, np.array([0.8, 0.0]), inputs, rng)
    estimates = {}
    for mode in ("replay", "augmented"):
        settings = EstimatorSettings(delay_compensation=mode, robot_delay_frames=1,
                                     ball_delay_frames=3, **NO_GATE)
        est = BallPlateEstimator(model, settings, np.array([0.7, 0.0]), 0.05 * np.eye(2),
                                 robot_rows=slice(0, 1), ball_rows=slice(1, 2))
        estimates[mode] = np.array([
            est.step(inputs[k], taken[k - 1, :1] if k >= 1 else None,
                     taken[k - 3, 1:] if k >= 3 else None).x for k in range(300)])
    for mode, x in estimates.items():
        assert np.sqrt(np.mean((x[50:, 0] - truth[50:, 0]) ** 2)) < 0.02, mode
    assert np.abs(estimates["augmented"][50:] - estimates["replay"][50:]).max() < 0.02


# Rewind (the maneuver detection's re-fusion) ------------------------------------------------

def _plain_advance(model, x, P, frame):
    """Predict and fuse whatever the frame holds (no gate)."""
    frame.unjudged = [False] * len(frame.unjudged)
    x, P = ekf.predict(x, P, frame.u, model.transition, model.Q)
    result = ekf.update(x, P, frame.z, model.h, model.H, model.R)
    return result.x, result.P


def test_a_rewind_that_changes_nothing_replays_the_same_estimates():
    """FifoReplay with history: rewinding from inside ``advance`` to a kept frame (or past the
    anchor) and replaying with the measurements as they arrived gives the estimates of a replay
    that never rewound, bit for bit; the frames after it are unjudged again."""
    model = constant_velocity()
    channels = (Channel(ROBOT, 1), Channel(BALL, 3))
    inputs, robot, ball = _streams(40, seed=9)
    plain = FifoReplay(model, np.zeros(4), np.eye(4), channels)
    kept = FifoReplay(model, np.zeros(4), np.eye(4), channels, history=6)
    rewinds = {12: 5, 20: 19, 30: 30, 35: 29}  # step -> frame to go back to
    for k in range(1, 41):
        arrivals = (robot[k - 1], ball[k - 1])
        x_ref, P_ref = plain.step(inputs[k - 1], arrivals, _plain_advance)
        state = {"armed": k in rewinds, "rejudged": []}

        def advance(model, x, P, frame, state=state, k=k):
            if any(frame.unjudged) and not state["armed"]:
                state["rejudged"].append(frame.time)
            if state["armed"] and frame.time == k:  # the newest frame: go back from it
                state["armed"] = False
                kept.rewind(rewinds[k])
            return _plain_advance(model, x, P, frame)

        x, P = kept.step(inputs[k - 1], arrivals, advance)
        np.testing.assert_array_equal(x, x_ref)
        np.testing.assert_array_equal(P, P_ref)
        assert kept.anchor_time == max(k - 3, 0)
        if k in rewinds:  # every frame after the rewound one with an arrival is judged again
            start = min(rewinds[k], k - 3)  # the anchor had moved to k - 3 by then
            expected = [t for t in range(start + 1, k + 1)
                        if any(v is not None for v in kept.frame(t).arrived)]
            assert expected
            assert state["rejudged"][-len(expected):] == expected


def test_a_rewind_needs_the_history():
    model = constant_velocity()
    channels = (Channel(ROBOT, 1), Channel(BALL, 3))
    with pytest.raises(ValueError, match="history"):
        FifoReplay(model, np.zeros(4), np.eye(4), channels).rewind(0)
    with pytest.raises(ValueError, match="history"):
        FifoReplay(model, np.zeros(4), np.eye(4), channels, history=-1)
    replay = FifoReplay(model, np.zeros(4), np.eye(4), channels, history=2)
    for k in range(1, 12):
        replay.step(np.zeros(2), (np.zeros(2), np.zeros(2)), _plain_advance)
    assert replay.anchor_time == 8
    assert replay.frame(6).posterior is not None and replay.frame(11).posterior is None
    with pytest.raises(ValueError, match="no longer kept"):
        replay.rewind(5)
    with pytest.raises(KeyError):
        replay.frame(5)
    # the measurements as they arrived: robot 1 frame late, ball 3 (frame 8's came at 11)
    np.testing.assert_array_equal(replay.frame(10).arrived[0], np.zeros(2))
    np.testing.assert_array_equal(replay.frame(8).arrived[1], np.zeros(2))
    assert replay.frame(11).arrived[0] is None and replay.frame(9).arrived[1] is None
