"""``ballbal identify``: the robot's inner loop (poles, delay) identified from a run directory.

What could fail: the grid of FRI cycles (jitter, a late packet, missed answers), the exact
zero-order hold with a delay that is not a whole cycle, the choice between a repeated and split
poles, an axis that never moved, the KRC's real answer/measurement timing, the CLI's one-line
errors and the experiment file it writes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.config import load_experiment
from ballbal.model.plant import discretize
from ballbal.model.robot import gains, inner_loop_matrices
from ballbal.model.state import N_AXES, POSE, POSE_NAMES
from ballbal.rig.analysis import identify as ident
from ballbal.rig.runtime.fri_tap import FRI_COLUMNS, FriTap
from ballbal.rig.runtime.journal import Journal, read_journal
from ballbal.rig.runtime.loop import journal_columns
from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.robot.transport import memory_pair

PERIOD = 0.002
HOME = np.array([0.6, 0.0, 0.5, 0.0, 0.0])
MODEL_POLES = np.full((N_AXES, 3), -20.0)  # the experiment's default robot
#: Test 1's robot: p1 <= p2 <= p3 per axis (z_P never moves) and its delay, 3.5 FRI cycles.
TRUE_POLES = np.array([[-14.0, -14.0, -14.0], [-30.0, -30.0, -30.0], [-40.0, -40.0, -40.0],
                       [-30.0, -22.0, -18.0], [-26.0, -20.0, -20.0]])
TRUE_DELAY = 0.007
NOISE = 1e-5  # m, rad: a third of the simulated KRC's default
runner = CliRunner()


# -- writing a run directory as `ballbal run` does --------------------------------------------

def _journal_row(columns, **values) -> list:
    row = dict.fromkeys(columns, math.nan)
    row.update(values)
    return [row[c] for c in columns]


class RunWriter:
    """``fri.csv`` and ``journal.csv`` through the run's own writers (:class:`Journal`)."""

    def __init__(self, directory) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory
        self.columns = journal_columns(False)
        self.fri = Journal(directory / "fri.csv", FRI_COLUMNS, fsync_interval=None)
        self.steps = Journal(directory / "journal.csv", self.columns, fsync_interval=None)

    def answer(self, row) -> None:
        self.fri.append([float(v) for v in row])

    def step(self, t: float, target: np.ndarray, msr: np.ndarray, commanding: bool) -> None:
        values = {"t": t, "t_command": t, "commanding": int(commanding),
                  **{f"cmd_{n}": float(v) for n, v in zip(POSE_NAMES, target)},
                  **{f"msr_{n}": float(v) for n, v in zip(POSE_NAMES, msr)}}
        self.steps.append(_journal_row(self.columns, **values))

    def close(self) -> None:
        self.fri.close()
        self.steps.close()


def _random_steps(rng, n: int, amplitude: float, dwell=(20, 100)) -> np.ndarray:
    out, i = np.zeros(n), 0
    while i < n:
        length = int(rng.integers(*dwell))
        out[i:i + length] = rng.uniform(-amplitude, amplitude)
        i += length
    return out


