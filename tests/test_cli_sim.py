"""``ballbal simulate`` and ``ballbal batch``: files, summary, one-line user errors."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ballbal.cli import app

runner = CliRunner()
SHORT = """name: short
ball: basketball
simulation: {duration: 1.0}
initial: {x_B: 0.05}
"""


@pytest.fixture()
def short(tmp_path):
    path = tmp_path / "short.yaml"
    path.write_text(SHORT)
    return path


def test_simulate_writes_the_run_and_prints_a_summary(short, tmp_path):
    out = tmp_path / "runs"
    result = runner.invoke(app, ["simulate", str(short), "--out", str(out)])
    assert result.exit_code == 0, result.output
    directory = out / "short"
    for name in ("trajectory.csv", "metrics.json", "experiment.yaml", "design.json", "ball.png"):
        assert (directory / name).is_file()
    assert "ball on the plate      yes" in result.stdout
    assert "settling time" in result.stdout and str(directory) in result.stdout
    assert len(result.stdout.splitlines()) < 25  # one screen
    assert json.loads((directory / "metrics.json").read_text())["duration_s"] == pytest.approx(1.0)


def test_simulate_uses_a_given_design_and_refuses_one_made_for_another_experiment(short, tmp_path):
    out = tmp_path / "designs"
    assert runner.invoke(app, ["design", str(short), "--out", str(out)]).exit_code == 0
    design = out / "short" / "design.json"
    ok = runner.invoke(app, ["simulate", str(short), "--out", str(tmp_path), "--design", str(design)])
    assert ok.exit_code == 0, ok.output
    other = tmp_path / "other.yaml"
    other.write_text(SHORT.replace("basketball", "gymnastic"))
    bad = runner.invoke(app, ["simulate", str(other), "--out", str(tmp_path), "--design", str(design)])
    assert bad.exit_code == 1
    assert "made for another experiment" in bad.output
    assert "Traceback" not in bad.output


def test_a_bad_experiment_is_one_line_and_exit_code_1(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\nnoise: {ball_std: -1}\n")
    result = runner.invoke(app, ["simulate", str(path), "--out", str(tmp_path)])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "noise.ball_std" in lines[0] and "Traceback" not in result.output
    both = runner.invoke(app, ["simulate", str(path), "--ball", "gymnastic"])
    assert both.exit_code == 1 and "not both" in both.output


def test_batch_prints_statistics_and_writes_them(short, tmp_path):
    result = runner.invoke(app, ["batch", str(short), "--runs", "3", "--workers", "1",
                                 "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "3 runs" in result.stdout and "rms_error_m" in result.stdout
    doc = json.loads((tmp_path / "short-batch" / "batch.json").read_text())
    assert doc["runs"] == 3 and doc["ball_on_plate_fraction"] == 1.0
    assert doc["statistics"]["rms_error_m"]["defined"] == 3


def test_batch_of_the_linear_plant_with_a_spread_of_initial_states(short, tmp_path):
    result = runner.invoke(app, ["batch", str(short), "--runs", "5", "--plant", "linear",
                                 "--estimator", "steady_state", "--spread", "x_B=0.02, dy_B=0.05",
                                 "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "lockstep engine" in result.stdout
    doc = json.loads((tmp_path / "short-batch" / "batch.json").read_text())
    assert (doc["engine"], doc["plant"], doc["estimator"]) == ("lockstep", "linear", "steady_state")
    assert set(doc["initial_state_std"]) == {"x_B", "dy_B"}
    assert 0.003 < doc["initial_state_std"]["x_B"] < 0.06


@pytest.mark.parametrize("args, message", [
    (["--spread", "x_Q=0.1"], "'x_Q' is not a state"),
    (["--spread", "x_B=wide"], "needs a number (std in m)"),
    (["--spread", "dx_B=-1"], "must be a finite std >= 0 (m/s)"),
    (["--plant", "rigid"], "--plant: 'rigid' is not one of nonlinear, linear"),
    (["--estimator", "ukf"], "--estimator: 'ukf' is not one of ekf, steady_state"),
])
def test_batch_options_report_a_mistake_in_one_line(short, args, message):
    result = runner.invoke(app, ["batch", str(short), "--runs", "2", *args])
    assert result.exit_code == 1
    assert message in result.output and "Traceback" not in result.output
