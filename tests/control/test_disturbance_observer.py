"""The disturbance-acceleration observer's pure parts: its model and gains against brute-force
Kalman and covariance iterations, the compensation tilt against the plant's own physics, the
compiled update (gain, bound, maneuver rollback and freeze, the force written into the model's
parameters), the settings."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ballbal.config import default_experiment, experiment_from_mapping
from ballbal.control import disturbance_observer as dob
from ballbal.errors import ConfigError
from ballbal.estimation import filter as est_filter
from ballbal.estimation.steady_state import steady_state_filter
from ballbal.experiment_sections import ControllerSettings
from ballbal.model import plant
from ballbal.model.params import PlantDisturbance

T, R_BALL, Q_BALL = 0.02, 0.05, 0.02  # the frame period and the estimator's thesis preset


def _kalman_iteration(F, Q, H, R, frames=50_000):
    """The predicted covariance's fixed point by iterating predict and update from a large P."""
    P = np.eye(F.shape[0]) * 10.0
    for _ in range(frames):
        S = H @ P @ H.T + R
        K = P @ H.T / S[0, 0]
        P_next = F @ ((np.eye(F.shape[0]) - K @ H) @ P) @ F.T + Q
        if np.allclose(P_next, P, rtol=1e-12, atol=0.0):
            break
        P = P_next
    return (P @ H.T / (H @ P @ H.T + R)[0, 0]).ravel()


def test_the_model_integrates_a_random_walk_acceleration_exactly():
    """Q_a is the covariance of the [p, v, a] increments of a Wiener-process acceleration over
    the frame: by a fine Riemann sum of F(s) G G^T F(s)^T over the frame."""
    q = 0.3
    F, Q = dob.disturbance_model(T, q, 0.0)
    s = (np.arange(20000) + 0.5) * T / 20000
    phi = np.stack([s**2 / 2, s, np.ones_like(s)], axis=1)  # F(s) e_a
    np.testing.assert_allclose(Q, q**2 * phi.T @ phi * (T / 20000), rtol=1e-6)
    np.testing.assert_allclose(F, [[1, T, T * T / 2], [0, 1, T], [0, 0, 1]])
    _, Qb = dob.disturbance_model(T, 0.0, Q_BALL)  # the EKF's own ball noise, as its Q
    ekf_q = est_filter.process_noise(est_filter.EstimatorSettings(process_noise_ball=Q_BALL), T,
                                     True)
    np.testing.assert_allclose(Qb[:2, :2], ekf_q[15:18:2, 15:18:2], rtol=1e-12)


@pytest.mark.parametrize("q", [0.001, 0.01, 0.1])
def test_the_3_state_gain_is_the_kalman_iterations_fixed_point(q):
    F, Q = dob.disturbance_model(T, q, Q_BALL)
    H, R = np.array([[1.0, 0.0, 0.0]]), np.array([[R_BALL**2]])
    np.testing.assert_allclose(dob.disturbance_gain(T, R_BALL, q, Q_BALL),
                               _kalman_iteration(F, Q, H, R), rtol=1e-6)


@pytest.mark.parametrize("estimator", [{"preset": "thesis"}, {}], ids=["thesis", "defaults"])
def test_the_estimators_ball_gain_is_the_ekfs(estimator):
    """The 2-state gain the observer assumes for the EKF is the steady-state filter's of the
    whole linearised plant (ball and plate, both measurements), on x and y alike."""
    e = default_experiment(estimator=estimator)
    r, q = e.estimator.measurement_noise_ball, e.estimator.process_noise_ball
    k = dob.estimator_ball_gain(T, r, q)
    F, Q = dob.disturbance_model(T, 0.0, q)
    np.testing.assert_allclose(k, _kalman_iteration(F[:2, :2], Q[:2, :2],
                                                    np.array([[1.0, 0.0]]), np.array([[r**2]]),
                                                    frames=500_000), rtol=1e-5)
    a, b, _, _ = plant.linearize(e.model_params)
    ad, _ = plant.discretize(a, b, T)
    _, gains = steady_state_filter(ad, est_filter.process_noise(e.estimator, T, True),
                                   plant.output_matrix(20),
                                   est_filter.measurement_noise(e.estimator))
    both = gains[2]  # (the plate's own noise shows at 1e-4 m/s^2: 0.2 %; 5e-8 at 0.02)
    tolerance = 1e-6 if estimator else 3e-3
    np.testing.assert_allclose([both[15, 5], both[17, 5]], k, rtol=tolerance)
    np.testing.assert_allclose([both[16, 6], both[18, 6]], k, rtol=tolerance)


