"""The simulated KRC in lockstep with the client session (no sockets, simulated time)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from ballbal.robot import fri_protocol as fp
from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.robot.krl_handshake import KrcFault, KrlStatus

HOME = (0.5, 0.0, 0.4, 0.0, 0.0)
T = 0.002


class Lockstep:
    """A simulator and a session wired together; ``answer`` may be replaced to misbehave."""

    def __init__(self, seed: int = 0, latency: float = 1e-4,
                 client: ClientConfig = ClientConfig(), **config) -> None:
        self.sim = KrcSimulator(KrcConfig(home_pose=HOME, **config), np.random.default_rng(seed))
        self.clock = 0.0
        self.session = FriSession(client, clock=lambda: self.clock)
        self.latency = latency
        self.answer = lambda packet, now: self.session.receive(packet, now)
        self.packets: list[bytes] = []

    def run(self, seconds: float, each=None) -> None:
        for _ in range(round(seconds / self.sim.config.cycle_time)):
            self.clock += self.sim.config.cycle_time
            packet = self.sim.tick(self.clock)
            if each is not None:
                each()
            if packet is None:
                continue
            self.packets.append(packet)
            answer = self.answer(packet, self.clock)
            if answer is not None:
                self.sim.receive(bytes(answer), self.clock + self.latency)

    def enter_command_mode(self) -> None:
        self.session.request_command_mode()
        self.run(0.5)
        assert self.sim.state == fp.FriState.CMD


def test_off_then_mon_then_cmd_by_the_krl_handshake() -> None:
    rig = Lockstep()
    assert rig.sim.tick(0.0) is None and rig.sim.state == fp.FriState.OFF  # silent while OFF
    rig.run(0.1)
    assert rig.sim.state == fp.FriState.MON and rig.sim.status == KrlStatus.MONITOR
    assert rig.sim.quality < fp.FriQuality.PERFECT          # window not full yet
    rig.run(0.3)
    assert rig.sim.quality == fp.FriQuality.PERFECT and rig.sim.state == fp.FriState.MON
    rig.enter_command_mode()
    packet = fp.decode_measurement(rig.packets[-1])
    assert packet.intf.state == fp.FriState.CMD and packet.krl.int_data[15] == KrlStatus.COMMAND
    assert packet.intf.answer_rate == 1.0 and packet.intf.miss_counter == 0
    assert packet.head.refl_seq_count == (packet.head.send_seq_count - 1) % 65536
    assert packet.intf.desired_cmd_sample_time == pytest.approx(T)
    rig.session.request_monitor_mode()
    rig.run(0.1)
    assert rig.sim.state == fp.FriState.MON and rig.sim.fault == KrcFault.NONE


def test_command_mode_is_refused_below_perfect() -> None:
    rig = Lockstep(latency=0.0015)  # answers arrive, but late: mean latency > T/2
    rig.session.request_command_mode()
    rig.run(1.0)
    assert rig.sim.quality == fp.FriQuality.OK
    assert rig.sim.state == fp.FriState.MON and rig.sim.fault == KrcFault.START_REFUSED


def test_dropped_answers_grade_the_link() -> None:
    rig = Lockstep()
    count = [0]
    inner = rig.answer

    def lossy(packet, now):
        count[0] += 1
        return inner(packet, now) if count[0] % 10 else None   # 90 % answered

    rig.answer = lossy
    rig.run(1.0)
    assert rig.sim.quality == fp.FriQuality.BAD
    assert fp.decode_measurement(rig.packets[-1]).intf.answer_rate == pytest.approx(0.9)


def test_commanded_move_is_followed_and_measured_with_small_noise() -> None:
    rig = Lockstep()
    rig.enter_command_mode()
    target = np.array(HOME) + [0.05, 0.0, 0.0, 0.0, math.radians(5)]
    rig.run(1.5, each=lambda: rig.session.set_target_pose(target))
    assert rig.sim.faults == []
    np.testing.assert_allclose(rig.sim.plate.pose, target, atol=1e-5)
    msr = np.array([lim.pose_from_frame(fp.decode_measurement(p).data.msr_cart_pos)
                    for p in rig.packets[-100:]])
    noise = msr[:, :3] - target[:3]
    assert 5e-6 < noise.std() < 1e-4                      # measured, but below 0.1 mm
    # the inner loop is third order: the plate's acceleration is continuous and returns to 0
    assert np.all(np.abs(rig.sim.plate.accel) < 1e-3)


def test_a_raw_jump_is_an_interpolation_error_and_brakes() -> None:
    rig = Lockstep()
    rig.enter_command_mode()
    inner = rig.answer

    def jump(packet, now):
        answer = bytearray(inner(packet, now))
        struct.pack_into("<f", answer, 172 + 4 * 3, struct.unpack_from("<f", answer, 172 + 12)[0]
                         + 0.01)                          # x + 1 cm in one cycle
        return answer

    rig.answer = jump
    rig.run(0.01)
    assert rig.sim.state == fp.FriState.MON and rig.sim.fault == KrcFault.INTERPOLATION
    assert np.all(np.abs(rig.sim.plate.rate) < 1e-9) and rig.sim.plate.pose[0] < HOME[0] + 1e-3
    assert fp.decode_measurement(rig.packets[-1]).krl.int_data[14] == KrcFault.INTERPOLATION
    # the latch: the client saw command mode end, asks for STOP; a new START is honoured
    rig.answer = inner
    rig.run(0.1)
    assert rig.session.statistics().command_mode_lost == 1
    rig.enter_command_mode()


def test_an_entry_that_does_not_match_the_krl_pose_is_refused() -> None:
    rig = Lockstep()
    inner = rig.answer

    def offset_entry(packet, now):
        answer = bytearray(inner(packet, now))
        struct.pack_into("<f", answer, 172 + 12, 0.51)      # never mirrored x
        return answer

    rig.answer = offset_entry
    rig.session.request_command_mode()
    rig.run(0.5)
    assert KrcFault.INTERPOLATION in [fault for _, fault in rig.sim.faults]


def test_a_silent_client_drops_the_krc_to_mon() -> None:
    rig = Lockstep()
    rig.enter_command_mode()
    rig.answer = lambda packet, now: None
    rig.run(0.05)
    assert rig.sim.state == fp.FriState.MON and rig.sim.fault == KrcFault.QUALITY
    assert rig.sim.faults[-1][0] == pytest.approx(rig.sim.time - 0.03, abs=0.01)


def test_seeded_runs_are_identical() -> None:
    runs = []
    for _ in range(2):
        rig = Lockstep(seed=7)
        rig.run(0.3)
        runs.append(rig.packets[-1][244:292])
    assert runs[0] == runs[1]


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="noise_std"):
        KrcConfig(noise_std=(2e-4, 0.0))
    with pytest.raises(ValueError, match="cycle_time"):
        KrcConfig(cycle_time=0.0005)


def test_per_axis_poles_set_each_axis_speed() -> None:
    slow_z = np.tile([-30.0, -40.0, -50.0], (5, 1))
    slow_z[2] = [-3.0, -4.0, -5.0]
    rig = Lockstep(poles=tuple(map(tuple, slow_z)))
    assert np.array(rig.sim.config.poles).shape == (5, 3)
    rig.enter_command_mode()
    target = np.array(HOME) + [0.02, 0.0, 0.02, 0.0, 0.0]
    rig.run(0.4, each=lambda: rig.session.set_target_pose(target))
    error = np.abs(rig.sim.plate.pose - target)
    assert error[0] < 1e-4 < 1e-3 < error[2]          # x has settled, the slow z has not
    assert KrcConfig(poles=(-1 + 1j, -1 - 1j, -2)).poles[4][2] == -2
    with pytest.raises(ValueError, match="poles"):
        KrcConfig(poles=(-1.0, 2.0, -3.0))


def test_missing_answers_during_a_fast_move_are_caught_up_without_a_fault() -> None:
    fast = lim.CartesianLimits(max_linear_velocity=0.8)     # 1.6 mm per cycle; the KRC: 2 mm
    rig = Lockstep(client=ClientConfig(limits=fast))
    rig.enter_command_mode()
    count = [0]
    inner = rig.answer

    def lossy(packet, now):   # the answer is computed (the client steps) but one in 50 is lost
        answer = inner(packet, now)
        count[0] += 1
        return None if count[0] % 50 == 0 else answer

    rig.answer = lossy
    target = np.array(HOME) + [0.1, 0.0, 0.0, 0.0, 0.0]
    rig.run(1.0, each=lambda: rig.session.set_target_pose(target))
    assert rig.sim.faults == [] and rig.sim.state == fp.FriState.CMD
    np.testing.assert_allclose(rig.sim.plate.pose, target, atol=1e-4)


def test_a_packet_sent_late_keeps_its_full_cycle_for_the_answer() -> None:
    rig = Lockstep()
    rig.run(0.4)                                  # MON, PERFECT, every answer on time
    sim, session, t = rig.sim, rig.session, rig.clock
    answered, missed = sim.counts["answered"], sim.counts["missed"]
    for delay in (0.0018, 0.0021):                # after its sending: in time, then too late
        first = sim.tick(t + T)
        sim.sent(t + T + 0.0015)                  # this simulator sent it 1.5 ms late
        second = sim.tick(t + 2 * T)              # the next one on time, before the answer
        sim.receive(bytes(session.receive(second, t + 2 * T)), t + 2 * T + 1e-4)
        sim.receive(bytes(session.receive(first, t + T + 0.0015)), t + T + 0.0015 + delay)
        t += 2 * T
    sim.tick(t + T)
    # answered: the last packet of the run, the late one answered after 1.8 ms, both on time
    assert sim.counts["answered"] - answered == 4 and sim.counts["missed"] - missed == 1
    assert sim.counts["late"] == 1


def test_after_a_late_tick_the_pacing_restarts_its_grid_and_never_bunches_packets() -> None:
    """``run_krc`` on a simulated clock, three ticks held up so that the next one starts
    0.7 ms late (a little: the grid holds), 1.3 ms late (more than half a cycle: the grid
    restarts from that tick) and 5 ms late (a whole cycle too). Packets never leave less than
    half a cycle apart; on the old absolute grid the 1.3 ms tick's successor would have left
    0.7 ms after it, with the late packet's answer still on its way."""
    from ballbal.robot.krc_runner import run_krc

    period = KrcConfig().cycle_time
    clock = [100.0]
    sent: list[float] = []
    delays = {300: period + 0.7e-3, 400: period + 1.3e-3, 500: period + 5e-3}
    ticks = [0]

    class Transport:
        def send(self, data: bytes) -> None:
            sent.append(clock[0])

        def recv(self, timeout: float):
            clock[0] += timeout          # nobody answers: the wait runs out
            return None

    def hold_up(sim: KrcSimulator) -> None:
        ticks[0] += 1
        clock[0] += delays.get(ticks[0], 0.0)

    report = run_krc(KrcSimulator(KrcConfig()), Transport(), 1.5, clock=lambda: clock[0],
                     on_tick=hold_up, gc_freeze=False)
    gaps = np.diff(sent)
    assert report["late_ticks"] == 2 and report["overruns"] == 1, report
    assert gaps.min() >= 0.5 * period - 1e-9, gaps.min()
    short = gaps[gaps < period - 1e-9]
    np.testing.assert_allclose(short, [period - 0.7e-3], atol=1e-9)   # only the grid kept
    np.testing.assert_allclose(np.sort(gaps)[-3:], [period + 0.7e-3, period + 1.3e-3,
                                                    period + 5e-3], atol=1e-9)


