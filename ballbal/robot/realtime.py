"""Real-time scheduling for the FRI loops: requested, reported, never required.

An FRI answer is due within one cycle (2 ms) of its measurement packet, on a host that also runs
the vision and the controller. Three things delay it, and each has one remedy here:

* **The scheduler.** A thread at normal priority waits for the CPU behind any busy process.
  :func:`request_realtime` puts the calling thread on ``SCHED_FIFO`` (Linux; root, or
  ``CAP_SYS_NICE``, or an ``rtprio`` limit in ``/etc/security/limits.conf``). Where that is not
  permitted (a user's laptop) it logs one line saying so and returns False; the caller runs on
  at normal priority and reports what it got.
* **The interpreter lock.** Python threads of one process take turns on one lock. A thread at
  normal priority that is preempted while it holds the lock stalls a real-time thread of the same
  process for as long as the scheduler keeps it off the CPU (milliseconds behind a busy core):
  give every thread that shares a process with an FRI loop a real-time priority below the loop's
  (:data:`CONTROLLER_PRIORITY`), or run the loop in a process of its own.
* **The garbage collector.** A full collection of a process with many objects (scipy, OpenCV, a
  test session) takes tens of milliseconds and runs in whichever thread allocates.
  :func:`freeze_gc` moves every object alive after start-up out of the collector's reach, so the
  collections that remain only scan what was allocated since (well under 1 ms).
* **The compiler.** A numba kernel compiled (seconds) or loaded from its cache (tens of ms) in a
  real-time thread keeps a core from every normal process for that long: compile and call
  every kernel once before asking for a priority. Once a thread of the process has been granted
  SCHED_FIFO, each compile or cache load (over 5 ms) that happens in a SCHED_FIFO thread logs
  a warning naming the thread and the time it took (:func:`compiles_at_realtime` counts them).

Priorities used by ballbal (higher runs first): the simulated KRC :data:`KRC_PRIORITY`, the FRI
client thread :data:`FRI_PRIORITY`, threads that share a process with the client
:data:`CONTROLLER_PRIORITY`.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
import time
from collections.abc import Iterator

KRC_PRIORITY = 20
FRI_PRIORITY = 10
CONTROLLER_PRIORITY = 5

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
            _watch_compiles()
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


def request_realtime(priority: int, role: str) -> bool:
    """Put the calling thread on ``SCHED_FIFO`` ``priority`` (1..99) if permitted.

    Parameters
    ----------
    priority : SCHED_FIFO priority; higher preempts lower.
    role : what the thread does, for the log line (e.g. ``"FRI client thread"``).

    Returns
    -------
    True if granted. If not, one warning is logged (what was asked, why it was refused) and
    the thread keeps its normal priority.
    """
    return is_realtime(request_priority(role, realtime=priority))


def drop_realtime() -> None:
    """Return the calling thread to normal (``SCHED_OTHER``) scheduling."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def pin_to_cpus(cpus: set[int], role: str) -> bool:
    """Restrict the calling thread (and the threads and processes it starts later) to ``cpus``.

    Returns True if done; otherwise logs one warning and leaves the affinity as it was.
    """
    try:
        os.sched_setaffinity(0, cpus)
    except AttributeError:
        reason = "this platform has no CPU affinity"
    except (OSError, ValueError) as error:
        reason = getattr(error, "strerror", None) or str(error)
    else:
        return True
    log.warning("%s: could not pin to CPUs %s: %s", role, sorted(cpus), reason)
    return False


def freeze_gc() -> int:
    """Collect once, then exempt every object alive now from later collections.

    Call it once, after start-up (imports, configuration, buffers) and before the loop. Objects
    frozen here are never collected: later garbage cycles among them stay in memory (start-up
    objects live for the whole run anyway). Returns the number of objects frozen.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


_compile_watch: list = []  # the listener, once installed
_COMPILE_NOTICED = 0.005  # s: shorter holds of the compiler lock (bookkeeping) are not reported
_compiles_at_realtime = [0]


def compiles_at_realtime() -> int:
    """numba compiles or cache loads seen in SCHED_FIFO threads of this process so far."""
    return _compiles_at_realtime[0]


def _on_fifo() -> bool:
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


def _watch_compiles() -> None:
    """Install (once, if numba is loaded) the listener behind the warning of the docstring."""
    if _compile_watch or "numba" not in sys.modules:
        return
    from numba.core import event

    class _Watch(event.Listener):
        """Times numba's compiler lock (taken to compile or to load a cached kernel)."""

        def __init__(self) -> None:
            self._started = threading.local()

        def on_start(self, _event) -> None:
            depth = getattr(self._started, "depth", 0)
            if depth == 0:
                self._started.at = time.perf_counter() if _on_fifo() else None
            self._started.depth = depth + 1

        def on_end(self, _event) -> None:
            self._started.depth -= 1
            at = getattr(self._started, "at", None)
            held = time.perf_counter() - at if at is not None else 0.0
            if self._started.depth == 0 and held > _COMPILE_NOTICED:
                _compiles_at_realtime[0] += 1
                log.warning("a numba kernel was compiled or loaded in the real-time thread %r "
                            "(%.0f ms at SCHED_FIFO): call it once before raising the priority",
                            threading.current_thread().name, 1e3 * held)

    _compile_watch.append(_Watch())
    event.register("numba:compiler_lock", _compile_watch[0])

