"""Pacing of the simulated KRC on a transport: in real time, or in lockstep with its client.

:func:`run_krc` is the loop of ``ballbal virtual-krc`` and of the virtual rig's KRC thread: one
tick per FRI cycle of wall time. :func:`run_krc_lockstep` is the virtual rig's in lockstep
(:mod:`ballbal.rig.virtual.lockstep`): tick k at the virtual time k T, the next packet only once the
answer to this one came. The controller itself (states, grading, the plate) is
:class:`~ballbal.robot.krc_sim.KrcSimulator` in both.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from ballbal.robot.realtime import KRC_PRIORITY, freeze_gc, request_realtime

if TYPE_CHECKING:
    from ballbal.robot.krc_sim import KrcSimulator


#: Late ticks whose times ``run_krc`` keeps (their count goes on beyond).
LATE_KEPT = 1000


def run_krc(simulator: KrcSimulator, transport, duration: float,
            clock: Callable[[], float] = time.perf_counter,
            on_tick: Callable[[KrcSimulator], None] | None = None,
            realtime_priority: bool = False, gc_freeze: bool = True,
            timing: dict[str, int] | None = None,
            late_at: list[tuple[float, float]] | None = None) -> dict[str, int]:
    """Run ``simulator`` in real time on ``transport`` for ``duration`` s, then ``friClose``.

    Ticks on the absolute grid start + k T (a little lateness does not shift the later ticks);
    after a tick more than half a cycle late the grid restarts from that tick, so two packets
    never leave less than half a cycle apart (a real KRC keeps its cycle; a packet right after
    a late one would find its predecessor's answer still on the way and count it missed); sends
    each packet on its tick (and tells the simulator when it left, see
    :meth:`KrcSimulator.sent`); takes answers as they arrive (waiting with ``select``), each
    booked at its arrival at the socket where the transport knows it
    (``transport.received_ago()``, the kernel's receive stamp), else when read: when this
    thread is held up, answers that came in time stay in time -- the KRC's own stall is
    counted as its lateness (below), never as the client's miss. Calls ``on_tick(simulator)``
    after each tick. ``realtime_priority``: ask for SCHED_FIFO
    :data:`~ballbal.robot.realtime.KRC_PRIORITY` (one log line if refused); ``gc_freeze``:
    freeze the heap built so far out of the garbage collector's reach first (see
    :func:`~ballbal.robot.realtime.freeze_gc`).

    Returns the simulator's counters (``missed``: packets the client did not answer within a
    cycle of their sending) plus the KRC's own timing: ``late_ticks`` (ticks started more
    than half a cycle after their time), ``overruns`` (of those, the ticks a whole cycle
    late), ``worst_tick_late_us``, and ``missed_near_late_ticks``: of the missed packets,
    those booked within two cycles after a late tick of the KRC's (the host held this thread
    up as well: a stall of the whole host rather than of the client alone; they are in
    ``missed`` all the same); ``foreign`` (datagrams from other addresses) and ``realtime``
    (1 if the priority asked for was granted). ``timing``: a dict kept up to date with the
    timing counters while the run goes on (for a status read from another thread);
    ``late_at``: a list that gets (time, lateness) in s of the first :data:`LATE_KEPT` late
    ticks. Ctrl-C (SIGINT) ends the run early with the same report.
    """
    period = simulator.config.cycle_time
    realtime = request_realtime(KRC_PRIORITY, "simulated KRC") if realtime_priority else False
    if gc_freeze:
        freeze_gc()
    ago = getattr(transport, "received_ago", None)

    def arrived(now: float) -> float:
        age = ago() if ago is not None else None
        return now if age is None else now - age

    timing = {} if timing is None else timing
    timing.update(late_ticks=0, overruns=0, worst_tick_late_us=0, missed_near_late_ticks=0)
    start = clock()
    next_tick, late_until = start, -math.inf
    try:
        while True:
            now = clock()
            if now >= next_tick:
                late = now - next_tick
                if late > 0.5 * period:
                    timing["late_ticks"] += 1
                    late_until = now + 2 * period
                    if late_at is not None and len(late_at) < LATE_KEPT:
                        late_at.append((now, late))
                timing["worst_tick_late_us"] = max(timing["worst_tick_late_us"], round(late * 1e6))
                while (data := transport.recv(0.0)) is not None:  # answers already queued
                    simulator.receive(data, arrived(clock()))
                if now - start >= duration and not simulator.closing:
                    simulator.close()
                missed = simulator.counts["missed"]
                packet = simulator.tick(now)
                if now <= late_until:
                    timing["missed_near_late_ticks"] += simulator.counts["missed"] - missed
                if packet is not None:
                    transport.send(packet)
                    simulator.sent(clock())
                elif simulator.closing:
                    break
                if on_tick is not None:
                    on_tick(simulator)
                next_tick += period
                if late > 0.5 * period:  # restart the grid: packets never bunch up
                    timing["overruns"] += int(next_tick <= now)
                    next_tick = now + period
            else:
                data = transport.recv(next_tick - now)
                if data is not None:
                    simulator.receive(data, arrived(clock()))
    except KeyboardInterrupt:  # Ctrl-C (SIGINT): stop at once, still report
        pass
    counts = dict(simulator.counts)
    counts.update(timing)
    counts["realtime"] = int(realtime)
    counts["foreign"] = getattr(transport, "dropped_foreign", 0)
    return counts


def run_krc_lockstep(simulator: KrcSimulator, transport, set_time: Callable[[float], None],
                     should_stop: Callable[[], bool], answer_timeout: float,
                     before_tick: Callable[[float], None] | None = None,
                     on_tick: Callable[[KrcSimulator], None] | None = None,
                     timing: dict[str, int] | None = None) -> dict[str, int]:
    """Run ``simulator`` in lockstep on ``transport`` until ``should_stop()``.

    Tick k: ``set_time(k T)``, then ``before_tick(k T)`` (the rig's cameras, which may wait for
    the loop), then the tick and its packet; a packet that left (``transport.send`` true) is
    waited for until its answer arrived, up to ``answer_timeout`` s of wall time (then it is
    missed, as a packet is whose answer did not come within the cycle: counted in
    ``answer_timeouts``); every datagram is received at k T. Then ``on_tick(simulator)``.
    Nothing sleeps: a run takes the time its parts compute. Returns the simulator's counters
    plus ``answer_timeouts``, ``ticks`` and ``answer_wait_us`` (the wall time spent waiting for
    answers); ``timing``: a dict kept up to date with those while the run goes on (for a status
    read from another thread).
    """
    period = simulator.config.cycle_time
    timing = {} if timing is None else timing
    timing.update(answer_timeouts=0, ticks=0, answer_wait_us=0)
    k = 0
    while not should_stop():
        now = k * period
        set_time(now)
        if before_tick is not None:
            before_tick(now)
            if should_stop():
                break
        while (data := transport.recv(0.0)) is not None:  # a late answer, or a stray one
            simulator.receive(data, now)
        packet = simulator.tick(now)
        if packet is not None and transport.send(packet):
            simulator.sent(now)
            sent = time.monotonic()
            deadline = sent + answer_timeout
            while simulator.awaiting_answer:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or should_stop():
                    timing["answer_timeouts"] += int(remaining <= 0)
                    break
                data = transport.recv(min(remaining, 0.05))
                if data is not None:
                    simulator.receive(data, now)
            timing["answer_wait_us"] += round(1e6 * (time.monotonic() - sent))
        elif packet is None and simulator.closing:
            break
        if on_tick is not None:
            on_tick(simulator)
        k += 1
        timing["ticks"] = k
    counts = dict(simulator.counts)
    counts.update(timing)
    counts["foreign"] = getattr(transport, "dropped_foreign", 0)
    return counts
