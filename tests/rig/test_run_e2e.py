"""`ballbal run` end to end on the virtual rig (a separate process: FRI over UDP, rendered Bayer
frames over the camera link), checked from the run directory it writes.

One run of ~36 s tells the whole story: the basketball is caught from WAIT and held for 20 s; the
plate steps y_P 0 -> 0.2 m; then 10 % camera dropouts, 5 % outliers and 1 % FRI packet loss
together; then a 300 ms camera blackout, which must end in FAULT and a level plate. Every FRI
command in ``fri.csv`` is checked against the limits, and ``analyze`` must find the rig's
configured 60 ms vision delay within one frame. A second test kills ``run`` (SIGKILL) and
interrupts another one (SIGINT) and reads their journals back.

The virtual rig is real time on a host that may not be: a shared virtual machine now and then
holds up even its highest-priority threads for milliseconds. A run that such a stall spoiled
(:func:`_host_trouble` says when, from the host stalls the rig and the FRI client record) is
run once more; a host that spoils both runs skips the tests with the reason, and never passes
them. The same story in lockstep (``tests/rig/test_lockstep.py``) never skips: that is the
check of the loop on any host; this one is the check of real time, kept out of the default run
(marker ``realtime``; ``pytest -m realtime`` runs it, best on a quiet machine).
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

from ballbal.errors import UserError
from ballbal.rig.analysis.analyze import analyze_run, load_run
from ballbal.rig.analysis.latency import HOST_STALL, host_stalls
from ballbal.rig.runtime.journal import read_events, read_journal
from ballbal.rig.runtime.run import execute_run
from ballbal.rig.runtime.supervisor import State
from ballbal.robot.realtime import compiles_at_realtime, realtime_permitted

from host_timing import krc_held_up
from run_checks import (assert_blackout_levels_the_plate, commands_beyond_the_limits,
                        faults_kept_the_ball, journal_once_it_spans)

pytestmark = pytest.mark.realtime

CATCH_TO_STEP = 20.5   # s of holding still after the catch
STEP_TO_FAULTS = 6.0   # s to follow the step
FAULTS_TO_BLACKOUT = 6.0
EXPERIMENT = f"""\
name: e2e
ball: basketball
trajectory:
  plate: [{{kind: step, coordinate: y_P, steps: [[{CATCH_TO_STEP}, 0.2]]}}]
rig:
  supervisor: {{level_speed_lin: 0.2, level_accel_lin: 1.0}}
  virtual: {{seed: 3}}
"""


#: Processes of a virtual-rig run: the rig (KRC and physics), its cameras, the loop, the FRI client.
RIG_PROCESSES = 4
COMPILED_AT_REALTIME = "numba kernel was compiled or loaded in the real-time thread"


#: Runs tried before the test gives up on a host that stalls real-time threads (each ~40 s).
ATTEMPTS = 2


@pytest.fixture(scope="module")
def e2e_run(tmp_path_factory):
    if (os.cpu_count() or 1) < RIG_PROCESSES and not realtime_permitted():
        pytest.skip(f"the virtual rig runs {RIG_PROCESSES} busy processes; on {os.cpu_count()} "
                    "cores they keep real time only with SCHED_FIFO, which this host does not "
                    "permit (root, CAP_SYS_NICE or an rtprio limit; the kill -9 and Ctrl-C test "
                    "below runs everywhere)")
    compiled_before = compiles_at_realtime()
    root = tmp_path_factory.mktemp("e2e")
    troubles = []
    for attempt in range(1, ATTEMPTS + 1):
        run = _run_once(root / f"attempt-{attempt}")
        trouble = _host_trouble(*run)
        if trouble is None:
            break
        troubles.append(f"run {attempt}: {trouble}")
        print(f"e2e {troubles[-1]}")
    else:
        pytest.skip(f"the host could not keep real time (load average {os.getloadavg()[0]:.1f})"
                    f", the loop cannot be judged: {'; '.join(troubles)}")
    outcome, steps, events, caught = run
    caught["compiled_at_realtime"] = compiles_at_realtime() - compiled_before  # the loop thread
    caught["retried_for"] = troubles
    return run


def _run_once(root):
    root.mkdir()
    experiment = root / "e2e.yaml"
    experiment.write_text(EXPERIMENT)
    rig = {}
    schedule = {"faults": CATCH_TO_STEP + STEP_TO_FAULTS}
    schedule["blackout"] = schedule["faults"] + FAULTS_TO_BLACKOUT
    caught = {}

    def on_step(loop):
        state, t = loop.last["state"], loop.last["t"]
        if state is State.BALANCE and "t" not in caught:
            caught["t"] = t
        if "t" not in caught:
            return
        since = t - caught["t"]
        if since >= schedule["faults"] and "faults_at" not in caught:
            caught["faults_at"] = t
            for kind, rate in (("dropout", 0.10), ("outlier", 0.05), ("fri_loss", 0.01)):
                assert rig["handle"].control({"fault": kind, "rate": rate})["ok"]
        if since >= schedule["blackout"] and "blackout_at" not in caught:
            caught["blackout_at"] = t
            assert rig["handle"].control({"fault": "blackout", "duration": 0.3})["ok"]

    try:
        outcome = execute_run(experiment, duration=schedule["blackout"] + 4.5,
                              out=root / "runs", status=False, figures=True, on_step=on_step,
                              on_rig_ready=lambda handle: rig.update(handle=handle))
    except UserError as error:  # judged by _host_trouble: the host's, or the code's
        if REFUSED not in str(error) or "handle" not in rig:
            raise
        return None, None, None, {"refused": str(error),
                                  "rig_end": _rig_end_status(rig["handle"])}
    steps = read_journal(outcome.directory / "journal.csv")
    events = read_events(outcome.directory / "events.jsonl")
    caught["rig_output"] = rig["handle"].output  # the rig's and its cameras' log lines
    caught["host_stalls"] = host_stalls(load_run(outcome.directory))
    return outcome, steps, events, caught


#: How ``run`` says the KRC refused command mode (its FRI quality was not PERFECT).
REFUSED = "did not enter command mode"
#: How the virtual rig's last line begins (its final status follows, as JSON).
RIG_STOPPED = "virtual rig stopped "


def _rig_end_status(handle, timeout=10.0):
    """The virtual rig's final status (its last line, once the process has ended), or None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in handle.output:
            if line.startswith(RIG_STOPPED):
                return json.loads(line[len(RIG_STOPPED):])
        time.sleep(0.05)
    return None


