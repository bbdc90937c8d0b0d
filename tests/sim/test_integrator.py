"""The adaptive integrator of the simulation (Dormand-Prince 5(4) between control instants)
against an independent reference (scipy's DOP853 at rtol 1e-12) and against RK4 at 0.1 ms in
closed loop; its settings are validated like every other key."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ballbal.config import default_experiment, load_experiment
from ballbal.errors import ConfigError
from ballbal.model import plant
from ballbal.sim.closed_loop import simulate
from ballbal.sim.integrator import dopri5_hold

PERIOD, SAMPLES = 0.02, 2


def _zoh_inputs(frames: int) -> np.ndarray:
    """A command that jumps every frame: plate tilts of a few degrees and moves of centimetres."""
    rng = np.random.default_rng(3)
    u = np.zeros((frames, 5))
    u[:, :3] = rng.normal(0.0, 0.02, (frames, 3))
    u[:, 3:] = rng.normal(0.0, 0.03, (frames, 2))
    return u


@pytest.mark.parametrize("variant,plate", [("physical", {"shape": "flat"}),
                                           ("thesis", {"shape": "rounded", "radius": 0.4})])
def test_dopri5_matches_dop853_on_a_zero_order_hold_input(variant, plate):
    e = default_experiment(model={"variant": variant}, plate=plate)
    model = plant.compiled(e.model_params)
    n, frames = model.n_states, 40
    x0 = np.zeros(n)
    x0[15:19] = [0.05, -0.05, 0.1, 0.05]
    u = _zoh_inputs(frames)
    # reference: DOP853 restarted at every jump of the input, samples at the same instants
    reference = [x0]
    x = x0.copy()
    for k in range(frames):
        span = np.linspace(0.0, PERIOD, SAMPLES + 1)
        sol = solve_ivp(lambda t, y: plant.f(y, u[k], model), (0.0, PERIOD), x, method="DOP853",
                        t_eval=span, rtol=1e-12, atol=1e-12)
        reference.extend(sol.y.T[1:])
        x = sol.y[:, -1]
    reference = np.array(reference)
    # ballbal: as the simulation loop runs it
    x = x0.copy()
    k1, step, counts = np.empty(n), PERIOD / SAMPLES, np.zeros(2, dtype=np.int64)
    ours = [x0.copy()]
    for k in range(frames):
        plant.rhs(x, u[k], model.gains, model.code, model.vector, k1)
        for _ in range(SAMPLES):
            step = dopri5_hold(x, u[k], PERIOD / SAMPLES, step, model.gains, model.code,
                               model.vector, 1e-6, k1, counts)
            ours.append(x.copy())
    ours = np.array(ours)
    assert np.ptp(reference[:, 15]) > 0.05  # the ball rolled (a rounded plate sheds it)
    # measured: ball 0.7e-9 m (physical) and 3.8e-9 m (thesis), the whole state 1.0e-6 (the
    # plate's accelerations, m/s^2); RK4 at 1 ms: ball 0.7e-10 m, the whole state 1.3e-7
    assert np.max(np.abs(ours[:, 15:17] - reference[:, 15:17])) < 1e-7
    assert np.max(np.abs(ours - reference)) < 1e-5
    # measured: 162 steps for 80 samples (RK4 at 1 ms: 800), 22 rejected
    assert counts[0] <= 3 * frames * SAMPLES and counts[1] < counts[0] / 4


def test_dopri5_closed_loop_agrees_with_rk4_at_0_1_ms():
    e = default_experiment(simulation={"duration": 4.0, "linear": False},
                           initial={"x_B": 0.1, "y_B": -0.08, "dx_B": 0.1, "alpha_y": 0.05})
    fine = simulate(dataclasses.replace(
        e, simulation=dataclasses.replace(e.simulation, integrator="rk4", dt=1e-4)))
    adaptive = simulate(e)
    assert e.simulation.integrator == "dopri5" and adaptive.completed
    accepted, rejected = adaptive.integrator_steps
    frames = len(adaptive.frame_t) - 1
    # measured: 3.2 accepted and 0.2 rejected steps per frame (RK4 at 1 ms: 20 steps)
    assert frames * 2 <= accepted <= frames * 4 and rejected < accepted / 4
    # measured: 1.3e-9 m (RK4 at 1 ms: 0.7e-10 m); the commands follow (2e-9)
    assert np.max(np.abs(adaptive.states[:, 15:17] - fine.states[:, 15:17])) < 1e-6
    np.testing.assert_allclose(adaptive.commands, fine.commands, rtol=0, atol=1e-6)


def test_chunked_runs_equal_one_call_and_a_diverging_state_stops():
    e = default_experiment(simulation={"duration": 2.0, "linear": False}, initial={"x_B": 0.1})
    calls = []
    chunked = simulate(e, progress=calls.append)
    assert len(calls) > 1
    np.testing.assert_array_equal(chunked.states, simulate(e).states)
    model = plant.compiled(e.model_params)
    x = np.full(model.n_states, np.nan)
    k1 = np.full(model.n_states, np.nan)
    counts = np.zeros(2, dtype=np.int64)
    dopri5_hold(x, np.zeros(5), 0.01, 0.01, model.gains, model.code, model.vector, 1e-6, k1,
                counts)
    assert counts[0] == 1 and counts[1] < 20  # gave up on the step instead of looping


@pytest.mark.parametrize("text,word", [("integrator: euler", "dopri5 or rk4"),
                                       ("tolerance: 0.1", "[1e-12, 1e-3]")])
def test_bad_integrator_settings_are_one_line_errors(tmp_path, text, word):
    path = tmp_path / "bad.yaml"
    path.write_text(f"name: x\nsimulation: {{{text}}}\n")
    with pytest.raises(ConfigError) as caught:
        load_experiment(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: simulation.{text.split(':')[0]}: ") and word in message
    assert "\n" not in message
