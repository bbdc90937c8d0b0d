"""What the model does not know, in ``simulate``: the disturbances section, its events on the
plant, the mismatch between plant and model, the estimator's start, and the events' metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbal.config import default_experiment, experiment_from_mapping
from ballbal.errors import ConfigError
from ballbal.model.state import BALL_POS, BALL_VEL
from ballbal.sim.batch import lockstep_applies
from ballbal.sim.closed_loop import loop_setup, simulate
from ballbal.control.design import design_experiment
from ballbal.sim.event_metrics import event_responses, summarise
from ballbal.sim.output import event_responses_of, metrics_document

QUIET = {"ball_std": 0.0, "robot_std": 0.0}


def _sample(result, t):
    return int(round(t / (result.t[1] - result.t[0])))


def test_a_push_changes_the_ball_velocity_at_its_control_instant():
    e = default_experiment(noise=QUIET, simulation={"duration": 2.0, "estimator_start": "truth"},
                           disturbances={"pushes": [{"time": 1.005, "dv": [0.1, -0.05]}]})
    result = simulate(e)
    i = _sample(result, 1.02)  # the first control instant at or after 1.005 s
    before = result.states[i - 1, BALL_VEL]
    np.testing.assert_allclose(result.states[i, BALL_VEL] - before, [0.1, -0.05], atol=2e-4)
    assert [ev.frame for ev in result.events] == [51]
    assert result.linear_states[i, 17] - result.linear_states[i - 1, 17] == pytest.approx(
        0.1, abs=2e-4)


def test_the_contact_check_does_not_judge_a_pushs_own_impulse():
    """A push is the finger's force: across it the sampled accelerations spike (a velocity
    step); the rolling-contact check judges the plate's forces around it, not the push."""
    from ballbal.sim.contact import contact_check

    e = default_experiment(noise=QUIET, simulation={"duration": 3.0},
                           disturbances={"pushes": [{"time": 1.0, "dv": [0.3, 0.0]}]})
    result = simulate(e)
    assert result.contact.holds
    assert not contact_check(result.t, result.states, e.plant_params).holds


def test_a_placement_puts_the_ball_down_rolling():
    e = default_experiment(noise=QUIET, simulation={"duration": 1.0},
                           disturbances={"placements": [
                               {"time": 0.5, "position": [0.1, -0.05], "velocity": [-0.2, 0.0]}]})
    result = simulate(e)
    i = _sample(result, 0.5)
    np.testing.assert_allclose(result.states[i, BALL_POS], [0.1, -0.05])
    np.testing.assert_allclose(result.states[i, BALL_VEL], [-0.2, 0.0])
    assert result.states[i, 19] == pytest.approx(0.0, abs=1e-9)  # no spin relative to the plate


def test_a_constant_force_is_the_plants_only():
    """F on the ball: the loop comes to rest off centre where the tilt's share of gravity
    balances F (m g sin alpha = F on the flat plate); the model (design, estimator) never
    hears of F."""
    # (the thesis' estimator: the default one's small process noise creeps to rest for long)
    plain = simulate(default_experiment(noise=QUIET, simulation={"duration": 20.0},
                                        estimator={"preset": "thesis"},
                                        disturbances={"force": [0.05, 0.0]}))
    assert plain.experiment.model_params.disturbance.is_zero
    assert plain.experiment.plant_params.disturbance.force == (0.05, 0.0)
    alpha = plain.states[-1, 4]
    assert plain.experiment.ball.mass * 9.81 * math.sin(-alpha) == pytest.approx(0.05, rel=0.02)
    np.testing.assert_allclose(plain.states[-1, BALL_VEL], 0.0, atol=1e-4)
    assert abs(plain.states[-1, 15]) > 0.02


def test_mismatch_makes_the_plant_differ_from_the_model():
    e = default_experiment(delay={"ball_frames": 3},
                           disturbances={"mismatch": {"mass_factor": 1.3, "inertia_factor": 0.7,
                                                      "robot_pole_factor": 0.5,
                                                      "ball_delay_frames": 1}})
    setup = loop_setup(e, design_experiment(e))
    assert setup.arrays["ball_delay"] == 4 and setup.arrays["comp_ball"] == 3
    assert e.plant_params.ball.mass == pytest.approx(1.3 * e.ball.mass)
    assert e.plant_params.ball.inertia == pytest.approx(0.7 * e.ball.inertia)
    np.testing.assert_allclose(setup.arrays["gains"][0, 0],
                               e.model_params.robot_gains[0, 0] * 0.5**3)
    assert not lockstep_applies(default_experiment(
        simulation={"plant": "linear"}, estimator={"kind": "steady_state"},
        disturbances={"mismatch": {"mass_factor": 1.1}}))


