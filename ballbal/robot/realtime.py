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

Priorities used by ballbal (higher runs first): the simulated KRC :data:`KRC_PRIORITY`, the FRI
client thread :data:`FRI_PRIORITY`, threads that share a process with the client
:data:`CONTROLLER_PRIORITY`.
"""

from __future__ import annotations

import gc
import logging
import os

KRC_PRIORITY = 20
FRI_PRIORITY = 10
CONTROLLER_PRIORITY = 5

log = logging.getLogger(__name__)


def request_realtime(priority: int, role: str) -> bool:
    """Put the calling thread on ``SCHED_FIFO`` ``priority`` (1..99) if permitted.

    Parameters
    ----------
    priority : SCHED_FIFO priority; higher preempts lower.
    role : what the thread does, for the log line (e.g. ``"FRI client"``).

    Returns
    -------
    True if granted. If not, one warning is logged (what was asked, why it was refused) and
    the thread keeps its normal priority.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except AttributeError:
        reason = "this platform has no SCHED_FIFO"
    except OSError as error:
        reason = error.strerror or str(error)
        if error.errno == 1:  # EPERM
            reason += " (needs root, CAP_SYS_NICE or an rtprio limit)"
    else:
        return True
    log.warning("%s: real-time priority SCHED_FIFO %d not granted: %s; running at normal "
                "priority (answers may be late on a busy host)", role, priority, reason)
    return False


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
