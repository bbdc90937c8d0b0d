"""The FRI thread's record of every answer it sends: :class:`FriTap`, and its row layout.

A tap wraps the FRI client's transport inside the FRI thread. Each answer becomes one float64
row of a ring: receive time, send time, the ``cartPos`` sent, arrival time (columns
:data:`RECV`, :data:`SEND`, :data:`CART`, :data:`ARRIVAL`; named :data:`FRI_COLUMNS` in
``fri.csv``). ``ballbal run`` keeps the ring in memory shared with the loop
(:mod:`ballbal.rig.runtime.fri_process`), which drains it into ``fri.csv`` every frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ballbal.robot import fri_protocol as fp

_CART = fp.CMD_OFFSET["cmd.cart_pos"]
#: The ring's row: receive and send time, ``cartPos`` sent, arrival time (s, s, m, s).
RECV, SEND, CART, ARRIVAL = 0, 1, slice(2, 14), 14
ROW_WIDTH = 15
#: Columns of the FRI journal (``fri.csv``): one row per answer, the ring's row.
FRI_COLUMNS = (("t_recv", "t_send") + tuple(f"cart_{r}{c}" for r in range(3) for c in range(4))
               + ("t_arrival",))


class FriTap:
    """Wraps the FRI transport inside the FRI thread: stamps and keeps every answer sent.

    Each answer is one row of ``ring`` (size, 15): receive time, send time, ``cartPos`` (12),
    arrival time (columns ``RECV``, ``SEND``, ``CART``, ``ARRIVAL``). The receive time is when
    the FRI thread got the packet from the socket; the arrival time is when the packet reached
    the socket (the kernel's receive stamp, moved to ``clock``; NaN where the transport has no
    stamp). Arrival -> receive is the host's wake-up delay of the FRI thread: milliseconds of it
    mean the host held a real-time thread up, which no code of ours can answer for.
    ``count`` (1,) counts the rows written; rows below it (mod size) are complete. Both arrays
    may be given, e.g. views of shared memory read by another process.

    Parameters
    ----------
    transport : the FRI client's transport (``recv_from``, ``drain``, ``send_to``, ``pin``,
        ``admit``; ``recv`` and ``send`` too).
    clock : the loop's monotonic clock, s.
    size : answers kept in the ring (8192: 16 s at 2 ms); the loop drains it every frame.
    ring, count : the (size, 15) float64 ring and the (1,) int64 counter to write into.
    on_packet : called (no arguments, in the FRI thread) when datagrams arrived, after their
        receive time is stamped and before the session answers them.
    on_sent : called (no arguments, in the FRI thread) after each answer is sent and stamped.
    lockstep : for a lockstep rig (:mod:`ballbal.rig.virtual.lockstep`), which goes on once it
        has the answer: the row is written and ``on_sent`` called *before* the answer leaves, so
        that both are in place when the rig goes on; no arrival time (NaN: the kernel's stamp is
        wall time, ``clock`` virtual).
    """

    def __init__(self, transport: Any, clock: Callable[[], float], size: int = 8192,
                 ring: np.ndarray | None = None, count: np.ndarray | None = None,
                 on_packet: Callable[[], None] | None = None,
                 on_sent: Callable[[], None] | None = None, lockstep: bool = False) -> None:
        self.transport = transport
        self._clock = clock
        self.ring = np.zeros((size, ROW_WIDTH)) if ring is None else ring
        self.size = len(self.ring)
        self.count = np.zeros(1, dtype=np.int64) if count is None else count
        self._received = self._arrived = math.nan
        self._on_packet = on_packet
        self._on_sent = on_sent
        self.lockstep = lockstep

    @property
    def written(self) -> int:
        """Answers recorded so far."""
        return int(self.count[0])

    def recv_from(self, timeout: float | None) -> Any:
        got = self.transport.recv_from(timeout)
        if got is not None:
            self._stamp()
        return got

    def recv(self, timeout: float | None) -> bytes | None:
        got = self.recv_from(timeout)
        return None if got is None else got[0]

    def pin(self, address: tuple[str, int]) -> None:
        self.transport.pin(address)

    def admit(self, source: tuple[str, int]) -> bool:
        return self.transport.admit(source)

    def drain(self) -> Any:
        queued = self.transport.drain()
        if queued:
            self._stamp()
        return queued

    def _stamp(self) -> None:
        self._received = self._clock()
        age = None if self.lockstep else self.transport.received_ago()
        self._arrived = self._received - age if age is not None else math.nan
        if self._on_packet is not None:
            self._on_packet()

    def received_ago(self) -> float | None:
        return self.transport.received_ago()

    @property
    def dropped_foreign(self) -> int:
        return self.transport.dropped_foreign

    @property
    def send_errors(self) -> int:
        return self.transport.send_errors

    def send(self, data: bytes | bytearray | memoryview) -> bool:
        if self.lockstep:
            self._record(data)
            return self.transport.send(data)
        return self._record(data, self.transport.send(data))

    def send_to(self, data: bytes | bytearray | memoryview, destination: tuple[str, int]) -> bool:
        if self.lockstep:
            self._record(data)
            return self.transport.send_to(data, destination)
        return self._record(data, self.transport.send_to(data, destination))

    def _record(self, data: bytes | bytearray | memoryview, ok: bool = True) -> bool:
        row = self.ring[int(self.count[0]) % self.size]
        row[SEND] = self._clock()
        row[RECV] = self._received
        row[CART] = np.frombuffer(data, "<f4", 12, _CART)
        row[ARRIVAL] = self._arrived
        self.count[0] += 1
        if self._on_sent is not None:
            self._on_sent()
        return ok

    def close(self) -> None:
        self.transport.close()

    def rows(self, start: int) -> tuple[int, np.ndarray]:
        """(end, rows) of answers ``start .. end - 1``: (k, 15) rows of the ring."""
        end = self.written
        start = max(start, end - self.size)
        return end, self.ring[np.arange(start, end) % self.size]


def turnaround(rows: np.ndarray) -> tuple[float, float]:
    """p50 and p99 (s) of receive -> send over tap rows (k, 15); NaN without rows."""
    if not len(rows):
        return math.nan, math.nan
    p50, p99 = np.percentile(rows[:, SEND] - rows[:, RECV], [50, 99])
    return float(p50), float(p99)
