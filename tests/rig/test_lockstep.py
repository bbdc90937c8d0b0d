"""`ballbal run --lockstep` end to end: the virtual rig on its own clock, waiting for the loop.

The same story as ``test_run_e2e`` -- catch, a 20 s hold, a set-point step, a push, camera
dropouts, outliers and FRI loss, a blackout that ends in FAULT and a level plate, the limits of
every command, ``analyze`` -- but in lockstep: the rig's virtual clock waits for the loop and
the FRI client, so a busy host makes the run slower, never different, and nothing here skips.
Two short runs of one seed (one through ``execute_run``, one through the command line) give
the same journal but for the columns of :data:`~ballbal.rig.virtual.lockstep.TIMING_COLUMNS`, and
``fri.csv`` byte for byte; the long run's first seconds are theirs too. The journal's ``t`` is
the virtual clock: steps exactly one frame apart, each at its frame's publication. A run
killed outright keeps its journal to within a (virtual) second of the kill; Ctrl-C levels the
plate and stops.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ballbal.rig.analysis.analyze import analyze_run
from ballbal.rig.runtime.journal import read_events, read_journal
from ballbal.rig.runtime.run import execute_run
from ballbal.rig.runtime.supervisor import State
from ballbal.rig.virtual.lockstep import TIMING_COLUMNS, LockstepClock

from run_checks import (assert_blackout_levels_the_plate, commands_beyond_the_limits,
                        faults_kept_the_ball, journal_once_it_spans)

CATCH_TO_STEP = 20.5  # s of holding still after the catch (the trajectory's time)
PUSH_AT = 27.5        # s from the scenario's start (the experiment's time)
FAULTS_AT = 31.0      # s from the scenario's start, sent over the control socket
BLACKOUT_AT = 35.0
DURATION = 38.5
SHORT = 3.0
EXPERIMENT = f"""\
name: lockstep
ball: basketball
trajectory:
  plate: [{{kind: step, coordinate: y_P, steps: [[{CATCH_TO_STEP}, 0.2]]}}]
disturbances:
  pushes: [{{time: {PUSH_AT}, dv: [0.2, 0.0]}}]
rig:
  supervisor: {{level_speed_lin: 0.2, level_accel_lin: 1.0}}
  virtual: {{seed: 3}}
