"""The thread that runs an FRI client session on a transport: :class:`FriClient`.

The session (:class:`~ballbal.robot.fri_client.FriSession`) is pure protocol logic; this module
is its I/O: a thread of its own, paced by the KRC (block on receive, answer at once, repeat),
real-time where permitted (:mod:`ballbal.robot.realtime`), with the receive -> send and the
arrival -> receive times it measures handed to the session's statistics.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from collections.abc import Callable

from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig, Feedback, Statistics
from ballbal.robot.realtime import FRI_PRIORITY, freeze_gc, request_realtime


def raise_to_realtime(priority: int = FRI_PRIORITY) -> bool:
    """Put the calling thread on SCHED_FIFO ``priority``; False (and one log line) if not
    permitted here. See :func:`ballbal.robot.realtime.request_realtime`."""
    return request_realtime(priority, f"thread {threading.current_thread().name!r}")


class FriClient:
    """Runs a :class:`FriSession` on a transport in a thread of its own (named ``"fri"``).

    The thread blocks on receive, answers the newest valid queued measurement at once (older
    valid ones are counted as stale, so received = answered + rejected + stale) and records the
    receive -> send time. What keeps the answer within its cycle on a busy host
    (:mod:`ballbal.robot.realtime`):

    * the thread asks for SCHED_FIFO ``realtime_priority``; if refused it logs one line and
      runs on at normal priority (``realtime`` and ``statistics().realtime`` say which);
    * ``start`` freezes the objects alive so far out of the garbage collector's reach, so no
      collection during the run scans the start-up heap (tens of ms in a large process);
    * the interpreter's switch interval is shortened so that a busy thread of the process hands
      over the interpreter lock within 0.2 ms instead of 5 ms.

    The other threads of the process still share the interpreter lock, and one preempted while
    it holds the lock stalls the answer until the scheduler runs it again (milliseconds behind a
    busy core): give them a real-time priority below this thread's
    (``request_realtime(CONTROLLER_PRIORITY, ...)``), or run the client in a process of its own.

    Parameters
    ----------
    transport : a ``UdpTransport`` (bound, peer set) or a ``MemoryTransport``.
    config : session parameters.
    clock : host clock, s.
    switch_interval : seconds for ``sys.setswitchinterval`` while running, or None to leave it.
    realtime_priority : SCHED_FIFO priority asked for by the FRI thread, or None for none.
    gc_freeze : freeze the start-up heap out of the garbage collector's reach in ``start``.
    """

    def __init__(self, transport, config: ClientConfig = ClientConfig(),
                 clock: Callable[[], float] = time.perf_counter,
                 switch_interval: float | None = 2e-4,
                 realtime_priority: int | None = FRI_PRIORITY, gc_freeze: bool = True) -> None:
        self.transport = transport
        self.session = FriSession(config, clock)
        self._clock = clock
        self._switch_interval = switch_interval
        self._priority = realtime_priority
        self._gc_freeze = gc_freeze
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.realtime = False
        self.error: Exception | None = None

    def start(self) -> FriClient:
        """Start the FRI thread."""
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
        if self._gc_freeze:
            freeze_gc()
        self._thread = threading.Thread(target=self._run, name="fri", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        if self._priority is not None:
            self.realtime = request_realtime(self._priority, "FRI client thread")
        try:
            self._serve()
        except Exception as error:  # noqa: BLE001 - a fault of ours or of the socket:
            self.error = error       # stop answering (the KRC brakes and drops to MON)

    def _serve(self) -> None:
        session, transport, clock = self.session, self.transport, self._clock
        received_ago = getattr(transport, "received_ago", lambda: None)
        held_up_after, held = session.config.held_up_after, False
        while not self._stop.is_set():
            data = transport.recv(0.05)
            if data is None:
                continue
            t0, cpu0 = clock(), time.thread_time()
            woken = received_ago()  # the oldest queued packet's age: the wake-up delay
            queued = transport.drain()
            stale = 0
            if queued:  # answer the newest valid packet; older valid ones are stale
                valid = [d for d in (data, *queued) if session.screen(d)]
                if not valid:
                    continue
                stale = len(valid) - 1
                session.count_stale(stale)
                answer = session.receive(valid[-1], t0, screened=True)
            else:
                answer = session.receive(data, t0)
            if woken is not None:
                session.record_wakeup(woken, stale, held)
            held = False
            if answer is not None:
                transport.send(answer)
                spent = clock() - t0
                session.record_turnaround(spent)
                # off the CPU for most of it: the host (or a lock) held the thread up
                held = spent - (time.thread_time() - cpu0) > held_up_after

    @property
    def running(self) -> bool:
        """True while the FRI thread answers (False after ``stop`` or an error, see ``error``)."""
        return self._thread is not None and self._thread.is_alive()

    def statistics(self) -> Statistics:
        """The session's counters plus the transport's (foreign datagrams, send errors)."""
        return dataclasses.replace(self.session.statistics(),
                                   dropped_foreign=self.transport.dropped_foreign,
                                   send_errors=self.transport.send_errors,
                                   realtime=self.realtime)

    def wait_for(self, predicate: Callable[[Feedback], bool], timeout: float) -> bool:
        """Poll the feedback every ms until ``predicate(feedback)`` or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            feedback = self.session.feedback()
            if feedback is not None and predicate(feedback):
                return True
            time.sleep(0.001)
        return False

    def stop(self) -> None:
        """Stop the thread (the transport stays open; close it yourself)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def __enter__(self) -> FriClient:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
