"""Maneuver detection with covariance inflation: a pushed ball, a still one, both estimator paths.

A push changes the ball's velocity by a step the model does not know. With the small process
noise a standstill needs (1e-4 m/s^2 at the thesis' 1.5 cm camera noise) the filter without
detection lags by many cm for seconds and its innovation gate rejects the true measurements;
the detection (``EstimatorSettings.maneuver_window``) inflates the covariance and follows;
with ``maneuver_refusion_frames`` it re-fuses the window's measurements with the velocity step
spread over the frames it may have happened in, and recovers sooner.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbal.estimation import ekf, replay_kernel
from ballbal.estimation.filter import (BallPlateEstimator, initial_covariance,
                                       maneuver_parameters, plant_model)
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.gating import BallGate, chi2_threshold, maneuver_onset
from ballbal.model import plant, state
from ballbal.model.params import BallParams, ModelParams

DT = 0.02
CAMERA_STD = 0.015  # the thesis' camera noise per coordinate (m)
PARAMS = ModelParams(BallParams("basketball", 0.122, 0.94, 0.0093))


def _settings(**changes) -> EstimatorSettings:
    """experiments/measurement-noise.yaml's estimator, the camera noise known to the filter."""
    values = dict(process_noise_ball=1e-4, measurement_noise_ball=CAMERA_STD, d_max=None,
                  initial_std_ball_position=0.002, initial_std_ball_velocity=0.005)
    values.update(changes)
    return EstimatorSettings(**values)


def _ball_run(frames: int, seed: int, velocity=(0.0, 0.0), push_frame: int = -1,
              push=(0.0, 0.0), params: ModelParams = PARAMS):
    """A ball rolling on the level plate at rest (u = 0) from the plate's centre with
    ``velocity`` (m/s), its velocity changed by ``push`` at ``push_frame``: truth (frames, n) and
    measurements (frames, 7) (robot pose 0.1 mm noise, ball 1.5 cm) of frames 0..frames-1."""
    rng = np.random.default_rng(seed)
    c = plant.compiled(params)
    x = np.zeros(params.n_states)
    x[state.BALL_VEL] = velocity
    truth, taken = [], []
    for k in range(frames):
        if k > 0:
            x = plant.rk4(x, np.zeros(5), DT, 20, c.gains, c.code, c.vector)
        if k == push_frame:
            x[state.BALL_VEL] += push
        truth.append(x.copy())
        y = plant.h(x)
        y[state.OUT_POSE] += 1e-4 * rng.standard_normal(5)
        y[state.OUT_BALL] += CAMERA_STD * rng.standard_normal(2)
        taken.append(y)
    return np.array(truth), np.array(taken)


def _estimate(settings: EstimatorSettings, truth, taken, compiled: bool | None = None):
    """Run an estimator started at the truth of frame 0 over the run (robot 1 frame late, ball
    ``ball_delay_frames`` late): ball position errors (frames,) (NaN at frame 0) and counters."""
    estimator = BallPlateEstimator(plant_model(PARAMS, settings, DT), settings, truth[0],
                                   initial_covariance(settings, PARAMS.has_spin),
                                   compiled=compiled)
    delay = settings.ball_delay_frames
    errors = [math.nan]
    for k in range(1, len(truth)):
        estimate = estimator.step(np.zeros(5), taken[k - 1, state.OUT_POSE],
                                  taken[k - delay, state.OUT_BALL] if k >= delay else None)
        errors.append(float(np.linalg.norm(estimate.x[state.BALL_POS]
                                           - truth[k, state.BALL_POS])))
    return np.array(errors), estimator.counters


# Settings -----------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value, match", [
    ("maneuver_window", 1, "maneuver_window must be 0 .* 2..50"),
    ("maneuver_window", 51, "maneuver_window must be"),
    ("maneuver_window", -1, "maneuver_window must be"),
    ("maneuver_window", 5.0, "maneuver_window must be"),
    ("maneuver_window", True, "maneuver_window must be"),
    ("maneuver_probability", 0.0, "maneuver_probability must be a probability"),
    ("maneuver_probability", 1.0, "maneuver_probability must be a probability"),
    ("maneuver_probability", "0.99", "maneuver_probability must be a probability"),
    ("maneuver_velocity_std", 0.0, "maneuver_velocity_std must be a positive number"),
    ("maneuver_velocity_std", -0.3, "maneuver_velocity_std must be a positive number"),
    ("maneuver_velocity_std", math.inf, "maneuver_velocity_std must be a positive number"),
])
def test_settings_reject_bad_maneuver_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        EstimatorSettings(**{field: value})


