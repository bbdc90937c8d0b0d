"""Experiment configs: good files load, every bad file gives one line naming the key path."""

from __future__ import annotations

import textwrap

import pytest

from ballbal.config import (EXPERIMENTS_DIR, ball_presets, default_experiment, dump_experiment, experiment_from_mapping,
                            load_experiment)
from ballbal.errors import ConfigError

BAD_FILES = [
    # (yaml text, key path expected in the message, a word of the message)
    ("name: x\nball: {radius: -0.1, mass: 1, inertia: 0.001}", "ball.radius", "> 0"),
    ("name: x\nball: {radius: 0.1, mass: 0, inertia: 0.001}", "ball.mass", "> 0"),
    ("name: x\nball: {radius: 0.1, mass: 1, inertia: 0.5}", "ball.inertia", "m r^2"),
    ("name: x\nball: {radius: 0.1, mass: 1, inertia: 0}", "ball.inertia", "> 0"),
    ("name: x\nball: {radius: .nan, mass: 1, inertia: 0.001}", "ball.radius", "finite"),
    ("name: x\nball: {radius: 0.1, mass: 1}", "ball.inertia", "missing"),
    ("name: x\nball: {radius: 0.1, mass: 1, inertia: 0.001, colour: red}", "ball.colour", "unknown key"),
    ("name: x\nball: football", "ball", "basketball, gymnastic"),
    ("name: x\nball: 3", "ball", "preset name or a mapping"),
    ("name: x\nplate: {shape: bowl}", "plate.shape", "flat, rounded"),
    ("name: x\nplate: {shape: rounded}", "plate.radius", "radius"),
    ("name: x\nplate: {shape: rounded, radius: 0.05}", "plate.radius", "exceed"),
    ("name: x\nplate: {shape: flat, radius: 0.4}", "plate.radius", "flat plate has no radius"),
    ("name: x\nplate: {pivot_depth: -0.02}", "plate.pivot_depth", ">= 0"),
    ("name: x\nplate: {half_size: .inf}", "plate.half_size", "finite"),
    ("name: x\nmodel: {variant: lagrange}", "model.variant", "physical, thesis"),
    ("name: x\nrobot: {poles: [-20, -20]}", "robot.poles", "3 entries"),
    ("name: x\nrobot: {poles: [-20, -20, 5]}", "robot.poles", "< 0"),
    ("name: x\nrobot: {axis_poles: {w_P: [-1, -2, -3]}}", "robot.axis_poles.w_P", "unknown axis"),
    ("name: x\ncontroller: {rate_hz: 0}", "controller.rate_hz", "> 0"),
    ("name: x\ncontroller: {rate_hz: fast}", "controller.rate_hz", "expected a number"),
    ("name: x\ncontroller: {q: {x_Q: 1}}", "controller.q.x_Q", "unknown state"),
    ("name: x\ncontroller: {q: {x_B: -1}}", "controller.q.x_B", ">= 0"),
    ("name: x\ncontroller: {r: 0}", "controller.r", "> 0"),
    ("name: x\ncontroller: {r: {r_w: 1}}", "controller.r.r_w", "unknown input"),
    ("name: x\ncontroller: {design: hybrid}", "controller.design", "discrete or continuous"),
    ("name: x\ncontroller: {integral: yes please}", "controller.integral", "true or false"),
    ("name: x\nestimator: {delay_compensation: magic}", "estimator.delay_compensation", "replay"),
    ("name: x\nestimator: {ball_delay_frames: 2}", "estimator.ball_delay_frames", "unknown key"),
    ("name: x\nnoise: {outlier_rate: 1.5}", "noise.outlier_rate", "[0, 1]"),
    ("name: x\nnoise: {ball_std: -0.01}", "noise.ball_std", ">= 0"),
    ("name: x\ndelay: {ball_frames: 2.5}", "delay.ball_frames", "integer"),
    ("name: x\ndelay: {ball_frames: -1}", "delay.ball_frames", "[0, 50]"),
    ("name: x\nsimulation: {duration: -5}", "simulation.duration", "(0, 3600]"),
    ("name: x\nsimulation: {dt: 0.02}", "simulation.dt", "0.005"),
    ("name: x\nsimulation: {seed: 1.5}", "simulation.seed", "integer"),
    ("name: x\ninitial: {x_Z: 0.1}", "initial.x_Z", "unknown state"),
    ("name: x\ninitial: {x_B: big}", "initial.x_B", "finite number"),
    ("name: x\ntrajectory: {ball: [{kind: spiral}]}", "trajectory.ball[0].kind", "circle"),
    ("name: x\ntrajectory: {ball: [{kind: circle, radius: -1, period: 5}]}", "trajectory.ball[0].radius", "> 0"),
    ("name: x\ntrajectory: {ball: [{kind: circle, radius: 0.1, period: 5, wobble: 1}]}",
     "trajectory.ball[0].wobble", "unknown key"),
    ("name: x\ntrajectory: {plate: [{kind: step, coordinate: y_P, steps: [[2.0]]}]}",
     "trajectory.plate[0].steps[0]", "2 entries"),
    ("name: x\ntrajectory: {feedforward: 1}", "trajectory.feedforward", "true or false"),
    ("name: x\nsimulations: {}", "simulations", "unknown key"),
    ("name: two words", "name", "without spaces"),
    ("- a\n- b", "", "mapping of sections"),
]


