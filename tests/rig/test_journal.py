"""The run journal: round trip through pandas, the flush rule, torn lines, events, the run
directory, and a writer killed with SIGKILL that loses at most its last second; the same for the
Parquet journal (typed columns, part files, the merge) and the ``journal_format`` setting."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from datetime import datetime, timezone

import numpy as np
import pandas as pd
import pytest

from ballbal.errors import ConfigError, UserError
from ballbal.rig.runtime.journal import (
    EventLog,
    Journal,
    Journals,
    RunDirectory,
    find_journal,
    read_events,
    read_journal,
)
from ballbal.rig.runtime.journal_parquet import ParquetJournal, read_parquet_journal
from ballbal.rig.runtime.settings import rig_settings_from_mapping
from ballbal.rig.runtime.supervisor import State, Transition

COLUMNS = ("t", "x_B", "y_B", "n_rejected", "state")


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_rows_round_trip_exactly_through_pandas(tmp_path):
    rng = np.random.default_rng(1)
    values = rng.normal(size=(50, 2)) * 1e-3
    with Journal(tmp_path / "j.csv", COLUMNS) as journal:
        for k, (x, y) in enumerate(values):
            journal.append([0.02 * k, x, y, k % 3, "BALANCE" if k % 2 else "WAIT"])
        journal.append([1.0, math.nan, math.inf, -1, "FAULT"])
        journal.append([np.float64(1.5), np.float64(-0.25), np.float32(0.5), np.int64(7), "LEVEL"])
    direct = pd.read_csv(tmp_path / "j.csv")
    frame = read_journal(tmp_path / "j.csv")
    pd.testing.assert_frame_equal(direct, frame)
    assert frame.attrs["dropped_lines"] == 0
    assert tuple(frame.columns) == COLUMNS and len(frame) == 52
    np.testing.assert_array_equal(frame[["x_B", "y_B"]].to_numpy()[:50], values)  # exact
    assert frame["n_rejected"].dtype == np.int64
    assert list(frame["state"][:2]) == ["WAIT", "BALANCE"]
    assert math.isnan(frame["x_B"][50]) and frame["y_B"][50] == math.inf
    assert list(frame.iloc[51]) == [1.5, -0.25, 0.5, 7, "LEVEL"]


def test_column_types_survive_the_round_trip(tmp_path):
    with Journal(tmp_path / "j.csv", COLUMNS) as journal:
        journal.append([1.0, 0.0, -2.0, 0, "WAIT"])  # integral floats stay floats
        journal.append([2, 1, 2**60, 1, "WAIT"])  # ints in float columns are written as floats
        with pytest.raises(ValueError, match="journal column x_B holds numbers .* got 'FAULT'"):
            journal.append([3.0, "FAULT", 0.0, 0, "WAIT"])
    frame = read_journal(tmp_path / "j.csv")
    assert list(frame.dtypes[:4]) == [np.float64] * 3 + [np.int64]
    assert pd.api.types.is_string_dtype(frame["state"])
    assert list(frame.iloc[1][:3]) == [2.0, 1.0, float(2**60)]


def test_rows_reach_the_file_within_the_flush_interval(tmp_path):
    clock = FakeClock()
    path = tmp_path / "j.csv"
    journal = Journal(path, COLUMNS, flush_interval=0.25, fsync_interval=None, clock=clock)
    assert path.read_text() == "t,x_B,y_B,n_rejected,state\n"  # the header is written through
    for k in range(10):
        clock.now = 0.02 * k  # 0 .. 0.18 s: still buffered
        journal.append([clock.now, 0.0, 0.0, 0, "WAIT"])
    assert len(read_journal(path)) == 0
    clock.now = 0.25
    journal.append([clock.now, 0.0, 0.0, 0, "WAIT"])
    assert len(read_journal(path)) == 11
    journal.close()
    journal.close()  # twice is fine
    assert journal.rows_written == 11


def test_a_torn_last_line_is_dropped_and_reported(tmp_path):
    path = tmp_path / "j.csv"
    with Journal(path, COLUMNS) as journal:
        for k in range(5):
            journal.append([float(k), 0.1, 0.2, k, "WAIT"])
    with open(path, "a") as f:
        f.write("5.0,0.1,0.")  # a kill mid-row
    frame = read_journal(path)
    assert frame.attrs["dropped_lines"] == 1
    assert list(frame["t"]) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert frame["x_B"].dtype == np.float64  # the torn row did not spoil the types

    path.write_text("t,x_")  # killed while writing the header
    torn_header = read_journal(path)
    assert torn_header.empty and torn_header.attrs["dropped_lines"] == 1


@pytest.mark.parametrize("row, match", [
    ([0.0, 1.0], "a row needs 5 values, got 2"),
    ([0.0, 1.0, 2.0, 3, "BAL,ANCE"], "without commas"),
    ([0.0, 1.0, 2.0, 3, 'say "hi"'], "quotes"),
    ([0.0, np.zeros(2), 2.0, 3, "WAIT"], "scalars"),
    ([0.0, 1.0, 2.0, 3, "two\nlines"], "line"),
])
def test_bad_rows_are_refused(tmp_path, row, match):
    with Journal(tmp_path / "j.csv", COLUMNS) as journal:
        with pytest.raises(ValueError, match=match):
            journal.append(row)
    assert len(read_journal(tmp_path / "j.csv")) == 0


@pytest.mark.parametrize("columns, match", [
    ((), "at least one column"),
    (("t", "x", "t"), "duplicate journal columns: t"),
    (("t", "a,b"), "bad journal column name"),
    (("t", " x"), "bad journal column name"),
])
def test_bad_columns_are_refused(tmp_path, columns, match):
    with pytest.raises(ValueError, match=match):
        Journal(tmp_path / "j.csv", columns)


def test_a_journal_is_never_opened_twice(tmp_path):
    Journal(tmp_path / "j.csv", COLUMNS).close()
    with pytest.raises(FileExistsError):
        Journal(tmp_path / "j.csv", COLUMNS)


def test_events_round_trip_and_tolerate_a_torn_line(tmp_path):
    path = tmp_path / "events.jsonl"
    transition = Transition(1.25, State.BALANCE, State.FAULT, "vision lost: 6 frames > 5")
    with EventLog(path) as events:
        events.write(transition.as_event())
        events.note(2.0, "operator pushed the ball", push_N=np.float64(3.5),
                    direction=np.array([1.0, 0.0]), residual=math.nan)
    with open(path, "a") as f:
        f.write('{"t": 3.0, "ki')
    assert read_events(path) == [
        {"t": 1.25, "kind": "transition", "from": "BALANCE", "to": "FAULT",
         "cause": "vision lost: 6 frames > 5"},
        {"t": 2.0, "kind": "note", "message": "operator pushed the ball", "push_N": 3.5,
         "direction": [1.0, 0.0], "residual": None},
    ]


def test_run_directory_holds_the_journal_events_and_inputs(tmp_path):
    experiment = tmp_path / "basketball.yaml"
    experiment.write_text("name: basketball\n")
    design = tmp_path / "gains.json"
    design.write_text("{}")
    now = datetime(2026, 12, 13, 3, 4, 5, tzinfo=timezone.utc)
    runs = tmp_path / "runs"
    run = RunDirectory(runs, "basketball", {"experiment": experiment, "design": design}, now=now)
    assert run.path == runs / "basketball-20261213T030405Z"
    assert (run.path / "experiment.yaml").read_text() == "name: basketball\n"
    assert run.inputs == {"experiment": run.path / "experiment.yaml",
                          "design": run.path / "design.json"}
    with run.open_journal(COLUMNS) as journal, run.open_events() as events:
        journal.append([0.0, 0.0, 0.0, 0, "WAIT"])
        events.note(0.0, "start")
    assert len(read_journal(run.journal_path)) == 1
    assert read_events(run.events_path)[0]["message"] == "start"
    again = RunDirectory(runs, "basketball", now=now)  # same second: a new directory
    assert again.path == runs / "basketball-20261213T030405Z-2"


def test_run_directory_reports_a_missing_input_and_a_bad_name(tmp_path):
    with pytest.raises(UserError, match=r"nope\.yaml: no such file \(wanted as the run's "
                                        r"calibration\)"):
        RunDirectory(tmp_path, "x", {"calibration": tmp_path / "nope.yaml"})
    with pytest.raises(ValueError, match="one path component"):
        RunDirectory(tmp_path, "../x")


def test_appending_a_row_is_cheap(tmp_path):
    """A 40-column row of floats in well under the 20 us aim (bound loose for loaded CI)."""
    columns = [f"c{i}" for i in range(39)] + ["state"]
    row = np.random.default_rng(0).normal(size=39).tolist() + ["BALANCE"]
    with Journal(tmp_path / "j.csv", columns) as journal:
        n = 2000
        start = time.perf_counter()
        for _ in range(n):
            journal.append(row)
        per_row = (time.perf_counter() - start) / n
    assert per_row < 200e-6


WRITER = textwrap.dedent("""
    import sys, time
    from ballbal.rig.runtime.journal import EventLog, Journal
    from ballbal.rig.runtime.journal_parquet import ParquetJournal
    kind = Journal if sys.argv[2] == "csv" else ParquetJournal
    journal = kind(sys.argv[1] + "/journal." + sys.argv[2], ["seq", "t", "x_B", "y_B", "state"])
    events = EventLog(sys.argv[1] + "/events.jsonl")
    period = 0.005
    seq = 0
    next_t = time.monotonic()
    while True:
        t = time.monotonic()
        journal.append([seq, t, 1e-3 * seq, -1e-3 * seq, "BALANCE"])
        if seq % 100 == 0:
            events.note(t, "tick", seq=seq)
        if seq == 0:
            print("ready", flush=True)
        seq += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
