"""The batch: runs on parallel threads equal the same runs on one thread, run for run."""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.config import default_experiment
from ballbal.control.design import design_experiment
from ballbal.sim.batch import simulate_batch


def test_threads_do_not_change_any_run():
    e = default_experiment(simulation={"duration": 1.0}, initial={"x_B": 0.05},
                           noise={"outlier_rate": 0.05})
    design = design_experiment(e)
    spread = {"y_B": 0.02}
    one = simulate_batch(e, design, runs=4, workers=1, initial_spread=spread)
    two = simulate_batch(e, design, runs=4, workers=2, initial_spread=spread)
    assert two.workers == 2
    np.testing.assert_array_equal(one.initial, two.initial)
    for key, values in one.values.items():
        np.testing.assert_array_equal(values, two.values[key], err_msg=key)
    assert len(set(one.values["rms_error_m"])) == 4  # the runs differ from each other


def _linear_experiment(**sections):
    base = dict(simulation={"duration": 3.0, "plant": "linear"}, initial={"x_B": 0.05},
                noise={"outlier_rate": 0.08, "dropout_rate": 0.1},
                estimator={"kind": "steady_state", "mahalanobis_gate": 0.999})
    return default_experiment(**(base | sections))


@pytest.mark.parametrize("jump_reference", ["measurement", "prediction"])
def test_lockstep_engine_gives_the_runs_of_the_per_run_engine(jump_reference):
    e = _linear_experiment(estimator={"kind": "steady_state", "mahalanobis_gate": 0.999,
                                      "jump_reference": jump_reference})
    design = design_experiment(e)
    spread = {"y_B": 0.03, "dx_B": 0.05}
    fast = simulate_batch(e, design, runs=7, workers=2, initial_spread=spread)
    slow = simulate_batch(e, design, runs=7, workers=1, initial_spread=spread, engine="per-run")
    assert (fast.engine, slow.engine) == ("lockstep", "per-run")
    assert fast.values["rejected_total_count"].sum() > 10  # the gate had work to do
    for key, values in fast.values.items():
        np.testing.assert_allclose(values, slow.values[key], rtol=1e-12, atol=1e-15,
                                   err_msg=key)
    np.testing.assert_array_equal(fast.completed, slow.completed)
    assert fast.simulated_seconds == slow.simulated_seconds


def test_lockstep_engine_stops_a_run_whose_ball_leaves_the_plate_like_the_per_run_engine():
    # started at the truth: from the cameras' first sight (at rest) every run loses this ball
    e = _linear_experiment(initial={"x_B": 0.2, "dx_B": 1.5},
                           simulation={"duration": 3.0, "plant": "linear",
                                       "estimator_start": "truth"})
    design = design_experiment(e)
    spread = {"dx_B": 0.6}
    fast = simulate_batch(e, design, runs=6, initial_spread=spread)
    slow = simulate_batch(e, design, runs=6, initial_spread=spread, engine="per-run")
    assert 0 < fast.completed.sum() < 6  # some runs lost the ball, some did not
    np.testing.assert_array_equal(fast.completed, slow.completed)
    np.testing.assert_array_equal(fast.ball_on_plate, slow.ball_on_plate)
    assert fast.simulated_seconds == slow.simulated_seconds
    for key in ("rms_error_m", "max_tilt_rad", "max_plate_acceleration_m_s2",
                "rejected_total_count"):
        np.testing.assert_allclose(fast.values[key], slow.values[key], rtol=1e-12, err_msg=key)


def test_lockstep_engine_refuses_what_it_does_not_simulate():
    e = default_experiment(simulation={"duration": 0.2})
    with pytest.raises(ValueError, match="lockstep needs simulation.plant: linear"):
        simulate_batch(e, design_experiment(e), runs=2, engine="lockstep")