def _refused_for_the_host(refused, rig):
    """Why the host made the KRC refuse command mode (:func:`krc_held_up`). Raises if the rig
    kept real time: then the refusal is the code's."""
    held = krc_held_up(rig)
    if held is None:
        raise AssertionError(f"{refused}, although the rig kept real time: {rig}")
    return f"{refused}: {held}"


def _near(stalls, t, before):
    """Whether a host stall came in the ``before`` s up to time t."""
    return bool(((stalls <= t) & (stalls > t - before)).any())


def _host_trouble(outcome, steps, events, caught):
    """Why the host, not ballbal, made this run unfit to judge, or None.

    The rig itself could not keep real time (under 90 % of its 50 Hz frames published, or its
    KRC's cycle jitter p99 over 1 ms: then frames come late and ticks late, whatever the loop
    does); or within 1 s after a host stall the supervisor faulted on the FRI quality or the
    KRC left command mode (the answers the stall cost: more than the supervisor rides out);
    or the supervisor lost vision before the scheduled blackout while the rig's cameras
    captured nothing (a gap in the frames' capture times). Any other fault is the loop's.
    A KRC that refused command mode: see :func:`_refused_for_the_host`.
    """
    if "refused" in caught:
        return _refused_for_the_host(caught["refused"], caught["rig_end"])
    rig = [e for e in events if e["kind"] == "end"][0]["rig"]
    # over the rig's own life (``t``: s since its cameras started, before the loop's set-up),
    # not the loop's steps: on a fresh compiled-code cache the set-up alone takes a while
    published = rig["camera_counts"]["published"] / (50.0 * rig["t"])
    jitter = rig["cycle_jitter"]["p99"]
    if published < 0.9 or jitter > 1e-3:
        return (f"the virtual rig published {published:.0%} of its frames, KRC cycle jitter "
                f"p99 {1e3 * jitter:.2f} ms")
    stalls = caught["host_stalls"]
    lost = [e for e in events if e.get("message") == "command mode lost"]
    for e in lost + [e for e in events if e["kind"] == "transition" and e["to"] == "FAULT"
                     and e["cause"].startswith("FRI quality")]:
        if _near(stalls, e["t"], 1.0):
            return (f"{e.get('cause') or e['message']} at {e['t']:.2f} s, after one of "
                    f"{len(stalls)} host stalls (worst KRC tick "
                    f"{1e-3 * rig['krc_timing']['worst_tick_late_us']:.1f} ms late)")
    captured = steps["t_capture"].dropna().to_numpy(float)
    for e in events:
        if (e["kind"] == "transition" and e["cause"].startswith("vision lost")
                and e["t"] < caught.get("blackout_at", np.inf)):
            window = captured[(captured > e["t"] - 1.0) & (captured <= e["t"])]
            if window.size < 2 or np.diff(window).max() > 0.1:
                return f"{e['cause']} at {e['t']:.2f} s, the rig's cameras stalled"
    return None