@pytest.mark.parametrize("text,key,word", BAD_FILES, ids=[k or "top" for _, k, _ in BAD_FILES])
def test_bad_file_names_the_key_path(tmp_path, text, key, word):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_experiment(path)
    message = str(caught.value)
    assert caught.value.key == key, message
    assert message.startswith(f"{path}: {key}: " if key else f"{path}: "), message
    assert word in message
    assert "\n" not in message


def test_empty_file_syntax_error_and_missing_file(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing here\n")
    with pytest.raises(ConfigError, match="the file is empty"):
        load_experiment(empty)
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: x\nball: {radius: 0.1\nplate: flat\n")
    with pytest.raises(ConfigError, match=r"YAML syntax error at line \d+, column \d+"):
        load_experiment(broken)
    with pytest.raises(ConfigError, match="no such file"):
        load_experiment(tmp_path / "absent.yaml")


def test_a_good_file_resolves_every_default(tmp_path):
    path = tmp_path / "good.yaml"
    path.write_text(textwrap.dedent("""\
        name: step
        ball: gymnastic
        plate: {pivot_depth: 0.02}
        controller: {q: {x_B: 20}, r: 0.5}
        initial: {x_B: 0.05}
        trajectory:
          plate: [{kind: step, coordinate: y_P, steps: [[2.0, 0.2]]}]
          ball: [{kind: circle, radius: 0.1, period: 8}]
        """))
    experiment = load_experiment(path)
    assert experiment.ball.radius == 0.085 and experiment.ball.zeta == pytest.approx(0.7152, abs=1e-4)
    assert experiment.controller.state_weights["x_B"] == 20
    assert experiment.controller.state_weights["y_B"] == 50  # the default
    assert experiment.controller.input_weights["r_alpha_y"] == 0.5
    assert experiment.model_params.plate.pivot_depth == 0.02
    assert experiment.estimator.ball_delay_frames == experiment.delay.ball_frames
    resolved = experiment.to_dict()
    assert resolved["ball"]["inertia"] == 0.0012
    assert resolved["trajectory"]["plate"][0]["kind"] == "step"
    assert "zeta = m / (m + I / r^2) = 0.7152" in dump_experiment(experiment)


def test_the_resolved_experiment_reads_back_unchanged(tmp_path):
    for experiment in (default_experiment("gymnastic", initial={"x_B": 0.05},
                                          trajectory={"ball": [{"kind": "circle", "radius": 0.1,
                                                                "period": 8}]}),
                       load_experiment(EXPERIMENTS_DIR / "setpoint-step.yaml")):
        path = tmp_path / "resolved.yaml"
        path.write_text(dump_experiment(experiment))
        again = load_experiment(path)
        assert again.to_dict() == experiment.to_dict()
        assert again.design_hash == experiment.design_hash


def test_design_hash_follows_what_the_design_depends_on():
    base = default_experiment()
    assert default_experiment().design_hash == base.design_hash
    assert default_experiment(simulation={"duration": 5}).design_hash == base.design_hash
    assert default_experiment(controller={"r": 0.5}).design_hash != base.design_hash
    assert default_experiment("gymnastic").design_hash != base.design_hash


def test_presets_and_inline_ball():
    assert {"basketball", "gymnastic"} <= set(ball_presets())
    inline = experiment_from_mapping({"name": "x", "ball": {"radius": 0.1, "mass": 0.5, "inertia": 0.002}})
    assert inline.ball.name == "custom"


def test_the_thesis_estimator_preset_and_keys_beside_it():
    from ballbal.config import default_experiment, experiment_from_mapping

    e = default_experiment(estimator={"preset": "thesis", "d_max": 0.05})
    assert (e.estimator.process_noise_ball, e.estimator.measurement_noise_ball) == (0.02, 0.05)
    assert e.estimator.maneuver_window == 0 and e.estimator.d_max == 0.05
    again = experiment_from_mapping(e.to_dict(), "resolved.yaml")  # resolved: no preset left
    assert again.estimator == e.estimator
    with pytest.raises(ConfigError, match=r"^f\.yaml: estimator\.preset: 'nope' is not one of "):
        experiment_from_mapping({"name": "x", "estimator": {"preset": "nope"}}, "f.yaml")


def test_anchors_aliases_and_merge_keys_within_the_limits_load(tmp_path):
    path = tmp_path / "aliases.yaml"
    path.write_text(textwrap.dedent("""\
        name: aliases
        noise: &quiet {ball_std: 0.002, robot_std: 0.0}
        controller: {q: &weights {x_B: 20, y_B: 20}}
        estimator: {d_max: 0.05}
        metrics: {band_m: 0.01}
        trajectory:
          ball: [&circle {kind: circle, radius: 0.05, period: 8}, {<<: *circle, period: 16}]
        """))
    experiment = load_experiment(path)
    assert experiment.noise.ball_std == 0.002
    assert [spec.period for spec in experiment.trajectory.ball] == [8, 16]


def test_a_reference_that_keeps_the_whole_ball_on_the_plate_loads():
    reach = 0.3 - 0.122  # plate half size - basketball radius, m
    for radius in (0.9 * reach, 0.999 * reach):
        default_experiment(trajectory={"ball": [{"kind": "circle", "radius": radius,
                                                 "period": 8}]})
    with pytest.raises(ConfigError, match=r"trajectory\.ball\[0\]: reaches"):
        default_experiment(trajectory={"ball": [{"kind": "circle", "radius": 1.01 * reach,
                                                 "period": 8}]})
