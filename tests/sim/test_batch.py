"""The batch: runs on parallel threads equal the same runs on one thread, run for run."""

from __future__ import annotations

import numpy as np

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