@pytest.mark.parametrize("changes, match", [
    (dict(maneuver_refusion_frames=10), "maneuver_refusion_frames must be 0"),
    (dict(maneuver_window=10, maneuver_refusion_frames=9), "maneuver_refusion_frames must be"),
    (dict(maneuver_window=10, maneuver_refusion_frames=101), "maneuver_refusion_frames must be"),
    (dict(maneuver_window=10, maneuver_refusion_frames=True), "maneuver_refusion_frames must be"),
    (dict(maneuver_window=10, maneuver_refusion_frames=20.0), "maneuver_refusion_frames must be"),
    (dict(maneuver_window=10, maneuver_onset_frames=4), "maneuver_onset_frames must be None"),
    (dict(maneuver_window=10, maneuver_refusion_frames=20, maneuver_onset_frames=-1),
     "maneuver_onset_frames must be"),
    (dict(maneuver_window=10, maneuver_refusion_frames=20, maneuver_onset_frames=101),
     "maneuver_onset_frames must be"),
    (dict(maneuver_window=10, maneuver_refusion_frames=20, maneuver_onset_frames=2.0),
     "maneuver_onset_frames must be"),
])
def test_settings_reject_bad_refusion_values(changes, match):
    with pytest.raises(ValueError, match=match):
        EstimatorSettings(**changes)


def test_settings_defaults_leave_the_detection_off_and_experiments_turn_it_on():
    from ballbal.config import default_experiment

    s = EstimatorSettings()
    assert (s.maneuver_window, s.maneuver_refusion_frames, s.maneuver_onset_frames) == (0, 0,
                                                                                      None)
    e = default_experiment().estimator
    assert (e.maneuver_window, e.maneuver_probability, e.maneuver_refusion_frames,
            e.maneuver_onset_frames) == (10, 0.99999, 25, 4)
    off = default_experiment(estimator={"maneuver_window": 0}).estimator
    assert (off.maneuver_window, off.maneuver_refusion_frames) == (0, 0)
    assert default_experiment(estimator={"kind": "steady_state"}).estimator.maneuver_window == 0
    for window in (0, 2, 25):
        assert EstimatorSettings(maneuver_window=window).maneuver_window == window
    for refusion, onset in ((10, None), (10, 0), (100, 100)):
        s = EstimatorSettings(maneuver_window=10, maneuver_refusion_frames=refusion,
                              maneuver_onset_frames=onset)
        assert (s.maneuver_refusion_frames, s.maneuver_onset_frames) == (refusion, onset)
    # off: the other modes take any probability and std
    EstimatorSettings(kind="steady_state", maneuver_probability=0.5, maneuver_velocity_std=2.0)


@pytest.mark.parametrize("changes", [dict(kind="steady_state"),
                                     dict(delay_compensation="augmented")])
def test_the_detection_is_off_where_it_does_not_run(changes):
    s = EstimatorSettings(maneuver_window=5, maneuver_refusion_frames=10, **changes)
    assert (s.maneuver_window, s.maneuver_refusion_frames, s.maneuver_onset_frames) == (0, 0,
                                                                                      None)
    assert maneuver_parameters(s, DT) == replay_kernel.NO_MANEUVER


def test_maneuver_parameters():
    assert maneuver_parameters(EstimatorSettings(), DT) == replay_kernel.NO_MANEUVER
    window, threshold, velocity_var, period, refusion, onset = maneuver_parameters(
        EstimatorSettings(maneuver_window=5, maneuver_probability=0.999,
                          maneuver_velocity_std=0.3), DT)
    assert (window, period, refusion, onset) == (5, DT, 0, -1)
    assert threshold == pytest.approx(29.588, abs=1e-3)  # chi-square 0.999 quantile, 10 dof
    assert velocity_var == pytest.approx(0.09)
    assert maneuver_parameters(EstimatorSettings(
        maneuver_window=5, maneuver_refusion_frames=20, maneuver_onset_frames=4), DT)[4:] == (20, 4)
    with pytest.raises(ValueError, match="period"):
        maneuver_parameters(EstimatorSettings(maneuver_window=5), 0.0)


