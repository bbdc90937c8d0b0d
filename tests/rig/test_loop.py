"""The rig loop on a deterministic one-thread rig (simulated KRC, FRI session, plant, fake vision).

What could fail: the catch rule, the plate frame at capture time, the delay-compensated EKF and
the LQR acting together on a ball that really rolls; a fault that must level the plate without
a jump; the limits of every command the KRC received; the journal's columns.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.config import default_experiment
from ballbal.control.design import design_experiment
from ballbal.model.state import BALL_POS
from ballbal.rig.runtime.fri_tap import ARRIVAL, CART, FRI_COLUMNS, RECV, SEND, FriTap
from ballbal.rig.runtime.journal import Journal, read_events, read_journal, EventLog
from ballbal.rig.runtime.loop import RigLoop, journal_columns
from ballbal.rig.runtime.pose_history import PoseHistory
from ballbal.rig.runtime.run import drive
from ballbal.rig.runtime.settings import RigSettings
from ballbal.robot import limits as lim
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krl_handshake import KrcFault
from ballbal.robot.transport import memory_pair

from sync_rig import CYCLE, HOME, FakeVision, RigReader, SyncRig, start_commanding


@pytest.fixture(scope="module")
def experiment():
    return default_experiment()


@pytest.fixture(scope="module")
def design(experiment):
    return design_experiment(experiment)


def run(experiment, design, tmp_path, seconds, ball=(0.01, -0.005), setup=None, vision=None,
        settings=RigSettings(), on_step=None):
    rig = SyncRig(experiment, settings.limits, ball=ball)
    if setup is not None:
        setup(rig)
    assert start_commanding(rig)
    journal = Journal(tmp_path / "journal.csv", journal_columns(True), fsync_interval=None)
    events = EventLog(tmp_path / "events.jsonl", fsync_interval=None)
    loop = RigLoop(experiment, design, vision or FakeVision(np.random.default_rng(3)),
                   rig.session, settings, journal, events, clock=lambda: rig.t)
    result = drive(loop, RigReader(rig), seconds, on_step=on_step, clock=lambda: rig.t)
    journal.close()
    events.close()
    return rig, loop, result, read_journal(tmp_path / "journal.csv"), read_events(
        tmp_path / "events.jsonl")


def assert_commands_within_limits(rig, limits):
    """Every cartPos the KRC received passes the limits at the 2 ms cycle, relative to the
    session's start frame."""
    start = rig.session.start_frame
    c = np.array([lim.relative_coordinates(frame, start) for _, frame in rig.sent])
    steps = np.diff(c, axis=0)
    for k in range(2, len(c)):
        assert lim.check_step(c[k - 1], steps[k - 2], c[k], CYCLE, limits, 1e-5) == 0, k


def test_catches_the_ball_from_wait_and_holds_it(experiment, design, tmp_path):
    rig, loop, result, rows, events = run(experiment, design, tmp_path, 6.0)
    transitions = [e for e in events if e["kind"] == "transition"]
    assert transitions[0]["from"] == "WAIT" and transitions[0]["to"] == "BALANCE"
    caught = transitions[0]["t"]
    assert 0.5 <= caught - rows["t"].iloc[0] < 1.0  # seen near the centre for 0.5 s
    assert result.stopped_cleanly and rows["state"].iloc[-1] == "STOPPED"
    balancing = rows[(rows["state"] == "BALANCE") & (rows["t"] > caught + 2.0)]
    error = np.hypot(balancing["true_x_B"], balancing["true_y_B"])
    assert len(balancing) > 100 and np.sqrt(np.mean(error**2)) < 0.003
    # the estimate in P agrees with the truth, although the camera sees the ball 60 ms late
    assert np.abs(balancing["hat_x_B"] - balancing["true_x_B"]).max() < 0.004
    assert rig.krc.faults == [] and rig.krc.counts["missed"] == 0
    assert_commands_within_limits(rig, RigSettings().limits)


