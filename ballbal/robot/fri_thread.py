"""The thread that runs an FRI client session on a transport: :class:`FriClient`.

The session (:class:`~ballbal.robot.fri_client.FriSession`) is pure protocol logic; this module
is its I/O: a thread of its own, paced by the KRC (block on receive, answer at once, repeat),
real-time where permitted (:mod:`ballbal.robot.realtime`), with the receive -> send and the
arrival -> receive times it measures handed to the session's statistics.

Who is answered: the source of the very packet answered, taken with it from the transport
(fri-protocol.md section 7.1). The KRC's address and port are pinned at its first valid packet
unless the port was configured; from then on the transport drops every other source unread
beyond its address and counts it (``dropped_foreign``), and a datagram queued behind the
KRC's packet, valid or not, never takes its answer.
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
    valid ones are counted as stale, so received = answered + rejected + stale) to the source
    it came from, and records the receive -> send time; :meth:`answer_pending` is one such
    cycle, for a caller that runs it itself. What keeps the answer within its cycle on a busy host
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
    transport : a ``UdpTransport`` (bound, peer set) or a ``MemoryTransport`` (``recv_from``,
        ``drain``, ``send_to``, ``pin``, ``admit``, ``peer``).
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
        self.krc: tuple[str, int] | None = None  # the KRC's address once pinned
        self._held = False
        self._cpu_at_answer: float | None = None  # the answering thread's CPU time, s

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
        while not self._stop.is_set():
            self.answer_pending(0.05)

    def answer_pending(self, timeout: float | None) -> bool:
        """One cycle: wait up to ``timeout`` s for datagrams, answer the newest valid
        measurement packet of the KRC among those queued; True if an answer was sent.

        A valid packet from another port of the KRC's host before the KRC is pinned, or any
        datagram whose source the pinned filter refuses, is counted as foreign and dropped;
        invalid ones are counted by field (``rejected``). Neither delays the answer beyond the
        time to read it."""
        session, transport, clock = self.session, self.transport, self._clock
        first = transport.recv_from(timeout)
        if first is None:
            self._cpu_at_answer = None  # idle: the next answer is not late for being busy
            return False
        t0, cpu0 = clock(), time.thread_time()
        woken = transport.received_ago()  # the first packet's age: the wake-up delay
        queued = transport.drain()
        batch = [first, *queued] if queued else [first]
        valid = []
        for data, source in batch:
            if self.krc is not None and source != self.krc:
                transport.admit(source)  # refused (and counted) since the pin below
                continue
            if session.screen(data):
                if self.krc is None:
                    self.krc = (source[0], int(source[1]))
                    transport.pin(self.krc)
                valid.append((data, source))
        stale = len(valid) - 1 if valid else 0
        if stale:
            session.count_stale(stale)
        if woken is not None:
            session.record_wakeup(woken, stale, self._held)
        self._held = False
        if not valid:
            return False
        data, source = valid[-1]
        answer = session.receive(data, t0, screened=True)
        transport.send_to(answer, source)  # the source of this very packet: the KRC
        now, cpu = clock(), time.thread_time()
        spent = now - t0
        session.record_turnaround(spent)
        # off the CPU for most of it: the host (or a lock) held the thread up
        self._held = spent - (cpu - cpu0) > session.config.held_up_after
        period = session.sample_time
        late = woken is not None and woken + spent > period
        # on the CPU for over a cycle since the previous answer: sifting and answering
        busy = self._cpu_at_answer is not None and cpu - self._cpu_at_answer > period
        self._cpu_at_answer = cpu
        if late or stale:
            session.record_lateness(late, (int(late) + stale) if busy else 0)
        return True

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
