"""Transports: the peer filter drops and counts foreign datagrams, each datagram comes with its
source, answers go where they are sent, and a pin narrows the filter to one port."""

from __future__ import annotations

import socket
import sys

import pytest

from ballbal.robot.transport import UdpTransport, memory_pair


def test_udp_gives_each_datagram_with_its_source_and_drops_other_ports_once_pinned() -> None:
    krc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    krc.bind(("127.0.0.1", 0))
    stranger.bind(("127.0.0.1", 0))
    krc.settimeout(1.0)
    stranger.settimeout(0.0)
    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None)) as pc:
        assert not pc.send(b"nowhere yet") and pc.send_errors == 1  # no port known
        krc.sendto(b"hello", pc.local_address)
        stranger.sendto(b"behind it", pc.local_address)
        assert pc.recv_from(1.0) == (b"hello", krc.getsockname())
        # the datagram queued behind comes with its own source: an answer to the KRC's packet
        # can only go where that packet came from
        assert pc.recv_from(1.0) == (b"behind it", stranger.getsockname())
        assert pc.send_to(b"answer", krc.getsockname())
        assert krc.recvfrom(100) == (b"answer", pc.local_address)
        with pytest.raises(OSError):
            stranger.recvfrom(100)
        pc.pin(krc.getsockname())
        assert pc.peer == krc.getsockname()
        stranger.sendto(b"intruder", pc.local_address)
        krc.sendto(b"again", pc.local_address)
        assert pc.recv_from(1.0) == (b"again", krc.getsockname())
        assert pc.dropped_foreign == 1  # by the kernel's filter on Linux, else here
        assert pc.kernel_filter == sys.platform.startswith("linux")
        assert not pc.admit(stranger.getsockname()) and pc.dropped_foreign == 2
        assert pc.admit(krc.getsockname()) and pc.dropped_foreign == 2
        with pytest.raises(ValueError, match="cannot pin"):
            pc.pin(stranger.getsockname())
        assert pc.send(b"to the peer") and krc.recvfrom(100)[0] == b"to the peer"
        for n in range(3):
            krc.sendto(bytes([n]), pc.local_address)
        first = pc.recv_from(1.0)
        assert first == (b"\x00", krc.getsockname())
        queued: list = []
        for _ in range(100):  # loopback delivery is quick but not instantaneous
            queued += pc.drain()
            if len(queued) == 2:
                break
        assert queued == [(b"\x01", krc.getsockname()), (b"\x02", krc.getsockname())]
    krc.close()
    stranger.close()


def test_udp_refuses_a_peer_host_that_is_no_address() -> None:
    for bad in ("10.0.0..2", "300.1.2.3"):
        with pytest.raises(ValueError, match="not a host address"):
            UdpTransport(("127.0.0.1", 0), peer=(bad, None))


def test_udp_fixed_peer_sends_to_it() -> None:
    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None)) as a:
        with UdpTransport(("127.0.0.1", 0), peer=a.local_address, reply_to_sender=False) as b:
            assert b.send(b"x" * 916)
            assert len(a.recv(1.0)) == 916


def test_memory_pair_filters_pins_and_keeps_what_goes_elsewhere() -> None:
    krc, pc = memory_pair(client_peer=("127.0.0.1", None))
    assert krc.send(b"msr")
    pc.inject(b"other port", ("127.0.0.1", 5))
    pc.inject(b"other host", ("10.0.0.1", 49939))
    assert pc.recv_from(0.0) == (b"msr", krc.address)
    assert pc.recv_from(0.0) == (b"other port", ("127.0.0.1", 5))  # before the pin: its host
    assert pc.recv(0.0) is None and pc.dropped_foreign == 1
    pc.pin(krc.address)
    pc.inject(b"other port", ("127.0.0.1", 5))
    assert pc.recv(0.0) is None and pc.dropped_foreign == 2
    assert pc.send_to(b"astray", ("127.0.0.1", 5)) and pc.elsewhere == [
        (("127.0.0.1", 5), b"astray")]
    assert krc.recv(0.0) is None
    pc.send(b"cmd")
    assert krc.recv(0.1) == b"cmd"
    pc.close()
    assert not krc.send(b"lost")


def test_udp_tells_how_long_ago_a_datagram_arrived() -> None:
    import time

    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None)) as a:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
            peer.sendto(b"answer", a.local_address)
            time.sleep(0.05)                   # it waits in the socket, as for a busy reader
            assert a.recv(1.0) == b"answer"
            age = a.received_ago()
    if not sys.platform.startswith("linux"):
        assert age is None or age >= 0
        return
    assert 0.045 <= age < 0.5