def test_blackout_faults_and_levels_the_plate_without_a_jump(experiment, design, tmp_path):
    def blackout(rig):
        rig.blackout = (2.5, 2.8)

    rig, loop, result, rows, events = run(experiment, design, tmp_path, 6.0, setup=blackout)
    transitions = [(e["from"], e["to"], e["cause"]) for e in events if e["kind"] == "transition"]
    assert transitions[1][:2] == ("BALANCE", "FAULT") and "vision lost" in transitions[1][2]
    assert ("FAULT", "LEVEL") in [t[:2] for t in transitions]
    levelled = rows[rows["state"] == "LEVEL"]
    assert len(levelled) > 0
    assert loop.counts["skipped_frames"] > 0  # the estimator predicted over the blackout
    last = rows.iloc[-1]
    assert abs(last["cmd_alpha_x"]) < 1e-9 and abs(last["cmd_alpha_y"]) < 1e-9
    assert rig.krc.faults == []  # no interpolation error: no jump anywhere
    commands = rows[[f"cmd_{n}" for n in ("x_P", "y_P", "z_P", "alpha_x", "alpha_y")]].to_numpy()
    assert np.abs(np.diff(commands[:, 3:], axis=0)).max() < 0.01  # rad per frame
    assert_commands_within_limits(rig, RigSettings().limits)


def test_dropouts_outliers_and_packet_loss_keep_the_ball_on(experiment, design, tmp_path):
    def faults(rig):
        rig.dropout_rate, rig.packet_loss = 0.10, 0.01

    vision = FakeVision(np.random.default_rng(5), outlier_rate=0.05)
    rig, loop, result, rows, events = run(experiment, design, tmp_path, 6.0, setup=faults,
                                          vision=vision)
    states = [e["to"] for e in events if e["kind"] == "transition"]
    assert states[0] == "BALANCE" and "FAULT" not in states
    assert rig.on_plate
    balancing = rows[rows["state"] == "BALANCE"]
    assert np.hypot(balancing["true_x_B"], balancing["true_y_B"]).max() < 0.03
    assert loop.counts["rejected"] > 3  # the outliers were seen and gated
    assert (rows["ball_status"] == "absent").sum() > 20  # dropped frames
    assert rig.krc.faults == []


def test_one_burst_of_lost_answers_does_not_fault_the_balance(experiment, design, tmp_path):
    """The PC held up 12 ms answers nothing for 6 cycles: the KRC grades BAD for its 100-packet
    window and stays in command mode; the supervisor, told of a quality below OK only once it
    lasts longer than that window, keeps balancing."""
    def stall(rig):
        rig.stalls = [(3.0, 3.012)]

    rig, loop, result, rows, events = run(experiment, design, tmp_path, 5.0, setup=stall)
    assert (rows["fri_quality"] < 2).any()  # the dip happened
    states = [e["to"] for e in events if e["kind"] == "transition"]
    assert states[0] == "BALANCE" and "FAULT" not in states
    assert rig.krc.faults == [] and loop.command_lost is None and result.reason == (
        "duration reached")


def test_answers_that_keep_getting_lost_fault_the_balance(experiment, design, tmp_path):
    """From 3 s on, 8 % of the answers are lost: the quality stays BAD past the KRC's window,
    and the supervisor faults on it (the KRC, never 10 missed in a row, stays in command)."""
    held = {}

    def lossy(loop):
        if loop.last["t"] > 3.0:
            held["rig"].packet_loss = 0.08

    rig, loop, result, rows, events = run(experiment, design, tmp_path, 5.0,
                                          setup=lambda r: held.update(rig=r), on_step=lossy)
    faults = [e for e in events if e["kind"] == "transition" and e["to"] == "FAULT"]
    assert faults and faults[0]["cause"].startswith("FRI quality")
    assert 3.25 < faults[0]["t"] < 4.0 and loop.command_lost is None


