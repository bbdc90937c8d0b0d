"""The crash-safe run journal: one CSV row per control step, one JSON line per event.

A run directory ``runs/<name>-<UTC timestamp>/`` (:class:`RunDirectory`) holds

- ``journal.csv``: a header line with the column names given at open time, then one row per
  control step, appended (:class:`Journal`). Plain CSV, so ``pandas.read_csv`` reads it;
  :func:`read_journal` also drops a torn last line.
- ``journal.parquet``: the same rows with typed columns
  (:class:`~ballbal.rig.runtime.journal_parquet.ParquetJournal`), beside or instead of the CSV
  (:meth:`RunDirectory.open_journal`'s ``journal_format``); :func:`read_journal` reads it too, and
  :func:`find_journal` picks a run's journal (Parquet first).
- ``events.jsonl``: one JSON object per line: supervisor transitions, faults, notes
  (:class:`EventLog`, :func:`read_events`).
- copies of the experiment, calibration and design files the run used.

What a crash loses
------------------
Rows are formatted on the caller's thread straight into a large user-space buffer (no queue, no
writer thread: a Python thread formatting rows would compete with the FRI thread for the GIL).
The buffer is handed to the operating system (``flush()``) by the first ``append`` after
``flush_interval`` (0.25 s) has passed, so a killed process (``kill -9``, a segfault) loses at
most the rows of the last ``flush_interval`` plus one step: what reached the OS survives the
process. A small daemon thread calls ``os.fsync`` every ``fsync_interval`` (1 s; it only touches
the file descriptor and releases the GIL), so a power loss or kernel crash loses at most
``flush_interval + fsync_interval``. The header and ``close`` are synced at once; each event is
handed to the OS as it is written (no fsync on the caller's thread: a disk sync can take
milliseconds, and events come at the worst moments, faults) and synced by the same kind of
thread. A kill can leave the last line half written; :func:`read_journal` and
:func:`read_events` drop it, and :func:`read_journal` says so.

Values are floats, ints and short strings without commas, quotes or line breaks (state names).
The first row fixes each column's format: where it holds a float, ``%#.17g`` (17 significant
digits read back as the same float64; the ``#`` keeps the decimal point, so ``1.0`` stays a
float for pandas; an int above 2**53 in such a column would be rounded); elsewhere ``str``.
That is about 1.5 times faster than ``str``/``repr`` on floats (whose shortest-digits search
dominates the cost of a row) at the price of longer numbers. Rows are fastest as Python floats
(``ndarray.tolist()``).
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ballbal.errors import UserError
from ballbal.robot.realtime import request_priority

if TYPE_CHECKING:
    import pandas

JOURNAL_NAME = "journal.csv"
EVENTS_NAME = "events.jsonl"
#: ``journal_format`` values: which step journals a run writes.
JOURNAL_FORMATS = ("csv", "parquet", "both")
_BUFFER_BYTES = 1 << 20
_FORBIDDEN_IN_ROW = ('"', "\r", "[")  # quotes, carriage returns, array reprs


class Journal:
    """Append-only CSV journal of control steps.

    Parameters
    ----------
    path : the CSV file to create (it must not exist: a journal is never appended to twice).
    columns : column names, written as the header; rows give values in this order.
    flush_interval : hand buffered rows to the OS at most this long after they were appended, s.
    fsync_interval : sync the file to disk this often from a background thread, s (None: only
        on ``flush``/``close``).
    clock : monotonic clock in s, injected for tests.
    sync_priority : SCHED_FIFO priority the sync thread asks for
        (:mod:`ballbal.rig.runtime.priority`; a process with a real-time thread needs it), or None.
    """

    def __init__(self, path: str | Path, columns: Sequence[str], *, flush_interval: float = 0.25,
                 fsync_interval: float | None = 1.0,
                 clock: Callable[[], float] = time.monotonic,
                 sync_priority: int | None = None) -> None:
        columns = tuple(columns)
        _check_columns(columns)
        if not flush_interval > 0 or (fsync_interval is not None and not fsync_interval > 0):
            raise ValueError("flush_interval and fsync_interval must be > 0")
        self.path = Path(path)
        self.columns = columns
        self.flush_interval = float(flush_interval)
        self._clock = clock
        self._n_columns = len(columns)
        self._file = open(self.path, "x", encoding="utf-8", newline="", buffering=_BUFFER_BYTES)
        self._file.write(",".join(columns) + "\n")
        self.rows_written = 0
        self._format: str | None = None  # from the first row's value types
        self.flush()
        self._syncer = (_Syncer(self._file.fileno(), fsync_interval, sync_priority)
                        if fsync_interval else None)

    def append(self, row: Sequence[Any]) -> None:
        """Append one row, values in column order (floats, ints, short strings)."""
        if len(row) != self._n_columns:
            raise ValueError(f"a row needs {self._n_columns} values, got {len(row)}")
        if self._format is None:
            self._format = _row_format(row)
        try:
            line = self._format % tuple(row)
        except TypeError:
            raise ValueError(self._explain(row)) from None
        if (line.count(",") != self._n_columns - 1 or line.count("\n") != 1
                or any(c in line for c in _FORBIDDEN_IN_ROW)):
            raise ValueError(f"row values must be scalars without commas, quotes or line "
                             f"breaks: {line[:80]!r}")
        self._file.write(line)
        self.rows_written += 1
        now = self._clock()
        if now >= self._next_flush:
            self._file.flush()
            self._next_flush = now + self.flush_interval

    def _explain(self, row: Sequence[Any]) -> str:
        for column, kind, value in zip(self.columns, self._format.split(","), row):
            try:
                kind.rstrip("\n") % value
            except TypeError:
                return (f"journal column {column} holds numbers (its first value was a float), "
                        f"got {value!r}")
        return f"row values must be scalars: {row!r:.80}"

    def flush(self) -> None:
        """Hand every buffered row to the OS and sync it to disk now."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self._next_flush = self._clock() + self.flush_interval

    def close(self) -> None:
        """Flush, sync and close; safe to call twice."""
        if self._file.closed:
            return
        if self._syncer is not None:
            self._syncer.stop()
        self.flush()
        self._file.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Syncer:
    """Daemon thread that fsyncs a file descriptor every ``interval`` s until stopped (at
    SCHED_FIFO ``priority`` if given and permitted)."""

    def __init__(self, fd: int, interval: float, priority: int | None = None) -> None:
        self._fd = fd  # the owner stops this thread before it closes the file
        self._interval = interval
        self._priority = priority
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, name="journal-fsync", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        if self._priority is not None:
            request_priority(None, realtime=self._priority)
        while not self._stopped.wait(self._interval):
            try:
                os.fsync(self._fd)
            except OSError:  # the file went away under us; close() will report problems
                return

    def stop(self) -> None:
        self._stopped.set()
        self._thread.join()


