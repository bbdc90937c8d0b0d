"""Constrained MPC: equals the LQR when no bound is active; respects bounds where a clipped LQR fails."""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.config import default_experiment
from ballbal.control import lqr
from ballbal.control.design import weight_matrices
from ballbal.control.mpc import ModelPredictiveController, MpcSettings, SolveDeadline
from ballbal.model import plant


#: Weights of the scenario (fixed here so the test does not follow the defaults): a fast ball
#: loop with cheap plate motion, where a clipped LQR keeps oscillating at a tight tilt bound.
WEIGHTS = {"q": {"dx_P": 0.1, "dy_P": 0.1, "ddx_P": 0.001, "ddy_P": 0.001}}


@pytest.fixture(scope="module")
def model():
    experiment = default_experiment(controller=WEIGHTS)
    a, b, _, _ = plant.linearize(experiment.model_params)
    ad, bd = plant.discretize(a[:19, :19], b[:19], 0.02)
    q, r = weight_matrices(experiment.controller.state_weights, experiment.controller.input_weights)
    k, s, _ = lqr.dlqr(ad, bd, q, r)
    return ad, bd, q, r, s, k


def test_without_active_bounds_the_first_move_is_the_lqr_move(model):
    ad, bd, q, r, s, k = model
    mpc = ModelPredictiveController(ad, bd, q, r, s, k, MpcSettings(horizon=20, max_tilt=10.0,
                                                                    max_acceleration=1e3))
    rng = np.random.default_rng(0)
    for _ in range(3):
        x = np.zeros(19)
        x[15:19] = rng.normal(scale=0.05, size=4)
        assert np.allclose(mpc.move(x, np.zeros(5)), -k @ x, rtol=1e-4, atol=1e-6)


def closed_loop(ad, bd, q, r, controller, steps=500):
    x = np.zeros(19)
    x[15], x[17] = 0.2, 0.3  # ball displaced and rolling outwards
    cost, max_tilt_command = 0.0, 0.0
    for _ in range(steps):
        u = controller(x)
        max_tilt_command = max(max_tilt_command, np.abs(u[3:5]).max())
        cost += x @ q @ x + u @ r @ u
        x = ad @ x + bd @ u
    return cost, max_tilt_command, abs(x[15])


def test_tilt_bound_respected_and_better_than_a_clipped_lqr(model):
    ad, bd, q, r, s, k = model
    bound = 0.02
    mpc = ModelPredictiveController(ad, bd, q, r, s, k, MpcSettings(horizon=40, max_tilt=bound,
                                                                    max_acceleration=1e3))
    mpc_cost, mpc_tilt, mpc_final = closed_loop(ad, bd, q, r, lambda x: mpc.move(x, np.zeros(5)))

    def clipped(x):
        u = -k @ x
        u[3:5] = np.clip(u[3:5], -bound, bound)
        return u

    lqr_cost, _, lqr_final = closed_loop(ad, bd, q, r, clipped)
    assert mpc.failures == 0
    assert mpc_tilt <= bound + 1e-4
    assert mpc_final < 1e-3 < lqr_final  # MPC has settled after 10 s, the clipped LQR has not
    assert mpc_cost < 0.97 * lqr_cost


def test_settings_are_validated():
    with pytest.raises(ValueError, match="horizon"):
        MpcSettings(horizon=0)
    with pytest.raises(ValueError, match="max_tilt"):
        MpcSettings(max_tilt=-1)


def test_a_solve_past_its_time_limit_is_a_failure_and_gives_the_bounded_lqr_move(model):
    """With a deadline no solve can meet, every move is the LQR's, clipped to the tilt bound,
    and counted; without one, the same state is solved (and differs from the clipped LQR)."""
    ad, bd, q, r, s, k = model
    settings = MpcSettings(horizon=25, max_tilt=0.02)
    x = np.zeros(19)
    x[15:17] = 0.2                           # far off: the LQR asks for more than 0.02 rad
    lqr_move = -k @ x
    clipped = lqr_move.copy()
    clipped[3:5] = np.clip(clipped[3:5], -0.02, 0.02)
    assert np.abs(lqr_move[3:5]).max() > 0.02
    late = ModelPredictiveController(ad, bd, q, r, s, k, settings, SolveDeadline(1e-7))
    np.testing.assert_allclose(late.move(x, np.zeros(5)), clipped)
    assert late.failures == 1
    timely = ModelPredictiveController(ad, bd, q, r, s, k, settings)
    solved = timely.move(x, np.zeros(5))
    assert timely.failures == 0 and np.abs(solved[3:5]).max() <= 0.02 + 1e-6
    assert not np.allclose(solved, clipped, atol=1e-4)


def test_the_deadline_counts_on_the_clock_it_is_given(model):
    """On a clock that stands still (a simulated rig's) even a deadline no wall-clock solve
    meets is met: the move is solved; on one that advances 1 s per reading, a 0.5 s deadline
    is missed however fast the solve was: the bounded LQR move, counted."""
    ad, bd, q, r, s, k = model
    settings = MpcSettings(horizon=25, max_tilt=0.02)
    x = np.zeros(19)
    x[15:17] = 0.2
    clipped = -k @ x
    clipped[3:5] = np.clip(clipped[3:5], -0.02, 0.02)
    still = ModelPredictiveController(ad, bd, q, r, s, k, settings,
                                      SolveDeadline(1e-9, clock=lambda: 0.0))
    solved = still.move(x, np.zeros(5))
    assert still.failures == 0 and not np.allclose(solved, clipped, atol=1e-4)
    ticks = iter(range(100))
    hurried = ModelPredictiveController(ad, bd, q, r, s, k, settings,
                                        SolveDeadline(0.5, clock=lambda: float(next(ticks))))
    np.testing.assert_allclose(hurried.move(x, np.zeros(5)), clipped)
    assert hurried.failures == 1
    with pytest.raises(ValueError, match="seconds"):
        SolveDeadline(0.0)