def test_new_estimator_validates_the_maneuver_argument():
    x0, P0 = np.zeros(PARAMS.n_states), initial_covariance(EstimatorSettings(), True)
    with pytest.raises(ValueError, match="whole number"):
        replay_kernel.new_estimator(x0, P0, 3, maneuver=(2.5, 10.0, 0.09, DT))
    with pytest.raises(ValueError, match="velocity_var > 0"):
        replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.0, DT))
    n = PARAMS.n_states
    steady = (np.eye(n), np.zeros((n, 5)), P0, np.zeros((3, n, 7)))
    with pytest.raises(ValueError, match="steady-state"):
        replay_kernel.new_estimator(x0, P0, 3, steady_state=steady, maneuver=(5, 10.0, 0.09, DT))
    with pytest.raises(ValueError, match="4 or 6 entries"):
        replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.09, DT, 20))
    with pytest.raises(ValueError, match="refusion_frames"):
        replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.09, DT, -1, -1))
    with pytest.raises(ValueError, match="onset_frames"):
        replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.09, DT, 20, -2))
    est = replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.09, DT))
    assert len(est) == replay_kernel.MANEUVER_SCRATCH + 1
    assert est[replay_kernel.MANEUVER_INTS][0] == 5 and replay_kernel.maneuvers(est) == 0
    assert est[2].shape[0] == 4  # the ring buffer: max_delay + 1 frames
    # the re-fusion: L more frames in the ring, the last L + 1 anchors' posteriors
    est = replay_kernel.new_estimator(x0, P0, 3, maneuver=(5, 10.0, 0.09, DT, 20, 4))
    assert est[2].shape[0] == 24 and est[replay_kernel.MANEUVER_HISTORY_P].shape[0] == 21
    np.testing.assert_array_equal(est[replay_kernel.MANEUVER_HISTORY_P][0], P0)
    assert list(est[replay_kernel.MANEUVER_INTS][6:8]) == [20, 4]


# The window ---------------------------------------------------------------------------------

def test_gate_window_fires_when_full_and_over_the_quantile_then_clears():
    gate = BallGate(maneuver_window=3, maneuver_probability=0.99)
    bound = chi2_threshold(0.99, 6)
    assert not gate.maneuver(1000.0)  # one huge value: the window is not full yet
    assert not gate.maneuver(0.0)
    assert gate.maneuver(0.0)  # full: 1000 > bound
    assert gate.maneuvers == 1
    # cleared: three values again before the next test, and the old 1000 is gone
    assert not gate.maneuver(bound / 3) and not gate.maneuver(bound / 3)
    assert not gate.maneuver(bound / 3 - 1e-9)  # sum just below the bound
    assert gate.maneuver(bound / 3 + 1e-6)  # sliding: drops the oldest, sum > bound
    assert gate.maneuvers == 2
    assert not BallGate().maneuver(1e9)  # off by default
    with pytest.raises(ValueError, match="maneuver_window"):
        BallGate(maneuver_window=-1)


def test_gate_state_restores_what_check_decides_from():
    gate = BallGate(d_max=0.04, probability=0.999, max_consecutive=2)
    before = gate.state()
    assert before == (None, 0, 0)
    assert gate.check(np.array([0.0, 0.0]), 1, 1.0) is None
    saved = gate.state()
    assert gate.check(np.array([0.5, 0.0]), 2, 1.0) is not None  # a jump
    assert gate.check(np.array([0.5, 0.0]), 3, 1.0) is not None
    assert gate.check(np.array([0.5, 0.0]), 4, 1.0) is None  # 2 in a row: accepted
    gate.restore(saved)
    np.testing.assert_array_equal(gate.last_accepted, [0.0, 0.0])
    assert (gate.last_frame, gate.consecutive) == (1, 0)
    assert gate.check(np.array([0.5, 0.0]), 2, 1.0) is not None  # decided as the first time
    saved[0][0] = 9.0  # a state is a copy
    gate.restore(before)
    assert gate.last_accepted is None