def test_the_estimator_starts_from_the_cameras_by_default():
    e = default_experiment(simulation={"duration": 0.5}, initial={"x_B": 0.1, "dx_B": 0.2},
                           noise={"ball_std": 0.015, "robot_std": 0.0})
    honest = simulate(e)
    expected = 0.1 - 3 * 0.02 * 0.2 + honest.errors.start_ball[0]
    assert honest.estimates[0, 15] == pytest.approx(expected)
    assert honest.estimates[0, 17] == 0.0  # at rest: the velocity comes from later frames
    truth = simulate(default_experiment(simulation={"duration": 0.5, "estimator_start": "truth"},
                                        initial={"x_B": 0.1, "dx_B": 0.2}))
    assert truth.estimates[0, 15] == 0.1 and truth.estimates[0, 17] == 0.2
    # the per-frame errors of a seed do not depend on the start's
    np.testing.assert_array_equal(honest.errors.ball[:5], simulate(e).errors.ball[:5])


def test_push_metrics_reach_metrics_json():
    e = default_experiment(noise=QUIET, simulation={"duration": 5.0},
                           disturbances={"pushes": [{"time": 1.0, "dv": [0.1, 0.0]}]})
    result = simulate(e)
    (response,) = event_responses_of(result)
    assert response.kind == "push" and response.time == pytest.approx(1.0)
    assert 0.005 < response.peak_excursion < 0.1 and not response.lost
    doc = metrics_document(result)
    assert doc["disturbance_events"][0]["kind"] == "push"
    assert doc["disturbance_summary"]["events"] == 1


@pytest.mark.parametrize("section, key, message", [
    ({"pushes": [{"time": -1.0, "dv": [0.1, 0.0]}]}, r"disturbances\.pushes\[0\]\.time", "0, 3600"),
    ({"pushes": [{"time": 1.0, "dv": [6.0, 0.0]}]}, r"disturbances\.pushes\[0\]\.dv", "5 m/s"),
    ({"pushes": [{"time": 1.0}]}, r"disturbances\.pushes\[0\]\.dv", "missing"),
    ({"placements": [{"time": 0.0, "position": [0.4, 0.0]}]},
     r"disturbances\.placements\[0\]\.position", "on the plate"),
    ({"mismatch": {"ball_delay_frames": -4}}, r"disturbances\.mismatch\.ball_delay_frames",
     "true delay"),
    ({"mismatch": {"inertia_factor": 3.0}}, r"disturbances\.mismatch", "not physical"),
    ({"mismatch": {"mass": 1.0}}, r"disturbances\.mismatch\.mass", "unknown key"),
    ({"viscous_damping": -1.0}, r"disturbances\.viscous_damping", ">= 0"),
    ({"force": [1.0]}, r"disturbances\.force", "2 entries"),
])
def test_bad_disturbances_are_one_line_errors(section, key, message):
    with pytest.raises(ConfigError, match=rf"^f\.yaml: {key}: .*{message}"):
        experiment_from_mapping({"name": "x", "disturbances": section}, "f.yaml")


def test_the_linear_plant_refuses_the_nonlinear_terms():
    with pytest.raises(ConfigError, match=r"disturbances: .*nonlinear"):
        experiment_from_mapping({"name": "x", "simulation": {"plant": "linear"},
                                 "disturbances": {"rolling_resistance": 0.01}}, "f.yaml")


def test_event_responses_closed_form():
    """A decaying excursion e(t) = 0.05 exp(-(t - 1) / 0.4) after an event at 1 s: its peak is
    0.05 m and it enters 5 mm at 1 + 0.4 ln 10 s; a second event's window ends the first."""
    t = np.linspace(0.0, 6.0, 6001)
    e = np.where(t >= 1.0, 0.05 * np.exp(-(t - 1.0) / 0.4), 0.0)
    ball = np.stack([e, np.zeros_like(e)], axis=1)
    ball[t >= 4.0, 0] = 0.2  # lost at 4 s? no: still on a 0.25 m plate, but never back
    (first, second) = event_responses(t, ball, np.zeros_like(ball),
                                      [(1.0, "push"), (4.0, "placement")], 0.005, 0.25)
    assert first.peak_excursion == pytest.approx(0.05, rel=1e-6)
    assert first.recovery_time == pytest.approx(0.4 * math.log(10), abs=1e-4)
    assert first.window == pytest.approx(3.0) and not first.lost
    assert second.recovery_time == math.inf and not second.recovered
    ball[t >= 5.0, 0] = 0.3
    (_, lost) = event_responses(t, ball, np.zeros_like(ball),
                                [(1.0, "push"), (4.0, "placement")], 0.005, 0.25)
    assert lost.lost and lost.to_dict()["peak_excursion_m"] is None
    summary = summarise((first, lost))
    assert summary["ball_lost"] and not summary["all_recovered"]
    assert summary["max_recovery_time_s"] is None


