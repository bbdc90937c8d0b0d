"""Metrics on signals whose answers are known in closed form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ballbal.sim.metrics import (MetricsSpec, compute_metrics, overshoot_percent, plate_tilt,
                                 settling_time)

DT = 1e-3


def _run(t, ball, ref, pose=None, acc=None, **kwargs):
    n = len(t)
    pose = np.zeros((n, 5)) if pose is None else pose
    acc = np.zeros((n, 5)) if acc is None else acc
    return compute_metrics(t, ball, ref, pose, acc, **kwargs)


def _step_along(direction, size, t, step_time, response):
    """Reference and ball for a step of ``size`` m along ``direction`` at ``step_time``."""
    u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    ref = np.where((t >= step_time)[:, None], size * u, 0.0)
    ball = response[:, None] * size * u
    return ref, ball


def test_first_order_step_settles_at_tau_ln_50_and_does_not_overshoot():
    tau, step_time, size = 0.4, 1.0, 0.2
    t = np.arange(0.0, 8.0, DT)
    y = np.where(t >= step_time, 1 - np.exp(-(t - step_time) / tau), 0.0)
    ref, ball = _step_along([1.0, 2.0], size, t, step_time, y)
    m = _run(t, ball, ref, spec=MetricsSpec(step_time=step_time, window=2.0))
    assert m.ball.settling_time == pytest.approx(tau * np.log(50), abs=1e-6)
    assert m.ball.band == pytest.approx(0.02 * size)
    assert m.ball.step_size == pytest.approx(size)
    assert m.ball.overshoot_percent == 0.0
    # mean error over the last 2 s: size * tau / W * (exp(-(T - W - t0)/tau) - exp(-(T - t0)/tau))
    end = t[-1]
    mean = size * tau / 2.0 * (np.exp(-(end - 2.0 - step_time) / tau)
                               - np.exp(-(end - step_time) / tau))
    assert m.steady_state_error == pytest.approx(mean, rel=1e-4)
    # 5 % band: tau ln 20
    m5 = _run(t, ball, ref, spec=MetricsSpec(step_time=step_time, band_fraction=0.05))
    assert m5.ball.settling_time == pytest.approx(tau * np.log(20), abs=1e-6)


def test_second_order_overshoot_and_settling_match_the_closed_form():
    zeta, wn, step_time, size = 0.3, 4.0, 0.5, 0.1
    wd = wn * np.sqrt(1 - zeta**2)
    phi = np.arccos(zeta)
    t = np.arange(0.0, 10.0, DT)
    tau = np.maximum(t - step_time, 0.0)
    y = 1 - np.exp(-zeta * wn * tau) * np.sin(wd * tau + phi) / np.sqrt(1 - zeta**2)
    ref, ball = _step_along([0.0, -1.0], size, t, step_time, y)
    m = _run(t, ball, ref, spec=MetricsSpec(step_time=step_time))
    expected = 100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))  # 37.2 %
    assert m.ball.overshoot_percent == pytest.approx(expected, rel=1e-5)
    ts = m.ball.settling_time
    # inside the envelope's bound, and |e| really touches the band there and stays below after
    assert ts <= np.log(1 / (0.02 * np.sqrt(1 - zeta**2))) / (zeta * wn)
    error = np.abs(1 - y)
    assert np.all(error[t > step_time + ts + DT] <= 0.02)
    assert error[np.searchsorted(t, step_time + ts) - 1] >= 0.02 - 1e-6


def test_settling_band_is_absolute_when_larger_and_never_settled_is_reported():
    t = np.arange(0.0, 5.0, DT)
    ref = np.zeros((len(t), 2))
    # regulation of a displaced ball: 0.1 m decaying with tau 1 s -> band 5 mm beats 2 % of 0.1 m
    ball = np.stack([0.1 * np.exp(-t), np.zeros_like(t)], axis=1)
    m = _run(t, ball, ref, spec=MetricsSpec(band_m=0.005))
    assert m.ball.band == 0.005 and m.ball.step_size == pytest.approx(0.1)
    assert m.ball.settling_time == pytest.approx(np.log(0.1 / 0.005), abs=1e-6)
    strict = _run(t, ball, ref, spec=MetricsSpec(band_fraction=0.001))
    assert strict.ball.settling_time == float("inf")
    d = strict.to_dict()
    assert d["settling_time_s"] is None and d["settled"] is False
    assert d["band_m"] == pytest.approx(1e-4)


def test_rms_of_a_sine_and_the_plate_maxima():
    t = np.linspace(0.0, 4.0, 4001)  # two full periods of a 2 s sine
    ref = np.zeros((len(t), 2))
    ball = np.stack([0.03 * np.sin(np.pi * t), 0.04 * np.cos(np.pi * t)], axis=1)
    pose = np.zeros((len(t), 5))
    pose[:, 3] = 0.1 * np.sin(t)
    pose[:, 4] = -0.2 * np.sin(t)
    acc = np.zeros((len(t), 5))
    acc[:, 0], acc[:, 1], acc[:, 2] = 3.0 * np.sin(t), 4.0 * np.sin(t), 0.0
    acc[:, 3] = -0.5 * np.cos(t)
    m = _run(t, ball, ref, pose, acc)
    assert m.rms_error == pytest.approx(np.sqrt((0.03**2 + 0.04**2) / 2), rel=1e-6)
    t_max = np.pi / 2
    assert m.max_tilt == pytest.approx(np.arccos(np.cos(0.1) * np.cos(0.2)), rel=1e-6)
    assert m.max_tilt == pytest.approx(plate_tilt(pose[[np.argmin(np.abs(t - t_max))]])[0])
    assert m.max_abs_alpha_x == pytest.approx(0.1, rel=1e-6)
    assert m.max_abs_alpha_y == pytest.approx(0.2, rel=1e-6)
    assert m.max_plate_acceleration == pytest.approx(5.0, rel=1e-6)
    assert m.max_plate_angular_acceleration == pytest.approx(0.5)
    late = _run(t, ball, ref, pose, acc, spec=MetricsSpec(rms_from=2.0))
    assert late.rms_error == pytest.approx(m.rms_error, rel=1e-6)


def test_ball_leaving_the_plate_is_detected():
    t = np.linspace(0.0, 2.0, 201)
    ref = np.zeros((len(t), 2))
    ball = np.stack([np.zeros_like(t), 0.2 * t], axis=1)
    spec = MetricsSpec(plate_half_size=0.305)
    m = _run(t, ball, ref, spec=spec)
    assert not m.ball_on_plate and m.left_plate_at == pytest.approx(1.53)
    assert _run(t, ball * 0.5, ref, spec=spec).ball_on_plate
    diverged = ball * 0.5
    diverged[150:] = np.nan
    m = _run(t, diverged, ref, spec=spec)
    assert not m.ball_on_plate and m.left_plate_at == pytest.approx(1.5)


def test_plate_step_of_the_thesis_set_point_experiment():
    t = np.arange(0.0, 12.0, 0.01)
    plate_ref = np.zeros((len(t), 5))
    plate_ref[t >= 2.0, 1] = 0.2
    pose = np.zeros((len(t), 5))
    pose[:, 1] = np.where(t >= 2.0, 0.2 * (1 - np.exp(-(t - 2.0))), 0.0)
    ball = np.zeros((len(t), 2))
    m = _run(t, ball, ball, pose, spec=MetricsSpec(step_time=2.0, band_m=0.001),
             plate_reference=plate_ref, rejected={"jump": 3, "innovation": 2})
    assert m.plate.step_size == pytest.approx(0.2)
    assert m.plate.settling_time == pytest.approx(np.log(50), abs=1e-3)
    assert m.plate.overshoot_percent == 0.0
    d = m.to_dict()
    assert d["rejected_jump_count"] == 3 and d["rejected_total_count"] == 5
    assert d["plate_settling_time_s"] == pytest.approx(np.log(50), abs=1e-3)
    # the still ball: zero step, so no overshoot; settled at once inside the absolute band
    assert d["overshoot_percent"] is None and d["settling_time_s"] == 0.0
    text = json.dumps(d, allow_nan=False)
    assert all(isinstance(v, (float, int, bool)) or v is None for v in json.loads(text).values())
    for key in ("settling_time_s", "band_m", "overshoot_percent", "steady_state_error_m",
                "steady_state_window_s", "rms_error_m", "max_tilt_rad",
                "max_plate_acceleration_m_s2", "ball_on_plate", "plate_half_size_m"):
        assert key in d


def test_single_metrics_edge_cases():
    t = np.array([0.0, 1.0, 2.0])
    assert settling_time(t, np.array([0.0, 0.0, 0.0]), 0.01, 0.0) == 0.0
    assert settling_time(t, np.array([1.0, np.nan, 0.0]), 0.5, 0.0) == 2.0
    assert settling_time(t, np.array([1.0, 0.0, 0.0]), 0.5, 0.0) == 0.5
    assert overshoot_percent(t, np.zeros((3, 1)), np.zeros(1), np.zeros(1), 0.0) is None
    y = np.array([[0.0], [1.5], [1.0]])
    assert overshoot_percent(t, y, np.zeros(1), np.ones(1), 0.0) == pytest.approx(50.0)
    # a step down overshoots below the final value
    assert overshoot_percent(t, 1 - y, np.ones(1), np.zeros(1), 0.0) == pytest.approx(50.0)


@pytest.mark.parametrize("kwargs, field", [
    ({"band_fraction": 1.5}, "band_fraction"),
    ({"band_m": -0.01}, "band_m"),
    ({"band_m": 0.0, "band_fraction": 0.0}, "band_m"),
    ({"window": 0.0}, "window"),
    ({"plate_half_size": float("inf")}, "plate_half_size"),
    ({"step_time": float("nan")}, "step_time"),
])
def test_invalid_spec_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}: "):
        MetricsSpec(**kwargs)


def test_bad_shapes_and_times_are_rejected():
    t = np.linspace(0.0, 1.0, 5)
    with pytest.raises(ValueError, match=r"^plate_pose: must have shape \(5, 5\)"):
        compute_metrics(t, np.zeros((5, 2)), np.zeros((5, 2)), np.zeros((5, 3)), np.zeros((5, 5)))
    with pytest.raises(ValueError, match="^t: sample times must strictly increase"):
        compute_metrics(t[::-1], np.zeros((5, 2)), np.zeros((5, 2)), np.zeros((5, 5)),
                        np.zeros((5, 5)))
    with pytest.raises(ValueError, match=r"^rejected.jump: "):
        compute_metrics(t, np.zeros((5, 2)), np.zeros((5, 2)), np.zeros((5, 5)),
                        np.zeros((5, 5)), rejected={"jump": -1})


def test_batch_metrics_equal_the_metrics_of_each_run():
    from ballbal.sim.metrics import batch_metrics

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 6.0, 301)
    runs = 5
    reference = np.zeros((len(t), 2))
    reference[t >= 1.0] = [0.1, -0.05]
    decay = np.exp(-np.outer(np.clip(t - 1.0, 0, None), rng.uniform(0.5, 3.0, runs)))
    ball = reference[:, None, :] * (1 - decay[..., None] * np.cos(3 * t)[:, None, None])
    ball += rng.normal(0, 0.002, ball.shape)
    pose = rng.normal(0, 0.02, (len(t), runs, 5))
    acc = rng.normal(0, 1.0, (len(t), runs, 5))
    spec = MetricsSpec(band_fraction=0.05, step_time=1.0, window=1.0)
    batch = batch_metrics(t, ball, reference, pose, acc, spec)
    for r in range(runs):
        one = compute_metrics(t, ball[:, r], reference, pose[:, r], acc[:, r], spec)
        assert batch["settling_time"][r] == pytest.approx(one.ball.settling_time, abs=1e-12)
        assert batch["overshoot_percent"][r] == pytest.approx(one.ball.overshoot_percent, abs=1e-9)
        for name in ("steady_state_error", "rms_error", "max_tilt", "max_plate_acceleration",
                     "max_plate_angular_acceleration", "max_abs_alpha_x"):
            assert batch[name][r] == pytest.approx(getattr(one, name), rel=1e-12), name
    assert len(set(np.round(batch["settling_time"], 6))) == runs  # the runs differ