def _row_format(row: Sequence[Any]) -> str:
    """The %-format of every row: ``%#.17g`` where the first row holds a float, ``%s`` elsewhere."""
    kinds = ["%#.17g" if isinstance(value, (float, np.floating)) else "%s" for value in row]
    return ",".join(kinds) + "\n"


def _check_columns(columns: tuple[str, ...]) -> None:
    if not columns:
        raise ValueError("a journal needs at least one column")
    if len(set(columns)) != len(columns):
        duplicates = sorted({c for c in columns if columns.count(c) > 1})
        raise ValueError(f"duplicate journal columns: {', '.join(duplicates)}")
    for column in columns:
        if (not column or not column.isascii() or column != column.strip()
                or any(c in column for c in ',"\n\r')):
            raise ValueError(f"bad journal column name {column!r}: use short ASCII names "
                             f"without commas, quotes or spaces at the ends")


def _complete_bytes(path: Path) -> tuple[bytes, int]:
    """The file's bytes up to its last newline, and how many trailing bytes were cut."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    return data[:end], len(data) - end


def read_journal(path: str | Path) -> pandas.DataFrame:
    """Read a journal into a DataFrame, dropping a torn (unterminated) last line; a path ending
    in ``.parquet`` is read as a Parquet journal
    (:func:`~ballbal.rig.runtime.journal_parquet.read_parquet_journal`).

    Returns
    -------
    DataFrame with one row per complete journal row; ``df.attrs["dropped_lines"]`` is 1 when a
    torn last line was dropped, else 0 (a journal without even a complete header gives an empty
    frame without columns).
    """
    import pandas  # only readers need it; the writing process stays light

    if Path(path).suffix == ".parquet":
        from ballbal.rig.runtime.journal_parquet import read_parquet_journal

        return read_parquet_journal(path)

    data, cut = _complete_bytes(Path(path))
    frame = pandas.read_csv(io.BytesIO(data)) if data else pandas.DataFrame()
    frame.attrs["dropped_lines"] = 1 if cut else 0
    return frame


def find_journal(directory: str | Path) -> Path | None:
    """The step journal of a run directory: ``journal.parquet`` if there is one (merged, or the
    parts of a killed run), else ``journal.csv``, else None."""
    from ballbal.rig.runtime.journal_parquet import PARQUET_NAME, parquet_journal_exists

    directory = Path(directory)
    if parquet_journal_exists(directory / PARQUET_NAME):
        return directory / PARQUET_NAME
    return directory / JOURNAL_NAME if (directory / JOURNAL_NAME).is_file() else None


class Journals:
    """Several journals of the same rows as one: each row goes to each (``journal_format:
    both``); ``close`` closes them all."""

    def __init__(self, *journals: Any) -> None:
        self.journals = journals
        self.columns = journals[0].columns

    @property
    def rows_written(self) -> int:
        return self.journals[0].rows_written

    def append(self, row: Sequence[Any]) -> None:
        for journal in self.journals:
            journal.append(row)

    def close(self) -> None:
        """Close every journal, then raise the first one's error, if any."""
        errors = []
        for journal in self.journals:
            try:
                journal.close()
            except Exception as error:  # noqa: BLE001 -- the others are closed all the same
                errors.append(error)
        if errors:
            raise errors[0]

    def __enter__(self) -> Journals:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EventLog:
    """Append-only JSON-lines file of events, each handed to the OS at once.

    Parameters
    ----------
    path : the ``.jsonl`` file to create (it must not exist).
    fsync_interval : sync the file to disk this often from a background thread, s (None: only
        on ``close``).
    sync_priority : as for :class:`Journal`.
    """

    def __init__(self, path: str | Path, *, fsync_interval: float | None = 1.0,
                 sync_priority: int | None = None) -> None:
        if fsync_interval is not None and not fsync_interval > 0:
            raise ValueError("fsync_interval must be > 0")
        self.path = Path(path)
        self._file = open(self.path, "x", encoding="utf-8", newline="")
        self._syncer = (_Syncer(self._file.fileno(), fsync_interval, sync_priority)
                        if fsync_interval else None)

    def write(self, event: Mapping[str, Any]) -> None:
        """Append one event (a mapping with JSON-able values; numpy scalars and arrays are
        converted, non-finite floats become null)."""
        line = json.dumps(_jsonable(dict(event)), allow_nan=False, separators=(",", ":"))
        self._file.write(line + "\n")
        self._file.flush()

    def note(self, t: float, message: str, **fields: Any) -> None:
        """Append a free-form note at time ``t`` (s)."""
        self.write({"t": t, "kind": "note", "message": message, **fields})

    def close(self) -> None:
        """Sync and close the file; safe to call twice."""
        if self._file.closed:
            return
        if self._syncer is not None:
            self._syncer.stop()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def read_events(path: str | Path) -> list[dict]:
    """Read an event file; a torn last line (a kill mid-write) is dropped."""
    data, _ = _complete_bytes(Path(path))
    return [json.loads(line) for line in data.decode("utf-8").splitlines() if line]