def test_the_rig_threads_got_the_priorities_asked_for(e2e_run):
    outcome, steps, events, caught = e2e_run
    granted = [e for e in events if e.get("message") == "priorities"][0]
    rig = [e for e in events if e["kind"] == "end"][0]["rig"]
    if (os.cpu_count() or 1) < RIG_PROCESSES:  # (where more cores made the run, it may not)
        assert granted["loop"] == "SCHED_FIFO 5" and granted["fri_realtime"]
        assert rig["camera_priorities"] == {"render": "SCHED_FIFO 2", "publish": "SCHED_FIFO 10"}
    assert outcome.report["run"]["priorities"]["loop"] == granted["loop"]


def test_no_kernel_was_compiled_at_real_time_priority(e2e_run):
    outcome, steps, events, caught = e2e_run
    assert caught["compiled_at_realtime"] == 0
    assert not [line for line in caught["rig_output"] if COMPILED_AT_REALTIME in line]


def test_catch_hold_and_step(e2e_run):
    outcome, steps, events, caught = e2e_run
    transitions = [e for e in events if e["kind"] == "transition"]
    assert transitions[0]["from"] == "WAIT" and transitions[0]["to"] == "BALANCE"
    catch = caught["t"]
    hold = steps[(steps["t"] > catch) & (steps["t"] < catch + CATCH_TO_STEP)]
    assert (hold["state"] == "BALANCE").all(), hold["state"].value_counts()
    assert hold["t"].iloc[-1] - hold["t"].iloc[0] > 20.0
    error = np.hypot(hold["true_x_B"], hold["true_y_B"])  # the reference is the centre
    assert np.sqrt(np.nanmean(error**2)) <= 0.005
    home_y = steps["msr_y_P"].iloc[0]
    followed = steps[(steps["t"] > caught["faults_at"] - 1.0) & (steps["t"] < caught["faults_at"])]
    assert np.allclose(followed["msr_y_P"] - home_y, 0.2, atol=0.01)
    assert np.hypot(followed["true_x_B"], followed["true_y_B"]).max() < 0.03
    nominal = steps[(steps["t"] > catch) & (steps["t"] < caught["faults_at"])]
    end = [e for e in events if e["kind"] == "end"][0]
    # PERFECT but for the host: a shared 2-core VM now and then holds up even the simulated
    # KRC, the highest priority of all, or the FRI thread waiting for a packet (both seen
    # as host stalls); the answers lost in such a stall grade the link OK or BAD for the
    # KRC's 100-packet window after it, and the supervisor rides that out. Below OK only just
    # after a host stall; PERFECT in >= 99 % of the steps besides those.
    stalls = caught["host_stalls"]
    below = nominal[nominal["fri_quality"] < 3]
    explained = np.array([_near(stalls, t, 0.25) for t in below["t"]], dtype=bool)
    print(f"FRI quality below PERFECT in {len(below)} of {len(nominal)} steps, "
          f"{int((~explained).sum())} of them not within 0.25 s after one of {len(stalls)} "
          f"host stalls; runs retried: {caught['retried_for']}")
    assert (below.loc[~explained, "fri_quality"] >= 2).all(), below["fri_quality"]
    assert (~explained).sum() <= 0.01 * len(nominal), below["fri_quality"]
    assert end["rig"]["krc_faults"] == []  # no interpolation error, no limit, no quality fault


def test_faults_keep_the_ball_then_a_blackout_levels_the_plate(e2e_run):
    outcome, steps, events, caught = e2e_run
    faults_kept_the_ball(steps, caught["faults_at"], caught["blackout_at"])
    assert_blackout_levels_the_plate(steps, events, caught["blackout_at"])


def test_every_command_sent_satisfied_the_limits(e2e_run):
    outcome, _, events, _ = e2e_run
    assert commands_beyond_the_limits(outcome.directory, events, min_commands=10000) == []


def test_latencies_are_reported_and_analyze_finds_the_delay(e2e_run):
    outcome, steps, events, caught = e2e_run
    latency = outcome.report["run"]["latency"]
    framed = int((steps["frame_ok"] == 1).sum())
    assert latency["frame_to_fri_command"]["n"] >= 0.99 * framed > 1000
    assert latency["fri_answer"]["n"] > 10000
    for name in ("latency.png", "ball.png", "plate.png", "metrics.json"):
        assert (outcome.directory / name).stat().st_size > 0
    result = analyze_run(outcome.directory, figures=False)
    assert abs(result["vision_delay_s"] - 0.060) < 0.020  # within one frame
    assert result["simulation_ball_rms_difference_m"] is not None


