"""Figures drawn in other processes while the command goes on: :class:`FigureWorker`.

Of a warm ``ballbal simulate`` (3.5 s on 2 cores), importing matplotlib and drawing the four
figures took 1.4 s, one after the other on one core while the other idled. A worker is forked when
the command starts, before the kernels load or any thread runs: it imports the plotting module
there while the command reads the experiment, designs and simulates, then waits. Sent the
figures' data (:meth:`FigureWorker.submit`: a function of that module and one argument tuple per
process, pickled), it forks once per further tuple and the calls run side by side (two on two
cores), while the command writes its other files; :meth:`FigureWorker.wait` returns when all
have ended and raises if one failed. The figures are the bytes drawn in-process (a test compares
them); only where they are drawn changes.

Where a fork is not safe or possible (no ``os.fork``; other threads running, whose locks a fork
would copy held) :func:`start_worker` returns a worker that runs the calls in-process, one after
the other, in :meth:`FigureWorker.submit`. The worker ignores Ctrl-C (the command's to handle:
closing a worker that still runs stops it and its forks, a process group of their own); it never
writes to the terminal and leaves with ``os._exit``, so the command's buffers and exit handlers
run once, in the command.
"""

from __future__ import annotations

import importlib
import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Sequence
from types import TracebackType
from typing import Any


class FigureError(RuntimeError):
    """A call in the worker failed; the message holds its traceback."""


class FigureWorker:
    """Calls of one module's functions in forked processes (or in-process: ``pid`` None).

    Use as a context manager, or call :meth:`close` when done: a worker still running there
    (never sent work, or the caller failed before :meth:`wait`) is stopped."""

    def __init__(self, module: str, pid: int | None = None, requests: int | None = None,
                 status: int | None = None) -> None:
        self.module = module
        self.pid = pid
        self._requests = requests  # write end: the pickled (function, calls)
        self._status = status  # read end: one line per failed call, EOF when all have ended
        self._sender: threading.Thread | None = None
        self._sent = False

    def submit(self, function: str, calls: Sequence[tuple[Any, ...]]) -> None:
        """Run ``module.function(*args)`` for each ``args`` of ``calls``, each in a process of
        its own; returns at once (in-process: after the calls)."""
        if self._sent:
            raise RuntimeError("a figure worker takes one submission")
        self._sent = True
        if self.pid is None:
            target = getattr(importlib.import_module(self.module), function)
            for args in calls:
                target(*args)
            return
        payload = pickle.dumps((function, tuple(calls)), protocol=pickle.HIGHEST_PROTOCOL)
        # written from a thread: the worker reads only once its import is done
        self._sender = threading.Thread(target=_write_all, args=(self._requests, payload),
                                        name="figure-worker-send", daemon=True)
        self._sender.start()

    def wait(self) -> None:
        """Return when every call has ended; raise :class:`FigureError` if one failed."""
        if self.pid is None:
            return
        if self._sender is not None:
            self._sender.join()
        status, self._status = self._status, None
        failures = _read_all(status).decode(errors="replace")
        code = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
        self.pid = None
        if failures or code != 0:
            raise FigureError(failures.strip() or f"the figure worker ended with status {code}")

    def close(self) -> None:
        """Stop the worker and its processes if they still run (never sent work, or the caller
        failed or was interrupted before :meth:`wait` returned)."""
        if self.pid is None:
            return
        try:
            os.killpg(self.pid, signal.SIGTERM)  # the worker leads a process group of its own
        except ProcessLookupError:
            pass  # ended already
        if not self._sent:
            os.close(self._requests)
        if self._status is not None:
            os.close(self._status)
            self._status = None
        os.waitpid(self.pid, 0)
        self.pid = None

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()


def start_worker(module: str) -> FigureWorker:
    """A worker for ``module``'s functions: forked now (it imports ``module`` at once) where a
    fork is safe, else one that runs them in-process."""
    if not hasattr(os, "fork") or threading.active_count() > 1:
        return FigureWorker(module)
    request_read, request_write = os.pipe()
    status_read, status_write = os.pipe()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()  # else the child would hold, and could write, a copy of their buffers
    pid = os.fork()
    if pid == 0:  # the worker
        code = 1
        try:
            os.setpgid(0, 0)
            os.close(request_write)
            os.close(status_read)
            code = _serve(module, request_read, status_write)
        finally:
            os._exit(code)
    try:  # a group of its own, so that one signal stops the worker and its forks (both
        os.setpgid(pid, pid)  # sides set it: either may run first)
    except OSError:
        pass  # the worker set it, or ended already
    os.close(request_read)
    os.close(status_write)
    return FigureWorker(module, pid, request_write, status_read)


def _serve(module: str, requests: int, status: int) -> int:
    """The worker: import ``module``, read one submission, run its calls in parallel."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        target = importlib.import_module(module)
        payload = _read_all(requests)
        if not payload:
            return 0  # closed unsent: the command ended without figures
        function, calls = pickle.loads(payload)
        function = getattr(target, function)
    except BaseException:
        _report(status, f"{module}: {traceback.format_exc()}")
        return 1
    children = []
    for args in calls[1:]:
        pid = os.fork()
        if pid == 0:
            os._exit(_call(function, args, status))
        children.append(pid)
    code = _call(function, calls[0], status) if calls else 0
    for pid in children:
        code |= os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) != 0
    return int(code)


def _call(function: Any, args: tuple[Any, ...], status: int) -> int:
    try:
        function(*args)
        return 0
    except BaseException:
        _report(status, traceback.format_exc())
        return 1


def _report(status: int, text: str) -> None:
    os.write(status, text.encode(errors="replace"))


def _write_all(fd: int, payload: bytes) -> None:
    try:
        view = memoryview(payload)
        while view:
            view = view[os.write(fd, view):]
    except BrokenPipeError:
        pass  # the worker ended early; its status says why
    finally:
        os.close(fd)


def _read_all(fd: int) -> bytes:
    chunks = []
    try:
        while chunk := os.read(fd, 1 << 16):
            chunks.append(chunk)
    finally:
        os.close(fd)
    return b"".join(chunks)