class RunDirectory:
    """``<root>/<name>-<UTC timestamp>/`` with the journal, the events and the run's inputs.

    Parameters
    ----------
    root : the directory that holds runs (e.g. ``runs``), created if missing.
    name : the run's name (the experiment's name), a single path component.
    inputs : role -> file, e.g. ``{"experiment": Path("experiments/basketball.yaml"),
        "calibration": ..., "design": ...}``; each is copied in as ``<role><suffix>``.
    now : the start time (UTC) for the directory's name; the current time when None.
    """

    def __init__(self, root: str | Path, name: str,
                 inputs: Mapping[str, str | Path] | None = None,
                 now: datetime | None = None) -> None:
        inputs = dict(inputs or {})
        if not name or Path(name).name != name or name in (".", ".."):
            raise ValueError(f"a run name must be one path component, got {name!r}")
        for role, source in inputs.items():
            if Path(role).name != role or not Path(source).is_file():
                raise UserError(f"{source}: no such file (wanted as the run's {role})")
        stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        self.path = _new_directory(root, f"{name}-{stamp}")
        self.inputs: dict[str, Path] = {}
        for role, source in inputs.items():
            target = self.path / (role + Path(source).suffix)
            shutil.copy2(source, target)
            self.inputs[role] = target

    @property
    def journal_path(self) -> Path:
        """Where the step journal (CSV) goes."""
        return self.path / JOURNAL_NAME

    @property
    def events_path(self) -> Path:
        """Where the event log (JSON lines) goes."""
        return self.path / EVENTS_NAME

    def open_journal(self, columns: Sequence[str], *, journal_format: str = "csv",
                     types: Mapping[str, str] | None = None, clock: Callable[[], float]
                     = time.monotonic, sync_priority: int | None = None) -> Any:
        """Create the run's step journal: ``journal.csv`` (:class:`Journal`), ``journal.parquet``
        (:class:`~ballbal.rig.runtime.journal_parquet.ParquetJournal`, with the column
        ``types``) or both (:class:`Journals`), by ``journal_format`` (:data:`JOURNAL_FORMATS`);
        ``clock`` and ``sync_priority`` as for both writers."""
        if journal_format not in JOURNAL_FORMATS:
            raise ValueError(f"journal_format {journal_format!r}: allowed: "
                             f"{', '.join(JOURNAL_FORMATS)}")
        opened = []
        if journal_format in ("csv", "both"):
            opened.append(Journal(self.journal_path, columns, clock=clock,
                                  sync_priority=sync_priority))
        if journal_format in ("parquet", "both"):
            from ballbal.rig.runtime.journal_parquet import PARQUET_NAME, ParquetJournal

            try:
                opened.append(ParquetJournal(self.path / PARQUET_NAME, columns, types=types,
                                             clock=clock, sync_priority=sync_priority))
            except BaseException:
                for journal in opened:
                    journal.close()
                raise
        return opened[0] if len(opened) == 1 else Journals(*opened)

    def open_events(self, **options: Any) -> EventLog:
        """Create the run's event log (options as for :class:`EventLog`)."""
        return EventLog(self.events_path, **options)


def _new_directory(root: Path, base: str) -> Path:
    """Create ``root/base``, or ``root/base-2``, ``-3``, ... if a run started in the same second."""
    for index in range(1, 1000):
        candidate = root / (base if index == 1 else f"{base}-{index}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise UserError(f"{root}: too many runs named {base}")
