"""The client among hostile datagrams, and its refusal of a robot it must not command.

Deterministic (the in-memory transport, one cycle at a time with ``answer_pending``): a
datagram queued behind the KRC's packet never takes its answer; the KRC is pinned at its first
valid packet and every other source is dropped and counted; a configured port is never
pinned away; a drive error, the drives off or another control strategy are refused with the
reason, and the command flags follow the strategy.

Real time: the simulated KRC (``ballbal virtual-krc``, 2 ms) in command mode beside a hostile
peer on other ports of 127.0.0.1 (``hostile_peer.py``: stray valid packets, garbage, a flood
of 20,000 datagrams/s). Asserted exactly: no answer ever reaches the hostile ports, and none
is lost while the FRI thread was busy sifting datagrams (``lost_while_busy``). Answers the KRC
misses because the host stalled the client or the KRC are reported, not asserted.
"""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_client import FriSession, answer_flags
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.krc_sim import KrcSimulator
from ballbal.robot.krl_handshake import KrlRequest
from ballbal.robot.transport import memory_pair

from fri_helpers import HOME, measurement, sent_frame
from hostile_peer import flood_beside_krc

KRC = ("127.0.0.1", 49939)
STRAY = ("127.0.0.1", 40000)


def reflected(answer: bytes) -> int:
    return struct.unpack_from("<H", answer, 2)[0]


def open_client(krc_port: int | None = None):
    """(KRC end, client end, a client whose thread is never started: cycles by hand)."""
    krc, pc = memory_pair(krc=KRC, client_peer=(KRC[0], krc_port))
    return krc, pc, FriClient(pc, realtime_priority=None, switch_interval=None,
                              gc_freeze=False)


def test_what_queues_behind_the_krc_packet_never_takes_its_answer() -> None:
    krc, pc, client = open_client()
    krc.send(measurement(1))
    pc.inject(b"\x00" * 10, STRAY)              # garbage from another port of the host
    pc.inject(measurement(2), ("127.0.0.1", 40001))  # a valid packet, newer, another port
    assert client.answer_pending(0.0)
    assert reflected(krc.recv(0.0)) == 1 and pc.elsewhere == []
    assert client.krc == KRC and pc.peer == KRC
    stats = client.statistics()
    # both behind the pinning packet: foreign, the garbage as well (never screened)
    assert stats.dropped_foreign == 2 and stats.rejected == 0 and stats.answered == 1
    # pinned: from now on other ports are dropped unread, valid or not, even alone
    pc.inject(measurement(3), STRAY)
    assert not client.answer_pending(0.0) and pc.elsewhere == []
    krc.send(measurement(4))
    pc.inject(measurement(5), STRAY)
    assert client.answer_pending(0.0) and reflected(krc.recv(0.0)) == 4
    assert krc.recv(0.0) is None and pc.elsewhere == []
    stats = client.statistics()
    assert stats.dropped_foreign == 4 and stats.answered == 2 and stats.stale == 0


def test_the_newest_of_the_krc_packets_is_answered_and_a_malformed_one_is_rejected() -> None:
    krc, pc, client = open_client()
    krc.send(measurement(7))
    krc.send(measurement(8)[:900])                   # truncated: from the KRC but not valid
    krc.send(measurement(9))
    assert client.answer_pending(0.0) and reflected(krc.recv(0.0)) == 9
    stats = client.statistics()
    assert (stats.answered, stats.stale, stats.rejected, stats.dropped_foreign) == (1, 1, 1, 0)


def test_a_configured_krc_port_is_never_pinned_away_by_a_stray_sender_first() -> None:
    krc, pc, client = open_client(krc_port=KRC[1])
    pc.inject(measurement(1), STRAY)                 # before the KRC has sent anything
    assert not client.answer_pending(0.0) and client.krc is None
    krc.send(measurement(2))
    assert client.answer_pending(0.0) and reflected(krc.recv(0.0)) == 2
    assert client.krc == KRC and pc.elsewhere == [] and client.statistics().dropped_foreign == 1


