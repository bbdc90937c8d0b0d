"""The figure worker: the figures it draws are the bytes drawn in-process; a failure in it is an
error in the caller; unsent it stops; with other threads running it draws in-process.

A worker forks only in a process that runs no other thread, and a test process may hold threads
left by the test files run before it (pytest-xdist runs several files in one process): each
scenario that needs the fork runs in a fresh interpreter of its own (:func:`_in_fresh_process`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ballbal.config import default_experiment
from ballbal.report.figure_data import FIGURE_GROUPS, FIGURE_NAMES, run_figures
from ballbal.report.figure_worker import FigureError, FigureWorker, start_worker
from ballbal.sim.closed_loop import simulate

PLOTS = "ballbal.report.sim_plots"


def _in_fresh_process(scenario: str, *args: str) -> None:
    """Run this file's function ``scenario(*args)`` in a new interpreter (no thread but its own)."""
    code = ("import runpy, sys; runpy.run_path(sys.argv[1])[sys.argv[2]](*sys.argv[3:])")
    run = subprocess.run([sys.executable, "-c", code, __file__, scenario, *args],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]


def _figure_data():
    experiment = default_experiment(simulation={"duration": 1.0}, initial={"x_B": 0.05},
                                    noise={"outlier_rate": 0.1})
    figures = run_figures(simulate(experiment))
    assert figures.rejected.any()  # the estimate figure shows refused measurements too
    return figures


def test_the_worker_draws_the_bytes_drawn_in_process(tmp_path):
    _in_fresh_process("_draws_the_bytes_drawn_in_process", str(tmp_path))


def _draws_the_bytes_drawn_in_process(directory):
    data, tmp_path = _figure_data(), Path(directory)
    worker = start_worker(PLOTS)
    assert worker.pid is not None  # forked: this test process runs no other thread
    with worker:
        worker.submit("draw_figures", [(data, tmp_path / "worker", g) for g in FIGURE_GROUPS])
        worker.wait()
    FigureWorker(PLOTS).submit("draw_figures", [(data, tmp_path / "here")])
    for name in FIGURE_NAMES:
        drawn = (tmp_path / "worker" / name).read_bytes()
        assert len(drawn) > 10_000 and drawn == (tmp_path / "here" / name).read_bytes(), name


def test_a_failed_call_is_an_error_with_its_traceback():
    _in_fresh_process("_a_failed_call_is_an_error_with_its_traceback")


def _a_failed_call_is_an_error_with_its_traceback():
    worker = start_worker("json")
    assert worker.pid is not None
    worker.submit("loads", [("[1]",), ("{",)])  # the second process fails
    with pytest.raises(FigureError, match="JSONDecodeError"):
        worker.wait()
    missing = start_worker("ballbal.no_such_module")
    missing.submit("f", [()])
    with pytest.raises(FigureError, match="No module named 'ballbal.no_such_module'"):
        missing.wait()


def test_a_worker_closed_unsent_stops():
    _in_fresh_process("_a_worker_closed_unsent_stops")


def _a_worker_closed_unsent_stops():
    worker = start_worker(PLOTS)
    pid = worker.pid
    assert pid is not None
    worker.close()
    with pytest.raises(ChildProcessError):  # reaped: no process left behind
        os.waitpid(pid, os.WNOHANG)


def test_a_worker_left_while_it_draws_stops_with_its_forks():
    _in_fresh_process("_a_worker_left_while_it_draws_stops_with_its_forks")


def _a_worker_left_while_it_draws_stops_with_its_forks():
    with pytest.raises(KeyboardInterrupt):
        with start_worker("time") as worker:
            pid = worker.pid
            assert pid is not None
            worker.submit("sleep", [(60,), (60,)])  # two processes that would draw for a minute
            raise KeyboardInterrupt  # Ctrl-C in the command
    for _ in range(500):  # the fork ends a moment after its signal, with no one to wait for it
        try:
            os.killpg(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.01)
    else:
        pytest.fail("the worker's process group still runs")


def test_with_another_thread_running_the_calls_run_in_process():
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        worker = start_worker("json")
    finally:
        release.set()
        other.join()
    assert worker.pid is None
    worker.submit("loads", [("[1]",)])
    with pytest.raises(json.JSONDecodeError):  # in-process: the error itself
        FigureWorker("json").submit("loads", [("{",)])