"""
#: s of wall time a run's start may take (a cold compiled-code cache costs minutes on 2 cores)
START_TIMEOUT = 300.0


def _scenario_start(events):
    return [e for e in events if e.get("message") == "scenario start"][0]["t"]


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    path = tmp_path_factory.mktemp("lockstep") / "lockstep.yaml"
    path.write_text(EXPERIMENT)
    return path


@pytest.fixture(scope="module")
def story(experiment):
    rig, sent = {}, {}

    def on_step(loop):  # faults at virtual times: the rig acts on them at this very step
        t = loop.last["t"] - rig["scenario_start"] if "scenario_start" in rig else None
        if t is None:
            rig["scenario_start"] = _scenario_start(read_events(loop.events.path))
            return
        if t >= FAULTS_AT and "faults" not in sent:
            sent["faults"] = loop.last["t"]
            for kind, rate in (("dropout", 0.10), ("outlier", 0.05), ("fri_loss", 0.01)):
                assert rig["handle"].control({"fault": kind, "rate": rate})["ok"]
        if t >= BLACKOUT_AT and "blackout" not in sent:
            sent["blackout"] = loop.last["t"]
            assert rig["handle"].control({"fault": "blackout", "duration": 0.3})["ok"]

    outcome = execute_run(experiment, duration=DURATION, out=experiment.parent / "runs",
                          status=False, figures=False, lockstep=True, on_step=on_step,
                          on_rig_ready=lambda handle: rig.update(handle=handle))
    steps = read_journal(outcome.directory / "journal.csv")
    events = read_events(outcome.directory / "events.jsonl")
    return outcome, steps, events, sent


def test_catch_hold_step_and_push(story):
    outcome, steps, events, sent = story
    transitions = [e for e in events if e["kind"] == "transition"]
    assert transitions[0]["from"] == "WAIT" and transitions[0]["to"] == "BALANCE"
    catch = transitions[0]["t"]
    hold = steps[(steps["t"] > catch) & (steps["t"] < catch + CATCH_TO_STEP)]
    assert (hold["state"] == "BALANCE").all() and hold["t"].iloc[-1] - hold["t"].iloc[0] > 20.0
    settled = hold[hold["t"] > catch + 2.0]
    error = np.hypot(settled["true_x_B"], settled["true_y_B"])  # the reference is the centre
    assert np.sqrt(np.mean(error**2)) <= 0.005 and error.max() < 0.01
    home_y = steps["msr_y_P"].iloc[0]
    push = _scenario_start(events) + PUSH_AT
    followed = steps[(steps["t"] > push - 1.0) & (steps["t"] < push)]
    assert np.allclose(followed["msr_y_P"] - home_y, 0.2, atol=0.01)
    assert np.hypot(followed["true_x_B"], followed["true_y_B"]).max() < 0.005
    after = steps[(steps["t"] >= push) & (steps["t"] < sent["faults"])]
    excursion = np.hypot(after["true_x_B"], after["true_y_B"]).to_numpy()
    assert excursion.max() > 0.02  # the push moved the ball ...
    back = after["t"].to_numpy()[excursion > 0.005].max()
    assert back - push <= 2.5 and (after["state"] == "BALANCE").all()  # ... and it came back
    end = [e for e in events if e["kind"] == "end"][0]
    assert end["rig"]["krc_faults"] == [] and end["rig"]["krc_timing"]["answer_timeouts"] == 0
    assert end["rig"]["camera_counts"]["step_timeouts"] == 0
    nominal = steps[(steps["t"] > catch) & (steps["t"] < sent["faults"])]
    assert (nominal["fri_quality"] == 3).all()  # PERFECT: no host can spoil a lockstep link


def test_faults_keep_the_ball_then_a_blackout_levels_the_plate(story):
    outcome, steps, events, sent = story
    faulty = faults_kept_the_ball(steps, sent["faults"], sent["blackout"])
    assert 0.95 < faulty["frame_ok"].mean() < 1 and faulty["seen_left"].mean() < 0.97  # dropouts
    end = [e for e in events if e["kind"] == "end"][0]
    assert end["rig"]["fri_lost"] > 0
    blackout = steps[(steps["t"] > sent["blackout"]) & (steps["t"] < sent["blackout"] + 0.45)]
    assert (blackout["frame_ok"] == 0).sum() >= 10  # the loop stepped on without frames
    assert_blackout_levels_the_plate(steps, events, sent["blackout"])


def test_every_command_sent_satisfied_the_limits(story):
    outcome, _, events, _ = story
    assert commands_beyond_the_limits(outcome.directory, events, min_commands=15000) == []


def test_the_journal_runs_on_the_virtual_clock(story):
    outcome, steps, events, sent = story
    t = steps["t"].to_numpy()
    assert np.abs(np.diff(t) - 0.02).max() < 1e-9  # one step per frame slot, exactly
    framed = steps[steps["frame_ok"] == 1]
    assert np.abs(framed["t"] - framed["t_publish"]).max() < 1e-12  # stepped at publication
    assert np.abs(framed["t_publish"] - framed["t_capture"] - 0.060).max() < 0.002 + 1e-9
    assert (steps["t_command"] == steps["t"]).all()  # the clock stands while the loop computes
    stamps = [e["t"] for e in events]
    assert stamps == sorted(stamps) and stamps[-1] <= t[-1] + 1e-9


def test_analyze_finds_the_delay(story):
    outcome, steps, events, sent = story
    result = analyze_run(outcome.directory, figures=False)
    assert abs(result["vision_delay_s"] - 0.060) < 0.020  # within one frame
    assert result["simulation_ball_rms_difference_m"] is not None
    assert outcome.report["run"]["latency"]["fri_answer"]["n"] > 15000


def _cli_run(experiment, name, duration, *extra):
    """``ballbal run --lockstep`` as a subprocess writing into ``<experiment dir>/<name>``."""
    return subprocess.Popen([sys.executable, "-m", "ballbal", "run", str(experiment),
                             "--lockstep", "--duration", str(duration), "--out",
                             str(experiment.parent / name), "--no-status", "--no-figures",
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _identical_but_timing(a, b):
    """The columns in which two journals (paths) differ; their lines (as text) otherwise."""
    lines_a, lines_b = a.read_text().splitlines(), b.read_text().splitlines()
    assert lines_a[0] == lines_b[0] and len(lines_a) == len(lines_b)
    header = lines_a[0].split(",")
    differ = {header[i] for x, y in zip(lines_a, lines_b) if x != y
              for i, (u, v) in enumerate(zip(x.split(","), y.split(","))) if u != v}
    return differ


def test_two_runs_of_a_seed_are_the_same(experiment, story):
    command_line = _cli_run(experiment, "cli", SHORT)
    outcome = execute_run(experiment, duration=SHORT, out=experiment.parent / "short",
                          status=False, figures=False, lockstep=True)
    output = command_line.communicate(timeout=START_TIMEOUT)[0]
    assert command_line.returncode == 0, output
    other = next((experiment.parent / "cli").glob("lockstep-*"))
    assert _identical_but_timing(outcome.directory / "journal.csv",
                                 other / "journal.csv") <= set(TIMING_COLUMNS)
    assert (outcome.directory / "fri.csv").read_bytes() == (other / "fri.csv").read_bytes()
    # the long run is the same up to where the short one began to stop
    short, long = (read_journal(d / "journal.csv") for d in (outcome.directory,
                                                               story[0].directory))
    stop = [e["t"] for e in read_events(outcome.directory / "events.jsonl")
            if e.get("cause") == "stop requested"][0]
    columns = [c for c in short.columns if c not in TIMING_COLUMNS]
    head = short[short["t"] < stop][columns]
    assert len(head) > 100
    assert head.equals(long[columns].iloc[:len(head)])


def _journal(root, timeout, process, span):
    """The journal under ``root`` once it spans ``span`` s; the run must not have ended."""
    journal = journal_once_it_spans(root, "lockstep-*/journal.csv", span, timeout, process)
    if process.poll() is not None:
        raise AssertionError(f"the run ended early: {process.communicate()[0]}")
    return journal


def test_kill_loses_at_most_a_second_and_ctrl_c_levels(experiment):
    killed = _cli_run(experiment, "killed", 60)
    interrupted = _cli_run(experiment, "interrupted", 60)
    try:
        journal = _journal(experiment.parent / "killed", START_TIMEOUT, killed, 3.0)
        started = [e for e in read_events(journal.parent / "events.jsonl")
                   if e.get("message") == "virtual rig started"][0]
        with LockstepClock(started["clock"]) as clock:
            os.kill(killed.pid, signal.SIGKILL)
            killed.wait(10)
            time.sleep(0.2)  # a tick in flight ends; then the rig waits for the dead loop
            killed_at = clock.now()
        rows = read_journal(journal)
        assert rows.attrs["dropped_lines"] <= 1 and rows["t"].notna().all()
        assert killed_at - 1.0 <= rows["t"].iloc[-1] <= killed_at

        journal = _journal(experiment.parent / "interrupted", START_TIMEOUT, interrupted, 1.5)
        interrupted.send_signal(signal.SIGINT)
        output = interrupted.communicate(timeout=60)[0]
    finally:
        for process in (killed, interrupted):
            if process.poll() is None:
                process.kill()
                process.wait(10)
    assert interrupted.returncode == 0, output
    events = read_events(journal.parent / "events.jsonl")
    assert any(e.get("cause") == "stop requested" for e in events)
    assert [e for e in events if e["kind"] == "end"][0]["reason"] == "stop requested"
    rows = read_journal(journal)
    assert rows["state"].iloc[-1] == "STOPPED" and rows.attrs["dropped_lines"] == 0
    assert rows["t"].iloc[-1] < 30.0  # stopped by the signal, long before its 60 s