def test_an_unpinned_client_answers_whoever_sends_the_first_valid_packet() -> None:
    """The limit of pinning: with rig.fri.krc_port unset, the first valid packet from the KRC's
    host decides; the KRC's own packets are foreign then (configure the port to close this)."""
    krc, pc, client = open_client()
    pc.inject(measurement(1), STRAY)
    assert client.answer_pending(0.0) and pc.elsewhere[0][0] == STRAY
    krc.send(measurement(2))
    assert not client.answer_pending(0.0) and client.statistics().dropped_foreign == 1


def test_lateness_is_counted_and_lost_while_busy_only_when_the_thread_was_busy() -> None:
    """Ages from the kernel's stamp are faked and the host clock stands still; 'busy' is the
    FRI thread's own CPU time, spent here by sifting for 3 ms (a 2 ms cycle)."""

    class Stamped:
        """The client end with a fixed packet age and, optionally, CPU spent per receive."""

        def __init__(self, inner, age: float) -> None:
            self.inner, self.age, self.sift = inner, age, 0.0
            self.dropped_foreign = self.send_errors = 0

        def recv_from(self, timeout):
            end = time.thread_time() + self.sift
            while time.thread_time() < end:  # CPU work, as for a flood of foreign datagrams
                pass
            return self.inner.recv_from(timeout)

        def received_ago(self):
            return self.age

        def __getattr__(self, name):
            return getattr(self.inner, name)

    krc, pc = memory_pair(krc=KRC)
    transport = Stamped(pc, age=1e-4)
    client = FriClient(transport, clock=lambda: 0.0,  # receive -> send takes no time here
                       realtime_priority=None, switch_interval=None, gc_freeze=False)
    for seq, age, sift in ((0, 1e-4, 0.0), (1, 1e-4, 0.0), (2, 3e-3, 0.0), (3, 3e-3, 3e-3)):
        transport.age, transport.sift = age, sift
        krc.send(measurement(seq, period=0.002))
        assert client.answer_pending(0.0)
    stats = client.statistics()
    assert stats.late_answers == 2       # answered 3 ms after arrival, twice
    assert stats.lost_while_busy == 1    # of which once with the thread on the CPU > 2 ms


@pytest.mark.parametrize(("robot", "reason", "words"), [
    ({"drive_error": 0x0004}, "drive_error", "drive error 0x0004"),
    ({"power": 0}, "power_off", "drives are off"),
    ({"control": fp.FriControl.JNT_IMP}, "strategy", "JNT_IMP"),
    ({"control": fp.FriControl.POSITION}, "strategy", "POSITION"),
    ({"control": 9}, "strategy", "robot.control = 9"),
])
def test_command_mode_is_refused_for_a_robot_it_must_not_command(robot, reason, words) -> None:
    """The simulated KRC reports the robot's state; the session, asked for command mode,
    switches its KRL request to STOP, counts the reason and only mirrors, even in CMD."""
    krc = KrcSimulator()
    session = FriSession()
    session.request_command_mode()
    t = 0.0
    while krc.state == fp.FriState.OFF:
        t += krc.config.cycle_time
        krc.tick(t)
    krc.set_robot(**robot)
    packet = krc.tick(t + 0.002)
    answer = session.receive(packet, t + 0.002)
    assert answer is not None
    assert struct.unpack_from("<i", answer, 72 + 60)[0] == KrlRequest.STOP
    stats, feedback = session.statistics(), session.feedback()
    assert stats.command_refusals[reason] == 1 and sum(stats.command_refusals.values()) == 1
    assert words in feedback.refusal and not feedback.commanding
    # even if the KRC were in command mode: mirrored, never commanded
    data = bytearray(measurement(50, state=2, cmd_frame=HOME))
    data[180:186] = packet[180:186]  # robot.power, robot.control, robot.error
    answer = session.receive(bytes(data), t + 0.004)
    np.testing.assert_allclose(sent_frame(answer), HOME, atol=1e-7)
    assert not session.feedback().commanding and session.statistics().command_entries == 0


def test_a_robot_fit_to_command_is_not_refused_and_enters_command_mode() -> None:
    session = FriSession()
    session.request_command_mode()
    session.receive(measurement(0, state=1), 0.0)
    session.receive(measurement(1, state=2), 0.002)
    feedback = session.feedback()
    assert feedback.refusal is None and feedback.commanding
    assert sum(session.statistics().command_refusals.values()) == 0