# -- the disturbance observer (controller.disturbance_observer, control/disturbance_observer.py)

def _a(experiment, force):
    from ballbal.control.disturbance_observer import effective_mass

    return force / effective_mass(experiment.ball)


def _last(result, seconds=5.0):
    """(mean true ball position (2,), RMS of the estimate's ball error, its mean (2,)) over the
    last seconds."""
    frames = result.frame_t > result.frame_t[-1] - seconds
    samples = np.minimum(np.round(result.frame_t / (result.t[1] - result.t[0])).astype(int),
                         len(result.t) - 1)
    truth = result.states[samples][frames][:, BALL_POS]
    error = result.estimates[frames][:, BALL_POS] - truth
    return (truth.mean(axis=0), float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
            error.mean(axis=0))


@pytest.mark.parametrize("estimator", [{}, {"preset": "thesis"}], ids=["defaults", "thesis"])
def test_the_disturbance_observer_learns_a_constant_force(estimator):
    """0.05 N on the basketball, no noise: without the observer the loop rests off centre (12 cm
    with the thesis' estimator, 3 cm with the defaults', whose maneuver re-fusions follow part
    of it), the estimate biased (its model predicts the ball rolling down the tilt that
    balances F); with it a_hat converges to F / (m + I / r^2), the EKF predicts with it and the
    plate tilts against it: the ball at the centre, the estimate unbiased."""
    runs = {on: simulate(default_experiment(noise=QUIET, simulation={"duration": 60.0},
                                            estimator=estimator,
                                            controller={"disturbance_observer": on},
                                            disturbances={"force": [0.05, 0.0]}))
            for on in (False, True)}
    plain, held = runs[False], runs[True]
    assert plain.disturbance_estimates is None
    assert np.hypot(*_last(plain)[0]) > 0.02 and _last(plain)[1] > 0.01
    assert held.completed
    np.testing.assert_allclose(held.states[-1, BALL_POS], 0.0, atol=1e-3)
    np.testing.assert_allclose(held.estimates[-1, BALL_POS] - held.states[-1, BALL_POS], 0.0,
                               atol=1e-3)
    a = _a(held.experiment, 0.05)
    np.testing.assert_allclose(held.disturbance_estimates[-1], [a, 0.0], atol=0.02 * a)
    # the plate holds the ball with the tilt whose share of gravity balances F
    assert held.states[-1, 4] == pytest.approx(-a / (held.experiment.ball.zeta * 9.81), rel=0.03)


def test_the_disturbance_observer_against_a_force_with_the_cameras_noise():
    """The same force with the thesis' 1.5 cm camera noise (seed 0, the estimator's defaults,
    ``process_noise_disturbance`` 0.001): over the last 5 s of 60 the ball within 3 mm of the
    centre, the estimate's error within 3 mm on average, a_hat within 10 %. The error's RMS is
    the 3-state filter's noise: below 6 mm (measured 3.7 mm; the EKF alone, without force and
    observer, 0.5-1.6 mm -- the observer's price, see its module); without the observer the
    ball stays > 2 cm off."""
    def run(on):
        return simulate(default_experiment(
            noise={"ball_std": 0.015, "robot_std": 0.0001}, simulation={"duration": 60.0},
            controller={"disturbance_observer": on, "process_noise_disturbance": 0.001},
            disturbances={"force": [0.05, 0.0]}))

    held, plain = run(True), run(False)
    ball, rms, bias = _last(held)
    assert np.hypot(*ball) < 0.003 and np.hypot(*bias) < 0.003 and rms < 0.006
    assert held.disturbance_estimates[-1, 0] == pytest.approx(_a(held.experiment, 0.05), rel=0.1)
    assert np.hypot(*_last(plain)[0]) > 0.02


