"""`ballbal view`: a run directory replayed into a Rerun recording, written headless and read
back (entity paths, rows per entity against the run's own files); the one-line refusals."""

from __future__ import annotations

import sys

import numpy as np
import pandas
import pytest
import typer
from typer.testing import CliRunner

from ballbal import cli_view
from ballbal.config import default_experiment, load_experiment
from ballbal.model.state import POSE_NAMES
from ballbal.report import view_frames

pytest.importorskip("rerun")
from ballbal.report.rerun_view import recorded_rows, view_directory  # noqa: E402

from journal_rows import HOME, N_STEPS  # noqa: E402

runner = CliRunner()


@pytest.fixture()
def app():
    """``view`` and ``simulate`` on one app (two commands: typer keeps their names)."""
    from ballbal import cli_sim

    app = typer.Typer(pretty_exceptions_enable=False)
    cli_view.register(app)
    cli_sim.register(app)
    return app


def one_line_error(result, *fragments):
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1, result.output
    assert lines[0].startswith("error: ") and all(f in lines[0] for f in fragments), lines[0]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A short `simulate` run directory (figures left out)."""
    from ballbal.control.design import design_experiment
    from ballbal.sim.closed_loop import simulate
    from ballbal.sim.output import write_run

    root = tmp_path_factory.mktemp("sim")
    path = root / "short.yaml"
    path.write_text("name: short\nsimulation: {duration: 1.0}\ninitial: {x_B: 0.05}\n"
                    "noise: {dropout_rate: 0.2}\n")
    experiment = load_experiment(path)
    return write_run(simulate(experiment, design_experiment(experiment)), root, figures=False)


def test_a_simulated_run_records_every_sample_and_every_control_instant(simulated, tmp_path):
    record = tmp_path / "sim.rrd"
    assert view_directory(simulated, record, spawn=False) == "simulation"
    rows = recorded_rows(record)
    table = pandas.read_csv(simulated / "trajectory.csv")
    instants = table.drop_duplicates("frame")
    measured = int(instants["meas_x_B"].notna().sum())
    assert 0 < measured < len(instants) < len(table)  # the dropouts leave gaps
    assert rows["world/plate"] == rows["world/ball"] == rows["world/ball/path"] == len(table)
    assert rows["plots/ball/x_B/true"] == rows["plots/plate/alpha_y/true"] == len(table)
    assert rows["plots/ball/x_B/reference"] == len(table)
    assert rows["plots/ball/x_B/measured"] == rows["plots/ball/y_B/measured"] == measured
    assert rows["plots/ball/x_B/estimated"] == len(instants)
    assert {rows[f"plots/command/{n}"] for n in POSE_NAMES} == {len(instants)}
    assert not any(path.startswith(("supervisor", "cameras")) for path in rows)


def test_a_rig_run_records_its_steps_states_and_sightings(journaled, tmp_path, app):
    record = tmp_path / "rig.rrd"
    result = runner.invoke(app, ["view", str(journaled), "--record", str(record)])
    assert result.exit_code == 0, result.output
    assert "rig run" in result.output
    rows = recorded_rows(record)
    assert rows["world/plate"] == rows["plots/plate/x_P/measured"] == N_STEPS
    assert rows["world/ball"] == rows["world/ball/path"] == N_STEPS - 2
    assert rows["plots/ball/x_B/measured"] == N_STEPS - 2
    assert rows["plots/command/alpha_x"] == N_STEPS
    assert rows["supervisor/state"] == 3  # WAIT, BALANCE, FAULT: at the changes only
    assert rows["cameras/left/ball"] == rows["cameras/left/ball/circle"] == N_STEPS - 2
    assert rows["cameras/right/ball"] == rows["cameras/right/ball/circle"] == N_STEPS - 3
    assert "plots/ball/x_B/true" not in rows  # no truth journaled: NaN rows are no samples


def test_the_journal_mapping_puts_the_home_at_the_origin(journaled):
    steps = pandas.read_csv(journaled / "journal.csv")
    frames = view_frames.from_journal({c: steps[c].to_numpy() for c in steps.columns},
                                      default_experiment().model_params, HOME)
    assert frames.plate.time[0] == 0.0 and frames.plate.time[-1] == pytest.approx(0.78)
    assert np.allclose(frames.plate.values[:, :3], 0.0)
    assert np.allclose(frames.plate.values[:, 3:], np.eye(3).ravel())
    assert frames.ball.values[0] == pytest.approx([0.0, 0.0, 0.122])
    assert frames.texts["supervisor/state"][1] == ["WAIT", "BALANCE", "FAULT"]
    circle = frames.circles["cameras/left/ball/circle"]
    assert circle.values[0] == pytest.approx([300.0, 200.0, 40.0])  # centre and radius, px
    outline = view_frames.circle_outline(*circle.values[0])
    assert np.hypot(*(outline - [300.0, 200.0]).T) == pytest.approx(40.0)
    assert outline[0] == pytest.approx(outline[-1])  # closed


def test_a_journal_from_before_the_radius_shows_the_centres_without_circles(journaled):
    steps = pandas.read_csv(journaled / "journal.csv").drop(columns=["r_left_px", "r_right_px"])
    frames = view_frames.from_journal({c: steps[c].to_numpy() for c in steps.columns},
                                      default_experiment().model_params, HOME)
    assert frames.circles == {} and len(frames.pixels["cameras/left/ball"].time) == N_STEPS - 2
    later = view_frames.from_journal({c: steps[c].to_numpy()[20:] for c in steps.columns},
                                     default_experiment().model_params, HOME,
                                     t0=100.0, last_state="BALANCE")
    assert later.texts["supervisor/state"][1] == ["FAULT"]


def test_the_ball_sits_on_the_plate_and_rolls_where_the_plate_tilts():
    params = default_experiment().model_params
    r_b = params.ball.radius
    level = view_frames.ball_in_world(np.array([[0.1, 0.0]]), np.zeros((1, 5)), params)
    assert level[0] == pytest.approx([0.1, 0.0, r_b + params.plate.pivot_depth])
    tilted = view_frames.ball_in_world(np.array([[0.1, 0.0]]),
                                       np.array([[0.0, 0.0, 0.0, 0.0, 0.1]]), params)
    assert tilted[0, 2] < r_b  # alpha_y > 0 lowers the +x edge


def test_the_recent_path_spans_the_last_second_only():
    t = np.arange(30) * 0.125  # exact in binary: the window's edge is a sample
    points = np.stack([t, t, t], axis=1)
    paths = view_frames.recent_paths(t, points, seconds=1.0)
    assert len(paths) == len(t) and len(paths[0]) == 1
    assert paths[-1][0, 0] == pytest.approx(t[-1] - 1.0) and paths[-1][-1, 0] == t[-1]
    tail = view_frames.recent_paths(t[20:], points[20:], 1.0, tail=(t[:20], points[:20]))
    assert all(np.array_equal(a, b) for a, b in zip(tail, paths[20:]))


@pytest.mark.parametrize("command", ["view", "simulate"])
def test_without_rerun_the_view_says_how_to_install_it(command, journaled, tmp_path, app,
                                                       monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError
    where = [str(journaled)] if command == "view" else ["--out", str(tmp_path / "runs")]
    result = runner.invoke(app, [command, *where, "--record", str(tmp_path / "a.rrd")])
    one_line_error(result, "pip install 'ballbal[view]'")
    assert not (tmp_path / "a.rrd").exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("case", ["missing", "empty", "file"])
def test_a_bad_run_directory_is_one_line(case, tmp_path, app):
    target = {"missing": tmp_path / "nowhere", "empty": tmp_path,
              "file": tmp_path / "trajectory.csv"}[case]
    if case == "file":
        target.write_text("t\n")
    result = runner.invoke(app, ["view", str(target), "--record", str(tmp_path / "a.rrd")])
    one_line_error(result, str(target), "run directory")


def test_no_display_and_no_record_is_one_line(journaled, app, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    one_line_error(runner.invoke(app, ["view", str(journaled)]), "--record")


def test_simulate_records_the_run_it_wrote(app, tmp_path):
    experiment = tmp_path / "short.yaml"
    experiment.write_text("name: short\nsimulation: {duration: 0.5}\ninitial: {x_B: 0.05}\n")
    record = tmp_path / "short.rrd"
    result = runner.invoke(app, ["simulate", str(experiment), "--out", str(tmp_path / "runs"),
                                     "--record", str(record)])
    assert result.exit_code == 0, result.output
    assert f"wrote {record}" in result.output
    table = pandas.read_csv(tmp_path / "runs" / "short" / "trajectory.csv")
    rows = recorded_rows(record)
    assert rows["world/plate"] == rows["plots/ball/x_B/true"] == len(table)
    assert rows["plots/command/alpha_y"] == table["frame"].nunique()


@pytest.mark.parametrize("record, message", [("out.csv", "ends in .rrd"),
                                             ("nowhere/out.rrd", "no such directory")])
def test_simulate_refuses_a_bad_recording_before_it_runs(app, tmp_path, record, message):
    result = runner.invoke(app, ["simulate", "--out", str(tmp_path / "runs"),
                                     "--record", str(tmp_path / record)])
    one_line_error(result, "--record", message)
    assert not (tmp_path / "runs").exists()
