"""Lockstep: the virtual rig owns the clock, and waits for the loop.

In real time the virtual rig, the FRI client and the loop are three processes that each keep up
with ``time.monotonic`` on their own; on a busy 2-core host they cannot, and a run judged on a
host that stalled is a run judged on the host. In lockstep (``ballbal run --lockstep``,
``ballbal virtual-rig --lockstep``; the software-in-the-loop lockstep of PX4 with Gazebo) the
rig keeps a virtual time t_v = k * cycle (k: the KRC's tick) and the other two wait for it:

* per tick the rig first publishes the camera slots due at t_v (a frame, or a slot flagged
  :attr:`~ballbal.rig.virtual.camera_link.FrameFlag.MISSING` when the cameras delivered nothing:
  a blackout, both images dropped) and waits until the loop has *finished its step* on each
  (the loop's next :meth:`~ballbal.rig.virtual.camera_link.CameraLinkReader.read` says so); then
  sends the KRC's measurement packet k and waits for its answer (a packet the rig's own FRI loss
  drops is not waited for); then advances the ball by one cycle;
* the waits are wall time with generous timeouts (counted: a run that needed one is no longer
  deterministic), nothing else in the rig sleeps: a 20 s run takes what its CPU takes;
* the code path is that of a real-time run: the same FRI client and codec over UDP on
  127.0.0.1, the same camera link, loop, supervisor and journal; only clocks and pacing differ.

One clock. :class:`LockstepClock` is a shared-memory word holding t_v, written by the rig
before each tick's work and read by the loop (steps, supervisor, journal, events, the camera
link reader's timeouts) and by the FRI client's process (its feedback times, its statistics,
its target time-outs). ``ballbal run`` creates it before it starts the FRI client, which must
be up before the rig, and names it to both; a rig started alone creates its own and names it
in its ready line.

Determinism. A lockstep run is a function of its experiment and seed: two runs give the same
journal byte for byte but for :data:`TIMING_COLUMNS` (CPU time, not a clock's). What makes it
so: the loop's step and its FRI target land between two known packets (the FRI thread takes
targets and requests when a packet arrives, and publishes its feedback before it answers);
the rig's random draws follow its ticks and frames; control messages (pushes, faults) act at
the tick the rig is waiting at, which is the step of the loop that sent them; the loop's set-up
waits count frames (``run``'s ``_wait_for_feedback``) instead of wall time. What the virtual
clock cannot measure reads 0: the loop's latencies (``t_vision``, ``t_command`` equal ``t``),
the FRI answer's turnaround (``fri.csv``'s ``t_recv`` equals its ``t_send``); the FRI client's
wake-up delays come from the kernel's stamps and stay wall time (in the run's end event, with
the lateness counts that follow from them, not in the journals); ``fri.csv``'s ``t_arrival``
is NaN.
"""

from __future__ import annotations

import os
import time
from multiprocessing import shared_memory

import numpy as np

#: Journal (``journal.csv``) columns that differ between two lockstep runs of one seed.
TIMING_COLUMNS = ("cpu_step",)
#: Wall time (s) the rig waits for the loop to finish a step on a frame (minutes: on a cold
#: compiled-code cache the loop's first frames compile the vision's kernels), and for an FRI
#: answer (nothing compiles there). A rig whose loop died stops with it (it watches its parent).
STEP_TIMEOUT = 300.0
ANSWER_TIMEOUT = 10.0


class LockstepClock:
    """The virtual time of a lockstep run, s, in 8 bytes of shared memory (one writer: the rig).

    Parameters
    ----------
    name : attach to this clock; None creates one (the creator removes it in :meth:`close`).
    attach : how to attach to ``name``; None (default): without registering it with this
        process' resource tracker (:func:`~ballbal.rig.virtual.camera_link.attach_shared_memory`); a
        child sharing its creator's tracker (``multiprocessing`` spawn, the FRI client's
        process, which imports no vision for it) attaches plainly.
    """

    def __init__(self, name: str | None = None, attach=None) -> None:
        self._owner = name is None
        if name is None:
            name = f"ballbal-clock-{os.getpid()}-{time.monotonic_ns() % 10**9}"
            self._shm = shared_memory.SharedMemory(name, create=True, size=8)
        else:
            if attach is None:
                from ballbal.rig.virtual.camera_link import attach_shared_memory as attach
            self._shm = attach(name)
        self.name = name
        self._time = np.ndarray((1,), np.float64, self._shm.buf, 0)
        if self._owner:
            self._time[0] = 0.0

    def now(self) -> float:
        """The virtual time, s (an aligned 8-byte word: read whole)."""
        return float(self._time[0])

    def set(self, t: float) -> None:
        """Move the clock to ``t`` s (the rig, before each tick's work)."""
        self._time[0] = t

    def close(self, unlink: bool = False) -> None:
        """Detach; the creator (or ``unlink``: an orphan, the last user) also removes it."""
        del self._time
        try:
            self._shm.close()
        except BufferError:  # a float read from it is a copy: should not happen
            pass
        if self._owner or unlink:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> LockstepClock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
