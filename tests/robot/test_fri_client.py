"""The client session, fed datagrams directly: echo, mirroring, entry, twist, holding, fuzz."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krl_handshake import KrlRequest

from fri_helpers import HOME, is_valid_measurement, measurement, sent_frame

DT = 0.002


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def request_of(answer) -> int:
    return struct.unpack_from("<i", answer, 72 + 60)[0]


def test_answers_echo_the_counter_and_mirror_outside_command_mode() -> None:
    session = FriSession()
    moved = HOME.copy()
    moved[0, 3] = 0.61
    answer = bytes(session.receive(measurement(65535, state=1, cmd_frame=moved), 0.0))
    assert len(answer) == 376
    assert struct.unpack_from("<4H", answer, 0) == (1, 65535, 376, 0x1005)
    assert answer[172:220] == measurement(0, cmd_frame=moved)[348:396]  # byte-exact mirror
    assert request_of(answer) == KrlRequest.STOP
    session.request_command_mode()
    answer = bytes(session.receive(measurement(0, state=1), 0.002))
    assert struct.unpack_from("<2H", answer, 0) == (2, 0) and request_of(answer) == 10
    # drives off in CMD: still mirroring
    answer = bytes(session.receive(measurement(1, state=2, power=0, cmd_frame=moved), 0.004))
    np.testing.assert_array_equal(sent_frame(answer), sent_frame(measurement_answer(moved)))
    assert session.statistics().missed_sequence == 0


def measurement_answer(frame: np.ndarray) -> bytes:
    """A command packet whose cartPos is ``frame`` as float32 (for comparisons)."""
    b = bytearray(376)
    struct.pack_into("<12f", b, 172, *frame.reshape(-1))
    return bytes(b)


def run_cmd(session: FriSession, clock: Clock, n: int, start_seq: int = 0,
            each=None) -> np.ndarray:
    """n CMD cycles; returns the sent frames (n, 3, 4)."""
    frames = []
    for k in range(n):
        clock.t += DT
        if each is not None:
            each(k)
        frames.append(sent_frame(session.receive(measurement(start_seq + k, state=2), clock.t)))
    return np.array(frames)


def test_entry_starts_at_the_commanded_pose_and_ramps_to_the_target() -> None:
    clock = Clock()
    session = FriSession(ClientConfig(ramp_time=0.2), clock)
    session.request_command_mode()
    target = np.array([0.55, 0.0, 0.4, 0.0, math.radians(5)])
    frames = run_cmd(session, clock, 500, each=lambda k: session.set_target_pose(target))
    np.testing.assert_allclose(frames[0], HOME, atol=1e-7)           # no jump at entry
    steps = np.linalg.norm(np.diff(frames[:, :, 3], axis=0), axis=1)
    assert steps[:20].max() < steps.max() / 2                          # the ramp
    assert steps.max() <= 0.5 * DT * math.sqrt(3) + 1e-7
    np.testing.assert_allclose(lim.pose_from_frame(frames[-1]), target, atol=1e-6)


def test_twist_is_integrated_every_cycle_even_from_a_50_hz_controller() -> None:
    clock = Clock()
    session = FriSession(ClientConfig(ramp_time=0.05), clock)
    session.request_command_mode()
    v, w = 0.05, 0.1

    def controller(k: int) -> None:
        if k % 10 == 0:  # 50 Hz on a 500 Hz link
            session.set_twist([v, 0, 0], [w, 0, 0])

    frames = run_cmd(session, clock, 750, each=controller)
    x = frames[:, 0, 3]
    alpha_x = np.array([lim.pose_from_frame(f)[3] for f in frames])
    late = slice(250, 750)
    assert np.polyfit(np.arange(500) * DT, x[late], 1)[0] == pytest.approx(v, rel=0.01)
    assert np.polyfit(np.arange(500) * DT, alpha_x[late], 1)[0] == pytest.approx(w, rel=0.01)
    # the controller goes silent: after controller_timeout the pose is held
    frames = run_cmd(session, clock, 200, start_seq=750)
    assert np.ptp(frames[-50:, 0, 3]) < 1e-6
    assert session.statistics().late_controller_cycles > 100


def test_bad_targets_are_counted_and_the_last_good_one_is_held() -> None:
    clock = Clock()
    session = FriSession(clock=clock)
    session.request_command_mode()
    good = np.array([0.52, 0.0, 0.4, 0.0, 0.0])
    run_cmd(session, clock, 10, each=lambda k: session.set_target_pose(good))
    assert not session.set_target_pose(np.array([np.nan, 0, 0, 0, 0]))
    assert not session.set_target_frame(2 * HOME)
    assert not session.set_twist([np.inf, 0, 0], [0, 0, 0])
    frames = run_cmd(session, clock, 400, start_seq=10,
                     each=lambda k: session.set_target_pose(good) if k % 10 == 0 else None)
    np.testing.assert_allclose(frames[-1][:, 3], good[:3], atol=1e-6)
    assert session.statistics().rejected_targets == 3


def test_losing_command_mode_switches_the_request_to_stop() -> None:
    session = FriSession()
    session.request_command_mode()
    session.receive(measurement(0, state=2), 0.0)
    answer = session.receive(measurement(1, state=1), 0.002)
    assert request_of(answer) == KrlRequest.STOP
    assert session.statistics().command_mode_lost == 1


def test_entry_outside_the_workspace_is_refused_and_held() -> None:
    session = FriSession()
    session.request_command_mode()
    session.receive(measurement(0, state=2), 0.0)             # start frame = HOME
    session.receive(measurement(1, state=1), 0.002)
    far = HOME.copy()
    far[1, 3] = 0.5
    session.request_command_mode()
    answers = [bytes(session.receive(measurement(2 + k, state=2, cmd_frame=far), 0.004 + k * DT))
               for k in range(5)]
    assert all(a[172:220] == answers[0][172:220] for a in answers)
    assert request_of(answers[-1]) == KrlRequest.STOP
    assert session.statistics().entries_refused == 1


def _mutate(draw, packet: bytes) -> bytes:
    kind = draw(st.sampled_from(["valid"] * 6 + ["truncated", "oversized", "wrong_id", "random",
                                 "bit_flip", "bit_flip"]))
    if kind == "valid":
        return packet
    if kind == "truncated":
        return packet[:draw(st.integers(0, 915))]
    if kind == "oversized":
        return packet + draw(st.binary(min_size=1, max_size=64))
    if kind == "wrong_id":
        bad = draw(st.integers(0, 65535).filter(lambda v: v != 0x2006))
        return packet[:6] + struct.pack("<H", bad) + packet[8:]
    if kind == "random":
        return draw(st.one_of(st.binary(min_size=916, max_size=916), st.binary(max_size=1200)))
    out = bytearray(packet)
    for bit in draw(st.lists(st.integers(0, 916 * 8 - 1), min_size=1, max_size=8)):
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


@st.composite
def datagram_stream(draw):
    stream = []
    for seq in range(draw(st.integers(1, 50))):
        state = draw(st.sampled_from([1] + [2] * 8))
        offset = np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3)))
        frame = HOME.copy()
        if draw(st.integers(0, 9)) == 0:
            frame[:, 3] += offset
        target = None
        if draw(st.booleans()):
            value = st.one_of(st.floats(-1.0, 1.0), st.just(math.nan))
            target = np.array(draw(st.lists(value, min_size=5, max_size=5))) + [0.5, 0, 0.4, 0, 0]
        stream.append((_mutate(draw, measurement(seq, state=state, cmd_frame=frame)), target))
    return stream


def feed_and_check(stream) -> int:
    """Feed (datagram, target or None) pairs; assert the fuzz properties; return the number of
    moving commands checked against the limits."""
    clock = Clock()
    config = ClientConfig()
    session = FriSession(config, clock)
    session.request_command_mode()
    invalid = checked = 0
    run: list[np.ndarray] = []  # wire frames of the current commanding run
    u_prev = np.zeros(6)
    for data, target in stream:
        clock.t += DT
        if target is not None:
            session.set_target_pose(target)
        answer = session.receive(data, clock.t)
        if not is_valid_measurement(data):
            invalid += 1
            assert answer is None
            continue
        assert answer is not None
        assert struct.unpack_from("<H", answer, 2) == struct.unpack_from("<H", data, 0)
        state = struct.unpack_from("<H", data, 144)[0]
        power, control, error = struct.unpack_from("<3H", data, 180)
        if state != 2 or power == 0 or control != 2 or error:  # mirrored, never commanded
            run = []
            continue
        frame = sent_frame(answer)
        if not run:
            assert bytes(answer[172:220]) == data[348:396]  # entry: the commanded pose itself
            u_prev = np.zeros(6)
        elif not np.array_equal(frame, run[-1]):
            start = session.start_frame
            c_prev = lim.relative_coordinates(run[-1], start)
            c = lim.relative_coordinates(frame, start)
            assert lim.check_step(c_prev, u_prev, c, session.command_period,
                                  config.limits) == lim.Violation.NONE
            u_prev = c - c_prev
            checked += 1
        else:
            u_prev = np.zeros(6)
        run.append(frame)
    stats = session.statistics()
    assert stats.rejected == invalid
    assert stats.received == len(stream) == stats.answered + stats.rejected
    assert sum(stats.rejected_by_field.values()) == invalid
    return checked


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(datagram_stream())
def test_fuzz_never_raises_counts_rejections_and_keeps_the_limits(stream) -> None:
    """Hypothesis streams, ~3,000 datagrams per run (the seeded stream below adds 3,000 more;
    the benchmark runs >= 1e5)."""
    if feed_and_check(stream):
        event("a moving command was checked")


def test_long_seeded_stream_keeps_the_limits_while_moving() -> None:
    """3,000 datagrams, mostly valid CMD packets, random far targets and random corruption."""
    rng = np.random.default_rng(4)
    stream = []
    for seq in range(3000):
        data = bytearray(measurement(seq, state=1 if rng.random() < 0.01 else 2))
        if rng.random() < 0.1:
            data[rng.integers(916)] ^= 1 << int(rng.integers(8))
        target = None
        if seq % 10 == 0:
            target = np.array([0.5, 0, 0.4, 0, 0]) + rng.uniform(-0.3, 0.3, 5)
        stream.append((bytes(data), target))
    assert feed_and_check(stream) > 1000


def test_client_thread_answers_over_the_memory_pair_and_stops_on_a_socket_error() -> None:
    from ballbal.robot.fri_thread import FriClient
    from ballbal.robot.transport import memory_pair

    krc, pc = memory_pair()
    with FriClient(pc) as client:
        for seq in range(5):
            krc.send(measurement(seq))
            answer = krc.recv(1.0)
            assert answer is not None and struct.unpack_from("<H", answer, 2)[0] == seq
        assert client.wait_for(lambda f: f.state == 1, 1.0) and client.running
    assert client.statistics().answered == 5 and not client.running

    class Broken:
        dropped_foreign = send_errors = 0

        def recv_from(self, timeout):
            raise OSError("socket closed")

    broken = FriClient(Broken()).start()
    broken._thread.join(timeout=1.0)      # the thread ends by itself
    assert isinstance(broken.error, OSError) and not broken.running


def test_feedback_reports_the_krl_slots_and_the_measured_pose() -> None:
    session = FriSession()
    assert session.feedback() is None
    msr = HOME.copy()
    msr[2, 3] = 0.375
    session.receive(measurement(4, state=1, quality=2, msr_frame=msr, krl_status=10, fault=3),
                    1.5)
    feedback = session.feedback()
    assert (feedback.krl_status, feedback.fault, feedback.time) == (10, 3, 1.5)
    assert feedback.quality == 2 and feedback.state == 1 and not feedback.commanding
    np.testing.assert_allclose(feedback.msr_pose, [0.5, 0.0, 0.375, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(feedback.sent_frame, HOME, atol=1e-7)


def test_the_host_holding_up_the_waiting_thread_is_measured_and_its_skipped_packets_counted():
    """Wake-ups are timed from the packet's arrival at the socket: one on time, one after the
    host held the thread up 5 ms while three packets queued (the newest answered, two skipped:
    answers the KRC misses through the host, counted as such); then an answer during which
    the thread was off the CPU for 5 ms, and the packet skipped at the wake-up after it."""
    import threading
    import time

    from ballbal.robot.fri_thread import FriClient
    from ballbal.robot.transport import memory_pair

    class HeldUp:
        """The client's transport; ``go`` lets the FRI thread take what is queued."""
        dropped_foreign = send_errors = 0

        def __init__(self, inner) -> None:
            self.inner, self.go, self.age, self.pause = inner, threading.Event(), 0.0, 0.0

        def recv_from(self, timeout):
            if not self.go.wait(timeout):
                return None
            self.go.clear()
            return self.inner.recv_from(0.0)

        def drain(self):
            return self.inner.drain()

        def pin(self, address):
            self.inner.pin(address)

        def admit(self, source):
            return self.inner.admit(source)

        def send_to(self, data, destination):
            time.sleep(self.pause)  # off the CPU in the middle of an answer
            return self.inner.send_to(data, destination)

        def received_ago(self):
            return self.age

    krc, pc = memory_pair()
    transport = HeldUp(pc)
    with FriClient(transport) as client:
        for seqs, age, pause in (((0,), 2e-4, 0.0), ((1, 2, 3), 5e-3, 0.0), ((4,), 2e-4, 5e-3),
                                 ((5, 6), 2e-4, 0.0)):
            for seq in seqs:
                krc.send(measurement(seq))
            transport.age, transport.pause = age, pause
            transport.go.set()
            answer = krc.recv(1.0)
            assert answer is not None and struct.unpack_from("<H", answer, 2)[0] == seqs[-1]
            assert krc.recv(0.05) is None  # one answer per wake-up
        stats = client.statistics()
    assert stats.answered == 4 and stats.stale == 3
    assert stats.held_up == 2 and stats.held_up_stale == 3
    assert stats.wakeup_max == pytest.approx(5e-3) and stats.wakeup_p50 == pytest.approx(2e-4)
    assert stats.turnaround_max > 5e-3