def test_the_krc_leaving_command_mode_ends_the_run(experiment, design, tmp_path):
    """40 ms without answers: the KRC leaves command mode (10 missed in a row) and holds the
    robot; the run ends at once with the KRC's reason, journaled."""
    def stall(rig):
        rig.stalls = [(3.0, 3.04)]

    rig, loop, result, rows, events = run(experiment, design, tmp_path, 6.0, setup=stall)
    assert [fault for _, fault in rig.krc.faults] == [KrcFault.QUALITY]
    assert result.reason == loop.command_lost and "fault QUALITY" in result.reason
    assert not result.stopped_cleanly and result.duration < 4.0
    (lost,) = [e for e in events if e.get("message") == "command mode lost"]
    assert lost["fault"] == "QUALITY" and 3.0 < lost["t"] < 3.2
    assert rows["commanding"].iloc[-1] == 0 and (rows["commanding"] == 1).sum() > 100


def test_the_estimator_predicts_with_the_commands_the_fri_session_sent(experiment, design,
                                                                       tmp_path):
    """Over each frame the estimator's command is the mean of the session's 10 cycles towards the
    loop's target (float32 on the wire), not the target. (The frames that queued up while the
    loop started are taken at once, in WAIT, whose target the session already holds.)"""
    rigs, steps = [], []

    def record(loop):
        steps.append((rigs[0].t, loop._u_model.copy(), loop._sent - loop.home))

    rig, loop, result, rows, events = run(experiment, design, tmp_path, 3.0, setup=rigs.append,
                                          on_step=record)
    start = rig.session.start_frame
    worst, shaped, frames = 0.0, 0.0, 0
    for (t0, held, target), (t1, _, _) in zip(steps[:-1], steps[1:]):
        cycles = [frame for t, frame in rig.sent if t0 < t <= t1]
        if len(cycles) != 10:
            continue
        frames += 1
        mean = np.mean([lim.relative_coordinates(frame, start) for frame in cycles], axis=0)
        got = lim.pose_from_frame(lim.frame_from_relative(mean, start)) - loop.home
        worst = max(worst, np.abs(got - held).max())
        shaped = max(shaped, np.abs(target - held).max())
    assert frames > 130 and worst < 2e-6, (frames, worst)
    assert shaped > 1e-4, shaped  # the limits held the robot back from the targets


def test_no_ball_keeps_the_plate_home(experiment, design, tmp_path):
    rig, loop, result, rows, events = run(experiment, design, tmp_path, 1.5, ball=None)
    assert set(rows["state"]) <= {"WAIT", "STOPPED"}
    commands = rows[["cmd_x_P", "cmd_y_P", "cmd_z_P", "cmd_alpha_x", "cmd_alpha_y"]].to_numpy()
    assert np.allclose(commands, HOME, atol=1e-4)
    assert (rows["seen_left"] == 0).all()


def test_journal_columns_and_fri_tap(experiment):
    columns = journal_columns(True)
    assert len(set(columns)) == len(columns)
    assert "hat_sigma" in columns and "hat_x_B" in columns and "cmd_alpha_y" in columns
    krc, client = memory_pair()
    times = iter(np.arange(100) * 0.001)
    tap = FriTap(client, lambda: next(times), size=4)
    answer = bytearray(264)
    frame = np.arange(12, dtype="<f4")
    answer[172:172 + 48] = frame.tobytes()
    for _ in range(6):
        krc.send(b"x")
        assert tap.recv(0.1) == b"x"
        tap.send(answer)
    end, rows = tap.rows(0)
    assert end == 6 and rows.shape == (4, len(FRI_COLUMNS))  # the ring keeps the newest 4
    assert np.all(rows[:, SEND] > rows[:, RECV]) and np.allclose(rows[:, CART], frame)
    assert np.isnan(rows[:, ARRIVAL]).all()  # a memory transport has no kernel stamp