def simulate_robot(command: np.ndarray, poles: np.ndarray, delay: float,
                   substeps: int = 4) -> np.ndarray:
    """(n, 5) the true plate pose at each FRI cycle's start: the inner loop of ``poles`` (5, 3)
    stepped exactly in ``substeps`` per cycle, the command (n, 5) held per cycle and delayed by
    ``delay`` (a whole number of substeps), at rest at ``command[0]`` before."""
    dt = PERIOD / substeps
    lag = round(delay / dt)
    assert abs(lag * dt - delay) < 1e-12
    a, b = inner_loop_matrices(gains(poles))
    ad, bd = discretize(a, b, dt)
    fine = np.repeat(command, substeps, axis=0)
    fine = np.concatenate([np.repeat(command[:1], lag, axis=0), fine[:len(fine) - lag]])
    x = np.zeros(15)
    x[POSE] = command[0]
    out = np.empty((len(command), N_AXES))
    for k in range(len(fine)):
        if k % substeps == 0:
            out[k // substeps] = x[POSE]
        x = ad @ x + bd @ fine[k]
    return out


def write_synthetic_run(directory, seconds: float = 30.0, seed: int = 0,
                        moving=(0, 1, 3, 4)) -> dict:
    """A run directory of a robot with :data:`TRUE_POLES` and :data:`TRUE_DELAY`: FRI answers
    every 2 ms (receive jitter, one packet late by 0.8 ms, 0.5 % missed answers: the KRC holds
    the command), journal steps every 10th answer measuring the pose with noise :data:`NOISE`.
    Commands: random steps on x_P, alpha_x and alpha_y, a chirp on y_P, z_P still."""
    rng = np.random.default_rng(seed)
    n = round(seconds / PERIOD)
    t = np.arange(n) * PERIOD
    offsets = np.zeros((n, N_AXES))
    offsets[:, 0] = _random_steps(rng, n, 0.04)
    offsets[:, 1] = 0.02 * np.sin(2 * np.pi * (0.2 + 3.8 * t / seconds / 2) * t)
    offsets[:, 3] = _random_steps(rng, n, 0.04)
    offsets[:, 4] = _random_steps(rng, n, 0.05)
    offsets[:, [i for i in range(N_AXES) if i not in moving]] = 0.0
    wanted = HOME + offsets
    answered = rng.random(n) > 0.005
    answered[0] = True
    held = np.maximum.accumulate(np.where(answered, np.arange(n), 0))
    frames = np.array([lim.frame_from_pose(p) for p in wanted]).astype("<f4")  # as sent
    sent = np.array([lim.pose_from_frame(f.astype(float)) for f in frames])
    truth = simulate_robot(sent[held], TRUE_POLES, TRUE_DELAY)
    t0 = 12.345
    t_recv = t0 + t + rng.uniform(0.0, 1e-4, n)
    t_recv[n // 3] += 8e-4  # woken late, by less than half a cycle
    t_send = t_recv + rng.uniform(2e-5, 8e-5, n)
    writer = RunWriter(directory)
    for k in np.flatnonzero(answered):
        writer.answer([t_recv[k], t_send[k], *frames[k].reshape(12), math.nan])
        if k % 10 == 5:
            writer.step(t_send[k] + 3e-4, wanted[k],
                        truth[k] + NOISE * rng.standard_normal(N_AXES), True)
    writer.close()
    return {"truth": truth, "sent": sent}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    directory = tmp_path_factory.mktemp("identify") / "run"
    write_synthetic_run(directory)
    record = ident.read_run(directory)
    return directory, record, ident.identify(record, MODEL_POLES)


# -- (1) pure: a robot of known poles and delay -----------------------------------------------

def test_axis_response_is_the_exact_zero_order_hold_with_a_fractional_delay():
    rng = np.random.default_rng(3)
    command = np.zeros((3000, N_AXES))
    command[:, 0] = _random_steps(rng, 3000, 0.02)
    poles = np.array([-26.0, -20.0, -20.0])
    truth = simulate_robot(command, np.tile(poles, (N_AXES, 1)), 0.0055, substeps=4)
    model = ident.axis_response(command[:, 0], poles, 0.0055, PERIOD)
    np.testing.assert_allclose(model, truth[:, 0], atol=1e-12)
    # a whole number of cycles and no delay too; and continuous across the cycle boundary
    for delay in (0.0, 0.004):
        truth = simulate_robot(command, np.tile(poles, (N_AXES, 1)), delay, substeps=2)
        np.testing.assert_allclose(ident.axis_response(command[:, 0], poles, delay, PERIOD),
                                   truth[:, 0], atol=1e-12)
    below = ident.axis_response(command[:, 0], poles, 0.004 - 1e-12, PERIOD)
    np.testing.assert_allclose(below, ident.axis_response(command[:, 0], poles, 0.004, PERIOD),
                               atol=1e-9)


def test_fri_grid_survives_jitter_late_packets_and_missed_answers():
    rng = np.random.default_rng(1)
    cycles = np.sort(rng.choice(20000, 19000, replace=False))
    t = 5.0 + cycles * 0.0020003 + rng.uniform(0, 2e-4, len(cycles))  # the KRC's clock drifts
    t[100] += 7e-4
    index, t0, period = ident.fri_grid(t)
    np.testing.assert_array_equal(index, cycles - cycles[0])
    assert period == pytest.approx(0.0020003, rel=1e-6)
    assert t0 == pytest.approx(5.0 + cycles[0] * 0.0020003 + 1e-4, abs=2e-5)


def test_identify_recovers_poles_and_delay_of_a_known_robot(synthetic):
    directory, record, result = synthetic
    assert record.period == pytest.approx(PERIOD, rel=1e-5)
    assert len(record.sample_index) > 1400
    by_axis = {fit.axis: fit for fit in result.axes}
    for i, name in enumerate(POSE_NAMES):
        fit = by_axis[name]
        if name == "z_P":
            assert not fit.identified and not fit.fitted and "not excited" in fit.reason
            np.testing.assert_array_equal(fit.poles, MODEL_POLES[i])  # the experiment's kept
            continue
        assert fit.identified, (name, fit.reason)
        np.testing.assert_allclose(fit.poles, TRUE_POLES[i], rtol=0.05, err_msg=name)
        assert abs(fit.delay - TRUE_DELAY) < PERIOD, name           # within one sample
        assert fit.explained > 0.999 and fit.rms < 2 * NOISE
        assert np.all(fit.gains_std < 0.01 * fit.gains)
        # the poles' uncertainty (no pattern assumed) covers the truth, and is honest about a
        # repeated pole: a few per cent where the pattern's choice is exact
        assert np.all(np.abs(fit.poles - TRUE_POLES[i]) <= 3 * fit.poles_std), name
        assert np.all(fit.poles_std < 0.1 * np.abs(fit.poles)), name
    assert by_axis["x_P"].structure == "p1 = p2 = p3"
    assert by_axis["alpha_y"].structure == "p1 < p2 = p3"
    assert by_axis["alpha_x"].structure == "p1 < p2 < p3"
    assert set(result.axis_poles) == {"x_P", "y_P", "alpha_x", "alpha_y"}
    model = ident.modelled(record, result)
    assert np.sqrt(np.mean((model - record.measured)[:, [0, 1, 3, 4]] ** 2)) < 2 * NOISE


def test_an_unexcited_run_keeps_the_experiment_and_a_poor_fit_says_so():
    rng = np.random.default_rng(0)
    command = np.zeros(5000)
    command[2500:] = 2e-4                                   # 0.2 mm: below the threshold
    index = np.arange(5, 5000, 10)
    fit = ident.identify_axis("x_P", command, index, rng.normal(0, 1e-5, len(index)), PERIOD,
                              np.array([-20.0, -20.0, -20.0]))
    assert not fit.identified and "not excited" in fit.reason
    noisy = _random_steps(rng, 5000, 0.002)                 # 2 mm steps under 1 mm of noise
    truth = ident.axis_response(noisy, np.array([-20.0, -20.0, -20.0]), 0.0, PERIOD)
    fit = ident.identify_axis("x_P", noisy, index, truth[index] + rng.normal(0, 1e-3, len(index)),
                              PERIOD, np.array([-20.0, -20.0, -20.0]))
    assert fit.fitted and not fit.identified and "poorly determined" in fit.reason
    np.testing.assert_array_equal(fit.poles, [-20.0, -20.0, -20.0])


# -- (2) the simulated KRC, driven through FRI ------------------------------------------------

KRC_POLES = ((-14.0, -14.0, -14.0), (-35.0, -25.0, -25.0), (-40.0, -40.0, -40.0),
             (-30.0, -22.0, -18.0), (-26.0, -20.0, -20.0))


def drive_krc(directory, seconds: float = 30.0, seed: int = 0,
              amplitude=(0.03, 0.03, 0.0, 0.05, 0.05)) -> None:
    """The simulated KRC with :data:`KRC_POLES` in lockstep with the FRI session, its answers
    stamped by a :class:`FriTap` as in ``ballbal run``; a 50 Hz 'loop' reads the feedback and
    sets random-step targets of ``amplitude`` (5,) (m, rad; z_P still), journaled as the loop
    journals them."""
    rng = np.random.default_rng(seed)
    clock = [0.0]
    krc = KrcSimulator(KrcConfig(home_pose=tuple(HOME), poles=KRC_POLES,
                                 noise_std=(NOISE, NOISE)), np.random.default_rng(seed + 1))
    session = FriSession(ClientConfig(), clock=lambda: clock[0])
    krc_end, client_end = memory_pair()
    tap = FriTap(client_end, lambda: clock[0])

    def cycle() -> None:
        clock[0] += krc.config.cycle_time
        packet = krc.tick(clock[0])
        if packet is None:
            return
        krc_end.send(packet)
        answer = session.receive(tap.recv(0.0), clock[0])
        if answer is not None:
            tap.send(answer)
            krc.receive(krc_end.recv(0.0), clock[0] + 1e-4)

    session.request_command_mode()
    while not (session.feedback() is not None and session.feedback().commanding):
        cycle()
        assert clock[0] < 2.0, "no command mode"
    writer = RunWriter(directory)
    start = tap.written
    steps = round(seconds * 50)
    amplitude = np.asarray(amplitude)
    change = np.zeros(N_AXES, dtype=int)
    target = HOME.copy()
    for step in range(steps):
        for _ in range(10):
            cycle()
        start, rows = tap.rows(start)
        for row in rows:
            writer.answer(row)
        feedback = session.feedback()
        t = clock[0] + 3e-4
        due = change <= step
        target[due] = HOME[due] + rng.uniform(-1, 1, N_AXES)[due] * amplitude[due]
        change[due] = step + rng.integers(2, 10, N_AXES)[due]  # 40-200 ms
        session.set_target_pose(target)
        writer.step(t, target, feedback.msr_pose, feedback.commanding)
    writer.close()
    assert krc.faults == [] and session.feedback().commanding


def test_identify_recovers_the_simulated_krcs_poles(tmp_path):
    drive_krc(tmp_path)
    record = ident.read_run(tmp_path)
    result = ident.identify(record, MODEL_POLES)
    for i, fit in enumerate(result.axes):
        if fit.axis == "z_P":
            assert not fit.identified and "not excited" in fit.reason
            continue
        assert fit.identified, (fit.axis, fit.reason)
        np.testing.assert_allclose(fit.poles, np.sort(KRC_POLES[i]), rtol=0.05,
                                   err_msg=fit.axis)
        assert fit.delay < PERIOD, fit.axis  # the simulated KRC follows the next cycle
    # the loop's target as the command: the FRI session's acceleration bound shaped it into
    # ramps before the KRC got it; the same samples
    journal = ident.read_run(tmp_path, "journal")
    assert journal.source == "journal" and journal.command.shape == record.command.shape
    np.testing.assert_array_equal(journal.sample_index, record.sample_index)
    shaped = np.abs(journal.command - record.command)[:, [0, 1, 3, 4]].max(axis=0)
    assert np.all(shaped > 0.01)
    # a run that journaled in Parquet alone (``rig.journal_format: parquet``): the same record
    steps = read_journal(tmp_path / "journal.csv")
    steps.to_parquet(tmp_path / "journal.parquet", index=False)
    (tmp_path / "journal.csv").unlink()
    from_parquet = ident.read_run(tmp_path, "journal")
    np.testing.assert_array_equal(from_parquet.command, journal.command)
    np.testing.assert_array_equal(from_parquet.sample_index, journal.sample_index)


# -- (3) the command line --------------------------------------------------------------------

EXPERIMENT = """# a comment that the round trip loses
name: identified
ball: basketball
robot: {poles: [-20, -20, -20], axis_poles: {z_P: [-30, -30, -30]}}
controller:
  q: {dx_P: 1.0}
simulation: {duration: 2, seed: 0}
"""


def test_cli_reports_a_missing_run_or_missing_files_in_one_line(tmp_path):
    for argv, needle in ((["identify", str(tmp_path / "nowhere")], "no such run directory"),
                         (["identify", str(tmp_path)], "fri.csv")):
        result = runner.invoke(app, argv)
        assert result.exit_code == 1, result.output
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in result.output
    (tmp_path / "fri.csv").write_text("t_recv,t_send\n1.0,1.0\n")
    (tmp_path / "journal.csv").write_text("t\n1.0\n")
    result = runner.invoke(app, ["identify", str(tmp_path)])
    assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1
    assert "missing columns" in result.output
    result = runner.invoke(app, ["identify", str(tmp_path), "--command", "camera"])
    assert result.exit_code == 1 and "allowed: fri, journal" in result.output
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    for target, needle in ((tmp_path / "none.yaml", "no such experiment file"),
                           (broken, "YAML syntax error")):
        result = runner.invoke(app, ["identify", str(tmp_path), "--write", str(target)])
        assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1
        assert needle in result.output and str(target) in result.output


def test_cli_writes_the_identified_robot_into_the_experiment(tmp_path):
    run = tmp_path / "run"
    write_synthetic_run(run, seconds=12.0, moving=(0, 4))
    experiment = tmp_path / "experiment.yaml"
    experiment.write_text(EXPERIMENT)
    result = runner.invoke(app, ["identify", str(run), "--write", str(experiment)])
    assert result.exit_code == 0, result.output
    assert "x_P" in result.output and "not excited" in result.output
    assert (run / "identify.png").is_file() and (run / "identify.json").is_file()
    loaded = load_experiment(experiment)
    assert loaded.name == "identified" and loaded.controller.q == {"dx_P": 1.0}
    assert set(loaded.robot.axis_poles) == {"x_P", "alpha_y", "z_P"}
    assert loaded.robot.axis_poles["z_P"] == (-30.0, -30.0, -30.0)  # not identified: kept
    np.testing.assert_allclose(loaded.robot.axis_poles["x_P"], TRUE_POLES[0], rtol=0.05)
    np.testing.assert_allclose(loaded.robot.axis_poles["alpha_y"], TRUE_POLES[4], rtol=0.05)
    assert loaded.robot.poles == (-20.0, -20.0, -20.0)
    assert "robot" in yaml.safe_load(experiment.read_text())
