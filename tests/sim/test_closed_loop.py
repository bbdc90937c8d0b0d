"""The closed loop: determinism, the compiled estimator against BallPlateEstimator, the thesis'
standstill noise result, delay compensation, the linearised twin, leaving the plate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballbal.config import default_experiment, load_experiment, EXPERIMENTS_DIR
from ballbal.estimation import filter as est_filter
from ballbal.sim.batch import simulate_batch
from ballbal.sim.closed_loop import simulate
from ballbal.sim.output import ball_estimation_rms


def _reference_estimates(result):
    """Feed the run's recorded measurements and the commands the robot got to
    BallPlateEstimator's generic path (the pure EKF steps, FifoReplay and BallGate in
    Python)."""
    e = result.experiment
    params = e.model_params
    model = est_filter.plant_model(params, e.estimator, result.design.sample_time)
    est = est_filter.BallPlateEstimator(model, e.estimator, result.estimates[0],
                                        est_filter.initial_covariance(e.estimator, params.has_spin),
                                        compiled=False)
    out = [est.x.copy()]
    db, dr = e.delay.ball_frames, e.delay.robot_frames
    for k in range(1, len(result.frame_t)):
        z_robot = result.measurements[k - dr, :5] if k >= dr else None
        z_ball = (result.measurements[k - db, 5:7]
                  if k >= db and np.isfinite(result.measurements[k - db, 5]) else None)
        out.append(est.step(result.robot_commands[k - 1], z_robot, z_ball).x.copy())
    return np.array(out), est


@pytest.mark.parametrize("mode", ["replay", "none"])
def test_compiled_loop_estimates_equal_ball_plate_estimator(mode):
    e = default_experiment(simulation={"linear": False, "duration": 3.0}, initial={"x_B": 0.1},
                           noise={"outlier_rate": 0.05, "dropout_rate": 0.05},
                           estimator={"delay_compensation": mode})
    result = simulate(e)
    reference, est = _reference_estimates(result)
    assert result.errors.outlier.sum() > 0 and result.errors.dropout.sum() > 0
    assert result.command_shaping["frames"] > 10  # the estimator predicted with shaped commands
    np.testing.assert_allclose(result.estimates, reference, rtol=0, atol=1e-9)
    assert result.counters["fused"] == est.counters.ball_fused
    assert result.counters["jump"] + result.counters["innovation"] == sum(
        est.counters.rejected.values())


def test_seeded_runs_are_identical_and_seeds_differ():
    e = default_experiment(simulation={"duration": 2.0}, initial={"x_B": 0.05},
                           noise={"outlier_rate": 0.02, "dropout_rate": 0.02})
    a, b, c = simulate(e), simulate(e), simulate(e, seed=1)
    for name in ("states", "linear_states", "measurements", "estimates", "commands"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.measurements, c.measurements)
    assert not np.array_equal(a.states, c.states)


def test_standstill_with_thesis_noise_keeps_the_ball_within_1mm_rms():
    """Thesis 4.1.2: 1-2 cm camera noise, deviation below 1 mm (the shipped experiment)."""
    e = load_experiment(EXPERIMENTS_DIR / "measurement-noise.yaml")
    assert e.noise.ball_std == 0.015 and e.delay.ball_frames == 3
    result = simulate(e)
    assert result.completed
    assert result.metrics.rms_error <= 1e-3, result.metrics.rms_error  # from 30 s, seed 0: 0.6 mm
    # the camera noise itself is 15 mm per coordinate: the loop averages it down by > 20x
    assert np.std(result.errors.ball) > 0.014
    # at the thesis' lower noise bound, 1 cm, another seed stays below 1 mm as well
    low = dataclasses.replace(e, noise=dataclasses.replace(e.noise, ball_std=0.01))
    assert simulate(low, seed=1).metrics.rms_error <= 1e-3


def test_delay_compensation_cuts_the_ball_estimation_error_of_a_moving_ball():
    """A ball on a circle (0.08 m/s) measured 60 ms late: replay vs fusing it as current."""
    base = dict(simulation={"duration": 8.0, "linear": False},
                noise={"ball_std": 0.005},
                trajectory={"ball": [{"kind": "circle", "radius": 0.1, "period": 8.0,
                                      "ramp_time": 1.0}]})
    errors = {}
    for mode in ("replay", "none"):
        result = simulate(default_experiment(estimator={"delay_compensation": mode}, **base))
        errors[mode] = ball_estimation_rms(result)
    # measured (seed 0): replay 1.2 mm, none 6.9 mm (the lag alone: 60 ms x 0.08 m/s = 4.7 mm);
    # the tracking error follows: 3.0 mm vs 9.1 mm RMS
    assert errors["replay"] < 0.3 * errors["none"], errors
    assert errors["none"] > 3e-3


def test_linearised_twin_matches_the_nonlinear_plant_for_a_small_displacement():
    # the unlimited loop: the twin is the linear reference of the controller and the plant
    unlimited = {"duration": 3.0, "command_limits": False}
    e = default_experiment(simulation=unlimited, initial={"x_B": 0.005},
                           noise={"ball_std": 0.0, "robot_std": 0.0})
    result = simulate(e)
    x, x_lin = result.states[:, 15], result.linear_states[:, 15]
    assert np.max(np.abs(x - x_lin)) < 0.01 * 0.005
    big = simulate(default_experiment(simulation=unlimited,
                                      initial={"x_B": 0.2, "alpha_y": 0.15},
                                      noise={"ball_std": 0.0, "robot_std": 0.0}))
    assert np.max(np.abs(big.states[:, 15] - big.linear_states[:, 15])) > 1e-3


def test_a_ball_rolling_off_an_uncontrolled_plate_stops_the_run_and_is_reported():
    e = default_experiment(simulation={"duration": 5.0}, initial={"dx_B": 0.5},
                           noise={"ball_std": 0.0, "robot_std": 0.0})
    design = _design(e)
    result = simulate(e, dataclasses.replace(design, gain=np.zeros_like(design.gain)))
    assert not result.completed
    assert not result.metrics.ball_on_plate
    assert abs(result.states[-1, 15]) > e.plate.half_size
    # on a level, still plate the ball rolls on at 0.5 m/s: it passes 0.3 m after 0.6 s
    assert result.t[-1] == pytest.approx(0.6, abs=0.011)
    assert len(result.t) == len(result.states) == len(result.reference)


def test_batch_runs_equal_single_runs_with_their_seeds():
    e = default_experiment(simulation={"duration": 1.0}, initial={"x_B": 0.05})
    batch = simulate_batch(e, None or _design(e), runs=3, workers=1)
    for i, seed in enumerate(batch.seeds):
        single = simulate(dataclasses.replace(
            e, simulation=dataclasses.replace(e.simulation, linear=False,
                                              sample_rate_hz=e.controller.rate_hz)), seed=int(seed))
        assert batch.values["rms_error_m"][i] == pytest.approx(single.metrics.rms_error, rel=1e-12)
    assert batch.ball_on_plate.all() and len(set(batch.values["rms_error_m"])) == 3


def _design(e):
    from ballbal.control.design import design_experiment

    return design_experiment(e)


def test_linear_plant_is_the_exact_zero_order_hold_of_the_linearisation():
    from ballbal.model import plant as plant_model

    e = default_experiment(simulation={"duration": 1.0, "plant": "linear", "sample_rate_hz": 100},
                           initial={"x_B": 0.05, "dy_B": 0.1})
    result = simulate(e)
    assert result.linear_states is None  # the twin would be the plant itself
    a, b, _, _ = plant_model.linearize(e.model_params)
    dt = result.t[1] - result.t[0]
    ad, bd = plant_model.discretize(a, b, dt)
    u = result.held(result.commands)
    predicted = result.states[:-1] @ ad.T + u[:-1] @ bd.T
    np.testing.assert_allclose(result.states[1:], predicted, rtol=0, atol=1e-12)
    nonlinear = simulate(default_experiment(simulation={"duration": 1.0, "sample_rate_hz": 100,
                                                        "command_limits": False},
                                            initial={"x_B": 0.05, "dy_B": 0.1}))
    # near rest the two plants agree closely, but not exactly
    gap = np.max(np.abs(result.states[:, 15:17] - nonlinear.states[:, 15:17]))
    assert 1e-9 < gap < 2e-3


def test_model_predictive_controller_keeps_the_tilt_bound_the_lqr_breaks():
    sections = dict(initial={"x_B": 0.15, "y_B": 0.1}, simulation={"duration": 4.0})
    lqr = simulate(default_experiment(**sections))
    mpc = simulate(default_experiment(controller={"kind": "mpc", "mpc": {"max_tilt": 0.05}},
                                      **sections))
    assert np.max(np.abs(lqr.commands[:, 3:5])) > 0.07  # the LQR asks for more tilt
    assert np.max(np.abs(mpc.commands[:, 3:5])) <= 0.05 + 1e-6
    assert np.max(np.abs(mpc.states[:, 3:5])) <= 0.05
    assert mpc.completed and mpc.metrics.ball_on_plate and mpc.mpc_fallbacks == 0
    assert mpc.linear_states is None and lqr.mpc_fallbacks is None


def test_model_predictive_controller_without_active_bounds_runs_the_lqr_loop():
    sections = dict(initial={"x_B": 0.03}, simulation={"duration": 2.0})
    lqr = simulate(default_experiment(**sections))
    mpc = simulate(default_experiment(controller={"kind": "mpc", "mpc": {"max_tilt": 1.0,
                                                                         "max_acceleration": 100.0}},
                                      **sections))
    np.testing.assert_allclose(mpc.commands, lqr.commands, atol=1e-4)
    np.testing.assert_allclose(mpc.states[:, 15:17], lqr.states[:, 15:17], atol=1e-4)


def test_model_predictive_controller_has_no_integral_action():
    from ballbal.errors import ConfigError

    with pytest.raises(ConfigError, match="integral action is the LQR's"):
        default_experiment(controller={"kind": "mpc", "integral": True})
