"""Run analysis on journals with a known truth: the vision delay, the latencies, the metrics."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from ballbal.errors import UserError
from ballbal.model.state import POSE_NAMES, state_names
from ballbal.rig.analysis.analyze import analyze_run, load_run, report_run, vision_delay
from ballbal.rig.analysis.latency import STALL_REACH, host_stalls, latencies
from ballbal.rig.runtime.fri_tap import FRI_COLUMNS
from ballbal.rig.runtime.loop import journal_columns

HOME = np.array([0.6, 0.0, 0.5, 0.0, 0.0])


def write_run(directory, delay=0.06, n=600, period=0.02, seed=0, motion=0.03):
    """A run directory whose plate moves in x and y (a smooth random path of ``motion`` m RMS)
    and whose camera sees a ball resting at the plate centre ``delay`` s late, with 1 mm noise."""
    rng = np.random.default_rng(seed)
    (directory / "experiment.yaml").write_text("name: synthetic\nball: basketball\n")
    t = 100.0 + period * np.arange(n)
    knots = np.linspace(t[0] - 1, t[-1] + 1, 30)
    path_x, path_y = (rng.normal(0, motion, knots.size) for _ in range(2))

    def plate(times):
        return np.column_stack([HOME[0] + np.interp(times, knots, path_x),
                                HOME[1] + np.interp(times, knots, path_y),
                                np.full(len(times), HOME[2])])

    columns = journal_columns(True)
    frame = pd.DataFrame(np.nan, index=range(n), columns=columns)
    frame["t"] = t
    frame["t_capture"] = t - delay
    frame["t_publish"] = t - 0.0005
    frame["t_vision"] = t + 0.003
    frame["t_command"] = t + 0.004
    frame["frame_ok"] = 1
    frame["quality"] = "ok"
    frame["ball_status"] = "fused"
    frame["state"] = "BALANCE"
    frame["t_ref"] = t - t[0]
    frame["fri_quality"] = 3
    ball = plate(t - delay) + np.array([0, 0, 0.122]) + rng.normal(0, 0.001, (n, 3))
    frame[["p_world_x", "p_world_y", "p_world_z"]] = ball
    frame[[f"msr_{p}" for p in POSE_NAMES]] = np.column_stack([plate(t), np.zeros((n, 2))])
    frame[[f"cmd_{p}" for p in POSE_NAMES]] = frame[[f"msr_{p}" for p in POSE_NAMES]].to_numpy()
    frame[[f"hat_{s}" for s in state_names(True)]] = 0.0
    frame[["true_x_B", "true_y_B", "meas_x_B", "meas_y_B", "ref_x_B", "ref_y_B"]] = 0.0
    frame.to_csv(directory / "journal.csv", index=False)
    send = np.arange(t[0], t[-1] + 0.01, 0.002)  # an FRI answer every 2 ms, 0.1 ms after receipt
    fri = pd.DataFrame(0.0, index=range(len(send)), columns=FRI_COLUMNS)
    fri["t_send"], fri["t_recv"], fri["t_arrival"] = send, send - 1e-4, send - 1.5e-4
    fri.to_csv(directory / "fri.csv", index=False)
    events = [{"t": t[0], "kind": "note", "message": "loop start", "home": HOME.tolist()},
              {"t": t[0], "kind": "note", "message": "virtual rig started",
               "settings": {"latency": delay}}]
    (directory / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    return directory


def test_host_stalls_are_the_fri_threads_late_wake_ups_and_the_krcs_late_ticks(tmp_path):
    """One packet taken 3 ms after it arrived, one KRC tick 4 ms late (one 0.6 ms late is not
    a stall), one frame taken 3.5 ms after its publication by a loop waiting for it: three
    stalls, and the frames whose command went out within STALL_REACH after one leave the
    latency 'without host stalls'."""
    directory = write_run(tmp_path)
    journal = pd.read_csv(directory / "journal.csv")
    j = len(journal) // 3  # (apart from the two others)
    journal.loc[j, "t_publish"] = journal.loc[j, "t"] - 0.0035
    journal.to_csv(directory / "journal.csv", index=False)
    frame_late = float(journal.loc[j, "t"])
    fri = pd.read_csv(directory / "fri.csv")
    k = len(fri) // 2
    fri.loc[k, "t_arrival"] = fri.loc[k, "t_recv"] - 0.003
    fri.to_csv(directory / "fri.csv", index=False)
    woken_late, tick_late = float(fri.loc[k, "t_recv"]), float(fri.loc[k // 2, "t_recv"])
    end = {"t": 200.0, "kind": "end", "rig": {"krc_late_at": [[tick_late, 0.004],
                                                              [tick_late + 1.0, 0.0006]]}}
    with open(directory / "events.jsonl", "a") as events:
        events.write(json.dumps(end) + "\n")
    run = load_run(directory)
    assert np.allclose(host_stalls(run), sorted([tick_late, woken_late, frame_late]))
    lat = latencies(run)
    frames_hit = 3 * STALL_REACH / 0.02  # 2.5 frames after each stall
    dropped = np.isfinite(lat["frame_to_fri"]).sum() - np.isfinite(lat["frame_to_fri_clear"]).sum()
    assert frames_hit - 1 <= dropped <= frames_hit + 1
    doc = report_run(directory, figures=False, echo=False)
    assert doc["run"]["host_stalls"] == 3
    assert doc["run"]["latency"]["frame_to_fri_command_without_host_stalls"]["n"] == (
        doc["run"]["latency"]["frame_to_fri_command"]["n"] - dropped)


@pytest.mark.parametrize("delay", [0.04, 0.06, 0.1])
def test_vision_delay_is_recovered_within_a_frame(tmp_path, delay):
    run = load_run(write_run(tmp_path, delay=delay))
    found = vision_delay(run)
    assert abs(found["delay_s"] - delay) < 0.005  # a quarter of a frame
    assert found["plate_speed_rms_m_s"] > 0.01


def test_vision_delay_of_a_still_plate_is_undetermined_not_zero(tmp_path):
    """A plate that hardly moves (a ball held at a still set-point: 0.2 mm of plate motion
    against 1 mm of camera noise) gives a flat spread whose minimum is noise, often at lag 0."""
    run = load_run(write_run(tmp_path, motion=0.0002))
    found = vision_delay(run)
    assert found["delay_s"] is None and "moved too little" in found["undetermined"]
    assert found["contrast"] < 1.2
    result = analyze_run(tmp_path, figures=False)
    assert result["vision_delay_s"] is None and result["vision_delay_undetermined"]
    assert json.loads((tmp_path / "analysis.json").read_text())["vision_delay_s"] is None


def test_latencies_from_the_two_journals(tmp_path):
    lat = latencies(load_run(write_run(tmp_path)))
    assert np.allclose(lat["fri_answer"], 1e-4)
    # command at t + 4 ms, next answer on the 2 ms grid, arrival at t - 0.5 ms
    assert np.all((lat["frame_to_fri"] >= 0.0045 - 1e-9) & (lat["frame_to_fri"] <= 0.0065 + 1e-9))


def test_report_and_analysis_files(tmp_path):
    directory = write_run(tmp_path, n=150)
    doc = report_run(directory, figures=False, echo=False)
    assert doc["run"]["latency"]["fri_answer"]["p99_ms"] == pytest.approx(0.1, abs=1e-6)
    assert doc["ball_on_plate"] and doc["run"]["ball_source"] == "truth"
    assert json.loads((directory / "metrics.json").read_text())["run"]["steps"] == 150
    result = analyze_run(directory, figures=False)
    assert result["configured_delay_s"] == 0.06
    assert abs(result["vision_delay_s"] - 0.06) < 0.01 and result["delay_contrast"] > 2
    assert result["vision_delay_undetermined"] is None
    assert (directory / "analysis.json").is_file()


def test_not_a_run_directory_is_one_clear_error(tmp_path):
    with pytest.raises(UserError, match="not a run directory"):
        load_run(tmp_path)


def test_csv_and_parquet_journals_of_one_run_give_the_same_results(tmp_path):
    """One run's rows through the run's own writers: ``journal.csv`` alone in one directory,
    both journals in the other (read from Parquet, flags as bools): the same metrics and
    analysis."""
    import shutil

    from ballbal.rig.runtime.journal import RunDirectory
    from ballbal.rig.runtime.run import STEP_JOURNAL_TYPES

    source = tmp_path / "source"
    source.mkdir()
    write_run(source, n=300)
    frame = pd.read_csv(source / "journal.csv")
    frame[["seen_left", "seen_right", "commanding", "limit_violations"]] = 1, 1, 1, 0
    frame.loc[::7, ["frame_ok", "seen_right"]] = 0  # flags that change
    frame.loc[::5, "ball_status"] = "jump"
    rows = [[v.item() if hasattr(v, "item") else v for v in row]
            for row in frame.astype(object).itertuples(index=False)]
    docs = {}
    for journal_format in ("csv", "both"):
        run = RunDirectory(tmp_path, journal_format)
        for name in ("experiment.yaml", "fri.csv", "events.jsonl"):
            shutil.copy(source / name, run.path / name)
        with run.open_journal(frame.columns, journal_format=journal_format,
                              types=STEP_JOURNAL_TYPES) as journal:
            for row in rows:
                journal.append(row)
        steps = load_run(run.path).steps
        assert (steps["frame_ok"].dtype == bool) == (journal_format == "both")
        docs[journal_format] = (report_run(run.path, figures=False, echo=False),
                                analyze_run(run.path, figures=False))
    assert docs["csv"][0]["run"]["ball_status"]["jump"] == 60
    assert docs["csv"][0]["run"]["latency"]["frame_to_fri_command"]["n"] < 300  # frames only
    assert docs["csv"] == docs["both"]


def test_vision_delay_of_a_ball_rolling_on_a_moving_plate():
    """A ball balanced, not fixed: it rolls on the plate (the virtual rig's physics) while the
    plate moves and tilts; the camera sees it 60 ms late. The rolling model finds the delay."""
    from ballbal.config import default_experiment
    from ballbal.rig.analysis.delay_measurement import estimate_delay
    from ballbal.rig.virtual.ball import VirtualBall

    params = default_experiment().model_params
    dt, delay = 0.002, 0.06
    w = np.array([2.1, 2.9, 3.7, 3.1])  # rad/s: x_P, y_P (0.05 m), alpha_x, alpha_y (0.01 rad)
    amp = np.array([0.05, 0.05, 0.01, 0.01])

    def plate(t):  # (15,) pose, rate, acceleration; translations start at rest
        q = np.concatenate([amp[:2] * (1 - np.cos(w[:2] * t)), [0.0], amp[2:] * np.cos(w[2:] * t)])
        dq = np.concatenate([amp[:2] * w[:2] * np.sin(w[:2] * t), [0.0],
                             -amp[2:] * w[2:] * np.sin(w[2:] * t)])
        ddq = np.concatenate([amp[:2] * w[:2]**2 * np.cos(w[:2] * t), [0.0],
                              -amp[2:] * w[2:]**2 * np.cos(w[2:] * t)])
        return np.concatenate([HOME + q, dq, ddq])

    ball = VirtualBall(params, substeps=2)
    ball.place(0.0, 0.0, plate(0.0))
    ticks = np.arange(0.0, 16.0, dt)
    world = np.empty((len(ticks), 3))
    for k, t in enumerate(ticks):
        world[k] = ball.world_position(plate(t)[:5])
        ball.step(plate(t), plate(t + dt), dt)
    rng = np.random.default_rng(0)
    t_frames = np.arange(1.0, 16.0, 0.02)  # arrival times; captured `delay` earlier
    seen = np.column_stack([np.interp(t_frames - delay, ticks, world[:, k]) for k in range(2)])
    poses = np.array([plate(t)[:5] for t in t_frames]) + rng.normal(0, 3e-5, (len(t_frames), 5))
    found = estimate_delay(t_frames, poses, t_frames, seen + rng.normal(0, 5e-4, seen.shape),
                           params.ball, params.plate.pivot_depth)
    assert found["model"] == "rolling" and found["undetermined"] is None
    assert abs(found["delay_s"] - delay) < 0.005


def test_the_run_summary_names_the_mpcs_fallbacks_when_it_drove():
    from ballbal.rig.analysis.analyze import latency_text

    doc = {"rms_error_m": 0.001, "ball_on_plate": True,
           "run": {"ball_source": "truth", "balanced_s": 9.5, "steps": 500,
                   "latency": {}, "end": {"counts": {"frames": 500, "mpc_fallbacks": 3}}}}
    assert "MPC: 3 of 500 steps fell back" in latency_text(doc)
    doc["run"]["end"]["counts"].pop("mpc_fallbacks")      # the LQR drove: no MPC line
    assert "MPC" not in latency_text(doc)
    doc["run"]["end"] = None                              # a run that never ended cleanly
    assert "MPC" not in latency_text(doc)


def test_a_rig_runs_disturbance_events_are_measured_and_set_beside_the_simulation(tmp_path):
    """A run of an experiment with two pushes, its true ball displaced after each one and
    decaying back (e(t) = 0.04 exp(-(t - t_push) / 0.3) m): each event's peak and time back
    within 5 mm come out of the journal at the scenario's clock, and ``analyze`` sets them
    beside the same experiment simulated."""
    import math

    from ballbal.rig.analysis.disturbance_report import compare_with_simulation, rig_event_responses

    directory = write_run(tmp_path, n=400, motion=0.0)
    (directory / "experiment.yaml").write_text(
        "name: pushed\nball: basketball\nsimulation: {duration: 8}\n"
        "disturbances:\n  pushes: [{time: 1.0, dv: [0.1, 0.0]}, {time: 4.0, dv: [0.0, 0.1]}]\n")
    journal = pd.read_csv(directory / "journal.csv")
    start = float(journal["t"].iloc[0]) + 0.5  # the scenario starts when the loop is ready
    s = journal["t_capture"].to_numpy() - start
    for push, column in ((1.0, "true_x_B"), (4.0, "true_y_B")):
        after = (s >= push) & (s < push + 3.0)
        journal.loc[after, column] = 0.04 * np.exp(-(s[after] - push) / 0.3)
    journal.to_csv(directory / "journal.csv", index=False)
    with open(directory / "events.jsonl", "a") as events:
        events.write(json.dumps({"t": start, "kind": "note", "message": "scenario start"}) + "\n")
    run = load_run(directory)
    responses, source = rig_event_responses(run)
    assert source == "truth" and [r.kind for r in responses] == ["push", "push"]
    for response in responses:
        assert response.peak_excursion == pytest.approx(0.04, rel=0.05)
        assert response.recovery_time == pytest.approx(0.3 * math.log(8), abs=0.03)
    doc = report_run(directory, figures=False, echo=False)
    assert doc["disturbance_summary"]["events"] == 2
    comparison = compare_with_simulation(run)
    assert [row["kind"] for row in comparison["events"]] == ["push", "push"]
    assert comparison["events"][0]["simulation"]["peak_excursion_m"] > 0.005
    result = analyze_run(directory, figures=False)
    assert "rig (truth) vs simulation" in result["disturbance_comparison_text"]