""")


def _kill(child: subprocess.Popen) -> None:
    """SIGKILL a writer child (kill -9) and reap it."""
    if child.poll() is None:
        os.kill(child.pid, signal.SIGKILL)
    assert child.wait(timeout=10) == -signal.SIGKILL


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_a_killed_writer_loses_at_most_its_last_second(tmp_path, suffix):
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), suffix],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "ready\n"
        time.sleep(1.6)
        t_kill = time.monotonic()  # CLOCK_MONOTONIC: the same clock as the child's
    finally:
        _kill(child)
    frame = read_journal(tmp_path / f"journal.{suffix}")
    assert frame.attrs["dropped_lines"] in (0, 1)
    # complete: every row from the first one on, none missing, in order
    np.testing.assert_array_equal(frame["seq"], np.arange(len(frame)))
    np.testing.assert_allclose(frame["x_B"], 1e-3 * frame["seq"])
    assert np.all(frame["state"] == "BALANCE")
    t_first, t_last = frame["t"].iloc[0], frame["t"].iloc[-1]
    assert t_last < t_kill
    assert t_last >= t_kill - 1.0  # the guarantee: at most the last second is lost
    # the child's own rate: ~200 rows/s, so the rows cover what it had written
    assert len(frame) >= 0.5 * 200 * (t_last - t_first)
    ticks = read_events(tmp_path / "events.jsonl")
    assert [e["seq"] for e in ticks] == list(range(0, 100 * len(ticks), 100))
    assert ticks[-1]["seq"] <= frame["seq"].iloc[-1] + 100


# --- the Parquet journal ----------------------------------------------------------------------

TYPED = ("t", "x_B", "n_rejected", "seen", "state")
FLAGS = {"seen": "bool"}


def _typed_row(k: int) -> list:
    return [0.02 * k, 1e-3 * k - 0.0123456789012345, k % 3, k % 2, "BALANCE" if k % 2 else "WAIT"]


def test_parquet_columns_are_typed_and_values_exact(tmp_path):
    path = tmp_path / "journal.parquet"
    with ParquetJournal(path, TYPED, types=FLAGS, fsync=False) as journal:
        for k in range(30):
            journal.append(_typed_row(k))
        journal.append([np.float64(1.5), np.float32(0.5), np.int64(7), np.bool_(True), "LEVEL"])
        journal.append([2, math.nan, 0, False, "FAULT"])  # an int in a float column is a float
    assert path.is_file()  # merged into one file at close
    frame = read_journal(path)
    assert frame.attrs["dropped_lines"] == 0 and len(frame) == 32
    assert tuple(frame.columns) == TYPED
    assert [str(d) for d in frame.dtypes[:4]] == ["float64", "float64", "int64", "bool"]
    assert pd.api.types.is_string_dtype(frame["state"])
    np.testing.assert_array_equal(frame["x_B"][:30], [_typed_row(k)[1] for k in range(30)])
    assert list(frame["seen"][:3]) == [False, True, False]
    assert list(frame.iloc[30]) == [1.5, 0.5, 7, True, "LEVEL"]
    assert frame["t"].iloc[31] == 2.0 and math.isnan(frame["x_B"].iloc[31])
    pd.testing.assert_frame_equal(frame, pd.read_parquet(path))  # pandas reads it as it is


def test_parquet_rows_reach_a_part_by_the_first_append_after_the_interval(tmp_path):
    clock = FakeClock()
    path = tmp_path / "journal.parquet"
    journal = ParquetJournal(path, TYPED, types=FLAGS, flush_interval=0.4, clock=clock,
                             fsync=False)
    for k in range(20):  # 0 .. 0.38 s: held by the caller
        clock.now = 0.02 * k
        journal.append(_typed_row(k))
    journal.wait_for_writer()
    assert read_parquet_journal(path).empty
    clock.now = 0.4
    journal.append(_typed_row(20))  # hands 21 rows to the writer: one part
    journal.wait_for_writer()
    assert sorted(p.name for p in path.iterdir()) == ["part-000000-000000.parquet"]
    assert list(read_parquet_journal(path)["t"]) == [0.02 * k for k in range(21)]
    assert list(pd.read_parquet(path)["t"]) == [0.02 * k for k in range(21)]  # as a dataset
    journal.close()
    journal.close()  # twice is fine
    assert journal.rows_written == 21 and len(read_journal(path)) == 21


def test_a_minute_of_parquet_parts_becomes_one_and_each_row_is_read_once(tmp_path):
    clock = FakeClock()
    path = tmp_path / "journal.parquet"
    journal = ParquetJournal(path, TYPED, types=FLAGS, flush_interval=0.4, clock=clock,
                             fsync=False)
    for k in range(3100):  # 62 s at 50 Hz: 155 hand-overs
        clock.now = 0.02 * k
        journal.append(_typed_row(k))
    journal.wait_for_writer()
    names = sorted(p.name for p in path.iterdir())
    assert names[0] == "part-000000-000149.parquet" and len(names) > 1
    assert names[1:] == [f"part-{k:06d}-{k:06d}.parquet" for k in range(150, 149 + len(names))]
    expected = [0.02 * k for k in range(len(read_parquet_journal(path)))]
    assert len(expected) >= 3100 - 21
    (path / "part-000149-000149.parquet").write_bytes(  # left by a kill during the removals
        (path / "part-000150-000150.parquet").read_bytes())
    assert list(read_parquet_journal(path)["t"]) == expected
    journal.close()
    assert list(read_journal(path)["t"]) == [0.02 * k for k in range(3100)]


def test_parquet_merge_cut_short_is_still_read(tmp_path):
    """A kill between the merge's renames: the parts moved aside (``journal.parquet.parts``)
    and the merged file not yet in place; ``find_journal`` and the reader take the parts."""
    path = tmp_path / "journal.parquet"
    journal = ParquetJournal(path, TYPED, types=FLAGS, clock=FakeClock(), fsync=False)
    for k in range(5):
        journal.append(_typed_row(k))
    journal.flush()
    path.rename(tmp_path / "journal.parquet.parts")
    (tmp_path / "journal.parquet.tmp").write_bytes(b"PAR1 half")
    assert find_journal(tmp_path) == path
    assert len(read_journal(path)) == 5


@pytest.mark.parametrize("row, match", [
    ([0.0, "FAULT", 0, 0, "WAIT"], "journal column x_B holds float64 values, got 'FAULT'"),
    ([0.0, 0.0, 2.5, 0, "WAIT"], "journal column n_rejected holds int64 values, got 2.5"),
    ([0.0, 0.0, 0, 2, "WAIT"], "journal column seen holds bool values, got 2"),
    ([0.0, 0.0, 0, 0, 3], "journal column state holds string values, got 3"),
])
def test_parquet_values_of_the_wrong_type_are_refused(tmp_path, row, match):
    clock = FakeClock()
    journal = ParquetJournal(tmp_path / "journal.parquet", TYPED, types=FLAGS, clock=clock,
                             fsync=False)
    journal.append(_typed_row(1))
    journal.flush()
    journal.append(row)
    with pytest.raises(ValueError, match=match):
        journal.close()  # found by the writer thread, raised on the caller's
    assert len(read_journal(tmp_path / "journal.parquet")) == 1  # the good part is kept


def test_parquet_bad_rows_and_types_are_refused(tmp_path):
    with pytest.raises(ValueError, match="types for columns the journal does not have: z"):
        ParquetJournal(tmp_path / "a.parquet", TYPED, types={"z": "bool"})
    with pytest.raises(ValueError, match="allowed: float64, int64, bool, string"):
        ParquetJournal(tmp_path / "b.parquet", TYPED, types={"seen": "flag"})
    with ParquetJournal(tmp_path / "c.parquet", TYPED, fsync=False) as journal:
        with pytest.raises(ValueError, match="a row needs 5 values, got 2"):
            journal.append([0.0, 1.0])
        with pytest.raises(ValueError, match="journal column x_B: a value must be"):
            journal.append([0.0, np.zeros(2), 0, 0, "WAIT"])
    with pytest.raises(FileExistsError):
        ParquetJournal(tmp_path / "c.parquet", TYPED)


PARQUET_WRITER = textwrap.dedent("""
    import sys, time
    from ballbal.rig.runtime.journal_parquet import ParquetJournal
    clock = [0.0]  # the run's clock, injected: 20 ms a step
    journal = ParquetJournal(sys.argv[1], ["seq", "t", "x_B", "state"], clock=lambda: clock[0])
    for seq in range(151):
        clock[0] = 0.02 * seq
        journal.append([seq, clock[0], 1e-3 * seq, "BALANCE"])
    journal.wait_for_writer()
    print(seq, flush=True)
    time.sleep(60)
