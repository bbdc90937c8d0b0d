"""The search space, the score of a trial and the tuned file of ``ballbal tune``: pure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbal.config import experiment_from_mapping
from ballbal.errors import UserError
from ballbal.sim.batch import KEYS
from ballbal.sim.sweep_grid import point_experiment
from ballbal.sim.tune_space import (Bound, Objective, Parameter, aggregate, best_trial,
                                    default_space, parse_bound, parse_objective, parse_parameter,
                                    score, search_space, tuned_mapping, value_at)

FILE = {"name": "t", "ball": "basketball", "controller": {"q": {"dx_P": 2.0}},
        "disturbances": {"pushes": [{"time": 1.0, "dv": [0.1, 0.0]}]}}


@pytest.fixture(scope="module")
def base():
    return experiment_from_mapping(FILE, "/data/t.yaml")


def test_a_search_range_is_parsed_with_its_base_value_log_and_integers(base):
    resolved = base.to_dict()
    weight = parse_parameter("controller.q.x_B=1:500:log", resolved)
    assert weight == Parameter(("controller.q.x_B",), 1, 500, log=True, integer=False, base=50.0)
    frames = parse_parameter("delay.ball_frames=1:6", resolved)
    assert frames.integer and not frames.log and frames.base == 3
    assert frames.values(4.0) == {"delay.ball_frames": 4}
    assert isinstance(frames.values(4.0)["delay.ball_frames"], int)
    pair = parse_parameter("controller.q.x_B, controller.q.y_B=1e-1:1e3:log", resolved)
    assert pair.name == "controller.q.x_B,controller.q.y_B" and pair.low == 0.1
    assert pair.values(7) == {"controller.q.x_B": 7.0, "controller.q.y_B": 7.0}
    push = parse_parameter("disturbances.pushes.0.dv.0=0.05:0.3", resolved)
    assert push.base == 0.1 and not push.integer


@pytest.mark.parametrize("item, fragment", [
    ("controller.q.x_B", "expected KEY=LOW:HIGH"),
    ("controller.q.x_B=1", "expected LOW:HIGH or LOW:HIGH:log"),
    ("controller.q.x_B=1:2:lin", "expected LOW:HIGH or LOW:HIGH:log"),
    ("controller.q.x_B=a:2", "low end 'a' is not a number"),
    ("controller.q.x_B=1:inf", "high end 'inf' is not a number"),
    ("controller.q.x_B=5:5", "needs LOW < HIGH, got 5:5"),
    ("controller.q.x_B=0:5:log", "a log range needs LOW > 0, got 0"),
    ("controller.q.x_b=1:5", "the experiment has no key 'controller.q.x_b'"),
    ("controller..x_B=1:5", "is not a dotted key path"),
    ("ball.name=1:5", "ball.name is 'basketball' in the experiment, not a number"),
    ("controller.integral=0:1", "controller.integral is False in the experiment, not a number"),
    ("controller.q=0:1", "controller.q is a mapping (keys x_P, y_P, "),
    ("disturbances.pushes=0:1", "disturbances.pushes is a list of 1 items"),
    ("delay.ball_frames=1:4.5", "delay.ball_frames is an integer; give integer ends"),
])
def test_a_bad_search_range_is_one_error_naming_it(base, item, fragment):
    with pytest.raises(UserError, match=f"^--search {item.split('=')[0]}.*"):
        parse_parameter(item, base.to_dict())
    with pytest.raises(UserError) as error:
        parse_parameter(item, base.to_dict())
    assert fragment in str(error.value)


def test_the_default_space_is_every_non_zero_weight_a_decade_either_way(base):
    space = default_space(base.to_dict())
    weights = {**{f"controller.q.{k}": v for k, v in base.controller.state_weights.items()},
               **{f"controller.r.{k}": v for k, v in base.controller.input_weights.items()}}
    assert [p.name for p in space] == [k for k, v in weights.items() if v > 0]
    x_b = next(p for p in space if p.name == "controller.q.x_B")
    assert (x_b.low, x_b.high, x_b.log, x_b.base) == (5.0, 500.0, True, 50.0)
    assert search_space(base, []) == space


def test_a_key_searched_twice_and_an_invalid_range_end_are_refused(base):
    with pytest.raises(UserError, match="controller.q.x_B is searched twice"):
        search_space(base, ["controller.q.x_B=1:5", "controller.q.y_B,controller.q.x_B=1:5"])
    with pytest.raises(UserError, match=r"controller.q.x_B is searched twice \(also in "
                                        r"--search controller.q.x_B=...\)"):
        search_space(base, ["controller.q.x_B=1:5", "controller.q.x_B=2:5"])
    with pytest.raises(UserError, match=r"^--search ball.mass=-1.0: /data/t.yaml: ball.mass: "
                                        r"must be"):
        search_space(base, ["ball.mass=-1:2"])


def test_bounds_objective_and_aggregate_are_checked():
    assert parse_bound("max_tilt_rad <= 0.15") == Bound("max_tilt_rad", 0.15)
    objective = parse_objective("max_recovery_time_s", "p90", ["max_tilt_rad<=0.15"])
    assert objective.text == "p90 max_recovery_time_s; worst run max_tilt_rad<=0.15"
    with pytest.raises(UserError, match="^--bound max_tilt_rad=0.1: expected METRIC<=VALUE"):
        parse_bound("max_tilt_rad=0.1")
    with pytest.raises(UserError, match="^--bound max_tilt<=0.1: 'max_tilt' is not a metric; "
                                        "allowed: settling_time_s, "):
        parse_bound("max_tilt<=0.1")
    with pytest.raises(UserError, match="^--bound max_tilt_rad<=x: 'x' is not a number"):
        parse_bound("max_tilt_rad<=x")
    with pytest.raises(UserError, match="^--objective recovery: 'recovery' is not a metric"):
        parse_objective("recovery")
    with pytest.raises(UserError, match="^--aggregate median: allowed: mean, max, p90"):
        parse_objective("rms_error_m", "median")


def test_the_aggregates_over_runs():
    values = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    assert aggregate(values, "mean") == 4.0
    assert aggregate(values, "max") == 10.0
    assert aggregate(values, "p90") == pytest.approx(4.0 + 0.6 * 6.0)  # between 4 and 10
    assert math.isnan(aggregate(np.array([]), "mean"))
    with pytest.raises(ValueError, match="aggregate"):
        aggregate(values, "min")


def _row(on: bool = True, completed: bool = True, **metrics: float | None) -> dict:
    return {"values": [metrics.get(k) for k in KEYS], "on": on, "completed": completed,
            "seconds": 1.0}


def test_a_trial_is_scored_failed_outside_a_bound_or_feasible():
    objective = Objective("max_recovery_time_s", "mean", (Bound("max_tilt_rad", 0.1),))
    good = score(objective, [_row(max_recovery_time_s=1.0, max_tilt_rad=0.05),
                             _row(max_recovery_time_s=2.0, max_tilt_rad=0.08)])
    assert (good.objective, good.bounds, good.status, good.feasible) == (1.5, (0.08,), "ok", True)
    assert good.violations == pytest.approx((-0.02,))
    tilted = score(objective, [_row(max_recovery_time_s=1.0, max_tilt_rad=0.05),
                               _row(max_recovery_time_s=1.0, max_tilt_rad=0.12)])
    assert tilted.status == "bound" and tilted.violations == pytest.approx((0.02,))
    lost = score(objective, [_row(max_recovery_time_s=1.0, max_tilt_rad=0.05),
                             _row(on=False, max_recovery_time_s=0.5, max_tilt_rad=0.05)])
    assert lost.status == "failed" and lost.failed_runs == 1
    assert lost.note == "ball lost in 1 of 2 runs"
    never = score(objective, [_row(max_recovery_time_s=None, max_tilt_rad=0.05),
                              _row(max_recovery_time_s=3.0, max_tilt_rad=None)])
    assert never.failed_runs == 2 and never.objective == 3.0 and never.bounds == (0.05,)
    assert never.note == ("max_recovery_time_s undefined in 1 of 2 runs; max_tilt_rad "
                          "undefined in 1 of 2 runs")
    nothing = score(objective, [_row(completed=False)])
    assert math.isnan(nothing.objective) and nothing.violations == (0.0,)
    assert best_trial([tilted, good, lost, never, good]) == 1
    assert best_trial([tilted, lost]) is None


def test_a_range_end_says_whether_the_best_sits_at_it():
    weight = Parameter(("q",), 1.0, 100.0, log=True)
    assert (weight.at_edge(1.05), weight.at_edge(10.0), weight.at_edge(99.0)) == (
        "low", "", "high")
    assert Parameter(("q",), 0.0, 100.0).at_edge(1.05) == "low"


def test_the_tuned_file_is_the_base_file_with_the_values_written_in(base):
    values = {"controller.q.x_B": 123.0, "controller.r.r_alpha_x": 0.5, "ball.mass": 0.8,
              "disturbances.pushes.0.dv.1": 0.05, "name": "t-tuned"}
    document = tuned_mapping(FILE, base.to_dict(), values, "/data/t.yaml")
    assert document["controller"] == {"q": {"dx_P": 2.0, "x_B": 123.0},
                                      "r": {"r_alpha_x": 0.5}}
    assert document["ball"] == {"name": "basketball", "radius": 0.122, "mass": 0.8,
                                "inertia": 0.0093}
    assert document["disturbances"]["pushes"] == [{"time": 1.0, "dv": [0.1, 0.05]}]
    assert FILE["controller"] == {"q": {"dx_P": 2.0}}  # the base file's mapping is untouched
    tuned = experiment_from_mapping(document, "/out/tuned.yaml")
    assert tuned.to_dict() == point_experiment(base, values).to_dict()
    assert value_at(tuned.to_dict(), "controller.q.y_B") == 50.0


def test_a_relative_colour_model_is_made_absolute(base):
    mapping = {**FILE, "vision": {"colour_model": "../balls/b.colour.yaml"}}
    document = tuned_mapping(mapping, base.to_dict(), {"controller.q.x_B": 1.0}, "/data/e/t.yaml")
    assert document["vision"]["colour_model"] == "/data/balls/b.colour.yaml"
