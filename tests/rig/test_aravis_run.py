"""``ballbal run --rig real --shadow`` on two GigE Vision cameras: Aravis' fake cameras over the
real protocol (:mod:`aravis_rig`, in a network namespace of its own: 127.0.0.1 and 127.0.0.2),
the simulated KRC, the right camera killed after 2 s of a 4 s run.

The fake cameras stream the virtual rig's images of a ball at rest at the plate's centre: the
supervisor catches it (BALANCE, in shadow: computed, not sent). Checked: the camera path
(frames paired and counted, their capture times the cameras', increasing, 20 ms apart) and,
after the kill, the supervisor's lost-vision path (FAULT for the vision lost, then LEVEL) while
the loop goes on without frames to the end of the run, nothing hanging.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.rig.runtime.journal import read_events, read_journal

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent / "vision"))
import fake_gige  # noqa: E402  (beside the source's own tests)
import aravis_rig  # noqa: E402

PERIOD = 0.02


def _why_not() -> str | None:
    if (reason := fake_gige.missing()) is not None:
        return reason
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "two fake cameras need a network namespace: no unshare or ip here"
    probe = subprocess.run(fake_gige.in_network_namespace(["true"]), capture_output=True,
                           text=True, timeout=30)
    if probe.returncode != 0:
        return f"no network namespace for two fake cameras: {probe.stderr.strip()}"
    return None


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The run, in its namespace: its JSON line, journal and end event."""
    if (reason := _why_not()) is not None:
        pytest.skip(reason)
    root = tmp_path_factory.mktemp("aravis")
    (root / "experiment.yaml").write_text(
        "name: gige\nball: basketball\n"
        f"rig:\n  fri: {{client_port: {_free_port()}, command_timeout: 10.0}}\n")
    calibration = yaml.safe_load(VIRTUAL_RIG_CALIBRATION.read_text())
    calibration["provenance"]["command"] = "for the fake GigE Vision cameras"
    (root / "calibration.yaml").write_text(yaml.safe_dump(calibration))
    path = os.pathsep.join([str(HERE.parent / "vision"), *sys.path])
    done = subprocess.run(
        fake_gige.in_network_namespace([sys.executable, str(HERE / "aravis_rig.py"), str(root)]),
        capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONPATH": path})
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    directory = Path(result["directory"])
    events = read_events(directory / "events.jsonl")
    end = next(e for e in events if e["kind"] == "end")
    return dict(result, journal=read_journal(directory / "journal.csv"), end=end,
                transitions=[e for e in events if e["kind"] == "transition"])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # any port: a namespace
        probe.bind(("127.0.0.1", 0))                                  # of its own
        return probe.getsockname()[1]


def test_the_cameras_frames_are_paired_with_their_own_capture_times(run):
    journal, killed = run["journal"], run["killed"]
    before = journal[journal["t"] < killed["t"]]
    framed = before[before["frame_ok"] == 1]
    assert len(framed) >= 0.8 * len(before) and len(framed) >= 70  # ~a pair per step
    captures = framed["t_capture"].to_numpy()
    assert np.diff(captures).min() > 0
    periods = np.diff(captures)
    off_grid = np.abs(periods - PERIOD * np.round(periods / PERIOD))
    assert np.median(periods) == pytest.approx(PERIOD, rel=0.05)  # the cameras' 50 Hz
    # (the fake cameras keep their time on a shared, loaded host: bounds that hold on 2 busy cores)
    # on their grid, but while each camera's clock offset is being learnt (its quickest frame
    # so far) and where a pair's two frames are apart (the fake cameras run unsynchronised)
    assert np.mean(off_grid < 0.002) >= 0.75 and off_grid.max() < 0.5 * PERIOD
    assert (framed["t"] - framed["t_capture"]).between(0.0, 0.1).all()  # captured, then read
    cameras = run["end"]["cameras"]
    assert cameras["paired"] >= len(framed)


def test_a_camera_killed_mid_run_leaves_the_loop_without_frames_to_the_end(run):
    journal, killed = run["journal"], run["killed"]
    assert killed["step"] == aravis_rig.KILL_AT_STEP
    assert run["reason"] == "duration reached" and run["stopped_cleanly"]
    after = journal[journal["t"] > killed["t"] + 0.1]  # the frames already on their way
    assert len(after) >= 20 and (after["frame_ok"] == 0).all()
    assert journal["t"].iloc[-1] >= aravis_rig.DURATION_S - 0.5  # it went on, nothing hung
    counts, cameras = run["end"]["counts"], run["end"]["cameras"]
    assert counts["missing_frames"] >= len(after)
    assert cameras["unpaired_left"] >= 1  # the left camera went on alone


def test_the_ball_the_cameras_show_is_caught_and_losing_a_camera_faults_then_levels(run):
    journal, killed, transitions = run["journal"], run["killed"], run["transitions"]
    before = journal[journal["t"] < killed["t"]]
    assert (before["state"] == "BALANCE").any()  # caught from the cameras' images
    seen = before[before["state"] == "BALANCE"]
    assert np.hypot(seen["meas_x_B"], seen["meas_y_B"]).max() < 0.01  # at the centre
    moves = [(e["from"], e["to"], e["t"], e["cause"]) for e in transitions]
    fault = next(m for m in moves if m[1] == "FAULT")
    assert fault[0] == "BALANCE" and fault[2] > killed["t"] and fault[3].startswith("vision lost")
    assert fault[2] - killed["t"] < 0.5  # within the frames the supervisor tolerates
    assert any(m[0] == "FAULT" and m[1] == "LEVEL" for m in moves)
