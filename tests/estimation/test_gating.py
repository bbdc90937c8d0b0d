"""Outlier rejection: the thesis' jump test, the innovation gate, counting, re-acquisition."""

from __future__ import annotations

import numpy as np
import pytest
from estimation_models import constant_velocity

from ballbal.estimation.filter import BallPlateEstimator
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.gating import (BallGate, Reason, chi2_threshold, jump_exceeds,
                                      jump_from_prediction_exceeds)


def test_jump_test_is_per_coordinate_and_scales_with_elapsed_frames():
    last = np.array([0.0, 0.0])
    assert not jump_exceeds(np.array([0.039, -0.039]), last, 1, 0.04)
    assert jump_exceeds(np.array([0.041, 0.0]), last, 1, 0.04)
    assert jump_exceeds(np.array([0.0, -0.041]), last, 1, 0.04)
    assert not jump_exceeds(np.array([0.07, 0.0]), last, 2, 0.04)


def test_chi_square_threshold():
    assert chi2_threshold(0.99, 2) == pytest.approx(9.2103, abs=1e-4)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        chi2_threshold(1.0, 2)


def _stream_with_outliers(rng, frames: int, noise: float, outlier_every: int):
    truth = np.column_stack([0.1 * np.sin(0.05 * np.arange(frames)), np.zeros(frames)])
    z = truth + noise * rng.standard_normal((frames, 2))
    outliers = np.zeros(frames, dtype=bool)
    outliers[outlier_every::outlier_every] = True
    direction = rng.standard_normal((outliers.sum(), 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    z[outliers] += direction * rng.uniform(0.10, 0.30, (outliers.sum(), 1))
    return z, outliers


def test_jump_test_rejects_outliers_beyond_10_cm_and_keeps_normal_measurements():
    rng = np.random.default_rng(8)
    z, outliers = _stream_with_outliers(rng, 2000, noise=0.01, outlier_every=17)
    gate = BallGate(d_max=0.04, probability=None)
    rejected = np.array([gate.check(zk, k) is not None for k, zk in enumerate(z, start=1)])
    assert rejected[outliers].all()
    assert rejected[~outliers].mean() < 0.01
    assert gate.counts[Reason.JUMP] == rejected.sum() == gate.rejected


def test_gate_reacquires_after_a_real_jump():
    gate = BallGate(d_max=0.04, probability=None, max_consecutive=5)
    assert gate.check(np.array([0.0, 0.0]), 1) is None
    moved = np.array([0.5, 0.0])  # the ball was put down elsewhere and stays there
    decisions = [gate.check(moved, k) for k in range(2, 10)]
    assert decisions[:5] == [Reason.JUMP] * 5
    assert decisions[5:] == [None] * 3


def test_non_finite_measurement_is_rejected_and_counted():
    gate = BallGate()
    assert gate.check(np.array([np.nan, 0.0]), 1) is Reason.NON_FINITE
    assert gate.counts[Reason.NON_FINITE] == 1
    assert gate.last_accepted is None


def test_gate_parameters_are_validated():
    with pytest.raises(ValueError, match="d_max"):
        BallGate(d_max=0.0)
    with pytest.raises(ValueError, match="probability"):
        BallGate(probability=1.5)


def _run(settings, z):
    model = constant_velocity(q=0.1, r=0.01)
    est = BallPlateEstimator(model, settings, np.array([0.0, 0.0, 0.5, -0.3]),
                             np.eye(4) * 0.01, robot_rows=slice(2, 4), ball_rows=slice(0, 2))
    results = [est.step(np.zeros(2), None, z[k - 3] if k >= 3 else None) for k in range(len(z))]
    return est, np.array([r.ball for r in results]), np.array([r.x[:2] for r in results])


@pytest.mark.parametrize("gates", [dict(d_max=0.04, mahalanobis_gate=None),
                                   dict(d_max=None, mahalanobis_gate=0.999)])
def test_estimator_rejects_injected_outliers_with_either_gate(gates):
    """A target moving at 0.5 m/s, 1 cm noise, an outlier of 10-30 cm every 13th frame."""
    rng = np.random.default_rng(12)
    frames = 600
    velocity = np.array([0.5, -0.3])
    truth = (0.02 * np.arange(1, frames + 1))[:, None] * velocity
    clean = truth + 0.01 * rng.standard_normal((frames, 2))
    outliers = np.zeros(frames, dtype=bool)
    outliers[20::13] = True
    dirty = clean.copy()
    dirty[outliers] += rng.choice([-1.0, 1.0], (outliers.sum(), 2)) * rng.uniform(
        0.1, 0.3, (outliers.sum(), 2))
    settings = EstimatorSettings(delay_compensation="replay", ball_delay_frames=3,
                                 robot_delay_frames=1, **gates)
    est, statuses, estimates = _run(settings, dirty)
    measured_outlier = outliers[:-3]
    statuses = statuses[3:]
    assert np.all(statuses[measured_outlier] != "fused")
    assert np.mean(statuses[~measured_outlier] == "fused") > 0.97
    assert sum(est.counters.rejected.values()) == np.sum(statuses != "fused")
    _, _, estimates_clean = _run(settings, clean)
    rms = np.sqrt(np.mean((estimates[50:] - truth[50:]) ** 2))
    rms_clean = np.sqrt(np.mean((estimates_clean[50:] - truth[50:]) ** 2))
    assert rms < 1.15 * rms_clean < 0.01
    ungated = EstimatorSettings(delay_compensation="replay", d_max=None, mahalanobis_gate=None)
    _, _, estimates_ungated = _run(ungated, dirty)
    assert np.sqrt(np.mean((estimates_ungated[50:] - truth[50:]) ** 2)) > 2 * rms


def test_jump_test_against_the_prediction_follows_a_moving_ball_and_forgets_an_outlier():
    assert not jump_from_prediction_exceeds(np.array([0.139, 0.0]), np.array([0.1, 0.0]), 0.04)
    assert jump_from_prediction_exceeds(np.array([0.1, -0.041]), np.array([0.1, 0.0]), 0.04)
    # a ball rolling at 3 m/s moves 6 cm per 50 Hz frame: the thesis' test rejects every frame
    # (until max_consecutive forces one in), the prediction's follows it
    path = np.column_stack([0.06 * np.arange(1, 11), np.zeros(10)])
    thesis = BallGate(d_max=0.04, probability=None, max_consecutive=25)
    against_prediction = BallGate(d_max=0.04, probability=None, jump_reference="prediction")
    thesis.check(np.zeros(2), 0)
    assert all(thesis.check(z, k) is Reason.JUMP for k, z in enumerate(path, start=1))
    assert all(against_prediction.check(z, k, predicted=z + 0.005) is None
               for k, z in enumerate(path, start=1))
    # after an outlier forced in, the thesis' test rejects the good measurements that follow
    forced = BallGate(d_max=0.04, probability=None, max_consecutive=1)
    forced.check(np.zeros(2), 0)
    assert forced.check(np.array([0.3, 0.0]), 1) is Reason.JUMP
    assert forced.check(np.array([0.3, 0.0]), 2) is None  # accepted: 1 rejection in a row
    assert forced.check(np.array([0.0, 0.0]), 3) is Reason.JUMP
    with pytest.raises(ValueError, match="jump_reference must be one of measurement, prediction"):
        BallGate(jump_reference="previous")
