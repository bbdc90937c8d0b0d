"""Judgements of a finished ``ballbal run`` that the real-time and the lockstep end-to-end tests
share: the ball kept through the faults, the supervisor's answer to a blackout, every command
checked against the limits from the run's own files; and the wait for a ``ballbal run``
subprocess's journal (wall time: the run is another process)."""

from __future__ import annotations

import time

import numpy as np

from ballbal.rig.runtime.journal import read_journal
from ballbal.robot import limits as lim


def faults_kept_the_ball(steps, faults_at: float, blackout_at: float):
    """The steps between the faults' start and the blackout (s, the run's clock), asserted
    balancing with the ball on the plate and the outliers gated; returned for more checks."""
    faulty = steps[(steps["t"] > faults_at) & (steps["t"] < blackout_at)]
    assert (faulty["state"] == "BALANCE").all()
    assert np.hypot(faulty["true_x_B"], faulty["true_y_B"]).max() < 0.1  # on the plate
    assert (faulty["ball_status"].isin(["jump", "innovation"])).sum() >= 3  # outliers gated
    return faulty


def assert_blackout_levels_the_plate(steps, events, blackout_at: float) -> None:
    """After the blackout at ``blackout_at`` (s, the run's clock): BALANCE -> FAULT (vision
    lost) -> LEVEL -> WAIT, the last command level and the plate at it, no KRC fault."""
    transitions = [(e["t"], e["from"], e["to"], e["cause"]) for e in events
                   if e["kind"] == "transition" and e["t"] > blackout_at]
    assert transitions[0][1:3] == ("BALANCE", "FAULT") and "vision lost" in transitions[0][3]
    assert [t[2] for t in transitions[:3]] == ["FAULT", "LEVEL", "WAIT"]
    last = steps.iloc[-1]
    assert abs(last["cmd_alpha_x"]) < 1e-9 and abs(last["cmd_alpha_y"]) < 1e-9
    assert abs(last["msr_alpha_x"]) < 2e-3 and abs(last["msr_alpha_y"]) < 2e-3
    end = [e for e in events if e["kind"] == "end"][0]
    assert end["rig"]["krc_faults"] == []  # the levelling did not jump either


def commands_beyond_the_limits(directory, events, min_commands: int) -> list[int]:
    """Indices of the FRI commands of the run in ``directory`` (``fri.csv``, relative to the
    start frame of its ``events``) that break a limit of its experiment's ``rig.limits``
    (workspace, tilt, velocity, acceleration over the 2 ms cycle); asserts that at least
    ``min_commands`` were sent."""
    from ballbal.config import load_experiment

    limits = load_experiment(directory / "experiment.yaml").rig.limits
    start = np.array([e for e in events if e.get("message") == "command mode"][0]["start_frame"])
    fri = read_journal(directory / "fri.csv")
    frames = fri[[c for c in fri.columns if c.startswith("cart_")]].to_numpy().reshape(-1, 3, 4)
    assert len(frames) > min_commands
    c = np.array([lim.relative_coordinates(f, start) for f in frames])
    steps = np.diff(c, axis=0)
    return [k for k in range(2, len(c))
            if lim.check_step(c[k - 1], steps[k - 2], c[k], 0.002, limits, 2e-5)]


def journal_once_it_spans(folder, pattern: str, span: float, timeout: float, process):
    """The journal matching ``pattern`` under ``folder`` once it spans ``span`` s of the run's
    clock; if the run (``process``) ended first, its journal as it is (None if it wrote none)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = sorted(folder.glob(pattern))
        rows = read_journal(found[0]) if found else None
        if rows is not None and len(rows) > 10 and rows["t"].iloc[-1] - rows["t"].iloc[0] > span:
            return found[0]
        if process.poll() is not None:
            return found[0] if found else None
        time.sleep(0.1)
    raise AssertionError(f"no journal {pattern} under {folder} after {timeout} s")


#: A simulated KRC in a process of its own, for a real-rig run against it: ``python -c
#: SIMULATED_KRC HOME_POSE(comma-separated) CLIENT_PORT SECONDS``.
SIMULATED_KRC = """
import sys
import numpy as np
from ballbal.robot.krc_runner import run_krc
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.robot.transport import UdpTransport
home = tuple(float(v) for v in sys.argv[1].split(","))
transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", int(sys.argv[2])),
                         reply_to_sender=False)
run_krc(KrcSimulator(KrcConfig(home_pose=home), np.random.default_rng(0)), transport,
        float(sys.argv[3]))
"""