def _combined_iteration(k, q, frames=20_000):
    """A constant-gain filter's posterior error covariance by iterating it (no Lyapunov solve)."""
    F, Q = dob.disturbance_model(T, q, Q_BALL)
    k = k.reshape(3, 1)
    I_KH = np.eye(3) - k @ np.array([[1.0, 0.0, 0.0]])
    P = np.zeros((3, 3))
    for _ in range(frames):
        P = F @ (I_KH @ P @ I_KH.T + R_BALL**2 * k @ k.T) @ F.T + Q
    return I_KH @ P @ I_KH.T + R_BALL**2 * k @ k.T


def test_the_3_state_k_a_beside_the_ekfs_own_gains_would_be_unstable():
    """Why the observer has a second stage: a_hat += k_a nu alone, beside the EKF's small p and
    v gains, is the filter [k_p2, k_v2, k_a3], whose error grows; the 3-state gain itself is
    stable, its covariance the iterated one."""
    q = 0.01
    kp, kv = dob.estimator_ball_gain(T, R_BALL, Q_BALL)
    k3 = dob.disturbance_gain(T, R_BALL, q, Q_BALL)
    assert dob.combined_covariance(np.array([kp, kv, k3[2]]), T, R_BALL, q, Q_BALL)[1] > 1.0
    P3, radius3 = dob.combined_covariance(k3, T, R_BALL, q, Q_BALL)
    assert radius3 < 1.0
    np.testing.assert_allclose(P3, _combined_iteration(k3, q), rtol=1e-6)


class _TwoStages:
    """One axis of the linear ball chain with an unknown acceleration: the loop's EKF (a 2-state
    filter with the steady gain k2 predicting with a_hat as a known input, the measurement
    ``delay`` frames late, its present estimate predicted from the measurement's frame with the
    a_hat it had) followed by ``observer_step`` and ``corrected_into``; beside it the 3-state
    Kalman filter with the steady gain k3 on the same measurements."""

    def __init__(self, q, delay):
        self.k2 = dob.estimator_ball_gain(T, R_BALL, Q_BALL)
        self.k3 = dob.disturbance_gain(T, R_BALL, q, Q_BALL)
        self.prm = np.zeros(dob.N_PARAMETERS)
        self.prm[[dob.P_ON, dob.P_GAIN, dob.P_BOUND, dob.P_MASS, dob.P_ZETA_G]] = (
            1.0, self.k3[2], 1e9, 1.0, 1.0)
        self.prm[[dob.P_KP3, dob.P_KV3, dob.P_KP2, dob.P_KV2]] = (*self.k3[:2], *self.k2)
        self.prm[dob.P_PERIOD], self.prm[dob.P_DELAY] = T, delay
        self.obs, self.model = dob.new_state(self.prm), np.zeros(10)
        self.ekf = np.zeros(2)  # the EKF's posterior [p, v] at the measurement's frame
        self.kf3 = np.zeros(3)  # the 3-state filter's [p, v, a] there
        self.h = delay * T

    def frame(self, z):
        """One frame with the measurement z of the frame ``delay`` ago: (the loop's present
        ball [p, v], the 3-state filter's predicted to the present, its a)."""
        a_used, h = self.model[6], self.h  # the force the EKF predicts with (m_eff = 1)
        prior = np.array([self.ekf[0] + T * self.ekf[1] + a_used * T * T / 2,
                          self.ekf[1] + a_used * T])
        nu = z - prior[0]
        self.ekf = prior + self.k2 * nu
        x = np.zeros(20)
        x[15], x[17] = self.ekf[0] + h * self.ekf[1] + a_used * h * h / 2, self.ekf[1] + a_used * h
        dob.observer_step(self.obs, self.prm, True, nu, 0.0, 0, self.model)
        corrected = np.zeros(20)
        dob.corrected_into(self.obs, self.prm, x, corrected)
        prior3 = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]]) @ self.kf3
        self.kf3 = prior3 + self.k3 * (z - prior3[0])
        p, v, a = self.kf3
        return corrected[[15, 17]], np.array([p + h * v + a * h * h / 2, v + a * h]), a