def _start(root, name):
    experiment = root / f"{name}.yaml"
    experiment.write_text(f"name: {name}\nball: basketball\n")
    return subprocess.Popen([sys.executable, "-m", "ballbal", "run", str(experiment),
                             "--duration", "60", "--out", str(root / "runs"), "--no-status",
                             "--no-figures"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _journal(root, name, timeout, process):
    """The journal of run ``name`` once it spans 3 s, or as it is if the run ended first."""
    journal = journal_once_it_spans(root / "runs", f"{name}-*/journal.csv", 3.0, timeout, process)
    assert journal is not None, f"run {name} ended without a journal: {process.communicate()[0]}"
    return journal


def _ended_by_a_host_stall(run_dir):
    """Why a run ended by itself, when the KRC left command mode after the host held up the
    FRI thread (for more than five times ``HOST_STALL``, its own statistics say: ten answers
    missed in a row, whatever the code does) or the virtual rig's KRC (:func:`krc_held_up`).
    None otherwise."""
    ends = [e for e in read_events(run_dir / "events.jsonl") if e["kind"] == "end"]
    if not ends or not ends[0]["reason"].startswith("the KRC left command mode"):
        return None
    fri = ends[0]["fri"] or {}
    held = np.nanmax([fri.get("wakeup_max", np.nan), fri.get("turnaround_max", np.nan), 0.0])
    if held > 5 * HOST_STALL:
        return f"{ends[0]['reason']}: the host held the FRI thread up {1e3 * held:.0f} ms"
    krc = krc_held_up(ends[0].get("rig"))
    return None if krc is None else f"{ends[0]['reason']}: {krc}"


def _skip_if_ended_by_a_host_stall(journal):
    excuse = _ended_by_a_host_stall(journal.parent)
    if excuse is not None:
        pytest.skip(f"{journal.parent.name} ended before its signal: {excuse}")


def _skip_if_refused_before_its_signal(process):
    """Skip when the run ended before its signal because the KRC refused command mode: a
    busy host spoils the link's quality; whether the host or the code made the KRC refuse is
    judged by the end-to-end run above, which has the rig's timing to tell."""
    if process.poll() is None:
        return
    output = process.communicate()[0]
    if REFUSED in output:
        pytest.skip(f"the run ended before its signal (load average {os.getloadavg()[0]:.1f}): "
                    f"{output.strip().splitlines()[-1]}")


def _stop(process):
    if process.poll() is None:
        process.kill()
        process.wait(10)


def test_kill_loses_at_most_a_second_and_ctrl_c_levels(tmp_path):
    # one run at a time: on a fresh machine the first one compiles the kernels (a minute or
    # more on 2 cores), and two virtual rigs side by side overload 2 cores (a KRC left command
    # mode for the answers they cost)
    killed = _start(tmp_path, "killed")
    try:
        killed_journal = _journal(tmp_path, "killed", 300, killed)
        _skip_if_refused_before_its_signal(killed)
        kill_time = time.monotonic()
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait(10)
    finally:
        _stop(killed)
    _skip_if_ended_by_a_host_stall(killed_journal)
    rows = read_journal(killed_journal)
    assert rows.attrs["dropped_lines"] <= 1 and rows["t"].notna().all()
    assert rows["t"].iloc[-1] >= kill_time - 1.0  # the journal reaches to within 1 s of the kill
    time.sleep(1.0)  # the killed run's rig notices its parent gone and stops
    interrupted = _start(tmp_path, "interrupted")
    try:
        interrupted_journal = _journal(tmp_path, "interrupted", 60, interrupted)
        _skip_if_refused_before_its_signal(interrupted)
        interrupted.send_signal(signal.SIGINT)
        output = interrupted.communicate(timeout=30)[0]
    finally:
        _stop(interrupted)
    _skip_if_ended_by_a_host_stall(interrupted_journal)
    assert interrupted.returncode == 0, output
    events = read_events(interrupted_journal.parent / "events.jsonl")
    assert any(e.get("cause") == "stop requested" for e in events)
    assert [e for e in events if e["kind"] == "end"][0]["reason"] == "stop requested"
    rows = read_journal(interrupted_journal)
    assert rows["state"].iloc[-1] == "STOPPED" and rows.attrs["dropped_lines"] == 0
    assert "frame arrival -> FRI command: p50" in output