def test_onset_of_a_ramp_in_the_innovations():
    """An offset plus a ramp from frame j + 2 (a velocity step in the prediction of j + 1) in
    the innovations: ``maneuver_onset`` returns j, noiseless or with 1.5 cm noise on 4 mm per
    frame within a few frames; the compiled twin returns the same frame."""
    first, last = 11, 40
    rng = np.random.default_rng(3)
    for j in (12, 20, 33):
        for noise in (0.0, CAMERA_STD):
            ramp = {f: np.array([0.003, 0.0]) + 0.004 * max(f - j - 1, 0) * np.array([0.6, -0.8])
                    + noise * rng.standard_normal(2) for f in range(first, last + 1) if f != 25}
            onset = maneuver_onset(ramp, first, last)
            assert onset == j if noise == 0.0 else abs(onset - j) <= 4, (j, noise, onset)
            nb = 45
            ring = np.full((nb, 2), np.nan)
            for f, e in ramp.items():
                ring[f % nb] = e
            assert replay_kernel.maneuver_onset(ring, first, last, nb) == onset
    assert maneuver_onset({}, first, last) == first - 1  # nothing to fit
    assert replay_kernel.maneuver_onset(np.full((45, 2), np.nan), first, last, 45) == first - 1


# Off: unchanged -----------------------------------------------------------------------------

def test_detection_off_or_never_firing_leaves_the_compiled_estimates_bit_identical():
    """new_estimator's default, NO_MANEUVER and a window whose bound is never reached (with the
    inflation, and with the re-fusion: its larger ring and the history it keeps) give the same
    numbers bit for bit, on a pushed ball (the window fills and slides all along)."""
    settings = _settings(d_max=0.04)
    model = plant_model(PARAMS, settings, DT)
    truth, taken = _ball_run(150, seed=2, velocity=(0.1, 0.0), push_frame=60, push=(0.0, 0.2))
    P0 = initial_covariance(settings, PARAMS.has_spin)
    states = [replay_kernel.new_estimator(truth[0], P0, 3),
              replay_kernel.new_estimator(truth[0], P0, 3, maneuver=replay_kernel.NO_MANEUVER),
              replay_kernel.new_estimator(truth[0], P0, 3, maneuver=(5, math.inf, 0.09, DT)),
              replay_kernel.new_estimator(truth[0], P0, 3,
                                          maneuver=(5, math.inf, 0.09, DT, 12, -1)),
              replay_kernel.new_estimator(truth[0], P0, 3,
                                          maneuver=(5, math.inf, 0.09, DT, 12, 3))]
    n = PARAMS.n_states
    fixed = (1, 3, False, np.zeros((n, n)), np.zeros((n, 5)), model.transition.kernel_args,
             model.Q, model.H, model.R, np.ascontiguousarray(model.R[5:, 5:]), 0.04,
             chi2_threshold(0.999, 2), 25)
    rejected = 0
    for k in range(1, len(truth)):
        steps = [replay_kernel.estimator_step(est, np.zeros(5), taken[k - 1, :5], True,
                                              taken[max(k - 3, 0), 5:], k >= 3, k, *fixed)
                 for est in states]
        rejected += steps[0][2] == replay_kernel.INNOVATION
        for x, P, status in steps[1:]:
            np.testing.assert_array_equal(x, steps[0][0])
            np.testing.assert_array_equal(P, steps[0][1])
            assert status == steps[0][2]
    for est in states[1:]:
        for i in (0, 1, 5, 6, 7, 8):  # the anchor, the integers and gate, counters, report
            np.testing.assert_array_equal(est[i], states[0][i])
    assert rejected > 0  # without the detection the push's measurements meet the gate
    assert all(replay_kernel.maneuvers(est) == 0 for est in states)


# The inflation ------------------------------------------------------------------------------