def test_pose_history_interpolates_and_holds_the_ends():
    history = PoseHistory()
    assert history.at(0.0) is None
    history.add(1.0, np.zeros(5))
    history.add(2.0, np.ones(5))
    assert np.allclose(history.at(1.25), 0.25)
    assert np.allclose(history.at(5.0), 1.0) and np.allclose(history.at(0.0), 0.0)


#: The FRI thread held up this long (s) while waiting for a packet: the host stalled it.
HOST_STALL = 5e-3


def _excuse_a_host_stall(stats) -> None:
    """Skip a failed real-time test whose FRI thread the host held up for milliseconds while
    it waited (its wake-up delay, from the kernel's receive stamps): ten answers missed in a
    row end the KRC's command mode, whatever the code does. Return to fail it otherwise."""
    if stats is not None and stats.wakeup_max > HOST_STALL:
        pytest.skip(f"the host held the waiting FRI thread up {1e3 * stats.wakeup_max:.1f} ms "
                    f"({stats.held_up} wake-ups late by more than "
                    f"{1e3 * ClientConfig().held_up_after:g} ms): the relay cannot be judged "
                    "on this host")


def test_fri_process_relays_targets_feedback_and_answers():
    """The FRI client in its own process, against a simulated KRC on UDP in this one."""
    import threading
    import time

    from ballbal.rig.runtime.fri_process import FriProcess
    from ballbal.rig.runtime.fri_tap import turnaround
    from ballbal.robot.krc_runner import run_krc
    from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
    from ballbal.robot.transport import UdpTransport

    settings = RigSettings()
    fri = FriProcess(("127.0.0.1", 0), ("127.0.0.1", None), settings.limits)
    try:
        krc_transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", fri.port),
                                     reply_to_sender=False)
        krc = KrcSimulator(KrcConfig(home_pose=tuple(HOME)))
        thread = threading.Thread(target=run_krc, args=(krc, krc_transport, 6.0),
                                  kwargs={"realtime_priority": True}, daemon=True)
        thread.start()
        try:
            assert fri.wait_for(lambda f: True, 5.0)
            fri.request_command_mode()
            assert fri.wait_for(lambda f: f.commanding and fri.start_frame is not None, 5.0), \
                krc.faults
            assert np.allclose(fri.start_frame[:, 3], HOME[:3], atol=1e-6)
            time.sleep(0.6)  # past the velocity ramp of the command mode's entry
            # the FRI thread takes a new target at the very next packet: the first answer to a
            # packet received after the hand-over moves away from the pose held until then
            rng = np.random.default_rng(0)
            for k in range(12):
                time.sleep(0.002 * rng.random())
                held = fri.tap.rows(fri.tap.written - 1)[1][-1, CART]
                step = np.array([0.0, 0.0005 * ((k + 1) % 2), 0, 0, 0])
                assert fri.set_target_pose(HOME + step)
                handed = time.monotonic()
                time.sleep(0.01)
                rows = fri.tap.rows(fri.tap.written - 20)[1]
                first = rows[rows[:, RECV] > handed][0, CART]
                assert not np.allclose(first, held, rtol=0, atol=1e-9), k
                assert fri.wait_for(lambda f: np.allclose(  # settled: the pose is held again
                    fri.tap.rows(fri.tap.written - 2)[1][0, CART],
                    fri.tap.rows(fri.tap.written - 2)[1][1, CART], rtol=0, atol=0), 1.0)
            target = HOME + np.array([0.0, 0.01, 0.0, 0.02, 0.0])
            assert fri.set_target_pose(target) and not fri.set_target_pose(np.full(5, np.nan))
            assert fri.wait_for(lambda f: np.allclose(f.msr_pose, target, atol=5e-4), 2.0)
            end, rows = fri.tap.rows(0)
            assert end > 200 and np.all(rows[:, SEND] >= rows[:, RECV])
            wakeup = rows[:, RECV] - rows[:, ARRIVAL]  # the kernel's stamp, on the loop's clock
            assert np.isfinite(wakeup).all() and np.median(wakeup) < 1e-3
            assert wakeup.min() > -2e-4
            assert np.isfinite(turnaround(rows)).all()
            stats = fri.statistics()
            assert stats is not None and stats.answered >= end - 5
            assert krc.faults == []
        except AssertionError:
            _excuse_a_host_stall(fri.statistics())
            raise
        thread.join(8.0)
        krc_transport.close()
    finally:
        fri.stop()
    assert not fri.process.is_alive()


