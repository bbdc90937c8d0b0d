"""The combined plant: linearisation entries (DESIGN.md section 4), Jacobians, shapes, robot."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from ballbal.model import _generated, derive, plant, robot
from ballbal.model.ball import JACOBIAN_STATE_INDEX
from ballbal.model.params import BallParams, ModelParams, PlateParams
from ballbal.model.state import ACCEL, BALL_POS, POSE, RATE, state_index, state_names

BASKETBALL = BallParams("basketball", 0.122, 0.94, 0.0093)
VARIANTS = [(v, s) for v in ("physical", "thesis") for s in ("flat", "rounded")]


def params_for(variant, shape, ball=BASKETBALL):
    plate = PlateParams("rounded", 0.4) if shape == "rounded" else PlateParams()
    return ModelParams(ball=ball, plate=plate, variant=variant)


@pytest.mark.parametrize("variant", ["physical", "thesis"])
@pytest.mark.parametrize("shape", ["flat", "rounded"])
def test_linearisation_entries(variant, shape):
    params = params_for(variant, shape)
    a, b, c, d = plant.linearize(params)
    spin = params.has_spin
    i = lambda name: state_index(name, spin)  # noqa: E731
    r, zeta, g = BASKETBALL.radius, BASKETBALL.zeta, 9.81
    tilt_coupling = r if variant == "physical" else zeta * r
    expected = np.zeros((2, params.n_states))
    expected[0, i("x_B")] = g * zeta / (r + 0.4) if shape == "rounded" else 0.0
    expected[1, i("y_B")] = g * zeta / (r + 0.4) if shape == "rounded" else 0.0
    expected[0, i("alpha_y")] = g * zeta
    expected[0, i("ddx_P")] = -zeta
    expected[0, i("ddalpha_y")] = -tilt_coupling
    expected[1, i("alpha_x")] = -g * zeta
    expected[1, i("ddy_P")] = -zeta
    expected[1, i("ddalpha_x")] = tilt_coupling
    rows = [i("dx_B"), i("dy_B")]
    assert np.allclose(a[rows], expected, atol=1e-12)
    assert np.allclose(a[i("x_B")], np.eye(params.n_states)[i("dx_B")])
    assert np.all(b[15:] == 0)
    if spin:
        assert np.allclose(a[i("sigma")], 0.0)
    assert c.shape == (7, params.n_states) and d.shape == (7, 5)


def test_robot_inner_loop_has_the_configured_poles_and_unit_static_gain():
    poles = np.array([[-10.0, -20.0, -30.0], [-5, -5, -5], [-20, -20, -20],
                      [-8, -12, -16], [-3, -4, -50]])
    a, b = robot.inner_loop_matrices(robot.gains(poles))
    assert np.allclose(np.sort(np.linalg.eigvals(a).real), np.sort(poles.ravel()), rtol=1e-4)
    static = -np.linalg.solve(a, b)
    assert np.allclose(static[POSE], np.eye(5))
    assert np.allclose(static[RATE], 0.0) and np.allclose(static[ACCEL], 0.0)


@pytest.mark.parametrize("variant,shape", VARIANTS)
def test_analytic_jacobians_match_finite_differences(variant, shape):
    params = params_for(variant, shape)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(scale=0.1, size=params.n_states)
        x[BALL_POS] = rng.uniform(-0.2, 0.2, size=2)
        u = rng.normal(scale=0.1, size=5)
        a, b = plant.jacobians(x, u, params)
        eps = 1e-6
        a_fd = np.column_stack([(plant.f(x + eps * e, u, params) - plant.f(x - eps * e, u, params))
                                / (2 * eps) for e in np.eye(params.n_states)])
        b_fd = np.column_stack([(plant.f(x, u + eps * e, params) - plant.f(x, u - eps * e, params))
                                / (2 * eps) for e in np.eye(5)])
        ball_rows = slice(15, params.n_states)
        assert np.allclose(a[ball_rows], a_fd[ball_rows], rtol=1e-6, atol=1e-7)
        assert np.allclose(a[:15], a_fd[:15], rtol=1e-6, atol=1e-4)
        assert np.allclose(b, b_fd, rtol=1e-6, atol=1e-4)


def test_batch_evaluation_equals_single_states():
    params = params_for("physical", "flat")
    rng = np.random.default_rng(2)
    xs = rng.normal(scale=0.1, size=(50, 20))
    us = rng.normal(scale=0.1, size=(50, 5))
    batch = plant.f(xs, us, params)
    assert batch.shape == (50, 20)
    assert np.allclose(batch, np.array([plant.f(x, u, params) for x, u in zip(xs, us)]))


def test_shapes_and_state_checks():
    params = params_for("thesis", "flat")
    x = np.zeros(19)
    assert plant.f(x, np.zeros(5), params).shape == (19,)
    assert plant.h(x).shape == (7,)
    assert state_names(False)[15] == "x_B"
    with pytest.raises(ValueError, match="19 entries"):
        plant.f(np.zeros(20), np.zeros(5), params)


def test_zoh_discretisation_matches_integration_of_the_linear_model():
    params = params_for("physical", "flat")
    a, b, _, _ = plant.linearize(params)
    ad, bd = plant.discretize(a[:19, :19], b[:19], 0.02)
    x = np.zeros(19)
    x[15] = 0.01
    u = np.full(5, 0.001)
    nonlinear = plant.step(np.append(x, 0.0), u, 0.02, params, substeps=40)[:19]
    assert np.allclose(ad @ x + bd @ u, nonlinear, atol=1e-8)


@pytest.mark.parametrize("variant", ["physical", "thesis"])
def test_generated_code_is_what_the_derivation_gives(variant):
    """The committed ``_generated.py`` agrees with a fresh sympy derivation (flat plate)."""
    residual = getattr(derive, variant)(False)
    args = derive.BALL_SYMBOLS + derive.PLATE_SYMBOLS + derive.PARAM_SYMBOLS + derive.UNKNOWNS
    evaluate = sp.lambdify(args, list(residual), "math")
    rng = np.random.default_rng(3)
    system = getattr(_generated, f"{variant}_flat_system")
    for _ in range(5):
        b = rng.normal(scale=0.2, size=5)
        pl = rng.normal(scale=0.2, size=15)
        prm = np.array([0.122, 0.94, 0.0093, 9.81, 0.01, np.inf])
        acc = rng.normal(size=3)
        out = np.empty(12)
        system(b, pl, prm, acc, out)
        generated = out[:9].reshape(3, 3) @ acc + out[9:]
        plate_args = [pl[3], pl[4], pl[8], pl[9], pl[13], pl[14], pl[5], pl[6], pl[7], pl[10], pl[11], pl[12]]
        fresh = np.array(evaluate(*b, *plate_args, *prm, *acc), dtype=float).ravel()
        assert np.allclose(generated, fresh, rtol=1e-10, atol=1e-12)
    assert len(JACOBIAN_STATE_INDEX) == len(derive.JACOBIAN_WRT)


def test_sparse_affine_step_equals_the_dense_step_bit_for_bit():
    from ballbal.model.sparse_step import sparse_affine, sparse_affine_step

    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 20)) * (rng.random((20, 20)) < 0.2)
    b = rng.normal(size=(20, 5)) * (rng.random((20, 5)) < 0.3)
    packed = sparse_affine(a, b)
    assert len(packed[2]) == np.count_nonzero(a) + np.count_nonzero(b)
    x, u = rng.normal(size=20), rng.normal(size=5)
    dense = np.empty(20)
    plant.affine_into(a, x, b, u, dense)
    np.testing.assert_allclose(dense, a @ x + b @ u, rtol=1e-13, atol=1e-14)
    y = x.copy()
    sparse_affine_step(y, u, *packed)
    np.testing.assert_array_equal(y, dense)
    with pytest.raises(ValueError, match="n \\+ m must be <= 32"):
        sparse_affine(np.zeros((30, 30)), np.zeros((30, 5)))