def test_the_observer_runs_each_run_on_its_own_copy_of_the_model():
    """The observer writes the force into the EKF transition's parameters: every run (and
    every thread of a batch) has its own copy, so runs repeat bit for bit and the set-up's
    parameters stay the model's."""
    from ballbal.sim.batch import simulate_batch
    from ballbal.sim.closed_loop import run_frames
    from ballbal.sim.measurements import draw_errors

    e = default_experiment(simulation={"duration": 3.0}, controller={"disturbance_observer": True},
                           disturbances={"force": [0.05, -0.03]})
    design = design_experiment(e)
    setup = loop_setup(e, design)
    errors = draw_errors(e.noise, setup.n_frames + 1, np.random.default_rng(0))
    first, again = run_frames(setup, errors), run_frames(setup, errors)
    np.testing.assert_array_equal(first["xs"], again["xs"])
    assert np.abs(first["ahat"][-1]).min() > 0  # it learnt something
    assert setup.arrays["targs"][4][6] == 0.0 and setup.arrays["targs"][4][7] == 0.0
    assert not lockstep_applies(default_experiment(
        simulation={"plant": "linear"}, estimator={"kind": "steady_state"},
        controller={"disturbance_observer": True}))
    one = simulate_batch(e, design, runs=4, workers=1)
    two = simulate_batch(e, design, runs=4, workers=2)
    for key, values in one.values.items():
        np.testing.assert_array_equal(values, two.values[key], err_msg=key)


def test_the_observer_leaves_the_linear_twin_and_an_undisturbed_loop_alone():
    """The twin (its plant carries no force, its filter its fixed linear model) runs without the
    observer: the same with it on or off. Off, the loop is bit for bit the old one."""
    e = dict(simulation={"duration": 2.0}, initial={"x_B": 0.05},
             disturbances={"force": [0.05, 0.0]})
    on = simulate(default_experiment(controller={"disturbance_observer": True}, **e))
    off = simulate(default_experiment(**e))
    np.testing.assert_array_equal(on.linear_states, off.linear_states)
    np.testing.assert_array_equal(on.linear_commands, off.linear_commands)
    assert not np.array_equal(on.commands, off.commands)


def test_the_observer_needs_the_ekf():
    e = experiment_from_mapping({"name": "x", "controller": {"disturbance_observer": True},
                                 "estimator": {"kind": "steady_state"}}, "f.yaml")
    with pytest.raises(ConfigError, match=r"controller\.disturbance_observer: needs estimator"):
        simulate(e)


def test_the_mpc_compensates_the_learnt_force_too():
    """``controller.kind: mpc`` computes the command in Python from the compiled estimate: the
    compensation tilt enters its reference as the LQR's does."""
    e = default_experiment(noise=QUIET, simulation={"duration": 40.0},
                           controller={"kind": "mpc", "disturbance_observer": True},
                           disturbances={"force": [0.0, 0.05]})
    held = simulate(e)
    assert held.completed and held.mpc_fallbacks == 0
    np.testing.assert_allclose(held.states[-1, BALL_POS], 0.0, atol=2e-3)
    assert held.disturbance_estimates[-1, 1] == pytest.approx(_a(e, 0.05), rel=0.05)
    assert held.states[-1, 3] > 0  # a force to +y is held by raising the +y edge


def _push_experiment(**sections):
    from ballbal.config import EXPERIMENTS_DIR
    from ballbal.yaml_files import read_yaml

    data = read_yaml(EXPERIMENTS_DIR / "push.yaml")
    for key, value in sections.items():
        data[key] = {**(data.get(key) or {}), **value}
    return experiment_from_mapping(data)


@pytest.mark.parametrize("q", [0.01, 0.001])
def test_pushes_with_the_observer_recover_as_fast_as_without(q):
    """``experiments/push.yaml``, eight pushes of 0.2 m/s, without camera noise (the recovery of
    the loop, not the noise's crossings of the 5 mm band): the worst time back within 5 mm with
    the observer not longer than without by more than 0.3 s, no larger excursion. The
    estimator's maneuver detection (its defaults) declares each push, and a_hat goes back to
    before it (without that rollback: with 0.001 two of eight pushes never come back within
    5 mm in their 3 s, with 0.01 none)."""
    quiet = {"ball_std": 0.0, "robot_std": 0.0}
    plain = event_responses_of(simulate(_push_experiment(noise=quiet)))
    held = simulate(_push_experiment(noise=quiet, controller={
        "disturbance_observer": True, "process_noise_disturbance": q}))
    responses = event_responses_of(held)
    assert len(responses) == len(plain) == 8 and held.counters["maneuvers"] >= 8
    worst = max(ev.recovery_time for ev in plain)
    assert math.isfinite(worst)
    assert max(ev.recovery_time for ev in responses) <= worst + 0.3
    assert max(ev.peak_excursion for ev in responses) <= max(ev.peak_excursion for ev in plain)
