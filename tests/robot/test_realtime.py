"""Real-time scheduling is asked for, reported, and its refusal is one log line, not an error."""

from __future__ import annotations

import errno
import logging
import os
import subprocess
import sys
import threading

import pytest
from fri_helpers import measurement

from ballbal.robot import realtime
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.transport import memory_pair


def refuse(*args) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_a_refused_priority_is_one_warning_and_false(monkeypatch, caplog) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.WARNING, logger="ballbal.robot.realtime"):
        assert realtime.request_realtime(10, "FRI client thread") is False
    assert len(caplog.records) == 1
    line = caplog.records[0].getMessage()
    assert "FRI client thread" in line and "SCHED_FIFO 10 not granted" in line
    assert "CAP_SYS_NICE" in line and "\n" not in line


def test_a_client_without_permission_answers_and_reports_it(monkeypatch, caplog) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    krc, end = memory_pair()
    with caplog.at_level(logging.WARNING, logger="ballbal.robot.realtime"):
        with FriClient(end) as client:
            krc.send(measurement(1))
            assert krc.recv(1.0) is not None           # answered all the same
            stats = client.statistics()
    assert client.realtime is False and stats.realtime is False and stats.answered == 1
    assert [r.getMessage().split(":")[0] for r in caplog.records] == ["FRI client thread"]


def test_granted_priority_is_reported_and_dropped() -> None:
    result = {}

    def probe() -> None:
        result["granted"] = realtime.request_realtime(realtime.CONTROLLER_PRIORITY, "probe")
        result["policy"] = os.sched_getscheduler(0)
        realtime.drop_realtime()
        result["after"] = os.sched_getscheduler(0)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    if not result["granted"]:
        pytest.skip("SCHED_FIFO is not permitted on this host")
    assert result["policy"] == os.SCHED_FIFO and result["after"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER   # only the calling thread was raised


_FREEZE = """
import gc
import numpy, ballbal.robot.fri_client
from ballbal.robot import realtime
frozen = realtime.freeze_gc()
print(frozen, gc.get_freeze_count(), sum(gc.get_count()))
"""


def test_freeze_gc_takes_the_start_up_heap_out_of_collections() -> None:
    """In a fresh interpreter: in this one, threads an earlier test left (a run's, an FRI
    client's) may freeze or unfreeze the heap at the same time."""
    out = subprocess.run([sys.executable, "-c", _FREEZE], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    frozen, count, waiting = (int(v) for v in out)
    assert frozen == count > 1000   # the modules and classes of the start-up
    assert waiting < 100            # nothing left waiting for a collection


def test_a_kernel_compiled_at_real_time_priority_is_reported(caplog) -> None:
    import numba

    result = {}

    def compile_at_fifo() -> None:
        result["granted"] = realtime.request_realtime(1, "compiling thread")
        before = realtime.compiles_at_realtime()
        numba.njit(lambda x: x + 1)(1)          # a fresh kernel: compiled here, at SCHED_FIFO
        result["counted"] = realtime.compiles_at_realtime() - before
        realtime.drop_realtime()
        numba.njit(lambda x: x + 2)(1)          # at normal priority: not reported
        result["after"] = realtime.compiles_at_realtime() - before

    with caplog.at_level(logging.WARNING, logger="ballbal.robot.realtime"):
        thread = threading.Thread(target=compile_at_fifo, name="compiling")
        thread.start()
        thread.join()
    if not result["granted"]:
        pytest.skip("SCHED_FIFO is not permitted on this host")
    assert result["counted"] == 1 and result["after"] == 1
    lines = [r.getMessage() for r in caplog.records if "numba kernel" in r.getMessage()]
    assert len(lines) == 1 and "'compiling'" in lines[0] and "SCHED_FIFO" in lines[0]
