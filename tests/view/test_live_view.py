"""`run --view/--record`: the live view takes the journal's rows and frames from the loop without
ever making it wait (a full queue drops, counted), and records what the replay would."""

from __future__ import annotations

import types

import numpy as np
import pytest

from ballbal.config import default_experiment

pytest.importorskip("rerun")
from ballbal.report.rerun_view import recorded_rows  # noqa: E402
from ballbal.rig.runtime.live_view import LiveView  # noqa: E402

from journal_rows import COLUMNS, HOME, N_STEPS, journal_rows  # noqa: E402


class ListJournal:
    def __init__(self) -> None:
        self.columns, self.rows = COLUMNS, []

    def append(self, row) -> None:
        self.rows.append(row)


class Frames:
    """A reader of stereo frames: 48 x 64 Bayer images, the right camera dropping every 3rd."""

    def __init__(self) -> None:
        self.n = 0

    def read(self, timeout):
        self.n += 1
        image = np.full((48, 64), self.n % 256, dtype=np.uint8)
        right = None if self.n % 3 == 0 else types.SimpleNamespace(image=image)
        return types.SimpleNamespace(left=types.SimpleNamespace(image=image), right=right)

    def latest(self):
        return None


def _step(reader, journal, row):
    reader.read(0.1)  # what `drive` does, then the loop's step journals
    journal.append(row)


def test_a_live_view_records_the_rows_and_every_nth_frame(tmp_path):
    record = tmp_path / "live.rrd"
    view = LiveView(record, image_every=4, image_scale=4, batch_seconds=0.01)
    inner = ListJournal()
    journal, reader = view.tee(inner), view.tap(Frames())
    notes = {}
    with view.running(default_experiment(), HOME, "live", note=notes.update):
        for row in journal_rows():
            _step(reader, journal, row)
    assert inner.rows == journal_rows()  # the run's journal gets every row, first
    right = sum(1 for step in range(4, N_STEPS + 1, 4) if step % 3)  # the dropped ones missing
    assert notes == {"offered": N_STEPS, "dropped": 0, "logged": N_STEPS,
                     "images": N_STEPS // 4 + right, "error": None}
    rows = recorded_rows(record)
    assert rows["world/plate"] == rows["plots/command/x_P"] == N_STEPS
    assert rows["world/ball"] == rows["world/ball/path"] == N_STEPS - 2
    assert rows["supervisor/state"] == 3  # across batches: each change once
    assert rows["cameras/left/image"] == N_STEPS // 4
    assert rows["cameras/right/image"] == right


def test_a_full_queue_drops_rows_and_never_blocks(tmp_path):
    view = LiveView(tmp_path / "x.rrd", queue_rows=5)
    inner = ListJournal()
    journal = view.tee(inner)
    for row in journal_rows(12):  # nobody takes them: the view's thread is stuck
        journal.append(row)
    assert len(inner.rows) == 12
    assert view.counts["offered"] == 12 and view.counts["dropped"] == 7


def test_a_view_that_dies_stops_logging_not_the_run(tmp_path):
    view = LiveView(tmp_path / "x.rrd", batch_seconds=0.01)
    inner = ListJournal()
    journal = view.tee(inner)
    notes = {}
    with view.running(default_experiment(), HOME, "live", note=notes.update):
        view._process.kill()
        view._process.join()
        for row in journal_rows():
            journal.append(row)
    assert len(inner.rows) == N_STEPS and notes["offered"] == N_STEPS
    assert "ended" in notes["error"]


def test_a_failing_view_reports_and_goes_on_taking_rows(tmp_path, monkeypatch):
    import multiprocessing
    import threading

    from ballbal.report import rerun_view
    from ballbal.rig.runtime.live_view import serve

    def broken(recording, frames):
        raise RuntimeError("viewer gone")

    monkeypatch.setattr(rerun_view, "send_frames", broken)
    ours, theirs = multiprocessing.Pipe()
    settings = {"columns": COLUMNS, "home": HOME, "image_scale": 1}
    thread = threading.Thread(target=serve, args=(theirs, "x", tmp_path / "x.rrd", False,
                                                  default_experiment(), settings))
    thread.start()
    assert ours.recv() is None  # the recording is open
    rows = journal_rows()
    for start in range(0, N_STEPS, 10):
        ours.send([(row, None) for row in rows[start:start + 10]])
    ours.send(None)
    done = ours.recv()
    thread.join()
    assert done["logged"] == 0 and "viewer gone" in done["error"]


@pytest.mark.slow
def test_a_lockstep_run_records_every_step_it_journaled(tmp_path):
    from ballbal.rig.runtime.journal import read_events, read_journal
    from ballbal.rig.runtime.run import execute_run

    record = tmp_path / "run.rrd"
    outcome = execute_run(None, duration=2.0, out=tmp_path / "runs", lockstep=True,
                          status=False, figures=False, viewer=LiveView(record))
    steps = read_journal(outcome.directory / "journal.csv")
    (note,) = [e for e in read_events(outcome.directory / "events.jsonl")
               if e.get("message") == "view"]
    assert note["offered"] == len(steps) and note["error"] is None
    rows = recorded_rows(record)
    assert rows["world/plate"] == note["logged"] == len(steps) - note["dropped"]
    assert rows["cameras/left/image"] > 0


def test_run_refuses_a_bad_recording_before_it_starts(tmp_path, monkeypatch):
    import typer
    from typer.testing import CliRunner

    from ballbal import cli_rig
    from ballbal.rig.runtime import run as rig_run

    monkeypatch.setattr(rig_run, "execute_run", lambda *a, **k: pytest.fail("the run started"))
    app = typer.Typer(pretty_exceptions_enable=False)
    cli_rig.register(app)
    result = CliRunner().invoke(app, ["run", "--out", str(tmp_path), "--record",
                                      str(tmp_path / "run.csv")])
    assert result.exit_code == 1, result.output
    assert result.output.strip().startswith("error: --record:") and "\n" not in result.output.strip()