def test_inflation_is_the_velocity_step_covariance_at_the_gated_frame():
    """No delay, no gate: the compiled step equals predict, NIS, + the step's covariance on a
    detection, update -- written out here with the pure functions."""
    window, std = 3, 0.25
    settings = _settings(delay_compensation="none", mahalanobis_gate=None, maneuver_window=window,
                         maneuver_velocity_std=std, maneuver_probability=0.999)
    model = plant_model(PARAMS, settings, DT)
    truth, taken = _ball_run(80, seed=5, velocity=(0.1, 0.0), push_frame=30, push=(0.2, -0.1))
    estimator = BallPlateEstimator(model, settings, truth[0],
                                   initial_covariance(settings, PARAMS.has_spin))
    assert estimator.compiled
    bound = chi2_threshold(0.999, 2 * window)
    block = std**2 * np.array([[(window * DT) ** 2, window * DT], [window * DT, 1.0]])
    x, P = truth[0], initial_covariance(settings, PARAMS.has_spin)
    nis_window: list[float] = []
    detections = []
    for k in range(1, len(truth)):
        u = np.zeros(5)
        estimate = estimator.step(u, taken[k, :5], taken[k, 5:])
        x, P = ekf.predict(x, P, u, model.transition, model.Q)
        _, _, nis = ekf.innovation(P, taken[k, 5:], x[state.BALL_POS],
                                   model.H[state.OUT_BALL], model.R[5:, 5:])
        nis_window = (nis_window + [nis])[-window:]
        if len(nis_window) == window and sum(nis_window) > bound:
            detections.append(k)
            nis_window = []
            P = P.copy()
            for axis in range(2):
                rows = [state.BALL_POS.start + axis, state.BALL_VEL.start + axis]
                P[np.ix_(rows, rows)] += block
            _, _, nis = ekf.innovation(P, taken[k, 5:], x[state.BALL_POS],
                                       model.H[state.OUT_BALL], model.R[5:, 5:])
        assert estimate.ball_nis == pytest.approx(nis, rel=1e-9)
        result = ekf.update(x, P, taken[k], None, model.H, model.R)
        x, P = result.x, result.P
        np.testing.assert_allclose(estimate.x, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(estimate.P, P, rtol=1e-9, atol=1e-18)
        assert estimator.counters.maneuvers == len(detections)
    assert detections and min(detections) > 30  # the push is detected ...
    assert min(detections) <= 45                # ... within 0.3 s


@pytest.mark.parametrize("onset", [None, 2])
def test_refusion_is_the_filter_with_the_step_spread_over_the_frames_before_the_detection(onset):
    """No delay, no gate: after every step the compiled estimate equals the plain EKF from frame
    0 whose predicted velocity variance gets, for each detection so far at frame d,
    ``velocity_std^2 / count`` in each of the frames d - L + 1 .. d (or the 2 k + 1 frames
    around the onset that fits the first innovations, ``gating.maneuver_onset``): the window's
    measurements are fused again with the step's covariance. The NIS entering the window is
    each measurement's first; the one reported on a detection is that of the re-fused prior.
    Written out with the pure functions."""
    window, refusion, std = 4, 8, 0.25
    settings = _settings(delay_compensation="none", mahalanobis_gate=None, maneuver_window=window,
                         maneuver_velocity_std=std, maneuver_probability=0.999,
                         maneuver_refusion_frames=refusion, maneuver_onset_frames=onset)
    model = plant_model(PARAMS, settings, DT)
    truth, taken = _ball_run(90, seed=5, velocity=(0.1, 0.0), push_frame=30, push=(0.2, -0.1))
    P0 = initial_covariance(settings, PARAMS.has_spin)
    estimator = BallPlateEstimator(model, settings, truth[0], P0)
    assert estimator.compiled
    bound = chi2_threshold(0.999, 2 * window)
    H_ball, R_ball = model.H[state.OUT_BALL], model.R[5:, 5:]
    inflation: dict[int, float] = {}  # frame -> velocity variance added after its prediction

    def filtered(k):
        """(prior, posterior) of frame k: the EKF over frames 1..k with the inflation."""
        x, P = truth[0], P0
        for j in range(1, k + 1):
            x, P = ekf.predict(x, P, np.zeros(5), model.transition, model.Q)
            if j in inflation:
                P = P.copy()
                for axis in range(2):
                    P[state.BALL_VEL.start + axis, state.BALL_VEL.start + axis] += inflation[j]
            prior = (x, P)
            result = ekf.update(x, P, taken[j], None, model.H, model.R)
            x, P = result.x, result.P
        return prior, (x, P)

    first_innovations, nis_window, detections = {}, [], []
    for k in range(1, len(truth)):
        estimate = estimator.step(np.zeros(5), taken[k, :5], taken[k, 5:])
        (x, P), _ = filtered(k)
        innovation, _, nis = ekf.innovation(P, taken[k, 5:], x[state.BALL_POS], H_ball, R_ball)
        first_innovations[k] = innovation
        nis_window = (nis_window + [nis])[-window:]
        if len(nis_window) == window and sum(nis_window) > bound:
            detections.append(k)
            nis_window = []
            first = max(k - refusion, 0) + 1
            lo, hi = first, k
            if onset is not None:
                centre = maneuver_onset(first_innovations, first, k) + 1
                lo, hi = max(centre - onset, first), min(centre + onset, k)
            for j in range(lo, hi + 1):
                inflation[j] = inflation.get(j, 0.0) + std**2 / (hi - lo + 1)
            (x, P), _ = filtered(k)
            _, _, nis = ekf.innovation(P, taken[k, 5:], x[state.BALL_POS], H_ball, R_ball)
        assert estimate.ball_nis == pytest.approx(nis, rel=1e-9)
        _, (x, P) = filtered(k)
        np.testing.assert_allclose(estimate.x, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(estimate.P, P, rtol=1e-9, atol=1e-18)
        assert estimator.counters.maneuvers == len(detections)
    print("detections", detections, "inflated frames", sorted(inflation))
    assert detections and min(detections) > 30  # the push is detected
    assert len(inflation) < (2 * onset + 1 if onset is not None else refusion) * len(detections) + 1


# Compiled == reference ----------------------------------------------------------------------

@pytest.mark.parametrize("refusion, onset", [(0, None), (12, None), (12, 3)])
@pytest.mark.parametrize("variant", ["physical", "thesis"])
@pytest.mark.parametrize("mode, ball_delay, robot_delay, jump_reference", [
    ("replay", 3, 1, "measurement"),
    ("replay", 1, 3, "prediction"),  # the ball's frame is replayed after its inflation
    ("none", 3, 1, "measurement"),
])
def test_compiled_estimator_equals_the_generic_steps_with_the_detection(
        variant, mode, ball_delay, robot_delay, jump_reference, refusion, onset):
    """Pushes, outliers, dropouts and a non-finite frame: compiled replay vs FifoReplay + BallGate
    + ekf.predict/update, with maneuvers declared; the inflation at the detecting frame, and the
    re-fusion of the window (its measurements judged again: the jump tests, the innovation
    gate and the re-acquisition after rejections in a row against the inflated covariance)."""
    params = ModelParams(PARAMS.ball, variant=variant)
    settings = _settings(delay_compensation=mode, ball_delay_frames=ball_delay,
                         robot_delay_frames=robot_delay, jump_reference=jump_reference,
                         d_max=0.04, maneuver_window=5, maneuver_refusion_frames=refusion,
                         maneuver_onset_frames=onset)
    truth, taken = _ball_run(160, seed=7, velocity=(0.1, 0.0), push_frame=40, push=(0.0, 0.25),
                             params=params)
    model = plant_model(params, settings, DT)
    P0 = initial_covariance(settings, params.has_spin)
    compiled = BallPlateEstimator(model, settings, truth[0], P0)
    generic = BallPlateEstimator(model, settings, truth[0], P0, compiled=False)
    assert compiled.compiled and not generic.compiled
    rng = np.random.default_rng(7)
    statuses = set()
    for k in range(1, len(truth)):
        z_robot = taken[k - robot_delay, :5] if k >= robot_delay and rng.random() > 0.1 else None
        z_ball = (taken[k - ball_delay, 5:].copy() if k >= ball_delay and rng.random() > 0.1
                  else None)
        if z_ball is not None and rng.random() < 0.05:
            z_ball += 0.3  # an outlier
        if k == 70:
            z_ball = np.array([0.0, np.nan])
        a = compiled.step(np.zeros(5), z_robot, z_ball)
        b = generic.step(np.zeros(5), z_robot, z_ball)
        assert a.ball == b.ball, k
        statuses.add(a.ball)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-15)
        assert np.isnan(a.ball_nis) == np.isnan(b.ball_nis)
        if not np.isnan(a.ball_nis):
            assert a.ball_nis == pytest.approx(b.ball_nis, rel=1e-9)
        assert compiled.counters == generic.counters, k
    assert compiled.counters.maneuvers >= 2, compiled.counters
    assert {"fused", "absent", "non_finite"} <= statuses


# A still ball: false alarms -----------------------------------------------------------------

def test_false_alarms_of_a_still_ball_stay_at_the_chi_square_rate():
    """60 s at 50 Hz, 1.5 cm camera noise, the ball 3 frames late, window 5, 0.999: a
    consistent filter's window sum exceeds its 0.999 quantile on 1 test in 1000, and there is
    one test per ball measurement once the window is full, so ~3 false alarms."""
    frames, window, probability = 3001, 5, 0.999
    settings = _settings(maneuver_window=window, maneuver_probability=probability)
    truth, taken = _ball_run(frames, seed=11)
    errors, counters = _estimate(settings, truth, taken)
    tests = counters.ball_fused + sum(counters.rejected.values()) - (window - 1)
    expected = tests * (1.0 - probability)
    print(f"false alarms in 60 s: {counters.maneuvers} (expected {expected:.2f}); ball RMS "
          f"from 30 s {np.sqrt(np.mean(errors[1500:] ** 2)) * 1000:.2f} mm")
    assert expected == pytest.approx(3.0, abs=0.05)
    assert counters.maneuvers <= 3 * expected + 2


# A pushed ball: tracking --------------------------------------------------------------------

PUSH_FRAME = 100  # 2 s of rolling at 0.1 m/s, then a push of 0.2 m/s across
PUSH = dict(velocity=(0.1, 0.0), push_frame=PUSH_FRAME, push=(0.0, 0.2))


def test_a_push_is_followed_with_the_detection_and_lost_without():
    """Error below 1.5 cm from 0.5 s after the push to the end (3 s on) with the detection;
    without it (the same small process noise), above 5 cm 1 s after the push: the gate rejects
    the true measurements."""
    truth, taken = _ball_run(PUSH_FRAME + 151, seed=0, **PUSH)
    on, counters_on = _estimate(_settings(maneuver_window=10), truth, taken)
    off, counters_off = _estimate(_settings(), truth, taken)
    half, one = PUSH_FRAME + 25, PUSH_FRAME + 50
    print(f"error 0.5 s after the push: on {on[half] * 100:.2f} cm, off {off[half] * 100:.2f} cm; "
          f"max from 0.5 s: on {on[half:].max() * 100:.2f} cm; 1 s after: off "
          f"{off[one] * 100:.2f} cm; maneuvers {counters_on.maneuvers}, rejected off "
          f"{counters_off.rejected['innovation']}")
    assert on[1:PUSH_FRAME].max() < 0.015  # tracking before the push
    assert on[half:].max() < 0.015
    assert counters_on.maneuvers >= 1
    assert off[one] > 0.05
    assert counters_off.rejected["innovation"] > 25


def test_pushes_over_seeds_are_mostly_followed_within_half_a_second():
    """The same over 20 noise realisations (window 10): the error settles below 1.5 cm within
    0.5 s in most, within 1.5 s in nearly all; without the detection it is above 5 cm 1 s after
    the push in all. (The inflation assumes the step ``window`` frames before the detection, a
    push is detected 8-14 frames after it: the estimate can overshoot and settle later.)"""
    settle_on, after_one_off = [], []
    for seed in range(20):
        truth, taken = _ball_run(PUSH_FRAME + 151, seed=100 + seed, **PUSH)
        on, _ = _estimate(_settings(maneuver_window=10), truth, taken)
        off, _ = _estimate(_settings(), truth, taken)
        late = np.flatnonzero(on[PUSH_FRAME:] >= 0.015)
        settle_on.append(0.0 if late.size == 0 else (late[-1] + 1) * DT)
        after_one_off.append(off[PUSH_FRAME + 50])
    settle_on = np.array(settle_on)
    print("settling time (s) with the detection:", np.round(np.sort(settle_on), 2))
    print("error 1 s after the push without (cm):", np.round(np.sort(after_one_off) * 100, 1))
    assert np.sum(settle_on <= 0.5) >= 12
    assert np.sum(settle_on <= 1.5) >= 16
    assert min(after_one_off) > 0.05


def test_the_measurement_that_reveals_a_push_is_fused_past_the_jump_test_on_the_prediction():
    """With ``jump_reference: prediction`` the push's innovations exceed d_max before the window
    sum does; the measurement that declares the maneuver skips that test (it ignores P), is
    gated on the inflated covariance and fused."""
    settings = _settings(maneuver_window=10, d_max=0.04, jump_reference="prediction")
    truth, taken = _ball_run(PUSH_FRAME + 151, seed=3, velocity=(0.1, 0.0),
                             push_frame=PUSH_FRAME, push=(0.0, 0.3))
    estimator = BallPlateEstimator(plant_model(PARAMS, settings, DT), settings, truth[0],
                                   initial_covariance(settings, PARAMS.has_spin))
    declared = []
    for k in range(1, len(truth)):
        before = estimator.counters.maneuvers
        estimate = estimator.step(np.zeros(5), taken[k - 1, :5],
                                  taken[k - 3, 5:] if k >= 3 else None)
        if estimator.counters.maneuvers > before:
            declared.append((k, estimate.ball, np.abs(estimate.ball_innovation).max()))
    print("maneuvers declared (frame, status, largest innovation):", declared)
    first = declared[0]
    assert first[0] > PUSH_FRAME and first[2] > settings.d_max and first[1] == "fused"
    assert estimator.counters.rejected["jump"] > 0  # the frames before it met the jump test


def test_the_refusion_recovers_from_a_push_faster_than_the_inflation_at_the_frame():
    """20 noise realisations of the push above (window 10, 0.9999): the position error RMS from
    1 s to 3 s after the push, when only the information limit of 1.5 cm measurements is left,
    falls by more than 15 % with the re-fusion of the window (spread over the 25 frames before
    the detection, or over +-4 frames around the onset the innovations fit); with the onset
    also from 0.5 s to 1 s. (Measured: inflation 8.9 / 5.9 mm, uniform 9.5 / 4.8 mm, onset
    7.9 / 4.7 mm.) The inflation at the detecting frame starts over from one measurement."""
    configs = {"inflation": {}, "uniform": dict(maneuver_refusion_frames=25),
               "onset": dict(maneuver_refusion_frames=25, maneuver_onset_frames=4)}
    early, late = {name: [] for name in configs}, {name: [] for name in configs}
    detections = {name: 0 for name in configs}
    for seed in range(20):
        truth, taken = _ball_run(PUSH_FRAME + 151, seed=100 + seed, **PUSH)
        for name, changes in configs.items():
            errors, counters = _estimate(
                _settings(maneuver_window=10, maneuver_probability=0.9999, **changes), truth, taken)
            early[name].append(errors[PUSH_FRAME + 25:PUSH_FRAME + 50])
            late[name].append(errors[PUSH_FRAME + 50:])
            detections[name] += counters.maneuvers
    rms = {name: (float(np.sqrt(np.mean(np.concatenate(early[name]) ** 2))),
                  float(np.sqrt(np.mean(np.concatenate(late[name]) ** 2)))) for name in configs}
    print("position error RMS (mm) 0.5-1 s, 1-3 s after the push:",
          {name: tuple(round(v * 1000, 2) for v in r) for name, r in rms.items()}, detections)
    assert all(count >= 20 for count in detections.values())  # every push detected
    assert rms["uniform"][1] < 0.85 * rms["inflation"][1]
    assert rms["onset"][1] < 0.85 * rms["inflation"][1]
    assert rms["onset"][0] < 0.95 * rms["inflation"][0]
    assert rms["onset"][1] < 0.0055
