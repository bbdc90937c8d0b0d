"""The camera link: stereo Bayer frames from the virtual rig's process to the loop's process.

Why shared memory: one stereo pair is two 659 x 493 Bayer images, 650 kB. Pushed through a socket
at 50 Hz that is 32 MB/s copied into and out of the kernel in chunks, with the reader's latency
depending on how the kernel schedules the transfer; through shared memory the writer copies each
image once into a ring slot (~0.1 ms) and the reader copies it once out, and only an 8-byte
notification datagram crosses a socket. Frames are stamped with ``time.monotonic()``
(CLOCK_MONOTONIC is system-wide, so both processes read one clock).

Layout of the segment (little endian), created by :class:`CameraLinkWriter` under ``name``:

* a link header (:data:`_LINK`): magic, format version, slot count, image width and height, the
  writer's notification UDP port (127.0.0.1), the writer's pid and the newest published count;
  then (:data:`_ACK`) the reader's acknowledgement: the publications it is done with (-1: no
  reader attached yet);
* ``n_slots`` slots, each a slot header (:data:`_SLOT`) followed by the left and the right image.
  Slot header: ``seq`` (seqlock word), frame index, capture and publish time (s, monotonic),
  flags (:class:`FrameFlag`), and ground truth for tests and analysis only: the ball centre in W
  (NaN when there is no ball) and the plate pose q (5,) at capture.

Torn reads: publication number k goes to slot k mod n_slots. The writer sets the slot's ``seq``
to 2k + 1 (odd: being written), writes header and images, then sets ``seq`` to 2k + 2. The reader
reads ``seq``, copies the slot, reads ``seq`` again and accepts the copy only if both are 2k + 2
for the k it wanted; otherwise the writer overwrote the slot meanwhile and the copy is rejected
(counted in ``torn``). (x86 keeps stores in order; on weakly ordered CPUs the check is
best-effort.)

Notification: the writer binds a UDP socket on 127.0.0.1 (port in the link header). A reader
binds its own, sends a subscribe datagram, and then ``read(timeout)`` blocks in ``select`` on
its socket instead of polling; the writer sends each subscriber the published count after every
frame and forgets a subscriber whose socket is gone.

Acknowledgement (what a lockstep rig waits for, :mod:`ballbal.rig.virtual.lockstep`): a reader
writes how many publications it has taken when it attaches and at every
:meth:`CameraLinkReader.read` (a new read means the caller is done with the frames read before: its
step on them is over) and sends the writer's socket a datagram;
:meth:`CameraLinkWriter.wait_acknowledged` waits for it. A real-time writer never waits, and the
words cost the reader a store and a datagram per read. A slot flagged :attr:`FrameFlag.MISSING`
carries no frame, only its time (a lockstep rig's frame that never came, so that the loop steps
without one then); readers return None for it.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from dataclasses import dataclass
from enum import IntFlag
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from ballbal.errors import UserError
from ballbal.vision.render import GC655C_SIZE
from ballbal.vision.sources import Frame, StereoPair

MAGIC = 0x42424C4B  # "BBLK"
VERSION = 2
#: Link header: magic, version, n_slots, width, height, notify port, writer pid, published count.
_LINK = struct.Struct("<IIIIIIiQ")
#: Slot header: seq, index, capture time, publish time, flags, ball centre (3), plate pose (5).
_SLOT = struct.Struct("<QQddI4x3d5d")
#: The reader's acknowledgement (int64) after the link header.
_ACK = struct.Struct("<q")
_ACK_OFFSET = 40
_ACK_NOTE = b"ack"
_SUBSCRIBE = b"subscribe"
_NOTE = struct.Struct("<Q")


class FrameFlag(IntFlag):
    """What happened to a frame (a set of bits in the slot header)."""

    NONE = 0
    DROPPED_LEFT = 1
    DROPPED_RIGHT = 2
    OUTLIER = 4  #: the ball was drawn somewhere else than where it is
    NO_BALL = 8  #: no ball in the scene (not placed yet, removed, fallen off)
    MISSING = 16  #: no frame at all: the slot holds a lockstep rig's frame time only


@dataclass(frozen=True)
class StereoFrame:
    """One stereo frame read from the link; compatible with :class:`vision.sources.StereoPair`.
    The real rig's cameras hand the loop the same (:mod:`ballbal.rig.runtime.camera_pairs`: capture
    time from the cameras or the recording, no ground truth).

    Attributes
    ----------
    index : frame index (the cameras' counter; gaps are frames that never arrived).
    capture_time, publish_time : s, ``time.monotonic()``: mid-exposure and hand-over to the link.
    left, right : the two images as :class:`~ballbal.vision.sources.Frame` ((493, 659) uint8
        Bayer RGGB, timestamp = capture time), or None when that camera dropped the frame.
    flags : :class:`FrameFlag`.
    ball_world : (3,) true ball centre in W, or None (ground truth: tests and analysis only).
    plate_pose : (5,) true plate pose q at capture (ground truth).
    """

    index: int
    capture_time: float
    publish_time: float
    left: Frame | None
    right: Frame | None
    flags: FrameFlag
    ball_world: np.ndarray | None
    plate_pose: np.ndarray

    @property
    def timestamp(self) -> float:
        """Capture time, s (as :attr:`StereoPair.timestamp`)."""
        return self.capture_time

    def pair(self) -> StereoPair | None:
        """The two frames as a :class:`StereoPair`, or None if a camera dropped the frame."""
        if self.left is None or self.right is None:
            return None
        return StereoPair(self.left, self.right)


def _layout(n_slots: int, width: int, height: int) -> tuple[int, int, int]:
    """(image bytes, slot stride, total size) of a link."""
    image = width * height
    stride = _SLOT.size + 2 * image
    stride += -stride % 64
    return image, stride, 64 + n_slots * stride


class CameraLinkWriter:
    """Creates the link ``name`` and publishes stereo frames into it (the rig's side).

    Parameters
    ----------
    name : shared-memory name (unique on the machine); an existing segment of that name is an
        error (``FileExistsError``).
    n_slots : ring length; a reader more than ``n_slots`` frames behind loses the oldest.
    image_size : (width, height) px.
    clock : monotonic clock for the publish time.
    """

    def __init__(self, name: str, n_slots: int = 8, image_size: tuple[int, int] = GC655C_SIZE,
                 clock=time.monotonic) -> None:
        if n_slots < 2:
            raise ValueError(f"n_slots must be >= 2, got {n_slots}")
        self.name, self.n_slots, self.image_size, self._clock = name, n_slots, image_size, clock
        width, height = image_size
        self._image, self._stride, size = _layout(n_slots, width, height)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(("127.0.0.1", 0))
        self._socket.setblocking(False)
        self._subscribers: set[tuple[str, int]] = set()
        self._shm = shared_memory.SharedMemory(name, create=True, size=size)
        self._buf = self._shm.buf
        self._count = 0
        self._write_link_header()
        _ACK.pack_into(self._buf, _ACK_OFFSET, -1)

    def _write_link_header(self) -> None:
        width, height = self.image_size
        _LINK.pack_into(self._buf, 0, MAGIC, VERSION, self.n_slots, width, height,
                        self._socket.getsockname()[1], os.getpid(), self._count)

    @property
    def published(self) -> int:
        """Frames published so far."""
        return self._count

    @property
    def acknowledged(self) -> int:
        """Publications the reader is done with (-1: no reader has attached yet)."""
        return _ACK.unpack_from(self._buf, _ACK_OFFSET)[0]

    def wait_acknowledged(self, count: int, timeout: float, stop=None) -> bool:
        """Wait until the reader is done with ``count`` publications (``count`` 0: until one
        attaches), for up to ``timeout`` s of wall time, or until ``stop`` (an Event) is set;
        True if it is."""
        deadline = time.monotonic() + timeout
        while self.acknowledged < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (stop is not None and stop.is_set()):
                return False
            select.select((self._socket,), (), (), min(remaining, 0.05))
            self._take_subscriptions()
        return True

    def publish(self, index: int, capture_time: float, left: np.ndarray | None,
                right: np.ndarray | None, flags: FrameFlag = FrameFlag.NONE,
                ball_world: np.ndarray | None = None,
                plate_pose: np.ndarray = np.zeros(5)) -> float:
        """Write one frame into the next slot and notify the readers; returns the publish time.

        ``left``/``right`` are (height, width) uint8 or None (that camera dropped the frame; its
        flag is set here).
        """
        k = self._count
        base = 64 + (k % self.n_slots) * self._stride
        struct.pack_into("<Q", self._buf, base, 2 * k + 1)
        width, height = self.image_size
        offset = base + _SLOT.size
        for image, flag in ((left, FrameFlag.DROPPED_LEFT), (right, FrameFlag.DROPPED_RIGHT)):
            if image is None:
                flags |= flag
            else:
                if image.shape != (height, width) or image.dtype != np.uint8:
                    raise ValueError(f"images must be ({height}, {width}) uint8, got "
                                     f"{image.shape} {image.dtype}")
                np.frombuffer(self._buf, np.uint8, self._image, offset)[:] = image.reshape(-1)
            offset += self._image
        ball = np.full(3, np.nan) if ball_world is None else np.asarray(ball_world, float)
        published = self._clock()
        _SLOT.pack_into(self._buf, base, 2 * k + 1, index, capture_time, published, int(flags),
                        *ball, *np.asarray(plate_pose, float))
        struct.pack_into("<Q", self._buf, base, 2 * k + 2)
        self._count = k + 1
        struct.pack_into("<Q", self._buf, _LINK.size - 8, self._count)
        self._notify()
        return published

    def _take_subscriptions(self) -> None:
        """Take the subscriptions (and drop the acknowledgement notes) that came."""
        while True:
            try:
                data, address = self._socket.recvfrom(64)
            except (BlockingIOError, ConnectionError):
                return
            if data == _SUBSCRIBE:
                self._subscribers.add(address)

    def _notify(self) -> None:
        self._take_subscriptions()
        note = _NOTE.pack(self._count)
        for address in list(self._subscribers):
            try:
                self._socket.sendto(note, address)
            except OSError:
                self._subscribers.discard(address)

    def close(self) -> None:
        """Remove the link (readers attached keep their mapping until they close); removed
        also while a view of it is still held (unmapped when that goes)."""
        self._buf = None
        try:
            self._shm.close()
        except BufferError:
            pass
        finally:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
            self._socket.close()

    def __enter__(self) -> CameraLinkWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def attach_shared_memory(name: str) -> shared_memory.SharedMemory:
    """Attach to an existing segment without owning it: Python < 3.13 registers an attached
    segment with this process' resource tracker, which would remove it when this process ends."""
    shm = shared_memory.SharedMemory(name)
    try:
        resource_tracker.unregister(shm._name, "shared_memory")
    except Exception:  # the tracker's internals differ between versions
        pass
    return shm


class CameraLinkReader:
    """Attaches to the link ``name`` and reads its frames in order (the loop's side).

    ``read(timeout)`` returns the oldest frame not read yet that is still in the ring (frames
    overwritten before they were read are counted in ``skipped``), waiting up to ``timeout`` s for
    one; ``latest()`` the newest frame without waiting. A torn copy is rejected and counted in
    ``torn``. A :attr:`FrameFlag.MISSING` slot is read as None (counted in ``missing``): no frame
    came then. Each ``read`` first acknowledges the frames read so far (module docstring).
    Raises ``FileNotFoundError`` if no writer has created ``name``.

    Parameters
    ----------
    name : the link's shared-memory name.
    clock : monotonic clock for the timeouts (a lockstep rig's virtual clock: it moves only
        while the rig ticks).
    stall_timeout : s of wall time after which a ``read`` that got nothing gives up with a
        one-line :class:`~ballbal.errors.UserError` (a lockstep rig that stopped would
        otherwise hold the virtual clock, and the read, for ever); None: never.
    """

    def __init__(self, name: str, clock=time.monotonic,
                 stall_timeout: float | None = None) -> None:
        self.name, self._clock, self.stall_timeout = name, clock, stall_timeout
        self._shm = attach_shared_memory(name)
        magic, version, self.n_slots, width, height, port, self.writer_pid, _ = _LINK.unpack_from(
            self._shm.buf, 0)
        if magic != MAGIC or version != VERSION:
            self._shm.close()
            raise ValueError(f"shared memory {name!r} is not a ballbal camera link v{VERSION}")
        self.image_size = (width, height)
        self._image, self._stride, _ = _layout(self.n_slots, width, height)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(("127.0.0.1", 0))
        self._socket.setblocking(False)
        self._writer = ("127.0.0.1", port)
        self._socket.sendto(_SUBSCRIBE, self._writer)
        self._next = self.published  # frames published before attaching are not read
        self.read_count = 0
        self.skipped = 0
        self.torn = 0
        self.missing = 0
        self._acknowledge()

    def _acknowledge(self) -> None:
        """Tell the writer the publications taken so far are done with."""
        if _ACK.unpack_from(self._shm.buf, _ACK_OFFSET)[0] != self._next:
            _ACK.pack_into(self._shm.buf, _ACK_OFFSET, self._next)
            try:
                self._socket.sendto(_ACK_NOTE, self._writer)
            except OSError:  # the writer is gone: nobody waits
                pass

    @property
    def published(self) -> int:
        """Frames the writer has published so far."""
        return struct.unpack_from("<Q", self._shm.buf, _LINK.size - 8)[0]

    def _copy(self, k: int) -> StereoFrame | None:
        """Frame number k from its slot, or None if it is torn or already overwritten."""
        base = 64 + (k % self.n_slots) * self._stride
        buf = self._shm.buf
        seq = struct.unpack_from("<Q", buf, base)[0]
        if seq != 2 * k + 2:
            return None
        header = _SLOT.unpack_from(buf, base)
        width, height = self.image_size
        images = np.frombuffer(buf, np.uint8, 2 * self._image, base + _SLOT.size).copy()
        if struct.unpack_from("<Q", buf, base)[0] != seq:
            self.torn += 1
            return None
        _, index, capture, publish, flags, *truth = header
        flags = FrameFlag(flags)
        left, right = (None if flags & drop else Frame(img.reshape(height, width), capture, index)
                       for img, drop in ((images[:self._image], FrameFlag.DROPPED_LEFT),
                                         (images[self._image:], FrameFlag.DROPPED_RIGHT)))
        ball = np.array(truth[:3])
        return StereoFrame(index, capture, publish, left, right, flags,
                           None if np.isnan(ball).any() else ball, np.array(truth[3:]))

    def _take(self) -> StereoFrame | None:
        """The next unread frame if one is published (skipping overwritten ones), else None."""
        while True:
            newest = self.published
            if self._next >= newest:
                return None
            if newest - self._next > self.n_slots - 1:  # fell behind: those are overwritten
                self.skipped += newest - (self.n_slots - 1) - self._next
                self._next = newest - (self.n_slots - 1)
            frame = self._copy(self._next)
            if frame is None:
                if self.published == newest:  # torn without a newer frame: should not happen
                    self.skipped += 1
                    self._next += 1
                continue
            self._next += 1
            self.read_count += 1
            return frame

    def read(self, timeout: float | None = 0.1) -> StereoFrame | None:
        """The next frame in order, waiting up to ``timeout`` s (None: forever); None on timeout
        or for a missing frame."""
        self._acknowledge()
        deadline = None if timeout is None else self._clock() + timeout
        stalled = None if self.stall_timeout is None else time.monotonic() + self.stall_timeout
        while True:
            self._drain_notes()
            frame = self._take()
            if frame is not None:
                return self._present(frame)
            remaining = None if deadline is None else deadline - self._clock()
            if remaining is not None and remaining <= 0:
                return None
            if stalled is not None:
                left = stalled - time.monotonic()
                if left <= 0:
                    raise UserError(f"camera link {self.name}: no frame for "
                                    f"{self.stall_timeout:g} s; the virtual rig stopped")
                remaining = left if remaining is None else min(remaining, left)
            select.select((self._socket,), (), (), remaining)

    def latest(self) -> StereoFrame | None:
        """The newest published frame (skipping any unread older ones), or None if none is new."""
        self._drain_notes()
        newest = self.published
        if self._next < newest - 1:
            self.skipped += newest - 1 - self._next
            self._next = newest - 1
        frame = self._take()
        return None if frame is None else self._present(frame)

    def _present(self, frame: StereoFrame) -> StereoFrame | None:
        if frame.flags & FrameFlag.MISSING:
            self.missing += 1
            return None
        return frame

    def _drain_notes(self) -> None:
        while True:
            try:
                self._socket.recv(64)
            except (BlockingIOError, ConnectionError):
                return

    def pairs(self, timeout: float = 1.0):
        """Yield :class:`StereoPair` objects of complete frames until none comes for ``timeout``."""
        while (frame := self.read(timeout)) is not None:
            pair = frame.pair()
            if pair is not None:
                yield pair

    def fileno(self) -> int:
        """The notification socket (readable when a frame may be new), for ``select``."""
        return self._socket.fileno()

    def close(self) -> None:
        """Detach from the link."""
        self._socket.close()
        try:
            self._shm.close()
        except BufferError:  # a returned Frame still views the buffer: never, frames are copies
            pass

    def __enter__(self) -> CameraLinkReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
