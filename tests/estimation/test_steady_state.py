"""The steady-state Kalman filter: the limit of the Kalman filter on the linearised plant."""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.estimation import ekf
from ballbal.estimation.filter import (BallPlateEstimator, initial_covariance,
                                       linear_frame_model, plant_model)
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.steady_state import steady_state_filter
from ballbal.model import state
from ballbal.model.params import BallParams, ModelParams

DT = 0.02
PARAMS = ModelParams(BallParams("basketball", 0.122, 0.94, 0.0093))


def _linear_kalman(model, ad, bd, frames, z_of):
    x, P = np.zeros(PARAMS.n_states), initial_covariance(EstimatorSettings(), True)

    def transition(x, u):
        return ad @ x + bd @ u, ad
    out = []
    for k in range(frames):
        x, P = ekf.predict(x, P, np.zeros(5), transition, model.Q)
        prior = P
        result = ekf.update(x, P, z_of(k), None, model.H, model.R)
        x, P = result.x, result.P
        out.append((x, prior))
    return out


def test_gains_are_the_limit_of_the_kalman_filter_on_the_linearised_plant():
    # the thesis' noise numbers: the filter converges within the 3000 frames iterated (the
    # default 1e-4 m/s^2 ball process noise takes far longer)
    settings = EstimatorSettings(process_noise_ball=0.02, measurement_noise_ball=0.05)
    model = plant_model(PARAMS, settings, DT)
    ad, bd = linear_frame_model(PARAMS, DT)
    P_ss, gains = steady_state_filter(ad, model.Q, model.H, model.R)
    run = _linear_kalman(model, ad, bd, 3000, lambda k: np.zeros(7))
    prior = run[-1][1]
    keep = slice(0, state.SPIN)
    np.testing.assert_allclose(prior[keep, keep], P_ss[keep, keep], rtol=1e-6,
                               atol=1e-6 * np.abs(P_ss[keep, keep]).max())
    K = prior @ model.H.T @ np.linalg.inv(model.H @ prior @ model.H.T + model.R)
    np.testing.assert_allclose(gains[2][keep], K[keep], rtol=0, atol=1e-6 * np.abs(K).max())
    assert np.all(gains[:, state.SPIN] == 0)
    assert np.all(gains[0][:, 5:] == 0) and np.all(gains[1][:, :5] == 0)


@pytest.mark.parametrize("mode", ["replay", "none"])
def test_steady_state_estimator_tracks_like_the_converged_kalman_filter(mode):
    """Linear plant, noisy measurements, the initial estimate right (the steady-state gains are
    those of a converged filter: an initial error decays at their slow rate): both track alike."""
    rng = np.random.default_rng(1)
    ad, bd = linear_frame_model(PARAMS, DT)
    frames = 400
    x, truth, taken = np.zeros(PARAMS.n_states), [], []
    for k in range(frames):
        u = np.zeros(5)
        u[4] = 0.02 * np.sin(0.05 * k)
        x = ad @ x + bd @ u
        truth.append((x.copy(), u))
        z = x[[0, 1, 2, 3, 4, 15, 16]] + np.r_[1e-4 * rng.standard_normal(5),
                                               0.01 * rng.standard_normal(2)]
        taken.append(z)
    errors = {}
    for kind in ("ekf", "steady_state"):
        settings = EstimatorSettings(kind=kind, delay_compensation=mode)
        est = BallPlateEstimator(plant_model(PARAMS, settings, DT), settings,
                                 np.zeros(PARAMS.n_states),
                                 initial_covariance(settings, True))
        delay_b, delay_r = (3, 1) if mode == "replay" else (0, 0)
        e = []
        for k in range(1, frames):
            z_r = taken[k - delay_r][:5] if k >= delay_r else None
            z_b = taken[k - delay_b][5:] if k >= delay_b else None
            estimate = est.step(truth[k][1], z_r, z_b)
            e.append(estimate.x[state.BALL_POS] - truth[k][0][state.BALL_POS])
        errors[kind] = np.array(e)
    late = slice(200, None)
    rms = {k: float(np.sqrt(np.mean(v[late] ** 2))) for k, v in errors.items()}
    assert rms["steady_state"] < 1.2 * rms["ekf"] + 1e-4, rms
    assert rms["steady_state"] < 0.005


def test_steady_state_needs_the_compiled_estimator_and_no_augmented_delay():
    with pytest.raises(ValueError, match="replay"):
        EstimatorSettings(kind="steady_state", delay_compensation="augmented")
    with pytest.raises(ValueError, match="kind must be one of ekf, steady_state"):
        EstimatorSettings(kind="luenberger")
    settings = EstimatorSettings(kind="steady_state")
    with pytest.raises(ValueError, match="compiled estimator"):
        BallPlateEstimator(plant_model(PARAMS, settings, DT), settings,
                           np.zeros(PARAMS.n_states), initial_covariance(settings, True),
                           compiled=False)


def test_closed_loop_with_the_steady_state_filter_holds_the_ball_like_the_ekf():
    """Thesis 4.1.2 standstill (1.5 cm camera noise, 3 frames late), both estimators, started
    at the truth: the constant-gain filter is the converged EKF, and from a start 1.5 cm off
    (the cameras' first measurement) its small steady-state gain needs far longer than the
    EKF, whose initial covariance opens it up (that start: ``test_closed_loop``)."""
    import dataclasses

    from ballbal.config import EXPERIMENTS_DIR, load_experiment
    from ballbal.sim.closed_loop import simulate

    e = load_experiment(EXPERIMENTS_DIR / "measurement-noise.yaml")
    e = dataclasses.replace(e, simulation=dataclasses.replace(e.simulation,
                                                              estimator_start="truth"))
    rms = {}
    for kind in ("ekf", "steady_state"):
        run = dataclasses.replace(e, estimator=dataclasses.replace(e.estimator, kind=kind))
        result = simulate(run)
        assert result.completed and result.metrics.ball_on_plate
        rms[kind] = result.metrics.rms_error
    assert rms["steady_state"] <= 1e-3, rms
    assert rms["steady_state"] < 1.5 * rms["ekf"], rms
