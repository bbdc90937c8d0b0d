"""The run journal in Parquet: typed columns, a part file per 0.4 s of the run, one file at the end.

``journal.parquet`` holds the rows of :class:`~ballbal.rig.runtime.journal.Journal` (the same
columns, the same values) with a type per column: ``float64`` for SI quantities, ``int64`` for
counters, ``bool`` for flags, ``string`` for states (Parquet dictionary-encodes them on disk).
The types come from the first row (float, int, bool, str), except where ``types`` names them:
the loop journals its flags as 0/1, which ``types={"frame_ok": "bool", ...}`` turns into bools.

Why parts, and what a crash loses
---------------------------------
A Parquet file is readable only once its footer is written, at the end, so a single file written
as the run goes would be lost whole by a ``kill -9``. While the run lasts, ``journal.parquet/`` is
a directory of part files: each hand-over of rows (below) is one, ``part-000007-000007.parquet``
(one row group, written as a dot file, synced and renamed into place: atomic), so every part in
the directory is complete and readers that skip dot files never see a half-written one. Each
part costs a footer for all the columns, so every 150 parts (a minute) the writer writes them
again as one compressed part, ``part-000000-000149.parquet``, and removes them: a long run's
directory keeps a file per minute, and the merge at the end reads those. (A kill between that
part's rename and the removals leaves both; :func:`read_parquet_journal` reads each row once,
``pandas.read_parquet`` of the directory would read that minute twice.) At :meth:`close` the
parts are merged into one file, ``journal.parquet`` again (``journal.parquet.tmp`` written and
synced, the directory renamed to ``journal.parquet.parts``, the file renamed into place, the
parts removed; a kill between two steps leaves a state :func:`read_parquet_journal` reads).

The caller's thread (the loop's) only keeps each row (a tuple) and, by the first ``append`` after
``flush_interval`` (0.4 s of the injected clock) has passed, hands the rows over to a writer
thread; there they are converted to columns, checked against their types, written, synced and
renamed. A killed process loses the rows it still held (< ``flush_interval`` + one step) and the
rows of a part being written (the ``flush_interval`` before them): at most 0.8 s and a step of
the run, plus the few milliseconds a part takes to write. A value of the wrong type (a string in
a float column) is found by the writer thread and raised as a ValueError by the next ``append``
or by ``close``; that part is not written.

A thread is fine here where the CSV journal has none (its formatting stays on the caller's
thread): the FRI thread runs in its own process (:mod:`ballbal.rig.runtime.fri_process`), so in
the loop's process only the loop waits for the lock, and the writer holds it briefly: about
0.6 ms for a part of 20 rows of 73 columns, 16 columns at a time with a 50 us gap (pyarrow
releases it while it encodes and writes). The writer runs at the journal syncers' priority
(:mod:`ballbal.rig.runtime.priority`), so the loop never waits for a preempted holder of the
lock; ``benchmarks/bench_journal.py`` measures both journals.
"""

from __future__ import annotations

import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ballbal.robot.realtime import request_priority

if TYPE_CHECKING:
    import pandas

PARQUET_NAME = "journal.parquet"
#: Column types a journal knows, as Arrow types' names.
KINDS = ("float64", "int64", "bool", "string")
#: Rows per row group of the merged file (about 22 minutes at 50 Hz).
_MERGED_ROW_GROUP = 1 << 16
_PART_GLOB = "part-*-*.parquet"
#: A part of the hand-overs ``first`` to ``last``.
_PART_NAME = "part-{first:06d}-{last:06d}.parquet"
#: Hand-overs merged into one part (a minute at 0.4 s): a long run's directory stays small.
_PARTS_PER_CHUNK = 150
#: How a hand-over's part is written: the cheapest (no compression, statistics or dictionaries;
#: the chunks and the merged file have them).
_PART_OPTIONS = {"compression": "none", "write_statistics": False, "use_dictionary": False}
#: The writer thread converts this many columns holding the interpreter lock, then sleeps
#: ``_LOCK_GAP`` s: CPython hands the lock to a waiting thread only when its holder blocks or
#: after the 5 ms switch interval, and the loop must not wait for a whole part's conversion.
_COLUMNS_PER_HOLD = 16
_LOCK_GAP = 50e-6


