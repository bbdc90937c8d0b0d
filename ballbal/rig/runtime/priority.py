"""The priorities of the rig's threads (asked for through :mod:`ballbal.robot.realtime`).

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