def test_lockstep_pacing_sends_each_packet_after_the_last_ones_answer() -> None:
    """``run_krc_lockstep`` with a session answering through a fake transport: tick k at
    exactly k T, each packet only once the last one was answered, a packet the transport
    lost (``send`` False) not waited for, one left unanswered waited for until the timeout
    (counted) and booked missed; the link is PERFECT (every answer at its packet's time),
    so the KRL handshake enters command mode."""
    from ballbal.robot.krc_runner import run_krc_lockstep

    session = FriSession(ClientConfig(), clock=lambda: times[-1])
    times: list[float] = [0.0]
    before: list[float] = []
    log = {"sent": 0, "lost": 0, "queue": []}
    lose, ignore = {40}, {60}

    class Transport:
        def send(self, data: bytes) -> bool:
            assert not log["queue"], "a packet left before the last one's answer came"
            log["sent"] += 1
            if log["sent"] in lose:
                log["lost"] += 1
                return False
            if log["sent"] not in ignore:
                log["queue"].append(bytes(session.receive(data, times[-1])))
            return True

        def recv(self, timeout: float):
            return log["queue"].pop(0) if log["queue"] else None

    sim = KrcSimulator(KrcConfig(home_pose=HOME))
    session.request_command_mode()
    report = run_krc_lockstep(sim, Transport(), times.append, lambda: len(times) > 501, 0.01,
                              before_tick=before.append)
    assert report["ticks"] == 500 and report["answer_timeouts"] == 1
    np.testing.assert_array_equal(times[1:], np.arange(501) * T)  # exactly k T
    assert before == times[1:]
    assert report["sent"] == log["sent"] and report["missed"] == 2  # the lost one, the ignored one
    assert report["answered"] == log["sent"] - 3  # the last one is booked at the next tick
    assert sim.state == fp.FriState.CMD and session.feedback().commanding