class ParquetJournal:
    """Append-only Parquet journal of control steps (see the module docstring).

    Parameters
    ----------
    path : the ``journal.parquet`` to create (it must not exist).
    columns : column names; rows give values in this order.
    types : column -> one of :data:`KINDS`, for the columns whose type is not the first row's
        (0/1 flags as ``"bool"``).
    flush_interval : hand the held rows to the writer thread at most this long after they were
        appended, s of ``clock``; each hand-over is one part file.
    clock : monotonic clock in s, injected for tests (a lockstep run's virtual clock).
    sync_priority : SCHED_FIFO priority the writer thread asks for, or None.
    compression : Parquet codec of the parts and the merged file.
    fsync : sync each part and the directory before and after its rename (False: tests only;
        a power loss may then lose parts).
    """

    def __init__(self, path: str | Path, columns: Sequence[str], *,
                 types: Mapping[str, str] | None = None, flush_interval: float = 0.4,
                 clock: Callable[[], float] = time.monotonic,
                 sync_priority: int | None = None, compression: str = "zstd",
                 fsync: bool = True) -> None:
        _warm_up()
        self.columns = tuple(columns)
        types = dict(types or {})
        unknown = sorted(set(types) - set(self.columns))
        if unknown:
            raise ValueError(f"types for columns the journal does not have: {', '.join(unknown)}")
        bad = {c: k for c, k in types.items() if k not in KINDS}
        if bad:
            raise ValueError(f"journal column types {bad}: allowed: {', '.join(KINDS)}")
        if not flush_interval > 0:
            raise ValueError("flush_interval must be > 0")
        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        self.compression = compression
        self._fsync = fsync
        self.rows_written = 0
        self._types = types
        self._kinds: tuple[str, ...] | None = None  # fixed by the first row
        self._clock = clock
        self.path.mkdir()  # FileExistsError: a journal is never written twice
        self._rows: list[tuple] = []
        self._next_flush = clock() + self.flush_interval
        self._parts = 0
        self._recent: list[Any] = []  # the tables of the parts since the last chunk
        self._error: ValueError | None = None
        self._closed = False
        self._queue: queue.Queue[list[tuple] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(sync_priority,),
                                        name="journal-parquet", daemon=True)
        self._thread.start()

    def append(self, row: Sequence[Any]) -> None:
        """Keep one row, values in column order (floats, ints, bools, short strings)."""
        if len(row) != len(self.columns):
            raise ValueError(f"a row needs {len(self.columns)} values, got {len(row)}")
        self._raise_error()
        if self._kinds is None:
            self._kinds = _row_kinds(self.columns, row, self._types)
        self._rows.append(tuple(row))
        self.rows_written += 1
        now = self._clock()
        if now >= self._next_flush:
            self._hand_over()
            self._next_flush = now + self.flush_interval

    def _hand_over(self) -> None:
        if self._rows:
            rows, self._rows = self._rows, []
            self._queue.put(rows)

    def wait_for_writer(self) -> None:
        """Block until every row handed to the writer thread is in a part file."""
        self._queue.join()

    def flush(self) -> None:
        """Write every held row to a part file now (and wait for it)."""
        self._hand_over()
        self.wait_for_writer()
        self._next_flush = self._clock() + self.flush_interval
        self._raise_error()

    def close(self) -> None:
        """Write the held rows, stop the writer, merge the parts into one file; safe to call
        twice. Raises the ValueError of a row of the wrong type (after merging the others)."""
        if self._closed:
            return
        self._closed = True
        self._hand_over()
        self._queue.put(None)
        self._thread.join()
        _merge(self.path, self._schema(), self.compression,
               self._recent, self._parts - len(self._recent))
        self._raise_error()

    def _raise_error(self) -> None:
        error, self._error = self._error, None
        if error is not None:
            raise error

    def _schema(self) -> Any:
        import pyarrow as pa

        kinds = self._kinds or tuple(self._types.get(c, "null") for c in self.columns)
        return pa.schema([(c, _arrow_type(k)) for c, k in zip(self.columns, kinds)])

    def _run(self, priority: int | None) -> None:
        if priority is not None:
            request_priority(None, realtime=priority)
        while True:
            rows = self._queue.get()
            try:
                if rows is None:
                    return
                self._write_part(rows)
            finally:
                self._queue.task_done()

    def _write_part(self, rows: list[tuple]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrays = []
        try:
            for name, kind, values in zip(self.columns, self._kinds, zip(*rows)):
                arrays.append(_to_arrow(name, kind, values))
                if len(arrays) % _COLUMNS_PER_HOLD == 0:
                    time.sleep(_LOCK_GAP)  # a loop thread waiting for the lock takes it now
        except ValueError as error:
            self._error = error
            return
        table = pa.Table.from_arrays(arrays, schema=self._schema())
        index = self._parts
        self._write_file(table, _part_name(index, index), **_PART_OPTIONS)
        self._parts += 1
        self._recent.append(table)
        if len(self._recent) == _PARTS_PER_CHUNK:  # a minute of parts as one: see the docstring
            first = index + 1 - len(self._recent)
            self._write_file(pa.concat_tables(self._recent), _part_name(first, index),
                             compression=self.compression)
            self._recent = []
            for k in range(first, index + 1):
                (self.path / _part_name(k, k)).unlink()

    def _write_file(self, table: Any, name: str, **options: Any) -> None:
        """``table`` as the part ``name``: written beside it under a dot name, synced, renamed."""
        import pyarrow.parquet as pq

        temporary = self.path / f".{name}.tmp"
        pq.write_table(table, temporary, **options)
        if self._fsync:
            _sync(temporary)
        os.replace(temporary, self.path / name)
        if self._fsync:
            _sync(self.path)

    def __enter__(self) -> ParquetJournal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _warm_up() -> None:
    """Convert and write a row of each kind to memory once: pyarrow's first conversion imports
    pandas (half a second holding the interpreter lock), which must not happen in the writer
    thread while the loop runs."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = [_to_arrow("warm-up", kind, (value,))
              for kind, value in zip(KINDS, (0.5, 1, True, "WAIT"))]
    pq.write_table(pa.Table.from_arrays(arrays, names=list(KINDS)), pa.BufferOutputStream())


def _row_kinds(columns: Sequence[str], row: Sequence[Any], types: Mapping[str, str]
               ) -> tuple[str, ...]:
    """Each column's kind: ``types``' if named there, else the first row's value's."""
    kinds = []
    for column, value in zip(columns, row):
        if column in types:
            kinds.append(types[column])
        elif isinstance(value, (bool, np.bool_)):
            kinds.append("bool")
        elif isinstance(value, (int, np.integer)):
            kinds.append("int64")
        elif isinstance(value, (float, np.floating)):
            kinds.append("float64")
        elif isinstance(value, str):
            kinds.append("string")
        else:
            raise ValueError(f"journal column {column}: a value must be a float, int, bool "
                             f"or str, got {value!r:.80}")
    return tuple(kinds)


def _arrow_type(kind: str) -> Any:
    import pyarrow as pa

    return {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
            "string": pa.string(), "null": pa.null()}[kind]


def _to_arrow(column: str, kind: str, values: tuple) -> Any:
    """One column of a part as an Arrow array of ``kind``; a value that is not of that kind
    (a float in an int64 column: Arrow would truncate it) is a ValueError naming the column."""
    import pyarrow as pa

    try:
        if kind == "bool":
            flags = np.asarray(values)
            if flags.dtype != bool:
                if flags.dtype.kind not in "iu" or flags.min() < 0 or flags.max() > 1:
                    raise TypeError
                flags = flags.astype(bool)
            return pa.array(flags)
        if kind == "int64":
            array = pa.array(values)
            if not pa.types.is_integer(array.type):
                raise TypeError
            return array.cast(pa.int64())
        return pa.array(values, type=_arrow_type(kind))
    except (TypeError, ValueError, pa.ArrowException):
        odd = next((v for v in values if not _fits(kind, v)), values[0])
        raise ValueError(f"journal column {column} holds {kind} values, got {odd!r:.80}"
                         ) from None


def _fits(kind: str, value: Any) -> bool:
    if kind == "bool":
        return isinstance(value, (bool, np.bool_)) or (
            isinstance(value, (int, np.integer)) and value in (0, 1))
    if kind == "int64":
        return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if kind == "float64":
        return isinstance(value, (int, float, np.integer, np.floating))
    return isinstance(value, str)


def _part_name(first: int, last: int) -> str:
    return _PART_NAME.format(first=first, last=last)


def _hand_overs(part: Path) -> tuple[int, int]:
    """The first and the last hand-over of a part, from its name."""
    first, last = part.stem.split("-")[1:3]
    return int(first), int(last)


def _first_hand_over(part: Path) -> int:
    return _hand_overs(part)[0]


def _live_parts(folder: Path) -> list[Path]:
    """The parts of ``folder`` that hold each hand-over once, in order: a chunk, and not the
    hand-overs' own parts that a kill left beside it before they were removed."""
    found = []
    for part in folder.glob(_PART_GLOB):
        first, last = _hand_overs(part)
        found.append((first, -last, part))
    parts, covered = [], -1
    for first, minus_last, part in sorted(found):
        if first > covered:
            parts.append(part)
            covered = -minus_last
    return parts


def _sync(path: Path) -> None:
    """fsync a file or a directory (the rename of a part into it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _parts_of(path: Path) -> Path:
    return path.with_name(path.name + ".parts")


def _merge(path: Path, schema: Any, compression: str, recent: list[Any], recent_from: int
           ) -> None:
    """The parts of the directory ``path`` as one file ``path`` (see the module docstring);
    the parts from the hand-over ``recent_from`` on are taken from their tables, ``recent``,
    not read again."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    merged = path.with_name(path.name + ".tmp")
    on_disk = [part for part in _live_parts(path) if _first_hand_over(part) < recent_from]
    with pq.ParquetWriter(merged, schema, compression=compression) as writer:
        pending: list[Any] = []
        rows = 0
        for table in [*(pq.read_table(part, schema=schema) for part in on_disk), *recent]:
            pending.append(table)
            rows += table.num_rows
            if rows >= _MERGED_ROW_GROUP:
                writer.write_table(pa.concat_tables(pending), row_group_size=_MERGED_ROW_GROUP)
                pending, rows = [], 0
        if pending:
            writer.write_table(pa.concat_tables(pending), row_group_size=_MERGED_ROW_GROUP)
    _sync(merged)
    os.rename(path, _parts_of(path))
    os.rename(merged, path)
    _sync(path.parent)
    shutil.rmtree(_parts_of(path))


def parquet_journal_exists(path: str | Path) -> bool:
    """Whether ``path`` (``.../journal.parquet``) holds a Parquet journal in any of its states:
    a merged file, a directory of parts, or the parts moved aside by a merge cut short."""
    path = Path(path)
    return path.exists() or _parts_of(path).is_dir()


def read_parquet_journal(path: str | Path) -> pandas.DataFrame:
    """Read a Parquet journal (merged, or the parts of a run that was killed or still runs)
    into a DataFrame; ``attrs["dropped_lines"]`` is 0 (nothing torn is ever read), as for
    :func:`~ballbal.rig.runtime.journal.read_journal`. A journal without a part yet gives an
    empty frame without columns."""
    import pandas
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if path.is_file():
        table = pq.read_table(path)
    else:
        folder = path if path.is_dir() else _parts_of(path)
        if not folder.is_dir():
            raise FileNotFoundError(f"{path}: no Parquet journal")
        parts = [pq.read_table(part) for part in _live_parts(folder)]
        table = pa.concat_tables(parts) if parts else None
    frame = table.to_pandas() if table is not None else pandas.DataFrame()
    frame.attrs["dropped_lines"] = 0
    return frame
