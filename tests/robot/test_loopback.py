"""Client against the simulated KRC over real UDP on 127.0.0.1 (free ports), both in threads.

The issue asks for 30 s of loopback; this CI test keeps it to about 5 s, and
``benchmarks/bench_fri.py`` runs the full 30 s scenario (and the 60 s turnaround measurement).
Both threads ask for real-time priority (granted where permitted). "PERFECT throughout" is
asserted strictly unless the host is overloaded (see ``allowed_not_perfect``).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
from fri_helpers import measurement

from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_client import FriClient, KrcFault
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator, run_krc
from ballbal.robot.transport import UdpTransport

HOME = np.array([0.5, 0.0, 0.4, 0.0, 0.0])
LOOPBACK = "127.0.0.1"


class Rig:
    """A KRC simulator thread and a client thread on two free UDP ports."""

    def __init__(self) -> None:
        self.client_transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
        self.client_address = self.client_transport.local_address
        self.krc_transport = UdpTransport((LOOPBACK, 0), peer=self.client_address,
                                          reply_to_sender=False)
        self.sim = KrcSimulator(KrcConfig(home_pose=tuple(HOME)), np.random.default_rng(3))
        self.counts: dict[str, int] = {}
        self.krc_thread = threading.Thread(
            target=lambda: self.counts.update(run_krc(self.sim, self.krc_transport, 60.0,
                                                      realtime_priority=True)),
            name="krc", daemon=True)
        self.client = FriClient(self.client_transport)

    def start(self) -> Rig:
        self.client.start()
        self.krc_thread.start()
        return self

    def close(self) -> None:
        self.client.stop()
        self.sim.close()
        self.krc_thread.join(timeout=2.0)
        self.client_transport.close()
        self.krc_transport.close()


def allowed_not_perfect(packets: int) -> int:
    """Packets in command mode that may grade below PERFECT: none, unless the host is overloaded
    (load average above its core count: no real-time scheduling to be had), then 10 % (two
    answers lost to one stall of the host grade the next 100 packets OK)."""
    overloaded = os.getloadavg()[0] > (os.cpu_count() or 1)
    return int(0.1 * packets) if overloaded else 0


def hold(client: FriClient, pose: np.ndarray, seconds: float) -> None:
    """A 50 Hz controller sending one target pose."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.session.set_target_pose(pose)
        time.sleep(0.02)


def answer_raw(sock: socket.socket, packet: bytes, request: int, dx: float = 0.0) -> None:
    """Answer one measurement packet by hand: mirror cmdCartPos (+ dx in x)."""
    seq = struct.unpack_from("<H", packet, 0)[0]
    out = bytearray(376)
    struct.pack_into("<4H", out, 0, seq, seq, 376, 0x1005)
    struct.pack_into("<i", out, 72 + 60, request)
    struct.pack_into("<I", out, 140, fp.CmdFlag.CARTPOS)
    out[172:220] = packet[348:396]
    x = struct.unpack_from("<f", packet, 348 + 12)[0]
    struct.pack_into("<f", out, 172 + 12, x + dx)
    sock.send(out)


@pytest.mark.slow
def test_loopback_handshake_move_jump_and_kill() -> None:
    rig = Rig().start()
    try:
        client, session, sim = rig.client, rig.client.session, rig.sim
        # MON -> CMD handshake
        assert client.wait_for(lambda f: f.state == fp.FriState.MON, 2.0), "KRC never opened"
        session.request_command_mode()
        assert client.wait_for(lambda f: f.state == fp.FriState.CMD, 3.0), (
            f"no command mode: quality {sim.quality.name}, fault {sim.fault.name}")
        before = session.statistics().quality_seen
        # a 5 cm / 5 deg move
        target = HOME + [0.05, 0.0, 0.0, 0.0, math.radians(5)]
        hold(client, target, 1.5)
        assert sim.state == fp.FriState.CMD and sim.faults == []
        np.testing.assert_allclose(sim.plate.pose, target, atol=2e-4)
        np.testing.assert_allclose(session.feedback().msr_pose, target, atol=5e-4)
        # a forced jump of 0.5 m: the client's limits clip it into the box, no KRC fault
        hold(client, target + [0.5, 0, 0, 0, 0], 1.0)
        stats = session.statistics()
        assert stats.shaped["WORKSPACE"] > 0 and sim.faults == []
        assert sim.plate.pose[0] <= HOME[0] + 0.15 + 1e-3
        after = stats.quality_seen
        in_cmd = sum(after.values()) - sum(before.values())
        not_perfect = in_cmd - (after["PERFECT"] - before["PERFECT"])
        assert not_perfect <= allowed_not_perfect(in_cmd), (
            f"{not_perfect} of {in_cmd} packets in command mode were not PERFECT")
        assert stats.rejected == 0 and stats.turnaround_p99 < 1e-3
        assert client.statistics().dropped_foreign == 0
        # kill the client: the KRC drops to MON
        client.stop()
        rig.client_transport.close()
        deadline = time.monotonic() + 1.0
        while sim.state == fp.FriState.CMD and time.monotonic() < deadline:
            time.sleep(0.005)
        assert sim.state == fp.FriState.MON and sim.fault == KrcFault.QUALITY
        # a raw client on the same address: back to CMD, then a 1 cm jump in one cycle
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(rig.client_address)
        raw.connect(rig.krc_transport.local_address)
        raw.settimeout(1.0)
        for k in range(2000):
            packet = raw.recv(2048)
            state = struct.unpack_from("<H", packet, 144)[0]
            if state == fp.FriState.CMD and k > 100:
                answer_raw(raw, packet, 10, dx=0.01)
                break
            answer_raw(raw, packet, 10 if k > 20 else 20)   # STOP first: re-arms the latch
        for _ in range(20):
            answer_raw(raw, raw.recv(2048), 10)
        assert sim.state == fp.FriState.MON and sim.fault == KrcFault.INTERPOLATION
        raw.close()
    finally:
        rig.close()


def test_garbage_over_udp_is_counted_and_valid_packets_still_answered() -> None:
    rng = np.random.default_rng(2)
    krc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    krc.bind((LOOPBACK, 0))
    stranger.bind((LOOPBACK, 0))
    krc.settimeout(1.0)
    with UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, krc.getsockname()[1])) as transport:
        with FriClient(transport) as client:
            answered = 0
            for k in range(300):
                if k % 3 == 0:
                    krc.sendto(measurement(k), transport.local_address)
                    answer = krc.recv(2048)
                    assert struct.unpack_from("<H", answer, 2)[0] == k
                    answered += 1
                else:
                    junk = rng.bytes(int(rng.integers(0, 1500)))
                    krc.sendto(junk, transport.local_address)
                    stranger.sendto(measurement(k), transport.local_address)
            assert client.wait_for(lambda f: True, 1.0)
            time.sleep(0.05)
            stats = client.statistics()
    assert client.running is False and client.error is None
    assert stats.answered == answered == 100 and stats.rejected == 200 and stats.stale == 0
    assert stats.received == 300 and stats.dropped_foreign == 200
    krc.close()
    stranger.close()
