"""The estimator on the combined plant: settings, noise matrices, transition Jacobian, wrapper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbal.estimation import ekf
from ballbal.estimation.filter import (BallPlateEstimator, PlantTransition,
                                       initial_covariance, measurement_noise, plant_model,
                                       process_noise)
from ballbal.estimation.settings import EstimatorSettings
from ballbal.model import plant, state
from ballbal.model.params import BallParams, ModelParams

DT = 0.02
BASKETBALL = BallParams("basketball", 0.122, 0.94, 0.0093)


@pytest.fixture(scope="module", params=["physical", "thesis"])
def params(request) -> ModelParams:
    return ModelParams(BASKETBALL, variant=request.param)


def test_defaults_are_standard_deviations_and_the_thesis_values_a_preset():
    from ballbal.config import default_experiment

    s = EstimatorSettings()
    assert (s.process_noise_ball, s.process_noise_robot) == (1e-4, 0.001)
    assert (s.measurement_noise_ball, s.measurement_noise_robot) == (0.015, 0.001)
    assert (s.ball_delay_frames, s.robot_delay_frames, s.d_max) == (3, 1, 0.1)
    assert s.delay_compensation == "replay"
    R = measurement_noise(s)
    np.testing.assert_allclose(np.diag(R), [0.001**2] * 5 + [0.015**2] * 2)
    thesis = default_experiment(estimator={"preset": "thesis"}).estimator
    assert (thesis.process_noise_ball, thesis.measurement_noise_ball, thesis.d_max) == (
        0.02, 0.05, 0.04)
    assert thesis.maneuver_window == 0


@pytest.mark.parametrize("field, value, match", [
    ("delay_compensation", "smith", "replay, augmented, none"),
    ("process_noise_ball", -0.1, "positive"),
    ("measurement_noise_robot", float("nan"), "positive"),
    ("ball_delay_frames", 1.5, "whole number"),
    ("robot_delay_frames", -1, "whole number"),
    ("d_max", 0.0, "d_max"),
    ("mahalanobis_gate", 1.0, "probability"),
    ("measurement_noise_ball", "0.05", "positive"),
    ("max_consecutive_rejections", 0, "max_consecutive"),
])
def test_settings_reject_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        EstimatorSettings(**{field: value})


def test_process_noise_is_the_white_acceleration_and_jerk_model():
    s = EstimatorSettings(process_noise_ball=0.3, process_noise_robot=0.2)
    Q = process_noise(s, DT, spin=True)
    assert Q.shape == (20, 20)
    ball = np.ix_([state.BALL_POS.start, state.BALL_VEL.start],
                  [state.BALL_POS.start, state.BALL_VEL.start])
    np.testing.assert_allclose(Q[ball], 0.3**2 * np.array([[DT**4 / 4, DT**3 / 2],
                                                           [DT**3 / 2, DT**2]]))
    assert Q[state.ACCEL.start, state.ACCEL.start] == pytest.approx((0.2 * DT) ** 2)
    assert np.linalg.eigvalsh(Q).min() > -1e-18
    assert process_noise(s, DT, spin=False).shape == (19, 19)
    assert initial_covariance(s, spin=False).shape == (19, 19)


def _finite_difference(params, x, u, eps=1e-6):
    c = plant.compiled(params)
    columns = []
    for j in range(x.size):
        d = np.zeros(x.size)
        d[j] = eps
        columns.append((plant.rk4(x + d, u, DT, 1, c.gains, c.code, c.vector)
                        - plant.rk4(x - d, u, DT, 1, c.gains, c.code, c.vector)) / (2 * eps))
    return np.column_stack(columns)


def test_plant_transition_is_the_plant_step_and_its_jacobian(params):
    transition = PlantTransition(params, DT)
    x0, u0 = plant.equilibrium(params)
    x_next, F = transition(x0, u0)
    np.testing.assert_array_equal(x_next, plant.step(x0, u0, DT, params, substeps=1))
    np.testing.assert_allclose(F, _finite_difference(params, x0, u0), atol=1e-7)
    rng = np.random.default_rng(2)
    x = 0.02 * rng.standard_normal(params.n_states)
    u = 0.02 * rng.standard_normal(5)
    x_next, F = transition(x, u)
    np.testing.assert_allclose(x_next, plant.step(x, u, DT, params, substeps=1))
    F_fd = _finite_difference(params, x, u)
    np.testing.assert_allclose(F[:15], F_fd[:15], atol=1e-7)
    # Ball rows: A is frozen at the frame's midpoint, so agreement is to second order only.
    assert np.abs(F[15:] - F_fd[15:]).max() < 0.01 * np.abs(F_fd[15:]).max()
    # ... and exactly the RK4 map of the linearisation there: sum_k (A h)^k / k!, k <= 4
    A, _ = plant.jacobians(0.5 * (x + x_next), u, params)
    T = sum(np.linalg.matrix_power(A * DT, k) / math.factorial(k) for k in range(5))
    np.testing.assert_allclose(F, T, rtol=0, atol=1e-13)


@pytest.mark.parametrize("substeps", [2, 3])
def test_plant_transition_with_substeps_is_the_product_of_their_maps(params, substeps):
    rng = np.random.default_rng(5)
    x = 0.02 * rng.standard_normal(params.n_states)
    u = 0.02 * rng.standard_normal(5)
    x_next, F = PlantTransition(params, DT, substeps)(x, u)
    np.testing.assert_allclose(x_next, plant.step(x, u, DT, params, substeps=substeps))
    A, _ = plant.jacobians(0.5 * (x + x_next), u, params)
    h = DT / substeps
    T = sum(np.linalg.matrix_power(A * h, k) / math.factorial(k) for k in range(5))
    np.testing.assert_allclose(F, np.linalg.matrix_power(T, substeps), rtol=0, atol=1e-12)


def test_wrapper_agrees_with_the_pure_functions(params):
    settings = EstimatorSettings(delay_compensation="none", d_max=None, mahalanobis_gate=None)
    model = plant_model(params, settings, DT)
    x0 = np.zeros(params.n_states)
    P0 = initial_covariance(settings, params.has_spin)
    estimator = BallPlateEstimator(model, settings, x0, P0)
    rng = np.random.default_rng(9)
    x, P = x0, P0
    for k in range(40):
        u = 0.05 * rng.standard_normal(5)
        z_robot = None if k % 7 == 3 else 0.01 * rng.standard_normal(5)
        z_ball = None if k % 5 == 2 else 0.05 * rng.standard_normal(2)
        estimate = estimator.step(u, z_robot, z_ball)
        x, P = ekf.predict(x, P, u, model.transition, model.Q)
        z = np.concatenate([np.full(5, np.nan) if z_robot is None else z_robot,
                            np.full(2, np.nan) if z_ball is None else z_ball])
        if z_ball is not None:
            y, _, nis = ekf.innovation(P, z_ball, x[state.BALL_POS],
                                       model.H[state.OUT_BALL], model.R[5:, 5:])
            np.testing.assert_allclose(estimate.ball_innovation, y, atol=1e-15)
            assert estimate.ball_nis == pytest.approx(nis, rel=1e-12)
            assert estimate.ball == "fused"
        else:
            assert estimate.ball == "absent"
        result = ekf.update(x, P, z, None, model.H, model.R)
        x, P = result.x, result.P
        np.testing.assert_allclose(estimate.x, x, rtol=0, atol=1e-14)
        np.testing.assert_allclose(estimate.P, P, rtol=0, atol=1e-14)
    assert estimator.counters.frames == 40
    assert estimator.counters.ball_fused + estimator.counters.ball_absent == 40


def _rolling_ball_run(params, seed: int, frames: int = 300):
    """The plate tilts back and forth, the ball rolls; truth at 1 kHz, camera noise 1 cm."""
    rng = np.random.default_rng(seed)
    c = plant.compiled(params)
    x = np.zeros(params.n_states)
    t = DT * np.arange(frames)
    inputs = np.zeros((frames, 5))
    inputs[:, 4] = 0.05 * np.sin(2 * np.pi * 0.4 * t)   # alpha_y
    inputs[:, 3] = 0.03 * np.cos(2 * np.pi * 0.3 * t)   # alpha_x
    truth, taken = [], []
    for u in inputs:
        x = plant.rk4(x, u, DT, 20, c.gains, c.code, c.vector)
        truth.append(x)
        y = plant.h(x)
        y[state.OUT_POSE] += 1e-4 * rng.standard_normal(5)
        y[state.OUT_BALL] += 0.01 * rng.standard_normal(2)
        taken.append(y)
    return inputs, np.array(truth), np.array(taken)


def test_delay_compensation_on_the_combined_plant(params):
    inputs, truth, taken = _rolling_ball_run(params, seed=3)
    errors = {}
    for mode in ("replay", "augmented", "none"):
        settings = EstimatorSettings(delay_compensation=mode)
        estimator = BallPlateEstimator(plant_model(params, settings, DT), settings,
                                       np.zeros(params.n_states),
                                       initial_covariance(settings, params.has_spin))
        e = []
        for k in range(len(inputs)):
            z_robot = taken[k - 1, state.OUT_POSE] if k >= 1 else None
            z_ball = taken[k - 3, state.OUT_BALL] if k >= 3 else None
            estimate = estimator.step(inputs[k], z_robot, z_ball)
            e.append(estimate.x[state.BALL_POS] - truth[k, state.BALL_POS])
            assert np.all(np.isfinite(estimate.x))
        errors[mode] = float(np.sqrt(np.mean(np.square(e[50:]))))
    print(params.variant, "ball position RMS error (m):",
          {m: round(v, 5) for m, v in errors.items()})
    assert errors["replay"] < 0.5 * errors["none"]
    assert errors["augmented"] < 0.5 * errors["none"]
    assert errors["replay"] < 0.005


def test_covariance_stays_symmetric_positive_definite_on_the_plant(params):
    """Thesis noise: 1 mm robot poses against a wide prior, dropouts, all three modes."""
    inputs, truth, taken = _rolling_ball_run(params, seed=6, frames=200)
    rng = np.random.default_rng(6)
    for mode in ("replay", "augmented", "none"):
        settings = EstimatorSettings(delay_compensation=mode, initial_std_robot=1.0)
        estimator = BallPlateEstimator(plant_model(params, settings, DT), settings,
                                       np.zeros(params.n_states),
                                       initial_covariance(settings, params.has_spin))
        for k in range(len(inputs)):
            z_robot = taken[k - 1, state.OUT_POSE] if k >= 1 and rng.random() > 0.2 else None
            z_ball = taken[k - 3, state.OUT_BALL] if k >= 3 and rng.random() > 0.2 else None
            P = estimator.step(inputs[k], z_robot, z_ball).P
            np.testing.assert_array_equal(P, P.T)
            assert np.linalg.eigvalsh(P).min() > 0, (mode, k)


@pytest.mark.parametrize("maneuver_window", [0, 5])
@pytest.mark.parametrize("mode, jump_reference", [("replay", "measurement"),
                                                   ("none", "measurement"),
                                                   ("replay", "prediction")])
def test_compiled_estimator_equals_the_generic_steps(params, mode, jump_reference,
                                                     maneuver_window):
    """The compiled replay against FifoReplay + BallGate + ekf.predict/update in Python, on a
    rolling ball with outliers, a non-finite frame, dropouts and measurements from before the
    start: estimates, covariances, statuses, innovations and counts; without and with the
    maneuver detection (the outliers set it off)."""
    inputs, truth, taken = _rolling_ball_run(params, seed=4, frames=120)
    rng = np.random.default_rng(4)
    settings = EstimatorSettings(delay_compensation=mode, jump_reference=jump_reference,
                                 maneuver_window=maneuver_window)
    model = plant_model(params, settings, DT)
    x0, P0 = np.zeros(params.n_states), initial_covariance(settings, params.has_spin)
    compiled = BallPlateEstimator(model, settings, x0, P0)
    generic = BallPlateEstimator(model, settings, x0, P0, compiled=False)
    assert compiled.compiled and not generic.compiled
    statuses = set()
    for k in range(len(inputs)):
        z_robot = taken[k - 1, state.OUT_POSE] if rng.random() > 0.1 else None
        z_ball = taken[k - 3, state.OUT_BALL].copy() if rng.random() > 0.1 else None
        if z_ball is not None and rng.random() < 0.08:
            z_ball += 0.3  # an outlier
        if k == 60:
            z_ball = np.array([np.nan, 0.0])
        a = compiled.step(inputs[k], z_robot, z_ball)
        b = generic.step(inputs[k], z_robot, z_ball)
        assert a.ball == b.ball, k
        statuses.add(a.ball)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(a.ball_innovation, b.ball_innovation, rtol=0, atol=1e-12)
        assert np.isnan(a.ball_nis) == np.isnan(b.ball_nis)
        if not np.isnan(a.ball_nis):
            assert a.ball_nis == pytest.approx(b.ball_nis, rel=1e-9)
    assert {"fused", "absent", "non_finite"} | ({"too_old"} if mode == "replay" else set()) <= statuses
    assert statuses & {"jump", "innovation"}
    assert compiled.counters == generic.counters
    assert (compiled.counters.maneuvers > 0) == (maneuver_window > 0)


def test_compiled_estimator_is_refused_for_a_model_it_cannot_run(params):
    settings = EstimatorSettings(delay_compensation="augmented")
    model = plant_model(params, settings, DT)
    with pytest.raises(ValueError, match="compiled estimator"):
        BallPlateEstimator(model, settings, np.zeros(params.n_states),
                           initial_covariance(settings, params.has_spin), compiled=True)
    assert not BallPlateEstimator(model, settings, np.zeros(params.n_states),
                                  initial_covariance(settings, params.has_spin)).compiled


def test_skipping_the_present_covariance_leaves_the_estimates_unchanged(params):
    """A closed loop that feeds back only x may skip the present frame's covariance."""
    from ballbal.estimation import replay_kernel
    from ballbal.estimation.gating import chi2_threshold

    inputs, truth, taken = _rolling_ball_run(params, seed=8, frames=60)
    settings = EstimatorSettings()
    model = plant_model(params, settings, DT)
    x0, P0 = np.zeros(params.n_states), initial_covariance(settings, params.has_spin)
    states = [replay_kernel.new_estimator(x0, P0, 3, present_covariance=flag)
              for flag in (True, False)]
    n = params.n_states
    for k in range(1, len(inputs)):
        steps = [replay_kernel.estimator_step(
            est, inputs[k], taken[k - 1, :5], True, taken[max(k - 3, 0), 5:], k >= 3, k, 1, 3,
            False, np.zeros((n, n)), np.zeros((n, 5)), model.transition.kernel_args, model.Q,
            model.H, model.R, model.R[5:, 5:].copy(), 0.04, chi2_threshold(0.999, 2), 25)
            for est in states]
        np.testing.assert_array_equal(steps[0][0], steps[1][0])
        np.testing.assert_array_equal(states[0][1], states[1][1])  # the anchor's covariance
        if k > 3:
            assert not np.array_equal(steps[0][1], steps[1][1])


def test_the_python_side_calls_the_estimator_the_compiled_loops_call(params):
    """``BallPlateEstimator`` passes the kernel the argument types ``sim.loop_kernel`` binds it
    for by name (``replay_kernel.step_types``): one compiled estimator, not two."""
    from ballbal.estimation import replay_kernel

    settings = EstimatorSettings()
    estimator = BallPlateEstimator(plant_model(params, settings, DT), settings,
                                   np.zeros(params.n_states),
                                   initial_covariance(settings, params.has_spin))
    estimator.step(np.zeros(5), np.zeros(5), np.zeros(2))
    assert replay_kernel.estimator_step.signatures == [replay_kernel.step_types()[0]]