@pytest.mark.parametrize("delay", [0, 3])
def test_the_two_stages_are_the_3_state_kalman_filter(delay):
    """Brute force: a ball under 0.03 m/s^2 and a slow wander, measured with 5 cm noise; the
    EKF with a_hat in its model plus the observer's second stage give, frame by frame, the
    3-state Kalman filter's ball now and its a."""
    rng = np.random.default_rng(1)
    stages = _TwoStages(0.01, delay)
    p = v = 0.0
    history = []
    for k in range(3000):
        a = 0.03 + 0.01 * math.sin(k / 300)
        p, v = p + v * T + a * T * T / 2, v + a * T
        history.append(p)
        z = (history[k - delay] if k >= delay else 0.0) + rng.normal(0.0, R_BALL)
        loop, kalman, a3 = stages.frame(z)
        np.testing.assert_allclose(loop, kalman, rtol=1e-9, atol=1e-12)
        assert stages.obs[dob.S_A] == pytest.approx(a3, rel=1e-9, abs=1e-12)
    assert stages.obs[dob.S_A] == pytest.approx(0.03 + 0.01 * math.sin(2999 / 300), abs=0.01)


@pytest.mark.parametrize("ball", ["basketball", "gymnastic"])
@pytest.mark.parametrize("a", [(0.032, 0.0), (0.0, -0.05), (0.03, 0.04)])
def test_the_compensation_tilt_holds_the_ball_still_in_the_plants_own_model(ball, a):
    """Physics, not the formula again: the plant (physical model, flat plate) with the force
    F = (m + I / r^2) a on the ball and the plate held at the compensation tilt: the ball at
    rest at the centre does not accelerate (to the small-angle error, a^3 / (zeta g)^2)."""
    e = default_experiment(ball)
    m_eff = dob.effective_mass(e.ball)
    assert m_eff == pytest.approx(e.ball.mass / e.ball.zeta)
    params = e.model_params
    pushed = dataclasses.replace(params, disturbance=PlantDisturbance(
        force=(m_eff * a[0], m_eff * a[1])))
    zeta_g = e.ball.zeta * params.gravity
    alpha_x, alpha_y = dob.compensation_tilt(a[0], a[1], zeta_g)
    x = np.zeros(20)
    x[3], x[4] = alpha_x, alpha_y
    u = x[:5].copy()  # the robot at rest at the tilt it is commanded
    dx = plant.f(x, u, pushed)
    np.testing.assert_allclose(dx[17:19], 0.0, atol=2e-5)
    free = plant.f(x, u, params)  # without the force the tilt rolls the ball against a
    np.testing.assert_allclose(free[17:19], -np.asarray(a), rtol=1e-3, atol=1e-6)


def _parameters(rollback=0, freeze=0, gain=0.5, bound=1.0):
    """Observer parameters with no second stage (k3 = k2 = 0 on p, v: c stays 0)."""
    prm = np.zeros(dob.N_PARAMETERS)
    prm[dob.P_ON], prm[dob.P_GAIN], prm[dob.P_BOUND] = 1.0, gain, bound
    prm[dob.P_MASS], prm[dob.P_ZETA_G] = 1.5, 6.0
    prm[dob.P_FREEZE], prm[dob.P_ROLLBACK] = freeze, rollback
    prm[dob.P_PERIOD], prm[dob.P_DELAY] = T, 3
    return prm


