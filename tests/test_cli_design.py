"""`ballbal design`: files written, one-line errors, exit codes."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from ballbal.cli import app

runner = CliRunner()


def test_design_with_a_ball_preset_writes_the_design(tmp_path):
    result = runner.invoke(app, ["design", "--ball", "gymnastic", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    directory = tmp_path / "gymnastic-default"
    design = json.loads((directory / "design.json").read_text())
    assert design["ball"]["name"] == "gymnastic" and len(design["gain"]) == 5
    assert (directory / "poles.png").stat().st_size > 1000
    assert "closed loop stable" in result.output


def test_design_with_an_experiment_file(tmp_path):
    experiment = tmp_path / "exp.yaml"
    experiment.write_text("name: mine\nball: basketball\ncontroller: {design: continuous}\n")
    result = runner.invoke(app, ["design", str(experiment), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "mine" / "design.json").read_text())["kind"] == "continuous"


def test_bad_input_is_one_line_and_exit_code_1(tmp_path):
    experiment = tmp_path / "bad.yaml"
    experiment.write_text("name: bad\nball: {radius: 0.1, mass: 1, inertia: 2}\n")
    result = runner.invoke(app, ["design", str(experiment), "--out", str(tmp_path)])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "ball.inertia" in lines[0] and "Traceback" not in result.output
    result = runner.invoke(app, ["design", "--ball", "football", "--out", str(tmp_path)])
    assert result.exit_code == 1 and "presets: basketball, gymnastic" in result.output
