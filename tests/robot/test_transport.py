"""Transports: the peer filter drops and counts foreign datagrams; replies go to the sender."""

from __future__ import annotations

import socket

from ballbal.robot.transport import UdpTransport, memory_pair


def test_udp_accepts_only_the_configured_peer_and_replies_to_it() -> None:
    krc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    krc.bind(("127.0.0.1", 0))
    stranger.bind(("127.0.0.1", 0))
    krc.settimeout(1.0)
    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", krc.getsockname()[1])) as pc:
        assert not pc.send(b"nowhere yet") and pc.send_errors == 1
        stranger.sendto(b"intruder", pc.local_address)
        krc.sendto(b"hello", pc.local_address)
        assert pc.recv(1.0) == b"hello"
        assert pc.dropped_foreign == 1
        assert pc.send(b"answer")
        assert krc.recvfrom(100) == (b"answer", pc.local_address)
        assert pc.recv(0.01) is None
        for n in range(3):
            krc.sendto(bytes([n]), pc.local_address)
        first = pc.recv(1.0)
        assert first == b"\x00"
        queued: list[bytes] = []
        for _ in range(100):  # loopback delivery is quick but not instantaneous
            queued += pc.drain()
            if len(queued) == 2:
                break
        assert queued == [b"\x01", b"\x02"]
    krc.close()
    stranger.close()


def test_udp_fixed_peer_sends_to_it() -> None:
    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None)) as a:
        with UdpTransport(("127.0.0.1", 0), peer=a.local_address, reply_to_sender=False) as b:
            assert b.send(b"x" * 916)
            assert len(a.recv(1.0)) == 916


def test_memory_pair_filters_and_delivers() -> None:
    krc, pc = memory_pair()
    assert krc.send(b"msr")
    pc.inject(b"foreign", ("10.0.0.1", 1))
    assert pc.recv(0.1) == b"msr"
    assert pc.recv(0.0) is None and pc.dropped_foreign == 1
    pc.send(b"cmd")
    assert krc.recv(0.1) == b"cmd"
    pc.close()
    assert not krc.send(b"lost")


def test_udp_tells_how_long_ago_a_datagram_arrived() -> None:
    import sys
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