def test_the_update_learns_from_fused_innovations_and_writes_the_force():
    prm = _parameters()
    obs, model = dob.new_state(prm), np.arange(10.0)
    dob.observer_step(obs, prm, True, 0.02, -0.01, 0, model)
    np.testing.assert_allclose(obs[:2], [0.01, -0.005])
    np.testing.assert_allclose(model[6:8], [1.5 * 0.01, -1.5 * 0.005])
    np.testing.assert_array_equal(model[:6], np.arange(6.0))  # the rest untouched
    dob.observer_step(obs, prm, False, 5.0, 5.0, 0, model)  # not fused: nothing learnt
    np.testing.assert_allclose(obs[:2], [0.01, -0.005])
    dob.observer_step(obs, prm, True, 10.0, 0.0, 0, model)  # |a_hat| bounded
    assert math.hypot(*obs[:2]) == pytest.approx(1.0)
    off = np.zeros(dob.N_PARAMETERS)
    before = model.copy()
    dob.observer_step(obs, off, True, 1.0, 1.0, 3, model)  # off: a no-op
    np.testing.assert_array_equal(model, before)


def test_the_second_stage_moves_with_the_ball_and_corrects_the_present():
    """c after one update is (k3 - k2) nu; it then moves as the ball chain (c_p += T c_v); the
    present's correction carries it over the delay with this frame's change of a_hat."""
    prm = _parameters(gain=0.2)
    prm[[dob.P_KP3, dob.P_KV3, dob.P_KP2, dob.P_KV2]] = 0.3, 0.4, 0.1, 0.05
    obs, model = dob.new_state(prm), np.zeros(10)
    dob.observer_step(obs, prm, True, 0.01, 0.0, 0, model)
    cp, cv = (0.3 - 0.1) * 0.01, (0.4 - 0.05) * 0.01
    np.testing.assert_allclose(obs[[dob.S_C, dob.S_C + 2]], [cp, cv])
    x, out = np.zeros(20), np.zeros(20)
    dob.corrected_into(obs, prm, x, out)
    h, da = 3 * T, 0.2 * 0.01
    np.testing.assert_allclose(out[[15, 17]], [cp + h * cv + da * h * h / 2, cv + da * h])
    assert out[16] == out[18] == 0.0 and not out[:15].any()
    dob.observer_step(obs, prm, False, 0.0, 0.0, 0, model)  # no measurement: c moves, a_hat not
    np.testing.assert_allclose(obs[[dob.S_C, dob.S_C + 2]], [cp + T * cv, cv])
    dob.corrected_into(obs, prm, x, out)
    np.testing.assert_allclose(out[[15, 17]], [cp + T * cv + h * cv, cv])
    dob.observer_step(obs, prm, False, 0.0, 0.0, 1, model)  # a maneuver: the EKF's as it is
    assert not obs[dob.S_C:dob.S_C + 4].any() and obs[0] == pytest.approx(da)


def test_a_maneuver_rolls_a_hat_back_and_can_freeze_it():
    """A declared maneuver takes a_hat back ``ROLLBACK_TIME`` (0.4 s; only with the maneuver
    detection on); ``FREEZE_TIME`` (0 by default, see the module) would freeze it."""
    assert dob.FREEZE_TIME == 0.0 and dob.ROLLBACK_TIME == 0.4
    for window, frames in ((0, 0), (10, 20)):
        e = default_experiment(controller={"disturbance_observer": True},
                               estimator={"maneuver_window": window})
        assert dob.observer_parameters(e, T)[dob.P_ROLLBACK] == frames
    prm = _parameters(rollback=3, freeze=2)
    obs, model = dob.new_state(prm), np.zeros(10)
    for nu in (0.1, 0.1, 0.1, 0.1, 0.1):  # a_hat 0.05 .. 0.25
        dob.observer_step(obs, prm, True, nu, 0.0, 0, model)
    assert obs[0] == pytest.approx(0.25)
    dob.observer_step(obs, prm, True, 0.1, 0.0, 1, model)  # a push declared in this step
    assert obs[0] == pytest.approx(0.15)  # the last 3 frames' learning undone (this one's too)
    for _ in range(2):  # frozen for 2 frames
        dob.observer_step(obs, prm, True, 0.1, 0.0, 1, model)
        assert obs[0] == pytest.approx(0.15)
    dob.observer_step(obs, prm, True, 0.1, 0.0, 1, model)
    assert obs[0] == pytest.approx(0.2) and model[6] == pytest.approx(1.5 * 0.2)


