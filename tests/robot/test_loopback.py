"""Client against the simulated KRC over real UDP on 127.0.0.1 (free ports).

The KRC runs as ``ballbal virtual-krc`` in a process of its own (as on the rig: no interpreter
lock shared with the client); the test reads its state from the packets it sends. The issue
asks for 30 s of loopback at the KRC's 2 ms cycle; this CI test runs the same steps at the same
2 ms in about 6 s, and ``benchmarks/bench_fri.py`` runs the full 30 s scenario and the 60 s
turnaround measurement. "PERFECT throughout" and the 1 ms turnaround p99 are asserted strictly
when the FRI thread and the test's controller thread got real-time priority and the host is not
overloaded and kept time for the simulated KRC (see ``strict``); otherwise stalls of the host
may cost up to 5 % of the answers, never command mode.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from fri_helpers import measurement

from ballbal.robot import fri_protocol as fp
from ballbal.robot.krl_handshake import KrcFault
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.realtime import (CONTROLLER_PRIORITY, drop_realtime, pin_to_cpus,
                                    request_realtime)
from ballbal.robot.transport import UdpTransport

HOME = np.zeros(5)  # the virtual KRC's default home pose
CYCLE_MS = 2
LOOPBACK = "127.0.0.1"


def overloaded() -> bool:
    """Load average above the core count: no real-time scheduling to be had on this host."""
    return os.getloadavg()[0] > (os.cpu_count() or 1)


def strict(client: FriClient, controller_realtime: bool, krc_report: dict[str, int]) -> bool:
    """Real-time priority for both threads of the client process, on a host that neither is
    overloaded nor stalled the simulated KRC (the highest priority of all) by half a cycle."""
    return (client.realtime and controller_realtime and not overloaded()
            and krc_report.get("worst_tick_late_us", 10**9) < CYCLE_MS * 500)


def allowed_misses(packets: int, strict: bool) -> int:
    """Answers the KRC may miss in command mode: none if ``strict`` (then every packet grades
    PERFECT), else 5 %: on a host that stalls even the simulated KRC, the highest priority of
    all (other real-time programs, a saturated kernel), answers are lost with its cycles; the
    link must still carry the move without a fault (asserted on the way)."""
    return 0 if strict else packets // 20


def stop_krc(krc: subprocess.Popen) -> dict[str, int]:
    """Stop ``ballbal virtual-krc`` with Ctrl-C and read the counters it reports."""
    krc.send_signal(signal.SIGINT)
    out = krc.communicate(timeout=30)[0]  # (a loaded host takes its time to wind down)
    return {key: int(value) for key, value in re.findall(r"(\w+)=(\d+)", out)}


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


def state_and_fault(packet: bytes) -> tuple[int, int]:
    """``intf.state`` and the KRL fault slot ``$FRI_TO_INT[15]`` of a measurement packet."""
    return struct.unpack_from("<H", packet, 144)[0], struct.unpack_from("<i", packet, 72 + 56)[0]


@pytest.mark.slow
def test_loopback_handshake_move_jump_and_kill() -> None:
    transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
    address = transport.local_address
    krc = subprocess.Popen(
        [sys.executable, "-m", "ballbal", "virtual-krc", "--port", "0", "--client-port",
         str(address[1]), "--duration", "30", "--seed", "3", "--cycle-ms", str(CYCLE_MS)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # the KRC and the client share one CPU (the FRI thread wakes where the KRC just went to
    # sleep, not on a CPU busy in another process's kernel code); the rest of the host the other
    cpus = os.sched_getaffinity(0)
    if len(cpus) > 1:
        os.sched_setaffinity(krc.pid, {min(cpus)})
        pin_to_cpus({min(cpus)}, "loopback test")
    # the test thread plays the controller: at (lower) real-time priority too, so that the host
    # never preempts it while it holds the interpreter lock the FRI thread needs
    controller_realtime = request_realtime(CONTROLLER_PRIORITY, "test controller thread")
    client = FriClient(transport).start()
    try:
        session = client.session
        # MON -> CMD handshake
        assert client.wait_for(lambda f: f.state == fp.FriState.MON, 10.0), "KRC never opened"
        session.request_command_mode()
        assert client.wait_for(lambda f: f.state == fp.FriState.CMD, 5.0), (
            f"no command mode: {session.feedback()}")
        first = session.statistics()
        before, misses_before = first.quality_seen, first.krc_miss_counter
        # a 5 cm / 5 deg move
        target = HOME + [0.05, 0.0, 0.0, 0.0, math.radians(5)]
        hold(client, target, 1.5)
        feedback = session.feedback()
        assert feedback.state == fp.FriState.CMD and feedback.fault == KrcFault.NONE
        np.testing.assert_allclose(feedback.msr_pose, target, atol=3e-4)  # noise < 0.1 mm
        # a forced jump of 0.5 m: the client's limits clip it into the box, no KRC fault
        hold(client, target + [0.5, 0, 0, 0, 0], 1.0)
        stats, feedback = session.statistics(), session.feedback()
        assert stats.shaped["WORKSPACE"] > 0
        assert feedback.state == fp.FriState.CMD and feedback.fault == KrcFault.NONE
        assert feedback.msr_pose[0] == pytest.approx(HOME[0] + 0.15, abs=3e-4)
        after = stats.quality_seen
        in_cmd = sum(after.values()) - sum(before.values())
        not_perfect = in_cmd - (after["PERFECT"] - before["PERFECT"])
        misses = stats.krc_miss_counter - misses_before
        assert stats.rejected == 0
        assert client.statistics().dropped_foreign == 0
        # kill the client: the KRC drops to MON; a raw client on the same address sees it
        client.stop()
        transport.close()
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(address)
        raw.settimeout(1.0)
        packet, krc_address = raw.recvfrom(2048)
        raw.connect(krc_address)
        killed_at = time.monotonic()
        while state_and_fault(packet)[0] == fp.FriState.CMD and time.monotonic() < killed_at + 1:
            packet = raw.recv(2048)           # listen only: the client is gone
        assert state_and_fault(packet) == (fp.FriState.MON, KrcFault.QUALITY)
        # back to CMD by hand, then a 5 cm jump in one cycle
        for k in range(1000):
            packet = raw.recv(2048)
            if state_and_fault(packet)[0] == fp.FriState.CMD and k > 10:
                answer_raw(raw, packet, 10, dx=0.05)
                break
            answer_raw(raw, packet, 10 if k > 5 else 20)   # STOP first: re-arms the latch
        for _ in range(5):
            packet = raw.recv(2048)
            answer_raw(raw, packet, 10)
        assert state_and_fault(packet) == (fp.FriState.MON, KrcFault.INTERPOLATION)
        raw.close()
        # the link while the client commanded: judged against how the host kept time
        report = stop_krc(krc)
        exact = strict(client, controller_realtime, report)
        assert misses <= allowed_misses(in_cmd, exact) and (not_perfect == 0 or not exact), (
            f"{misses} answers missed, {not_perfect} of {in_cmd} packets in command mode not "
            f"PERFECT (real-time: FRI {client.realtime}, controller {controller_realtime}; "
            f"load {os.getloadavg()[0]:.1f}; KRC {report}; stale {stats.stale}, turnaround "
            f"max {stats.turnaround_max * 1e3:.1f} ms)")
        assert stats.turnaround_p99 < (1e-3 if exact else 5e-3)
    finally:
        client.stop()
        transport.close()
        if krc.poll() is None:
            krc.kill()
            krc.communicate(timeout=5)
        if controller_realtime:
            drop_realtime()
        os.sched_setaffinity(0, cpus)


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


def test_a_stall_of_the_krc_is_its_lateness_not_the_clients_miss() -> None:
    """The KRC thread sleeps 20 ms right after sending a packet (as a host stalls it): the
    client's answer reaches the KRC's socket in time and is booked at its arrival (the kernel's
    receive stamp), so nothing is missed; the stall is counted as the KRC's own late tick."""
    from ballbal.robot.krc_runner import run_krc
    from ballbal.robot.krc_sim import KrcConfig, KrcSimulator

    client_transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
    krc_transport = UdpTransport((LOOPBACK, 0), peer=client_transport.local_address,
                                 reply_to_sender=False)
    ticks, missed = [0], {}

    def stall_once(sim: KrcSimulator) -> None:
        ticks[0] += 1
        missed[ticks[0]] = sim.counts["missed"]
        if ticks[0] == 400:   # MON and PERFECT by then
            time.sleep(0.02)

    with client_transport, krc_transport, FriClient(client_transport):
        report = run_krc(KrcSimulator(KrcConfig()), krc_transport, 1.2, on_tick=stall_once)
    # the 20 ms stall, less the part of a cycle it began in (a loaded host measured 14.6 ms)
    assert report["worst_tick_late_us"] >= 10_000 and report["late_ticks"] >= 1
    assert report["overruns"] >= 1                   # the grid restarted, no burst of packets
    if 402 not in missed:  # fewer than 402 ticks in 1.2 s of 2 ms cycles: the host's stalls
        pytest.skip(f"the host stalled the KRC: {len(missed)} ticks in 1.2 s ({report})")
    if report["worst_tick_late_us"] < 40_000:        # (a host that stalls the test as well
        # may lose answers for real) the answer to the packet sent before the stall, booked in
        # the two ticks after it, is not a miss; the host's own stalls elsewhere in the run
        # may cost answers (a loaded CI host did), so only these two ticks are judged
        assert missed[402] == missed[400], report
    if report["answered"] < 0.95 * report["sent"]:  # the host's own stalls beside the test's
        assert report["late_ticks"] > 1, report
        pytest.skip(f"the host stalled the KRC beside the test's stall: {report}")
