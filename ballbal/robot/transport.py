"""Datagram transports for FRI: a UDP socket bound to an explicit address, and an in-memory pair.

Both have the same small interface, used by the client (PC side) and the simulated KRC:

* ``recv(timeout) -> bytes | None``: the next datagram accepted from the peer, ``None`` on
  timeout. Datagrams from any other address are dropped and counted in ``dropped_foreign``.
* ``send(data)``: one datagram to the peer. With ``reply_to_sender=True`` (the PC side, as every
  FRI client does) it goes to the source address of the last accepted datagram; otherwise to the
  configured peer address.
* ``drain() -> list[bytes]``: the datagrams already queued, without waiting.
* ``received_ago() -> float | None``: how long ago (s) the datagram ``recv`` returned last
  arrived at the socket, from the kernel's receive timestamp (Linux ``SO_TIMESTAMPNS``); None
  where the kernel gives none. The simulated KRC books an answer at its arrival, not at the
  moment its own thread got round to reading it: a KRC thread held up for a while must not
  turn answers that came in time into late ones.

The peer filter: a peer given as ``(host, port)`` accepts only that address; ``(host, None)``
accepts any port of that host (the KRC's own port is configured on the KRC, so the PC may not
know it).
"""

from __future__ import annotations

import collections
import select
import socket
import struct
import sys
import threading
import time

from ballbal.robot.fri_protocol import DEFAULT_PORT

DEFAULT_HOST = "127.0.0.1"
_MAX_DATAGRAM = 65536
#: SO_TIMESTAMPNS (= SCM_TIMESTAMPNS) on Linux; Python names it from 3.12 only.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@qq")  # struct timespec: tv_sec, tv_nsec

Address = tuple[str, int]


class _Endpoint:
    """What both transports share: ``drain`` on top of their ``recv``."""

    def recv(self, timeout: float | None) -> bytes | None:
        raise NotImplementedError

    def drain(self) -> list[bytes]:
        """The datagrams from the peer already queued, oldest first, without waiting."""
        queued = []
        while (data := self.recv(0.0)) is not None:
            queued.append(data)
        return queued

    def received_ago(self) -> float | None:
        """s since the last datagram ``recv`` returned arrived; None: not known here."""
        return None


