"""``ballbal run`` killed outright (``kill -9``): its children end quietly and remove what they
shared, and both step journals keep all but the run's last second.

The run's process group -- the run, its FRI child, the virtual rig and its cameras, and their
resource trackers -- is watched from outside: after the kill no process of the group may be
left, the group's stderr (the run's, which its FRI child and its resource tracker share) shows
no traceback and no warning of leaked shared memory, and none of the /dev/shm segments the
group had mapped remains; in real time and in lockstep (whose clock the run creates and its
FRI child removes when orphaned). The run writes both journals (``rig.journal_format: both``):
the Parquet journal's parts, as the kill left them, hold the CSV's rows up to within a second
of the CSV's last one (the run's clock: a lockstep run's is virtual), and the CSV's last row is
within a second of the kill (real time).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import numpy as np

from ballbal.rig.runtime.journal import read_journal
from ballbal.rig.runtime.run import STEP_JOURNAL_TYPES

#: s the run may take to reach its loop (a cold compiled-code cache costs minutes on 2 cores).
START_TIMEOUT = 300.0
#: s the children may take to notice the kill and end (they poll their parent every few ms to
#: 0.1 s, then stop their threads and remove their segments; generous for a busy machine).
END_TIMEOUT = 20.0
#: Ends of a run before its kill that are the host's, not the code's: a busy host spoils the
#: link's quality, and the KRC refuses (or leaves) command mode.
HOST_ENDINGS = ("did not enter command mode", "left command mode")


def _group(pgid: int) -> list[int]:
    """The processes of the process group ``pgid``."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # ended meanwhile
            continue
        if int(stat.rsplit(")", 1)[1].split()[2]) == pgid:  # state, ppid, pgrp
            members.append(int(entry.name))
    return members


def _segments(pids: list[int]) -> set[str]:
    """The /dev/shm files the processes ``pids`` have mapped."""
    found = set()
    for pid in pids:
        try:
            maps = Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            continue
        found.update(line.split(maxsplit=5)[5] for line in maps.splitlines()
                     if "/dev/shm/" in line)
    return found


def _wait_until(condition, timeout: float, poll: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll)
    return condition()


def _looping(root: Path) -> bool:
    """The run's loop has journaled 2 s of steps (the Parquet journal a few parts)."""
    found = sorted((root / "runs").glob("killed-*/journal.csv"))
    rows = read_journal(found[0]) if found else None
    return rows is not None and len(rows) > 10 and rows["t"].iloc[-1] - rows["t"].iloc[0] > 2.0


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux's /proc")
@pytest.mark.parametrize("lockstep", [False, True], ids=["realtime", "lockstep"])
def test_a_killed_run_leaves_no_process_no_traceback_and_no_shared_memory(tmp_path, lockstep):
    experiment = tmp_path / "killed.yaml"
    experiment.write_text("name: killed\nball: basketball\nrig: {journal_format: both}\n")
    stderr_path = tmp_path / "stderr.txt"
    with open(stderr_path, "w") as stderr:
        run = subprocess.Popen([sys.executable, "-m", "ballbal", "run", str(experiment),
                                "--duration", "60", "--out", str(tmp_path / "runs"),
                                "--no-status", "--no-figures", *(["--lockstep"] * lockstep)],
                               stdout=subprocess.DEVNULL,
                               stderr=stderr, start_new_session=True)
    try:
        if not _wait_until(lambda: _looping(tmp_path) or run.poll() is not None, START_TIMEOUT):
            raise AssertionError(f"the run's loop did not start within {START_TIMEOUT:g} s")
        if run.poll() is not None:
            said = stderr_path.read_text()
            if any(ending in said for ending in HOST_ENDINGS):
                pytest.skip(f"the run ended before its kill (load average "
                            f"{os.getloadavg()[0]:.1f}): {said.strip().splitlines()[-1]}")
            raise AssertionError(f"the run ended before its kill: {said}")
        children = [pid for pid in _group(run.pid) if pid != run.pid]
        segments = _segments([run.pid, *children])
        # the FRI block, the virtual rig's snapshot block, the camera link (and the clock)
        assert len(segments) >= 3 + lockstep, segments
        kill_time = time.monotonic()
        os.kill(run.pid, signal.SIGKILL)
        run.wait(10.0)
        killed = time.monotonic()
        assert _wait_until(lambda: not _group(run.pid), END_TIMEOUT), (
            f"alive {END_TIMEOUT:g} s after the kill: {_group(run.pid)}")
        print(f"{len(children)} children ended {time.monotonic() - killed:.2f} s after the kill")
    finally:
        if _group(run.pid):
            os.killpg(run.pid, signal.SIGKILL)
        run.wait(10.0)
    said = stderr_path.read_text()
    assert "Traceback" not in said and "leaked" not in said, said
    assert [segment for segment in segments if os.path.exists(segment)] == []
    _assert_journals_survived(next((tmp_path / "runs").glob("killed-*")), kill_time, lockstep)


def _assert_journals_survived(directory: Path, killed: float, lockstep: bool) -> None:
    """Both journals the same rows as far as both go, their ends within 1 s of each other (each
    writer hands its rows over on its own schedule: either may hold the later rows); the CSV's
    end within 1 s of the kill (``killed``, CLOCK_MONOTONIC: the real-time run's clock)."""
    csv = read_journal(directory / "journal.csv")
    assert (directory / "journal.parquet").is_dir()  # never merged: the parts of the kill
    parquet = read_journal(directory / "journal.parquet")
    assert csv.attrs["dropped_lines"] <= 1 and len(parquet) > 10
    assert [str(parquet[c].dtype) for c in STEP_JOURNAL_TYPES] == ["bool"] * 4
    common = min(len(parquet), len(csv))
    head = csv.iloc[:common].astype({c: bool for c in STEP_JOURNAL_TYPES})
    np.testing.assert_array_equal(parquet["t"].iloc[:common], head["t"])
    assert parquet.iloc[:common].equals(head)
    assert abs(parquet["t"].iloc[-1] - csv["t"].iloc[-1]) <= 1.0
    if not lockstep:
        assert killed - 1.0 <= csv["t"].iloc[-1] < killed
