"""Every shipped experiment loads and runs; the ball stays on the plate (and could keep rolling)
wherever the thesis reports a stable loop; the fast heart is reported as not stable."""

from __future__ import annotations

import pytest

from ballbal.config import EXPERIMENTS_DIR, load_experiment
from ballbal.sim.closed_loop import simulate
from ballbal.sim.output import metrics_document

NOT_STABLE = {"heart-fast"}  # thesis C.2: "the system becomes unstable"
THESIS_CASES = {"equilibrium", "displaced-ball", "displaced-plate", "rolling-ball", "tilted-plate",
                "all-combined", "measurement-noise", "circle", "ball-and-plate-circles",
                "heart-slow", "heart-fast", "rectangle", "delay-compensated",
                "delay-uncompensated", "rounded-plate", "setpoint-step", "gymnastic-ball",
                "basketball"}
FILES = sorted(EXPERIMENTS_DIR.glob("*.yaml"))


def test_the_thesis_cases_are_shipped():
    assert {p.stem for p in FILES} >= THESIS_CASES


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_experiment_runs_and_is_stable_where_the_thesis_says_so(path):
    experiment = load_experiment(path)
    assert experiment.name == path.stem and experiment.description.strip()
    result = simulate(experiment)
    doc = metrics_document(result)
    if path.stem in NOT_STABLE:
        assert doc["stable"] is False
        assert doc["rolling_contact_holds"] is False or doc["ball_on_plate"] is False
        return
    assert result.completed and doc["ball_on_plate"] and doc["rolling_contact_holds"], doc
    assert doc["stable"] is True
    if result.linear_metrics is not None:  # the twin (not with the MPC)
        assert doc["linear"]["ball_on_plate"]
    if not experiment.trajectory.ball and not experiment.trajectory.plate:
        # regulation: the ball ends near the centre (1 cm, the noisy runs' band)
        assert doc["steady_state_error_m"] < 0.01, doc["steady_state_error_m"]


def test_fast_heart_needs_more_friction_and_tracks_worse_than_the_slow_one():
    slow = simulate(load_experiment(EXPERIMENTS_DIR / "heart-slow.yaml"))
    fast = simulate(load_experiment(EXPERIMENTS_DIR / "heart-fast.yaml"))
    assert fast.contact.max_friction_ratio > 5 * slow.contact.max_friction_ratio
    assert fast.metrics.rms_error > 5 * slow.metrics.rms_error
    assert fast.metrics.max_tilt > 0.4 > slow.metrics.max_tilt


def test_rounded_plate_oscillates_more_than_the_flat_one():
    """Thesis 4.3: larger oscillations on the rounded plate (r_P = 0.4 m) than on the flat one."""
    import dataclasses

    from ballbal.model.params import PlateParams

    rounded = load_experiment(EXPERIMENTS_DIR / "rounded-plate.yaml")
    flat = dataclasses.replace(rounded, plate=PlateParams())
    r, f = simulate(rounded), simulate(flat)
    assert r.metrics.max_tilt > f.metrics.max_tilt
    assert r.metrics.ball.settling_time > f.metrics.ball.settling_time
