"""LQR: closed forms, agreement with python-control and scipy, the controllability check."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
import scipy.linalg

from ballbal.config import default_experiment
from ballbal.control import lqr
from ballbal.control.design import Design, DesignError, command, design_experiment, design_lqr
from ballbal.model import plant
from ballbal.model.state import state_names


def test_scalar_integrator_closed_form():
    # dx = u, J = int q x^2 + r u^2: S = sqrt(q r), K = sqrt(q / r), pole -sqrt(q / r)
    q, r = 4.0, 0.25
    k, s, e = lqr.lqr(np.array([[0.0]]), np.array([[1.0]]), np.array([[q]]), np.array([[r]]))
    assert k[0, 0] == pytest.approx(np.sqrt(q / r))
    assert s[0, 0] == pytest.approx(np.sqrt(q * r))
    assert e[0] == pytest.approx(-np.sqrt(q / r))


def test_scalar_discrete_closed_form():
    # x+ = a x + b u: the scalar DARE s = q + a^2 s - (a b s)^2 / (r + b^2 s)
    a, b, q, r = 1.1, 0.5, 2.0, 0.3
    k, s, e = lqr.dlqr(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    s0 = s[0, 0]
    assert s0 == pytest.approx(q + a * a * s0 - (a * b * s0) ** 2 / (r + b * b * s0))
    assert k[0, 0] == pytest.approx(a * b * s0 / (r + b * b * s0))
    assert e[0] == pytest.approx(a - b * k[0, 0])


@pytest.mark.parametrize("seed", range(5))
def test_gain_riccati_solution_and_poles_are_python_controls(seed):
    rng = np.random.default_rng(seed)
    n, m = 6, 2
    a, b = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    root = rng.normal(size=(n, n))
    q, r = root @ root.T + 0.1 * np.eye(n), np.diag(rng.uniform(0.1, 2.0, m))
    for ours, theirs, system in ((lqr.lqr, control.lqr, a), (lqr.dlqr, control.dlqr, 0.3 * a)):
        k, s, e = ours(system, b, q, r)
        k_ref, s_ref, e_ref = theirs(system, b, q, r)
        np.testing.assert_allclose(k, k_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s, s_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.sort_complex(e), np.sort_complex(np.asarray(e_ref)),
                                   rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
@pytest.mark.parametrize("variant", ["physical", "thesis"])
def test_design_agrees_with_python_control_and_scipy(kind, variant):
    experiment = default_experiment(model={"variant": variant}, controller={"design": kind})
    design = design_experiment(experiment)
    a, b, _, _ = plant.linearize(experiment.model_params)
    a, b = a[:19, :19], b[:19]
    q = np.diag([experiment.controller.state_weights[n] for n in state_names(False)])
    r = 0.3 * np.eye(5)
    if kind == "discrete":
        ad, bd = plant.discretize(a, b, 0.02)
        k_ref, _, _ = control.dlqr(ad, bd, q, r)
        s = scipy.linalg.solve_discrete_are(ad, bd, q, r)
        k_scipy = np.linalg.solve(r + bd.T @ s @ bd, bd.T @ s @ ad)
    else:
        k_ref, _, _ = control.lqr(a, b, q, r)
        s = scipy.linalg.solve_continuous_are(a, b, q, r)
        k_scipy = np.linalg.solve(r, b.T @ s)
    assert np.allclose(design.gain[:, :19], k_ref, rtol=1e-6, atol=1e-9)
    assert np.allclose(design.gain[:, :19], k_scipy, rtol=1e-5, atol=1e-8)
    assert design.stable()
    if variant == "physical":
        assert np.all(design.gain[:, 19] == 0)


def test_controllability_check_names_the_uncontrollable_direction():
    experiment = default_experiment()
    a, b, _, _ = plant.linearize(experiment.model_params)
    modes = lqr.uncontrollable_modes(a, b, state_names(True))
    assert [m.states for m in modes] == [("sigma",)]
    # cut the alpha_y command: the x-direction ball/tilt chain can no longer be driven
    b_cut = b.copy()
    b_cut[:, 4] = 0.0
    b_cut[:, 0] = 0.0
    names = {s for m in lqr.uncontrollable_modes(a, b_cut, state_names(True)) for s in m.states}
    assert {"x_B", "alpha_y"} & names


def test_a_plant_with_an_extra_uncontrollable_mode_is_refused(monkeypatch):
    experiment = default_experiment()
    real = plant.linearize

    def crippled(params, x0=None, u0=None):
        a, b, c, d = real(params, x0, u0)
        b = b.copy()
        b[:, 2] = 0.0  # no z command
        return a, b, c, d

    monkeypatch.setattr(plant, "linearize", crippled)
    with pytest.raises(DesignError, match="z_P"):
        design_experiment(experiment)


def test_every_discrete_pole_is_inside_the_unit_circle_with_integral_action():
    design = design_experiment(default_experiment(controller={"integral": True}))
    assert design.integral_gain.shape == (5, 2)
    assert np.all(np.abs(design.poles) < 1)
    table = design.pole_table()
    assert all(row["damping"] > 0 and row["time_constant_s"] > 0 for row in table)


def test_design_file_round_trip_and_control_law():
    design = design_experiment(default_experiment())
    again = Design.from_dict(json.loads(json.dumps(design.to_dict())))
    assert np.array_equal(again.gain, design.gain)
    assert again.experiment_hash == design.experiment_hash
    x = np.zeros(20)
    x[15] = 0.1  # ball displaced to +x: tilt the plate to roll it back (alpha_y < 0)
    u = command(design, x, np.zeros(20), np.zeros(5))
    assert u[4] < 0


def test_pole_table_of_a_known_pole():
    row = lqr.pole_table(np.array([-3 + 4j]))[0]
    assert row["frequency_rad_s"] == pytest.approx(5.0)
    assert row["damping"] == pytest.approx(0.6)
    assert row["time_constant_s"] == pytest.approx(1 / 3)
    discrete = lqr.pole_table(np.array([np.exp(-0.5 * 0.02)]), sample_time=0.02)[0]
    assert discrete["time_constant_s"] == pytest.approx(2.0)


def test_design_lqr_rejects_an_unknown_kind():
    experiment = default_experiment()
    with pytest.raises(ValueError, match="kind"):
        design_lqr(experiment.model_params, experiment.controller.state_weights,
                   experiment.controller.input_weights, 0.02, kind="hybrid")


def test_every_shipped_experiment_has_a_stable_closed_loop():
    from ballbal.config import EXPERIMENTS_DIR, load_experiment

    paths = sorted(EXPERIMENTS_DIR.glob("*.yaml"))
    assert len(paths) >= 10
    for path in paths:
        design = design_experiment(load_experiment(path))
        radius = np.abs(design.poles) if design.kind == "discrete" else None
        assert design.stable(), path.name
        if radius is not None:
            assert radius.max() < 1.0, path.name