def test_status_line_shows_state_ball_quality_latency_and_counters():
    import io

    from ballbal.rig.runtime.status import StatusLine
    from ballbal.rig.runtime.supervisor import State

    now = [0.0]
    stream = io.StringIO()
    line = StatusLine(stream, rate_hz=5.0, clock=lambda: now[0])
    last = {"state": State.BALANCE, "ball": np.array([0.004, -0.002]), "quality": 3,
            "latency": 0.0021}
    counts = {"frames": 615, "missing_frames": 3, "rejected": 2, "limit_violations": 0}
    assert line.update(last, counts, lambda: (8e-5, 3.1e-4, 2))
    now[0] = 1.0
    assert not line.update(last, counts)  # not a terminal: a line every 2 s
    now[0] = 2.5
    assert line.update(last, counts)
    text = stream.getvalue().splitlines()[0]
    for part in ("BALANCE", "+0.004 -0.002 m", "FRI PERFECT", "loop  2.1 ms",
                 "FRI 0.08/0.31 ms  held 2", "frames 615 lost 3 rej 2 lim 0"):
        assert part in text, text


def test_a_short_fri_quality_dip_is_not_a_fault_a_lasting_one_is(experiment, design, tmp_path):
    """The KRC grades the last 100 packets: a few lost ones make BAD for a moment."""
    from types import SimpleNamespace

    rig = SyncRig(experiment, RigSettings().limits, ball=(0.0, 0.0))
    assert start_commanding(rig)
    session = rig.session
    bad_from = {"t": None, "until": None}

    class Dipping:  # the real session, its quality overridden while a dip lasts
        def feedback(self):
            fb = session.feedback()
            if bad_from["t"] is not None and bad_from["t"] <= rig.t < bad_from["until"]:
                return SimpleNamespace(**{**fb.__dict__, "quality": 1})
            return fb

        def set_target_pose(self, pose):
            return session.set_target_pose(pose)

    loop = RigLoop(experiment, design, FakeVision(np.random.default_rng(1)), Dipping(),
                   RigSettings(), clock=lambda: rig.t)
    reader = RigReader(rig)
    states = []
    for _ in range(200):
        frame = reader.read(0.03)
        if rig.t > 2.0 and bad_from["t"] is None:
            bad_from.update(t=rig.t, until=rig.t + 0.06)  # 60 ms of BAD: ignored
        if rig.t > 3.0 and bad_from["t"] < 2.5:
            bad_from.update(t=rig.t, until=rig.t + 0.5)   # 500 ms of BAD: a fault
        states.append((rig.t, loop.step(frame, rig.t).value))
    assert [s for t, s in states if 1.5 < t < 3.0] == ["BALANCE"] * len(
        [1 for t, _ in states if 1.5 < t < 3.0])
    assert "FAULT" in [s for t, s in states if 3.0 < t < 3.3]