def test_the_compensated_reference_and_the_python_wrapper():
    e = default_experiment(controller={"disturbance_observer": True})
    observer = dob.DisturbanceObserver(e, T)
    s = e.estimator
    k3 = dob.disturbance_gain(T, s.measurement_noise_ball, 0.01, s.process_noise_ball)
    assert observer.on and observer.gain == pytest.approx(k3[2])
    p = observer.parameters
    assert p[dob.P_KP3] == pytest.approx(k3[0]) and p[dob.P_DELAY] == s.ball_delay_frames
    twin, model, model_twin = dob.new_state(p), np.zeros(10), np.zeros(10)
    for k in range(10):  # the wrapper is the compiled step
        nu = np.array([0.01, -0.02]) * (k + 1)
        observer.step(True, nu, 0, model)
        dob.observer_step(twin, p, True, nu[0], nu[1], 0, model_twin)
    np.testing.assert_array_equal(observer.state, twin)
    a = observer.acceleration
    assert a[0] > 0 and a[1] < 0
    np.testing.assert_allclose(model[6:8], dob.effective_mass(e.ball) * a)
    x_ref, r = np.arange(20.0), np.arange(5.0)
    xc, rc = observer.compensated(x_ref, r)
    alpha_x, alpha_y = dob.compensation_tilt(a[0], a[1], e.ball.zeta * e.model_params.gravity)
    # a_x > 0 pushes the ball to +x: raise the +x edge (alpha_y < 0); a_y < 0 pushes it to -y:
    # lower the +y edge (alpha_x < 0) -- DESIGN.md sect. 3
    assert alpha_x < 0 and alpha_y < 0
    np.testing.assert_allclose(xc - x_ref, np.r_[0, 0, 0, alpha_x, alpha_y, np.zeros(15)])
    np.testing.assert_allclose(rc - r, [0, 0, 0, alpha_x, alpha_y])
    corrected = observer.corrected(x_ref)
    assert corrected[15] != 15.0 and np.array_equal(corrected[:15], x_ref[:15])
    observer.forget_correction()
    np.testing.assert_allclose(observer.corrected(x_ref), x_ref)
    plain = dob.DisturbanceObserver(default_experiment(), T)
    assert not plain.on
    xc, rc = plain.compensated(x_ref, r)
    np.testing.assert_array_equal(xc, x_ref)
    np.testing.assert_array_equal(rc, r)
    np.testing.assert_array_equal(plain.corrected(x_ref), x_ref)


def test_settings_are_validated_as_one_line_errors():
    s = ControllerSettings()
    assert (s.disturbance_observer, s.process_noise_disturbance) == (False, 0.01)
    for value in (0.0, -1.0, math.inf, math.nan, True):
        with pytest.raises(ValueError, match="^process_noise_disturbance: "):
            ControllerSettings(process_noise_disturbance=value)
    with pytest.raises(ValueError, match="^disturbance_observer: "):
        ControllerSettings(disturbance_observer=1)
    with pytest.raises(ConfigError, match=r"^f\.yaml: controller\.process_noise_disturbance: "):
        experiment_from_mapping({"name": "x", "controller": {"process_noise_disturbance": 0}},
                                "f.yaml")
    e = experiment_from_mapping({"name": "x", "controller": {
        "disturbance_observer": True, "process_noise_disturbance": 0.003}}, "f.yaml")
    assert e.controller.disturbance_observer and e.controller.process_noise_disturbance == 0.003


def test_the_steady_state_filter_cannot_take_the_force():
    e = experiment_from_mapping({"name": "x", "controller": {"disturbance_observer": True},
                                 "estimator": {"kind": "steady_state"}}, "f.yaml")
    with pytest.raises(ConfigError, match=r"^f\.yaml: controller\.disturbance_observer: .*ekf"):
        dob.require_supported(e)
    dob.require_supported(default_experiment(estimator={"kind": "steady_state"}))  # off: fine
