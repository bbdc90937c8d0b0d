"""Datagram transports for FRI: a UDP socket bound to an explicit address, and an in-memory pair.

Both have the same small interface, used by the client (PC side) and the simulated KRC:

* ``recv_from(timeout) -> (bytes, source) | None``: the next datagram the peer filter admits,
  with the address it came from; ``None`` on timeout. Datagrams from any other address are
  dropped and counted in ``dropped_foreign``. ``recv(timeout)``: the same without the source.
* ``send_to(data, destination)``: one datagram to ``destination``: the PC answers the source of
  the very packet it answers (fri-protocol.md section 7.1), taken with that packet from
  ``recv_from``, never a source remembered from an earlier datagram. ``send(data)``: one datagram
  to the peer (its port configured, or pinned).
* ``pin(address)``: from now on admit only ``address``: the client pins the KRC's address and
  port at the first valid measurement packet when the port was left open. On Linux the UDP
  transport then has the kernel drop every other source before it is queued (a socket filter,
  ``SO_ATTACH_FILTER``), and reads the socket's drop count (``SO_MEMINFO``): a flood from
  other ports never wakes the reading thread nor costs it any time.
* ``admit(source) -> bool``: the peer filter itself (a refused source is counted as foreign),
  for datagrams already received before a ``pin``.
* ``dropped_foreign``: datagrams dropped for their source, by the filter here or (UDP on
  Linux) in the kernel; the kernel's count is the socket's drop count, which also holds any
  datagram dropped because the socket's queue was full.
* ``drain() -> list[(bytes, source)]``: the datagrams already queued, without waiting.
* ``received_ago() -> float | None``: how long ago (s) the datagram ``recv_from`` returned last
  arrived at the socket, from the kernel's receive timestamp (Linux ``SO_TIMESTAMPNS``); None
  where the kernel gives none. The simulated KRC books an answer at its arrival, not at the
  moment its own thread got round to reading it: a KRC thread held up for a while must not
  turn answers that came in time into late ones.

The peer filter: a peer given as ``(host, port)`` admits only that address; ``(host, None)``
admits any port of that host until a ``pin`` (the KRC's own port is configured on the KRC, so
the PC may not know it).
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
_LINUX = sys.platform.startswith("linux")
_SO_ATTACH_FILTER, _SO_MEMINFO = 26, 55  # Linux socket options, not named by Python
_MEMINFO = struct.Struct("@9I")  # SK_MEMINFO_*; the socket's drop count is the last

Address = tuple[str, int]
Datagram = tuple[bytes, Address]


class _Endpoint:
    """What both transports share: the peer filter, ``recv``, ``drain`` and ``send`` on top of
    their ``recv_from`` and ``send_to``."""

    def __init__(self, peer_host: str, peer_port: int | None) -> None:
        self._peer_host = peer_host
        self._peer_port = peer_port
        self._foreign = 0
        self.send_errors = 0

    @property
    def kernel_dropped(self) -> int:
        """Datagrams the kernel dropped before they were queued (0 where it does not)."""
        return 0

    @property
    def dropped_foreign(self) -> int:
        """Datagrams dropped for their source (here, or by the kernel's filter)."""
        return self._foreign + self.kernel_dropped

    @property
    def peer(self) -> tuple[str, int | None]:
        """(host, port or None) admitted; port None: any port of the host."""
        return self._peer_host, self._peer_port

    def admit(self, source: Address) -> bool:
        """True if the peer filter admits ``source``; else count it as foreign."""
        if source[0] == self._peer_host and self._peer_port in (None, source[1]):
            return True
        self._foreign += 1
        return False

    def pin(self, address: Address) -> None:
        """Admit only ``address`` from now on (it must pass the filter as it stands)."""
        if not (address[0] == self._peer_host and self._peer_port in (None, address[1])):
            raise ValueError(f"cannot pin {address}: the peer is {self.peer}")
        self._peer_port = int(address[1])

    def recv_from(self, timeout: float | None) -> Datagram | None:
        raise NotImplementedError

    def send_to(self, data: bytes | bytearray | memoryview, destination: Address) -> bool:
        raise NotImplementedError

    def recv(self, timeout: float | None) -> bytes | None:
        """The next admitted datagram without its source, or None after ``timeout`` s."""
        got = self.recv_from(timeout)
        return None if got is None else got[0]

    def send(self, data: bytes | bytearray | memoryview) -> bool:
        """One datagram to the peer; False (and counted) while its port is not known."""
        if self._peer_port is None:
            self.send_errors += 1
            return False
        return self.send_to(data, (self._peer_host, self._peer_port))

    def drain(self) -> list[Datagram]:
        """The admitted datagrams already queued, oldest first, with their sources, without
        waiting."""
        queued = []
        while (got := self.recv_from(0.0)) is not None:
            queued.append(got)
        return queued

    def received_ago(self) -> float | None:
        """s since the last datagram ``recv_from`` returned arrived; None: not known here."""
        return None


class UdpTransport(_Endpoint):
    """A UDP socket bound to ``local`` that talks to one peer.

    Parameters
    ----------
    local : (host, port) to bind; port 0 picks a free port (see ``local_address``).
    peer : (host, port or None) the only address datagrams are admitted from; port ``None``
        admits any port of the host (until :meth:`pin`). Needs a port unless
        ``reply_to_sender``.
    reply_to_sender : the PC side: the peer's port may be left open, answers go to each
        datagram's source (:meth:`send_to`). False: the KRC side, :meth:`send` to ``peer``.
    """

    def __init__(self, local: Address = (DEFAULT_HOST, DEFAULT_PORT),
                 peer: tuple[str, int | None] = (DEFAULT_HOST, None),
                 reply_to_sender: bool = True) -> None:
        if not reply_to_sender and peer[1] is None:
            raise ValueError("a transport that does not reply to the sender needs a peer port")
        try:
            host = socket.gethostbyname(peer[0])
        except (OSError, UnicodeError) as error:
            raise ValueError(f"peer host {peer[0]!r}: not a host address ({error})") from None
        super().__init__(host, None if peer[1] is None else int(peer[1]))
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
        self._kernel_dropped = self._drops_at_pin = 0
        self.kernel_filter = False  # the kernel drops other sources (after a pin)
        if self._peer_port is not None:  # configured: filtered from the start
            self.pin((self._peer_host, self._peer_port))

    def pin(self, address: Address) -> None:
        """Admit only ``address`` from now on; on Linux the kernel drops every other source
        before it is queued (counted in ``dropped_foreign``)."""
        super().pin(address)
        if _LINUX:
            try:
                self._drops_at_pin = self._socket_drops()  # readable, or no filter there
                code, program = _source_filter(self._peer_host, self._peer_port)
                self._socket.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, program)
                self.kernel_filter = True
            except (OSError, ValueError):
                self.kernel_filter = False  # the filter here still drops them

    @property
    def local_address(self) -> Address:
        """(host, port) actually bound."""
        return self._socket.getsockname()

    def recv_from(self, timeout: float | None) -> Datagram | None:
        """Next admitted datagram and its source, or ``None`` after ``timeout`` seconds
        (``None``: block). Foreign datagrams queued ahead are dropped on the way, without
        waiting.

        Waits with ``select`` (microsecond resolution; socket timeouts round up to whole ms).
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            try:
                if self._stamped:
                    size, ancillary, _, source = self._socket.recvmsg_into(
                        (self._buffer,), self._ancillary)
                else:
                    size, source = self._socket.recvfrom_into(self._buffer)
                    ancillary = ()
            except BlockingIOError:
                if deadline is None:
                    select.select(self._readable, (), ())
                    continue
                remaining = deadline - time.perf_counter()
                if remaining <= 0 or not select.select(self._readable, (), (), remaining)[0]:
                    return None
                continue
            if self.admit(source):
                self._arrival = None
                for level, kind, value in ancillary:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                        seconds, nanoseconds = _TIMESPEC.unpack_from(value)
                        self._arrival = seconds + 1e-9 * nanoseconds
                return bytes(self._view[:size]), source

    @property
    def kernel_dropped(self) -> int:
        """The socket's drops in the kernel since its filter was attached (Linux
        ``SO_MEMINFO``; the last read once the socket is closed): the sources the filter
        refused, and any datagram dropped because the socket's queue was full."""
        if self.kernel_filter:
            try:
                self._kernel_dropped = self._socket_drops() - self._drops_at_pin
            except OSError:
                pass
        return self._kernel_dropped

    def _socket_drops(self) -> int:
        return _MEMINFO.unpack(self._socket.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO,
                                                       _MEMINFO.size))[-1]

    def received_ago(self) -> float | None:
        """s since the last datagram :meth:`recv_from` returned arrived (kernel timestamp), or
        None.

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

    def send_to(self, data: bytes | bytearray | memoryview, destination: Address) -> bool:
        """Send one datagram to ``destination``; False (and counted) if the network refused."""
        try:
            self._socket.sendto(data, destination)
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


def _source_filter(host: str, port: int) -> tuple[object, bytes]:
    """A classic BPF socket filter that accepts UDP datagrams from ``host:port`` only: (the
    instructions' buffer, alive until attached; the ``struct sock_fprog`` pointing to it, for
    SO_ATTACH_FILTER, which copies the program into the kernel).

    A UDP socket's filter sees the datagram from its UDP header on: the source port is the
    half-word at 0; the IPv4 source address is at 12 past the network header
    (``SKF_NET_OFF``). Loaded values are in host order."""
    import ctypes
    import ipaddress

    ld_h, ld_w, jeq, ret = 0x28, 0x20, 0x15, 0x06  # BPF_LD|H|ABS, LD|W|ABS, JMP|JEQ|K, RET|K
    net_source = (-0x100000 + 12) & 0xFFFFFFFF
    program = ((ld_h, 0, 0, 0), (jeq, 0, 3, port), (ld_w, 0, 0, net_source),
               (jeq, 0, 1, int(ipaddress.IPv4Address(host))), (ret, 0, 0, 0xFFFFFFFF),
               (ret, 0, 0, 0))
    code = ctypes.create_string_buffer(b"".join(struct.pack("@HBBI", *op) for op in program))
    return code, struct.pack("@HP", len(program), ctypes.addressof(code))


class MemoryTransport(_Endpoint):
    """One end of an in-memory datagram pair (see :func:`memory_pair`); thread-safe.

    ``inject(data, source)`` delivers a datagram as if it came from ``source``, for tests of the
    peer filter; a datagram sent to any address but the other end's is kept in ``elsewhere``
    as (destination, data), for tests that nothing goes astray.
    """

    def __init__(self, address: Address, peer: tuple[str, int | None]) -> None:
        super().__init__(peer[0], peer[1])
        self.address = address
        self.other: MemoryTransport | None = None
        self.elsewhere: list[tuple[Address, bytes]] = []
        self._queue: collections.deque[Datagram] = collections.deque()
        self._ready = threading.Condition()
        self.closed = False

    def inject(self, data: bytes, source: Address) -> None:
        """Queue ``data`` as a datagram from ``source``."""
        with self._ready:
            self._queue.append((bytes(data), source))
            self._ready.notify()

    def recv_from(self, timeout: float | None) -> Datagram | None:
        """Next admitted datagram and its source, or ``None`` after ``timeout`` seconds."""
        with self._ready:
            while True:
                if not self._queue and not self._ready.wait_for(lambda: self._queue,
                                                                timeout):
                    return None
                data, source = self._queue.popleft()
                if self.admit(source):
                    return data, source

    def send_to(self, data: bytes | bytearray | memoryview, destination: Address) -> bool:
        """Deliver one datagram to the other end if ``destination`` is its address."""
        if self.other is None or self.closed or self.other.closed:
            self.send_errors += 1
            return False
        if tuple(destination) != self.other.address:
            self.elsewhere.append((tuple(destination), bytes(data)))
            return True
        self.other.inject(bytes(data), self.address)
        return True

    def close(self) -> None:
        """Stop delivering in both directions."""
        self.closed = True


def memory_pair(krc: Address = (DEFAULT_HOST, 49939),
                client: Address = (DEFAULT_HOST, DEFAULT_PORT),
                client_peer: tuple[str, int | None] | None = None
                ) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory ends: (KRC side, client side). ``client_peer``: what the client
    end admits (default: exactly ``krc``; ``(host, None)``: any port of the host)."""
    krc_end = MemoryTransport(krc, client)
    client_end = MemoryTransport(client, krc if client_peer is None else client_peer)
    krc_end.other, client_end.other = client_end, krc_end
    return krc_end, client_end