def test_the_mpc_drives_the_rig_within_its_tilt_bound(tmp_path):
    """``controller.kind: mpc`` on the rig: a 0.15 m step of the ball's set-point asks the LQR
    of the same weights for 0.084 rad of tilt; the MPC commands at most its 0.03 rad bound,
    reaches it (so the bound is active), and brings the ball to the set-point all the same.
    The solve's deadline counts on the rig's clock, which stands still while the loop
    computes: no solve is late, however busy the machine."""
    from ballbal.config import experiment_from_mapping

    experiment = experiment_from_mapping({
        "name": "mpc-on-the-rig", "ball": "basketball",
        "controller": {"kind": "mpc", "mpc": {"max_tilt": 0.03}},
        "trajectory": {"ball": [{"kind": "step", "coordinate": "x_B", "steps": [[1.0, 0.15]]}]}})
    rig, loop, result, rows, events = run(experiment, design_experiment(experiment), tmp_path,
                                          7.0)
    balancing = rows[rows["state"] == "BALANCE"]
    tilt = np.abs(balancing[["ctrl_alpha_x", "ctrl_alpha_y", "cmd_alpha_x", "cmd_alpha_y"]])
    assert 0.99 * 0.03 <= tilt.to_numpy().max() <= 0.03 + 1e-6
    assert abs(balancing["true_x_B"].iloc[-1] - 0.15) < 0.005
    assert abs(balancing["true_y_B"].iloc[-1]) < 0.003
    assert loop.counts["mpc_fallbacks"] == 0 and rig.krc.faults == []
    assert result.stopped_cleanly and rows["state"].iloc[-1] == "STOPPED"
    assert_commands_within_limits(rig, RigSettings().limits)


def test_the_ball_on_a_rounded_plate_is_held_on_the_rig(tmp_path):
    """The thesis' next step (its outlook): the ball-on-rounded-plate controller on the robot.
    On the convex plate (r_P 0.4 m) the ball is unstable by itself (it rolls off from 1 cm
    within a few seconds on a level plate); the loop, seeing it where the model's geometry
    puts it, catches it after the experiment's short catch time and holds it near the centre."""
    from ballbal.config import EXPERIMENTS_DIR, load_experiment

    experiment = load_experiment(EXPERIMENTS_DIR / "rounded-plate.yaml")
    assert experiment.rig.supervisor.catch_time == 0.1   # the file's: 0.5 s would lose the ball
    rig, loop, result, rows, events = run(experiment, design_experiment(experiment), tmp_path,
                                          6.0, settings=experiment.rig)
    caught = [e for e in events if e["kind"] == "transition"][0]["t"]
    balancing = rows[(rows["state"] == "BALANCE") & (rows["t"] > caught + 2.0)]
    error = np.hypot(balancing["true_x_B"], balancing["true_y_B"])
    # (measured: 3.8 mm RMS, 6.7 mm at most, with the fake vision's 2 mm noise; 0.9 mm on the
    # virtual rig's cameras; the flat plate's is below 3 mm here)
    assert len(balancing) > 100 and np.sqrt(np.mean(error**2)) < 0.006 and error.max() < 0.01
    assert rig.krc.faults == [] and result.stopped_cleanly
    assert_commands_within_limits(rig, RigSettings().limits)

    still = SyncRig(experiment, RigSettings().limits, ball=(0.01, 0.0))
    for _ in range(1500):                    # 3 s, the plate level and still at home
        still.cycle()
    assert not still.on_plate or abs(still.x[BALL_POS][0]) > 0.1


