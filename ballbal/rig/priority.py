"""Scheduling of the rig's threads: asked for, reported, never required.

On a machine with few cores (the virtual rig runs four busy processes on two) what decides the
latencies is which thread gets the CPU when two want it. Linux ``SCHED_FIFO`` threads run before
every normal one, higher priorities first, and are never time-sliced against normal work. ballbal
asks for it (root, ``CAP_SYS_NICE`` or an ``rtprio`` limit in ``/etc/security/limits.conf``);
where it is refused (a user's laptop) the thread runs on at a lower nice value or at normal
priority, one log line says so, and the run's journal records what each thread got.

The order, highest first, and why:

===================================  ====  ==================================================
simulated KRC (virtual rig)           20    the 2 ms cycle everything is graded against; a
                                            tick is tens of microseconds
the virtual rig's other threads       19    control socket, lifetime: short work
FRI client thread, camera publisher   10    answer each packet within the cycle; put a
                                            frame on the link at its due time: short work
FRI relay, camera control thread       9    short work beside the FRI thread / the cameras
journal syncers (loop process)         6    an fsync every second: sleep in the kernel
the loop (vision, EKF, LQR)            5    a few ms per 20 ms frame; above all normal work,
                                            below everything that is due within a cycle
real cameras' pairing thread           4    beside the loop; hands it the newest pair
virtual cameras' renderer              2    stands in for camera hardware, which keeps its
                                            frame rate whatever else the host does
===================================  ====  ==================================================

Every thread of a process that holds a real-time thread is real-time itself, because Python
threads share one interpreter lock and CPython hands it over on request: a real-time thread
that must pass the lock to a normal-priority thread of its process (a control socket waking
up, an fsync thread) waits until the scheduler runs that thread, which behind a busy host's
normal work is milliseconds -- the KRC's cycle slipped by up to 13 ms that way on 2 loaded
cores. Real-time, such a thread runs at once, does its microseconds and sleeps again.

The loop sits below the KRC on purpose: a step takes a few milliseconds of CPU, so above the
KRC it would delay KRC ticks by up to a step whenever both cores are busy (missed answers, FRI
quality below PERFECT); below it, it loses only the KRC's and the FRI thread's few tens of
microseconds per 2 ms cycle.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Iterator

#: SCHED_FIFO priorities of the rig's threads (see the module docstring).
KRC = 20
RIG_SERVICE = 19
FRI = 10
PUBLISH = 10
RELAY = 9
CAMERA_SERVICE = 9
SYNC = 6
LOOP = 5
READER = 4
RENDER = 2

log = logging.getLogger(__name__)


def request_priority(role: str | None, realtime: int | None = None,
                     nice: int | None = None) -> str:
    """Put the calling thread on SCHED_FIFO ``realtime`` if permitted, else at ``nice``.

    Parameters
    ----------
    role : what the thread does, for the log line; None: no log line (a helper thread whose
        main thread reports for the process).
    realtime : SCHED_FIFO priority (1..99), or None to ask for none.
    nice : the fallback nice value of the thread (negative: ahead of normal work), or None.

    Returns
    -------
    What the thread got: ``"SCHED_FIFO <p>"``, ``"nice <n>"`` or ``"normal"``. When SCHED_FIFO
    was asked for and refused, one warning is logged.
    """
    reason = None
    if realtime is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime))
            return f"SCHED_FIFO {realtime}"
        except AttributeError:
            reason = "this platform has no SCHED_FIFO"
        except OSError as error:
            reason = (error.strerror or str(error)) + (
                " (needs root, CAP_SYS_NICE or an rtprio limit)" if error.errno == 1 else "")
    got = "normal"
    if nice is not None:
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            got = f"nice {os.getpriority(os.PRIO_PROCESS, tid)}"
        except (OSError, AttributeError):
            pass
    if reason is not None and role is not None:
        log.warning("%s: SCHED_FIFO %d not granted (%s); running at %s priority, latencies "
                    "may be higher on a busy host", role, realtime, reason, got)
    return got


@contextlib.contextmanager
def raised_priority(role: str | None, realtime: int | None = None,
                    nice: int | None = None) -> Iterator[str]:
    """:func:`request_priority` for the calling thread while the block runs, then its scheduling
    as before (a process that goes on, e.g. a test session, must not start its later children
    at a real-time priority: they would inherit it). Yields what the thread got."""
    tid = threading.get_native_id()
    try:
        before = (os.sched_getscheduler(0), os.sched_getparam(0),
                  os.getpriority(os.PRIO_PROCESS, tid))
    except (AttributeError, OSError):
        before = None
    try:
        yield request_priority(role, realtime, nice)
    finally:
        if before is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, before[0], before[1])
                os.setpriority(os.PRIO_PROCESS, tid, before[2])


def is_realtime(got: str) -> bool:
    """True if :func:`request_priority` returned a SCHED_FIFO grant."""
    return got.startswith("SCHED_FIFO")


def realtime_permitted() -> bool:
    """True if this process may put threads on SCHED_FIFO (tried in a throwaway thread)."""
    granted: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            granted.append(True)
        except (AttributeError, OSError):
            granted.append(False)

    thread = threading.Thread(target=probe, name="realtime-probe")
    thread.start()
    thread.join()
    return granted[0]
