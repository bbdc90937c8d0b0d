"""Step journal benchmark: ``journal.csv`` against ``journal.parquet`` (and both, the default).

1. Cost and size: the rows of a run (``--journal RUN_DIR/journal.csv`` replays a real run's rows,
   typed as the loop journals them; without it, synthetic rows of the loop's 73 columns: smooth
   plate and ball paths with noise, NaN where the loop writes NaN, constant counters and states)
   appended at 50 Hz of an injected clock. Prints per format the caller's (the loop thread's)
   cost per row (mean, p99, max: the hand-over append is the slowest), the CPU per row of all
   threads (the Parquet writer thread's conversion and writing included), the time ``close``
   takes (the merge), and the bytes per second of run: the finished file, and for Parquet the
   part files a killed run leaves. Each as a ratio Parquet / CSV.
2. The loop beside it (``--loop-seconds``, real time): a thread that wakes every 20 ms, does
   ~2 ms of pure-Python work and appends a row, as the rig loop does; its step time p50 / p99 /
   max without a journal, with the CSV, with Parquet: the writer thread must not delay it.

    python benchmarks/bench_journal.py [--journal RUN_DIR/journal.csv] [--seconds 120]
                                       [--loop-seconds 10]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ballbal.rig.runtime.journal import Journal, Journals, read_journal  # noqa: E402
from ballbal.rig.runtime.journal_parquet import ParquetJournal  # noqa: E402
from ballbal.rig.runtime.loop import journal_columns  # noqa: E402
from ballbal.rig.runtime.run import STEP_JOURNAL_TYPES  # noqa: E402

PERIOD = 0.02
STRINGS = ("quality", "ball_status", "state")
INTS = ("fri_quality", "limit_violations")


def synthetic_rows(n: int, seed: int = 0) -> list[list]:
    """Rows shaped as the loop's: each float column a smooth path plus noise (a tenth of them
    NaN throughout, as the unused columns of a run), flags 0/1, counters, short states."""
    rng = np.random.default_rng(seed)
    columns = journal_columns(True)
    t = 100.0 + PERIOD * np.arange(n)
    values = {}
    for name in columns:
        if name in STEP_JOURNAL_TYPES:
            values[name] = (rng.random(n) > 0.02).astype(int)
        elif name in INTS:
            values[name] = np.full(n, 3 if name == "fri_quality" else 0)
        elif name in STRINGS:
            values[name] = np.where(rng.random(n) > 0.05, {"quality": "ok", "ball_status":
                                    "fused", "state": "BALANCE"}[name], "none")
        elif name.startswith("t"):
            values[name] = t + rng.normal(0, 1e-4, n)
        elif rng.random() < 0.1:
            values[name] = np.full(n, math.nan)
        else:
            path = np.cumsum(rng.normal(0, 1e-3, n))
            values[name] = path + rng.normal(0, 1e-4, n)
    return [[values[name][k].item() for name in columns] for k in range(n)]


def replayed_rows(path: Path, n: int) -> list[list]:
    """A real journal's rows, as the loop passed them (flags and counters as ints), repeated
    to ``n`` rows."""
    frame = read_journal(path)
    rows = [[v.item() if hasattr(v, "item") else v for v in row]
            for row in frame.astype(object).itertuples(index=False)]
    return [rows[k % len(rows)] for k in range(n)]


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def open_journal(kind: str, folder: Path, clock: Clock):
    columns = journal_columns(True)
    csv = lambda: Journal(folder / "journal.csv", columns, clock=clock)  # noqa: E731
    parquet = lambda: ParquetJournal(folder / "journal.parquet", columns,  # noqa: E731
                                     types=STEP_JOURNAL_TYPES, clock=clock)
    return {"csv": csv, "parquet": parquet, "both": lambda: Journals(csv(), parquet())}[kind]()


def size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir())
    return path.stat().st_size if path.exists() else 0


def measure(kind: str, rows: list[list]) -> dict:
    folder = Path(tempfile.mkdtemp(prefix=f"bench-journal-{kind}-"))
    try:
        clock = Clock()
        journal = open_journal(kind, folder, clock)
        per_row = np.empty(len(rows))
        cpu_start = time.process_time()
        for k, row in enumerate(rows):
            clock.now = PERIOD * k
            start = time.perf_counter()
            journal.append(row)
            per_row[k] = time.perf_counter() - start
        parquet = folder / "journal.parquet"
        for inner in getattr(journal, "journals", (journal,)):
            if isinstance(inner, ParquetJournal):
                inner.wait_for_writer()
        live = size(parquet)
        cpu = time.process_time() - cpu_start
        start = time.perf_counter()
        journal.close()
        closing = time.perf_counter() - start
        seconds = PERIOD * len(rows)
        return {"mean_us": 1e6 * per_row.mean(), "p99_us": 1e6 * np.percentile(per_row, 99),
                "max_us": 1e6 * per_row.max(), "cpu_us": 1e6 * cpu / len(rows),
                "close_ms": 1e3 * closing,
                "csv_bytes_s": size(folder / "journal.csv") / seconds,
                "parquet_bytes_s": size(parquet) / seconds, "parts_bytes_s": live / seconds}
    finally:
        shutil.rmtree(folder)


def loop_beside(kind: str | None, rows: list[list], seconds: float) -> np.ndarray:
    """Step times (s) of a 50 Hz thread doing ~2 ms of Python work and a journal row each."""
    folder = Path(tempfile.mkdtemp(prefix="bench-journal-loop-"))
    journal = open_journal(kind, folder, time.monotonic) if kind else None
    steps = []

    def work() -> None:
        next_t = time.monotonic()
        for k in range(int(seconds / PERIOD)):
            start = time.perf_counter()
            acc = 0.0
            for i in range(20000):  # ~2 ms of interpreter work, holding the lock
                acc += i * 1e-9
            if journal is not None:
                journal.append(rows[k % len(rows)])
            steps.append(time.perf_counter() - start)
            next_t += PERIOD
            time.sleep(max(0.0, next_t - time.monotonic()))

    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    if journal is not None:
        journal.close()
    shutil.rmtree(folder)
    return np.array(steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--journal", type=Path, help="a run's journal.csv to replay")
    parser.add_argument("--seconds", type=float, default=120.0, help="s of run journaled")
    parser.add_argument("--loop-seconds", type=float, default=10.0,
                        help="s of real time per format for the loop beside (0: skip)")
    args = parser.parse_args()
    n = int(args.seconds / PERIOD)
    rows = replayed_rows(args.journal, n) if args.journal else synthetic_rows(n)
    print(f"{n} rows of {len(rows[0])} columns ({args.seconds:g} s at 50 Hz, "
          f"{'replayed from ' + str(args.journal) if args.journal else 'synthetic'}); "
          f"load average {os.getloadavg()[0]:.2f}")
    results = {kind: measure(kind, rows) for kind in ("csv", "parquet", "both")}
    csv, parquet = results["csv"], results["parquet"]
    print(f"{'':34s}{'csv':>12s}{'parquet':>12s}{'both':>12s}{'parquet/csv':>13s}")
    for key, label in (("mean_us", "loop thread per row, mean (us)"),
                       ("p99_us", "loop thread per row, p99 (us)"),
                       ("max_us", "loop thread per row, max (us)"),
                       ("cpu_us", "CPU per row, all threads (us)"),
                       ("close_ms", "close (merge) (ms)")):
        values = [results[k][key] for k in results]
        print(f"{label:34s}" + "".join(f"{v:12.1f}" for v in values)
              + f"{parquet[key] / csv[key]:13.2f}")
    print(f"{'bytes per s of run, finished':34s}{csv['csv_bytes_s']:12.0f}"
          f"{parquet['parquet_bytes_s']:12.0f}"
          f"{results['both']['csv_bytes_s'] + results['both']['parquet_bytes_s']:12.0f}"
          f"{parquet['parquet_bytes_s'] / csv['csv_bytes_s']:13.2f}")
    print(f"{'bytes per s of run, killed (parts)':34s}{csv['csv_bytes_s']:12.0f}"
          f"{parquet['parts_bytes_s']:12.0f}{'':12s}"
          f"{parquet['parts_bytes_s'] / csv['csv_bytes_s']:13.2f}")
    if args.loop_seconds > 0:
        print(f"\na 50 Hz loop thread (~2 ms of Python a step) beside the journal, "
              f"{args.loop_seconds:g} s each; step time in ms:")
        for kind in (None, "csv", "parquet", "both"):
            steps = 1e3 * loop_beside(kind, rows, args.loop_seconds)
            print(f"  {kind or 'no journal':10s} p50 {np.percentile(steps, 50):6.3f}  "
                  f"p99 {np.percentile(steps, 99):6.3f}  max {steps.max():6.3f}  "
                  f"({steps.size} steps, load average {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