class UdpTransport(_Endpoint):
    """A UDP socket bound to ``local`` that talks to one peer.

    Parameters
    ----------
    local : (host, port) to bind; port 0 picks a free port (see ``local_address``).
    peer : (host, port or None) the only address datagrams are accepted from; port ``None``
        accepts any port of the host. Needs a port unless ``reply_to_sender``.
    reply_to_sender : send to the source of the last accepted datagram (PC side) instead of
        ``peer``.
    """

    def __init__(self, local: Address = (DEFAULT_HOST, DEFAULT_PORT),
                 peer: tuple[str, int | None] = (DEFAULT_HOST, None),
                 reply_to_sender: bool = True) -> None:
        if not reply_to_sender and peer[1] is None:
            raise ValueError("a transport that does not reply to the sender needs a peer port")
        self._peer_host = socket.gethostbyname(peer[0])
        self._peer_port = peer[1]
        self._reply_to_sender = reply_to_sender
        self._destination: Address | None = None if reply_to_sender else (self._peer_host,
                                                                          int(peer[1]))
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind(local)
        except OSError as error:
            self._socket.close()
            raise OSError(f"cannot bind UDP {local[0]}:{local[1]}: {error.strerror}") from None
        self._buffer = bytearray(_MAX_DATAGRAM)
        self._view = memoryview(self._buffer)
        self._socket.setblocking(False)
        self._readable = (self._socket,)
        self._arrival: float | None = None  # CLOCK_REALTIME of the last datagram returned, s
        self._stamped = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self._socket.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self._ancillary = socket.CMSG_SPACE(_TIMESPEC.size) if self._stamped else 0
        self.dropped_foreign = 0
        self.send_errors = 0

    @property
    def local_address(self) -> Address:
        """(host, port) actually bound."""
        return self._socket.getsockname()

    def _accept(self, address: Address) -> bool:
        if address[0] == self._peer_host and self._peer_port in (None, address[1]):
            if self._reply_to_sender:
                self._destination = address
            return True
        self.dropped_foreign += 1
        return False

    def recv(self, timeout: float | None) -> bytes | None:
        """Next datagram from the peer, or ``None`` after ``timeout`` seconds (``None``: block).

        Waits with ``select`` (microsecond resolution; socket timeouts round up to whole ms).
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            try:
                if self._stamped:
                    size, ancillary, _, address = self._socket.recvmsg_into(
                        (self._buffer,), self._ancillary)
                else:
                    size, address = self._socket.recvfrom_into(self._buffer)
                    ancillary = ()
            except BlockingIOError:
                if deadline is None:
                    select.select(self._readable, (), ())
                    continue
                remaining = deadline - time.perf_counter()
                if remaining <= 0 or not select.select(self._readable, (), (), remaining)[0]:
                    return None
                continue
            if self._accept(address):
                self._arrival = None
                for level, kind, value in ancillary:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                        seconds, nanoseconds = _TIMESPEC.unpack_from(value)
                        self._arrival = seconds + 1e-9 * nanoseconds
                return bytes(self._view[:size])

    def received_ago(self) -> float | None:
        """s since the last datagram :meth:`recv` returned arrived (kernel timestamp), or None.

        The stamp is wall-clock time (the kernel's only receive clock); an age that is negative
        or over a second (a clock step in between) is not trusted and gives None.
        """
        if self._arrival is None:
            return None
        age = time.time() - self._arrival
        return age if 0.0 <= age < 1.0 else None

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""
        return self._socket.fileno()

    def send(self, data: bytes | bytearray | memoryview) -> bool:
        """Send one datagram to the peer; False (and counted) if there is nowhere to send or
        the network refused it."""
        if self._destination is None:
            self.send_errors += 1
            return False
        try:
            self._socket.sendto(data, self._destination)
        except OSError:
            self.send_errors += 1
            return False
        return True

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()

    def __enter__(self) -> UdpTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MemoryTransport(_Endpoint):
    """One end of an in-memory datagram pair (see :func:`memory_pair`); thread-safe.

    ``inject(data, source)`` delivers a datagram as if it came from ``source``, for tests of the
    peer filter.
    """

    def __init__(self, address: Address, peer: Address) -> None:
        self.address = address
        self.peer_address = peer
        self.peer: MemoryTransport | None = None
        self._queue: collections.deque[tuple[bytes, Address]] = collections.deque()
        self._ready = threading.Condition()
        self.dropped_foreign = 0
        self.send_errors = 0
        self.closed = False

    def inject(self, data: bytes, source: Address) -> None:
        """Queue ``data`` as a datagram from ``source``."""
        with self._ready:
            self._queue.append((bytes(data), source))
            self._ready.notify()

    def recv(self, timeout: float | None) -> bytes | None:
        """Next datagram from the peer, or ``None`` after ``timeout`` seconds."""
        with self._ready:
            while True:
                if not self._queue and not self._ready.wait_for(lambda: self._queue,
                                                                timeout):
                    return None
                data, source = self._queue.popleft()
                if source == self.peer_address:
                    return data
                self.dropped_foreign += 1

    def send(self, data: bytes | bytearray | memoryview) -> bool:
        """Deliver one datagram to the other end."""
        if self.peer is None or self.closed or self.peer.closed:
            self.send_errors += 1
            return False
        self.peer.inject(bytes(data), self.address)
        return True

    def close(self) -> None:
        """Stop delivering in both directions."""
        self.closed = True


def memory_pair(krc: Address = (DEFAULT_HOST, 49939),
                client: Address = (DEFAULT_HOST, DEFAULT_PORT)
                ) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory ends: (KRC side, client side)."""
    krc_end, client_end = MemoryTransport(krc, client), MemoryTransport(client, krc)
    krc_end.peer, client_end.peer = client_end, krc_end
    return krc_end, client_end