def test_a_shadow_run_never_moves_the_plate_and_journals_what_it_would_command(
        experiment, design, tmp_path):
    """``shadow``: the KRC stays in monitor mode, the session is never handed a target; the
    ball lies 1 cm off the centre of the still plate, so the loop catches it and asks for a
    tilt, which is journaled and never sent. The estimator follows the still plate (its input
    is the KRC's own commanded pose): with the loop's commands as its input it would see the
    plate tilting."""
    settings = RigSettings()
    rig = SyncRig(experiment, settings.limits, ball=(0.01, -0.005))
    for _ in range(300):                      # MON and PERFECT, no command mode asked for
        rig.cycle()
    journal = Journal(tmp_path / "journal.csv", journal_columns(True), fsync_interval=None)
    events = EventLog(tmp_path / "events.jsonl", fsync_interval=None)
    loop = RigLoop(experiment, design, FakeVision(np.random.default_rng(3)), rig.session,
                   settings, journal, events, clock=lambda: rig.t, shadow=True)
    result = drive(loop, RigReader(rig), 4.0, clock=lambda: rig.t)
    journal.close()
    events.close()
    rows = read_journal(tmp_path / "journal.csv")
    balancing = rows[rows["state"] == "BALANCE"]
    assert len(balancing) > 100 and result.stopped_cleanly
    assert (rows["commanding"] == 0).all() and (rows["fri_quality"] == 3).all()
    tilt = balancing[["ctrl_alpha_x", "ctrl_alpha_y"]].abs().to_numpy().max()
    assert tilt > 0.005                        # it would have tilted the plate
    sent = np.array([lim.pose_from_frame(frame) for _, frame in rig.sent])
    assert np.abs(sent - HOME).max() < 1e-6    # and the KRC was asked for nothing
    assert np.abs(rig.krc.plate.pose - HOME).max() < 1e-3 and rig.krc.faults == []
    hat = balancing[["hat_alpha_x", "hat_alpha_y"]].abs().to_numpy().max()
    assert hat < 0.2 * tilt, (hat, tilt)       # the estimate saw the plate still


def test_the_disturbance_observer_compensates_a_constant_force_on_the_rig(tmp_path):
    """``controller.disturbance_observer`` on the rig: a constant 0.05 N on the synchronous
    rig's basketball (a plate 0.3 deg off level; the rig's plant carries it, the loop's model
    does not). Without the observer the loop holds the ball off centre, its estimate biased;
    with it the loop learns a_hat = F / (m + I / r^2) from the fused measurements' innovations
    while balancing, predicts with it, corrects its ball estimate and tilts the plate against
    it: the ball back at the centre, the estimate unbiased (measured, mean of the last 5 s of
    40: without 3.5 cm off, the estimate 1.6 cm from the truth -- 12.2 and 8.3 cm with the
    thesis' estimator; with 0.6 mm and 0.1 mm, a_hat within 1 %, the ball never more than
    2 cm off while it learns)."""
    from ballbal.config import default_experiment
    from ballbal.control.disturbance_observer import effective_mass
    from ballbal.model import plant

    force = 0.05
    results = {}
    for on in (False, True):
        experiment = default_experiment(controller={"disturbance_observer": on},
                                        disturbances={"force": [force, 0.0]})

        def pushed(rig, experiment=experiment):
            rig.params = plant.compiled(experiment.plant_params)  # the true ball feels F

        out = tmp_path / str(on)
        out.mkdir()
        rig, loop, result, rows, events = run(experiment, design_experiment(experiment), out,
                                              40.0, ball=(0.0, 0.0), setup=pushed)
        assert rig.on_plate and rig.krc.faults == [] and result.stopped_cleanly
        last = rows[(rows["state"] == "BALANCE") & (rows["t"] > rows["t"].iloc[-1] - 5.0)]
        results[on] = (last["true_x_B"].mean(), (last["hat_x_B"] - last["true_x_B"]).mean(),
                       loop.observer.acceleration, rows)
    (plain, plain_bias, _, _), (held, bias, a_hat, rows) = results[False], results[True]
    assert plain > 0.02 and plain_bias < -0.01  # the old offset and the estimate's bias
    assert abs(held) < 0.003 and abs(bias) < 0.003
    a = force / effective_mass(default_experiment().ball)
    assert a_hat[0] == pytest.approx(a, rel=0.1) and abs(a_hat[1]) < 0.1 * a
    assert rows["dob_a_x"].iloc[-1] == pytest.approx(a_hat[0])
    balancing = rows[rows["state"] == "BALANCE"]
    assert np.hypot(balancing["true_x_B"], balancing["true_y_B"]).max() < 0.05