""")


def test_a_killed_parquet_writer_keeps_all_but_its_last_interval_of_run_time(tmp_path):
    """kill -9 after 3 s of (injected) run time: the parts hold every row up to the last
    hand-over, 0.4 s or less before the last row; nothing torn is read."""
    path = tmp_path / "journal.parquet"
    child = subprocess.Popen([sys.executable, "-c", PARQUET_WRITER, str(path)],
                             stdout=subprocess.PIPE, text=True)
    try:
        last = int(child.stdout.readline())
    finally:
        _kill(child)
    assert path.is_dir()  # never merged: the parts as the kill left them
    frame = read_journal(path)
    np.testing.assert_array_equal(frame["seq"], np.arange(len(frame)))
    np.testing.assert_array_equal(frame["t"], 0.02 * frame["seq"])
    assert frame["seq"].dtype == np.int64 and frame["t"].dtype == np.float64
    assert 0.02 * last - 0.4 - 0.02 <= frame["t"].iloc[-1] < 0.02 * last


def test_run_directory_opens_the_journal_format_asked_for(tmp_path):
    run = RunDirectory(tmp_path, "r")
    with run.open_journal(TYPED, journal_format="both", types=FLAGS) as journal:
        assert isinstance(journal, Journals)
        for k in range(10):
            journal.append(_typed_row(k))
    assert find_journal(run.path) == run.path / "journal.parquet"  # Parquet first
    csv, parquet = read_journal(run.journal_path), read_journal(run.path / "journal.parquet")
    pd.testing.assert_frame_equal(parquet, csv.astype({"seen": bool}))
    only = RunDirectory(tmp_path, "s")
    with only.open_journal(TYPED, journal_format="parquet") as journal:
        journal.append(_typed_row(0))
    assert not only.journal_path.exists() and find_journal(only.path).suffix == ".parquet"
    with pytest.raises(ValueError, match="journal_format 'xml': allowed: csv, parquet, both"):
        run.open_journal(TYPED, journal_format="xml")


@pytest.mark.parametrize("value", ["xml", "CSV", 1, None])
def test_the_journal_format_setting_refuses_other_values(value):
    with pytest.raises(ConfigError) as error:
        rig_settings_from_mapping({"journal_format": value}, "e.yaml")
    assert str(error.value) == (f"e.yaml: rig.journal_format: {value!r} is not one of csv, "
                                f"parquet, both")
    assert "\n" not in str(error.value)
    assert rig_settings_from_mapping(None).journal_format == "both"
    assert rig_settings_from_mapping({"journal_format": "csv"}).journal_format == "csv"