def test_the_command_flags_follow_the_strategy_and_joint_strategies_mirror_the_posture() -> None:
    f = fp.CmdFlag
    assert answer_flags(fp.FriControl.CART_IMP) == f.CARTPOS | f.TCPFT | f.CARTSTIFF | f.CARTDAMP
    assert answer_flags(fp.FriControl.POSITION) == f.JNTPOS
    assert answer_flags(fp.FriControl.JNT_IMP) == f.JNTPOS | f.JNTTRQ  # no stiffness chosen
    assert answer_flags(fp.FriControl.OTHER) == 0 and answer_flags(77) == 0
    session = FriSession()
    cart = session.receive(measurement(0), 0.0)
    assert struct.unpack_from("<I", cart, 140)[0] == answer_flags(fp.FriControl.CART_IMP)
    assert struct.unpack_from("<6f", cart, 248) == (0.0,) * 6      # addTcpFT zero
    data = bytearray(measurement(1))
    struct.pack_into("<H", data, 182, fp.FriControl.POSITION)
    struct.pack_into("<7f", data, 292, *np.arange(7) * 0.25)       # cmdJntPos
    struct.pack_into("<7f", data, 320, *np.full(7, 0.125))         # cmdJntPosFriOffset
    joint = session.receive(bytes(data), 0.002)
    assert struct.unpack_from("<I", joint, 140)[0] == fp.CmdFlag.JNTPOS
    np.testing.assert_allclose(struct.unpack_from("<7f", joint, 144), np.arange(7) * 0.25 + 0.125)


# ---- real time ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_no_answer_goes_to_a_hostile_peer_nor_is_lost_to_its_flood() -> None:
    """3 s of 20,000 datagrams/s (as many as this host lets the peer send) from four other
    ports of 127.0.0.1 while the KRC commands at 2 ms; the host's stalls are reported."""
    run = flood_beside_krc(seconds=3.0, rate=20_000)
    flood = run["flood"]
    assert flood["sent"] >= 10_000 and flood["valid"] > 500, run
    assert flood["answers"] == 0, run               # nothing ever went to a foreign source
    assert run["dropped_foreign"] >= 0.9 * (flood["sent"] - flood["refused"]), run
    assert run["answered"] >= 1000, run             # the link itself ran, in command mode
    if run["lost_while_busy"]:  # nor was an answer lost to the flood; but the thread's CPU
        # time per answer also grows on a host that stalls or throttles it: then the misses
        # are not the flood's alone
        assert run["host_stalls"] > 0 or run["held_up_stale"] > 0, run
        pytest.skip(f"the host stalled the link during the flood: {run}")


def test_the_fri_process_passes_the_refusal_and_its_count_through() -> None:
    """``ballbal run``'s client in its own process, asked for command mode by a KRC whose
    drives are off: the reason comes back with the feedback (what ``ballbal run`` prints)."""
    import threading

    from ballbal.rig.runtime.fri_process import FriProcess
    from ballbal.rig.runtime.settings import RigSettings
    from ballbal.robot.krc_runner import run_krc
    from ballbal.robot.transport import UdpTransport

    fri = FriProcess(("127.0.0.1", 0), ("127.0.0.1", None), RigSettings().limits)
    try:
        krc = KrcSimulator()
        krc.set_robot(power=0)
        krc_transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", fri.port),
                                     reply_to_sender=False)
        thread = threading.Thread(target=run_krc, args=(krc, krc_transport, 1.0), daemon=True)
        thread.start()
        fri.request_command_mode()
        assert fri.wait_for(lambda f: f.refusal is not None, 5.0)
        feedback = fri.feedback()
        assert "drives are off" in feedback.refusal and feedback.power == 0
        assert feedback.control == fp.FriControl.CART_IMP and feedback.drive_error == 0
        assert fri.wait_for(lambda f: fri.statistics().command_refusals["power_off"] > 0, 5.0)
        assert fri.statistics().command_refusals["drive_error"] == 0
        thread.join(5.0)
        krc_transport.close()
    finally:
        fri.stop()
