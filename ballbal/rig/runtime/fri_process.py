"""The FRI client in a process of its own for ``ballbal run``: no interpreter lock shared
with vision.

Why a process: in one Python process the FRI thread needs the interpreter lock to answer, and
the loop thread holds it for the pure-Python parts of vision and estimation. On a busy machine
the operating system preempts the loop thread *while it holds the lock*, and the FRI thread,
although real-time, waits: answers come late, the KRC's quality drops. In a process of its own
the FRI thread (SCHED_FIFO when permitted, as in :class:`~ballbal.robot.fri_thread.FriClient`)
shares the lock only with this module's small relay thread, also real-time and asleep but for a
few microseconds per millisecond.

The two processes share one block of memory (:class:`_Block`, float64 words):

- the target pose, written by the loop under a sequence word (odd while writing). The FRI
  thread itself takes it into the session when a KRC packet arrives, before it computes the
  answer (:class:`~ballbal.rig.runtime.fri_tap.FriTap`'s ``on_packet``), so a new target rides on
  the very next answer: the frame -> command latency gains nothing from the hand-over but the wait
  for that packet (at most one FRI cycle), where a relay thread polling every ``relay_period`` added
  up to that period and its scheduling delay on top. The FRI thread never waits for the loop: a
  target caught mid-write is taken at the next packet;
- the latest feedback (time, state, quality, power, commanding, KRL slots, measured and sent
  frames), written by the relay under a sequence word, read by the loop without locks. The
  relay wakes when the FRI thread has sent an answer (an event set by ``FriTap``), so it
  runs in the gap before the next KRC packet, once per packet, instead of polling (a relay
  polling every 0.5 ms took a fifth of a core and could hold the lock when a packet came);
- requests (command mode, monitor mode, stop) as counters;
- the :class:`~ballbal.rig.runtime.fri_tap.FriTap` ring of every answer (receive time, send time,
  cartPos), drained by the loop into ``fri.csv``.

:class:`FriProcess` is the loop's side: ``set_target_pose``, ``feedback``, ``statistics``,
``request_command_mode``/``request_monitor_mode``, ``wait_for``, ``stop``, and ``tap`` (the
ring's reader). The child watches its parent and stops when the parent dies.

Lifetime of the block. The loop's side creates it and removes it in ``stop`` (also after a
failed start). A parent killed outright (``kill -9``) removes nothing: its child, seeing the
end of file on its pipe or a new parent pid, removes the block itself and exits with status 0,
printing nothing (no traceback, no resource-tracker warning of a leaked segment). Ctrl-C is
the loop's: the child ignores SIGINT and is stopped by the loop in order.

Lockstep (``clock``: the name of a :class:`~ballbal.rig.virtual.lockstep.LockstepClock`): the
child's clock is the rig's virtual one, and what the relay does at its own pace the FRI thread does
at each packet instead (:class:`_Requests` when a packet arrives, the feedback published just before
the answer leaves, see ``FriTap(lockstep=True)``), so that the rig, going on once it has the
answer, finds them done: the loop's step lands between two determined packets. The relay then
only watches the parent and answers for the statistics. The child removes the clock with its
block when orphaned.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from ballbal.rig.runtime.fri_tap import ROW_WIDTH, FriTap
from ballbal.rig.runtime.priority import RELAY
from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_records import Feedback, Statistics

RING = 8192
# word offsets in the control block
_TARGET_SEQ, _TARGET = 0, slice(1, 6)
_REQUEST_START, _REQUEST_STOP, _STOP = 6, 7, 8
_FB_SEQ, _FB_TIME, _FB_STATE, _FB_QUALITY, _FB_POWER, _FB_COMMANDING = 10, 11, 12, 13, 14, 15
_FB_STATUS, _FB_FAULT, _FB_VALID, _FB_ROBOT = 16, 17, 18, 19  # robot: control * 65536 + error
_FB_MSR, _FB_SENT, _START_FRAME = slice(20, 32), slice(32, 44), slice(44, 56)
_START_VALID, _REALTIME, _COUNT = 56, 57, 58
_CONTROL_WORDS = 64


class _Block:
    """Views of the shared block: control words (64,), the tap ring (RING, 15), its counter."""

    def __init__(self, shm: shared_memory.SharedMemory) -> None:
        self.shm = shm
        self.control = np.ndarray((_CONTROL_WORDS,), np.float64, shm.buf, 0)
        self.count = np.ndarray((1,), np.int64, shm.buf, 8 * _COUNT)
        self.ring = np.ndarray((RING, ROW_WIDTH), np.float64, shm.buf, 8 * _CONTROL_WORDS)

    @staticmethod
    def size() -> int:
        return 8 * (_CONTROL_WORDS + RING * ROW_WIDTH)


def _read_consistent(control: np.ndarray, seq: int, part: slice | int) -> Any:
    """A copy of ``control[part]`` written under the sequence word ``seq`` (retried if torn)."""
    while True:
        before = control[seq]
        value = control[part].copy() if isinstance(part, slice) else control[part]
        if before == control[seq] and int(before) % 2 == 0:
            return value


class _Requests:
    """Requests (command mode, monitor mode) counted in the block, handed to the session."""

    def __init__(self, control: np.ndarray) -> None:
        self._c = control
        self._seen = {_REQUEST_START: 0.0, _REQUEST_STOP: 0.0}
        self.session: Any = None

    def __call__(self) -> None:
        for word, seen in self._seen.items():
            if self._c[word] != seen:
                self._seen[word] = self._c[word]
                if word == _REQUEST_START:
                    self.session.request_command_mode()
                else:
                    self.session.request_monitor_mode()


class _TargetTaker:
    """The FRI thread's side of the target hand-over (see the module docstring): a new target
    in the block goes to the session; one caught mid-write waits for the next packet."""

    def __init__(self, control: np.ndarray) -> None:
        self._c = control
        self._seen = 0.0
        self.session: Any = None

    def __call__(self) -> None:
        c = self._c
        seq = c[_TARGET_SEQ]
        if seq == self._seen or int(seq) % 2 or self.session is None:
            return
        pose = c[_TARGET].copy()
        if c[_TARGET_SEQ] != seq:  # overwritten while copied
            return
        self._seen = seq
        self.session.set_target_pose(pose)


def _serve(name: str, local: tuple[str, int], peer: tuple[str, int | None], limits: dict,
           ramp_time: float, relay_period: float, parent: int, conn,
           clock_name: str | None = None) -> None:
    """The child: the FRI client on a UDP transport (taking targets at each packet), and the
    relay of requests and feedback to the shared block, until a stop request or the death of
    the parent (then it also removes the block, see the module docstring); ``clock_name``:
    in lockstep on that clock."""
    from ballbal.robot.fri_records import ClientConfig
    from ballbal.robot.fri_thread import FriClient, raise_to_realtime
    from ballbal.robot.limits import CartesianLimits
    from ballbal.robot.transport import UdpTransport

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    shm = shared_memory.SharedMemory(name)  # the parent's resource tracker owns it (spawn)
    try:
        transport = UdpTransport(local, peer=peer)
    except (OSError, ValueError) as error:
        _release(shm, orphaned=not _tell(conn, ("error", str(error))))
        return
    if not _tell(conn, ("port", transport.local_address[1])):
        transport.close()
        _release(shm, orphaned=True)
        return
    block = _Block(shm)
    c = block.control
    lockstep = None
    if clock_name is not None:
        from ballbal.rig.virtual.lockstep import LockstepClock

        lockstep = LockstepClock(clock_name, attach=shared_memory.SharedMemory)
    clock = time.monotonic if lockstep is None else lockstep.now
    taker, requests = _TargetTaker(c), _Requests(c)
    answered = threading.Event()
    holder: dict[str, Any] = {}

    def publish() -> None:
        session = holder["client"].session  # before the start frame: it is set on entry
        _publish(c, session.feedback(), session.start_frame, holder["client"].realtime)

    def at_packet() -> None:
        requests()
        taker()

    tap = FriTap(transport, clock, ring=block.ring, count=block.count,
                 on_packet=taker if lockstep is None else at_packet,
                 on_sent=answered.set if lockstep is None else publish,
                 lockstep=lockstep is not None)
    config = ClientConfig(limits=CartesianLimits(**limits), ramp_time=ramp_time)
    client = holder["client"] = FriClient(tap, config, clock=clock)
    session = taker.session = requests.session = client.session
    client.start()
    raise_to_realtime(priority=RELAY)  # the relay: never preempted while it holds the lock
    orphaned = False
    try:
        while c[_STOP] == 0:
            if os.getppid() != parent:
                orphaned = True
                break
            answered.wait(relay_period)  # woken by each answer; requests at least this often
            answered.clear()
            if lockstep is None:
                requests()
                publish()
            if conn.poll() and not _answer_statistics(conn, session):
                orphaned = True
                break
    finally:
        client.stop()
        transport.close()
        del block, c, taker, requests, tap, client, session, holder
        if lockstep is not None:
            lockstep.close(unlink=orphaned)
        _release(shm, orphaned)


def _tell(conn, message: tuple) -> bool:
    """Send ``message`` to the parent; False if the parent is gone."""
    try:
        conn.send(message)
    except OSError:  # a broken pipe: the parent died
        return False
    return True


def _answer_statistics(conn, session: Any) -> bool:
    """Answer the parent's request for the session's statistics; False if the parent is gone
    (the end of file on the pipe that made it readable)."""
    try:
        conn.recv()
    except (EOFError, OSError):
        return False
    return _tell(conn, ("statistics", dataclasses.asdict(session.statistics())))


def _release(shm: shared_memory.SharedMemory, orphaned: bool) -> None:
    """Detach the child from the block; an orphan, the last one using it, also removes it."""
    shm.close()
    if orphaned:
        try:
            shm.unlink()
        except FileNotFoundError:
            pass


def _publish(c: np.ndarray, feedback: Feedback | None, start_frame: Any, realtime: bool) -> None:
    c[_REALTIME] = float(realtime)
    if start_frame is not None and c[_START_VALID] == 0:
        c[_START_FRAME] = np.asarray(start_frame).ravel()
        c[_START_VALID] = 1.0
    if feedback is None:
        return
    c[_FB_SEQ] += 1
    c[_FB_TIME], c[_FB_STATE], c[_FB_QUALITY] = feedback.time, feedback.state, feedback.quality
    c[_FB_POWER], c[_FB_COMMANDING] = feedback.power, float(feedback.commanding)
    c[_FB_STATUS], c[_FB_FAULT] = feedback.krl_status, feedback.fault
    c[_FB_ROBOT] = feedback.control * 65536 + feedback.drive_error
    c[_FB_MSR], c[_FB_SENT] = feedback.msr_frame.ravel(), feedback.sent_frame.ravel()
    c[_FB_VALID] = 1.0
    c[_FB_SEQ] += 1


class FriProcess:
    """The FRI client running in a child process (see the module docstring).

    Parameters
    ----------
    local : (host, port) the client binds (port 0: any free one, see ``port``).
    peer : (host, port or None) of the KRC.
    limits : the Cartesian limits every command passes.
    ramp_time : s of the velocity ramp after entering command mode.
    relay_period : s between relays of requests and feedback when no KRC packet comes (with
        packets, the relay follows each answer; targets never wait for the relay).
    timeout : s to wait for the child to bind its port.
    clock : the name of a :class:`~ballbal.rig.virtual.lockstep.LockstepClock`: run in lockstep
        on it (the module docstring); None: real time.
    """

    def __init__(self, local: tuple[str, int], peer: tuple[str, int | None], limits: Any,
                 ramp_time: float = 0.5, relay_period: float = 0.005,
                 timeout: float = 30.0, clock: str | None = None) -> None:
        self._shm = shared_memory.SharedMemory(create=True, size=_Block.size())
        self._block = _Block(self._shm)
        self._block.control[:] = 0.0
        self._block.count[0] = 0
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self.process = context.Process(
            target=_serve, name="ballbal-fri", daemon=True,
            args=(self._shm.name, local, peer, dataclasses.asdict(limits), ramp_time,
                  relay_period, os.getpid(), child, clock))
        self.process.start()
        if not self._conn.poll(timeout):
            self.stop()
            raise RuntimeError(f"the FRI process did not start within {timeout} s")
        kind, value = self._conn.recv()
        if kind == "error":
            self.stop()
            raise OSError(value)
        self.port = int(value)
        self.tap = _RingReader(self._block)

    # -- the loop's side --------------------------------------------------------------------------

    def set_target_pose(self, pose: np.ndarray) -> bool:
        """Hand the session a target plate pose (5,); False (not sent) if not finite."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (5,) or not np.isfinite(pose).all():
            return False
        c = self._block.control
        c[_TARGET_SEQ] += 1
        c[_TARGET] = pose
        c[_TARGET_SEQ] += 1
        return True

    def feedback(self) -> Feedback | None:
        """The latest feedback the relay published, or None before the first packet."""
        from ballbal.robot import limits as lim

        c = self._block.control
        if c[_FB_VALID] == 0:
            return None
        words = _read_consistent(c, _FB_SEQ, slice(_FB_TIME, _FB_SENT.stop))
        get = lambda index: words[index - _FB_TIME]  # noqa: E731
        control, drive_error = divmod(int(get(_FB_ROBOT)), 65536)
        msr = words[_FB_MSR.start - _FB_TIME:_FB_MSR.stop - _FB_TIME].reshape(3, 4)
        sent = words[_FB_SENT.start - _FB_TIME:_FB_SENT.stop - _FB_TIME].reshape(3, 4)
        return Feedback(time=float(get(_FB_TIME)), state=fp.FriState(int(get(_FB_STATE))),
                        quality=fp.FriQuality(int(get(_FB_QUALITY))), power=int(get(_FB_POWER)),
                        control=control, drive_error=drive_error,
                        msr_frame=msr, msr_pose=lim.pose_from_frame(msr), sent_frame=sent,
                        commanding=bool(get(_FB_COMMANDING)), krl_status=int(get(_FB_STATUS)),
                        fault=int(get(_FB_FAULT)))

    @property
    def start_frame(self) -> np.ndarray | None:
        """(3, 4) the commanded pose at the first entry into command mode, or None."""
        c = self._block.control
        return c[_START_FRAME].reshape(3, 4).copy() if c[_START_VALID] else None

    @property
    def realtime(self) -> bool:
        """The FRI thread runs SCHED_FIFO."""
        return bool(self._block.control[_REALTIME])

    def request_command_mode(self) -> None:
        self._block.control[_REQUEST_START] += 1

    def request_monitor_mode(self) -> None:
        self._block.control[_REQUEST_STOP] += 1

    def statistics(self, timeout: float = 1.0) -> Statistics | None:
        """The session's counters (asked of the child), or None if it does not answer."""
        if not self.process.is_alive():
            return None
        self._conn.send("statistics")
        if not self._conn.poll(timeout):
            return None
        return Statistics(**self._conn.recv()[1])

    def wait_for(self, predicate: Callable[[Feedback], bool], timeout: float) -> bool:
        """Poll the feedback every ms until ``predicate(feedback)`` or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            feedback = self.feedback()
            if feedback is not None and predicate(feedback):
                return True
            if not self.process.is_alive():
                return False
            time.sleep(0.001)
        return False

    def stop(self, timeout: float = 3.0) -> None:
        """Stop the child (it stops its FRI thread and closes the socket), free the block."""
        if self._shm is None:
            return
        self._block.control[_STOP] = 1.0
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout)
        self.tap = None
        del self._block
        shm, self._shm = self._shm, None
        try:
            shm.close()
        except BufferError:  # a view of the block still held: it is unmapped when that goes
            pass
        finally:
            shm.unlink()


class _RingReader:
    """The loop's view of the child's ``FriTap`` ring (``rows``)."""

    def __init__(self, block: _Block) -> None:
        self._ring, self._count = block.ring, block.count

    @property
    def written(self) -> int:
        return int(self._count[0])

    def rows(self, start: int) -> tuple[int, np.ndarray]:
        end = self.written
        start = max(start, end - RING)
        return end, self._ring[np.arange(start, end) % RING].copy()
