"""The pure EKF steps against the closed-form Kalman filter, chi-square consistency, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from ballbal.estimation import ekf
from ballbal.estimation.delay import FilterModel
from estimation_models import constant_velocity, pendulum, simulate


def _closed_form_step(x, P, u, F, B, Q, z, H, R):
    """Textbook Kalman filter (eq. 2.18-2.24 with an explicit inverse), written out here."""
    x = F @ x + B @ u
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    P = (np.eye(len(x)) - K @ H) @ P
    return x, P


def _linear_model(seed: int = 0, n: int = 5, m: int = 3):
    rng = np.random.default_rng(seed)
    F = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, 2))
    H = rng.standard_normal((m, n))
    Q = 0.01 * np.eye(n) + 0.001 * np.ones((n, n))
    R = np.diag(rng.uniform(0.01, 0.1, m))
    return rng, F, B, H, Q, R


def test_ekf_equals_closed_form_kalman_filter_on_linear_model():
    rng, F, B, H, Q, R = _linear_model()
    n = F.shape[0]
    x_ref = x = rng.standard_normal(n)
    P_ref = P = np.eye(n)
    peer = KalmanFilter(dim_x=n, dim_z=H.shape[0], dim_u=2)
    peer.x, peer.P, peer.F, peer.B, peer.H, peer.Q, peer.R = x.copy(), P.copy(), F, B, H, Q, R
    for _ in range(50):
        u, z = rng.standard_normal(2), rng.standard_normal(H.shape[0])
        x, P = ekf.predict(x, P, u, lambda x_, u_: (F @ x_ + B @ u_, F), Q)
        result = ekf.update(x, P, z, None, H, R)
        x, P = result.x, result.P
        x_ref, P_ref = _closed_form_step(x_ref, P_ref, u, F, B, Q, z, H, R)
        peer.predict(u=u)
        peer.update(z)
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(x, peer.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(result.innovation, peer.y, rtol=0, atol=1e-10)
        np.testing.assert_allclose(result.S, peer.S, rtol=0, atol=1e-10)
        assert result.nis == pytest.approx(float(peer.y @ np.linalg.solve(peer.S, peer.y)),
                                           rel=1e-9)


def test_shapes_are_those_documented():
    rng, F, B, H, Q, R = _linear_model(n=4, m=3)
    x, P = ekf.predict(np.zeros(4), np.eye(4), np.zeros(2), lambda x_, u_: (F @ x_, F), Q)
    assert x.shape == (4,) and P.shape == (4, 4)
    result = ekf.update(x, P, np.ones(3), None, H, R)
    assert result.x.shape == (4,) and result.P.shape == (4, 4)
    assert result.innovation.shape == (3,) and result.S.shape == (3, 3) and result.mask.shape == (3,)
    partial = ekf.update(x, P, np.ones(3), None, H, R, mask=np.array([True, False, True]))
    assert partial.innovation.shape == (2,) and partial.S.shape == (2, 2)


def test_no_measurement_returns_prior_unchanged():
    _, F, B, H, Q, R = _linear_model()
    x, P = np.arange(5.0), np.eye(5)
    for result in (ekf.update(x, P, None, None, H, R),
                   ekf.update(x, P, np.ones(3), None, H, R, mask=np.zeros(3, dtype=bool)),
                   ekf.update(x, P, np.full(3, np.nan), None, H, R)):
        assert not result.applied
        assert np.isnan(result.nis)
        assert result.innovation.shape == (0,)
        np.testing.assert_array_equal(result.x, x)
        np.testing.assert_array_equal(result.P, P)


def test_partial_measurement_equals_update_with_the_present_rows_only():
    rng, F, B, H, Q, R = _linear_model(m=4)
    x, P = rng.standard_normal(5), np.eye(5) + 0.1
    z = rng.standard_normal(4)
    mask = np.array([True, False, True, True])
    z_nan = z.copy()
    z_nan[1] = np.nan
    rows = [0, 2, 3]
    expected = ekf.update(x, P, z[rows], None, H[rows], R[np.ix_(rows, rows)])
    for result in (ekf.update(x, P, z, None, H, R, mask=mask),
                   ekf.update(x, P, z_nan, None, H, R)):
        np.testing.assert_allclose(result.x, expected.x, atol=1e-14)
        np.testing.assert_allclose(result.P, expected.P, atol=1e-14)
        np.testing.assert_array_equal(result.mask, mask)
        assert result.nis == pytest.approx(expected.nis)


def test_joseph_form_keeps_covariance_symmetric_positive_definite():
    """A 1 mm-precise measurement against a 10 m-wide correlated prior, many times over."""
    rng = np.random.default_rng(7)
    n = 8
    M = rng.standard_normal((n, n))
    P = 100.0 * M @ M.T
    x = np.zeros(n)
    F = np.eye(n) + 0.01 * rng.standard_normal((n, n))
    for _ in range(300):
        x, P = ekf.predict(x, P, np.zeros(0), lambda x_, u_: (F @ x_, F), 1e-12 * np.eye(n))
        H = rng.standard_normal((2, n))
        result = ekf.update(x, P, rng.standard_normal(2), None, H, 1e-6 * np.eye(2))
        assert result.applied
        x, P = result.x, result.P
        np.testing.assert_array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() > 0


def test_joseph_form_is_right_where_the_short_form_needs_the_optimal_gain():
    """Joseph form equals (I-KH)P(I-KH)^T + KRK^T; check against that formula in float64."""
    rng, F, B, H, Q, R = _linear_model()
    P = np.eye(5) + 0.2
    result = ekf.update(np.zeros(5), P, np.ones(3), None, H, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    A = np.eye(5) - K @ H
    np.testing.assert_allclose(result.P, A @ P @ A.T + K @ R @ K.T, atol=1e-12)


def test_update_is_skipped_not_crashed_when_S_is_not_positive_definite():
    H = np.array([[1.0, 0.0]])
    result = ekf.update(np.zeros(2), np.eye(2), np.ones(1), None, H, np.array([[-2.0]]))
    assert not result.applied
    np.testing.assert_array_equal(result.P, np.eye(2))


def _nees_nis(model, runs: int, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    n, m = model.n_states, model.n_outputs
    nees = np.empty((runs, steps))
    nis = np.empty((runs, steps))
    P0 = 0.1 * np.eye(n)
    for run in range(runs):
        x_true0 = rng.multivariate_normal(np.zeros(n), P0)
        inputs = rng.standard_normal((steps, 2))
        truth, zs = simulate(model, x_true0, inputs, rng)
        x, P = np.zeros(n), P0
        for k in range(steps):
            x, P = ekf.predict(x, P, inputs[k], model.transition, model.Q)
            result = ekf.update(x, P, zs[k], model.h, model.H, model.R)
            x, P = result.x, result.P
            e = truth[k] - x
            nees[run, k] = e @ np.linalg.solve(P, e)
            nis[run, k] = result.nis
    return nees, nis, n, m


def test_nees_and_nis_lie_in_their_chi_square_bounds_over_seeded_runs():
    runs, steps = 40, 100
    nees, nis, n, m = _nees_nis(constant_velocity(), runs, steps, seed=11)
    for values, dof in ((nees, n), (nis, m)):
        # Bar-Shalom's test: the run average at each step, times the runs, is chi2(runs * dof).
        lo, hi = chi2.ppf([0.005, 0.995], runs * dof) / runs
        inside = np.mean((values.mean(axis=0) > lo) & (values.mean(axis=0) < hi))
        assert inside >= 0.95, inside
        # Over everything: the mean is the dimension.
        assert values.mean() == pytest.approx(dof, rel=0.05)


def test_ekf_on_a_pendulum_is_consistent():
    """Nonlinear transition and measurement: consistency holds to first order only."""
    nees, nis, n, m = _nees_nis(pendulum(), runs=20, steps=150, seed=5)
    assert 0.7 * n < nees[:, 20:].mean() < 1.4 * n
    assert 0.8 * m < nis.mean() < 1.25 * m


def test_ekf_with_a_wrong_process_noise_fails_the_nees_test():
    """The consistency test can fail: a filter that trusts its model 20x too much."""
    good = constant_velocity()
    overconfident = FilterModel(good.transition, None, good.H, good.Q / 20, good.R)
    rng = np.random.default_rng(3)
    truth, zs = simulate(good, np.zeros(4), np.zeros((200, 2)), rng)
    x, P, nees = np.zeros(4), 1e-4 * np.eye(4), []
    for k in range(200):
        x, P = ekf.predict(x, P, np.zeros(2), overconfident.transition, overconfident.Q)
        result = ekf.update(x, P, zs[k], None, overconfident.H, overconfident.R)
        x, P = result.x, result.P
        nees.append((truth[k] - x) @ np.linalg.solve(P, truth[k] - x))
    assert np.mean(nees[50:]) > 2 * 4
