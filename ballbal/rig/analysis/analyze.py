"""After a run: metrics, latencies, the vision delay and the simulation overlay, from the journal.

:func:`report_run` (the end of every ``ballbal run``) reads the step journal (``journal.parquet``
where there is one, else ``journal.csv``: the same rows, the same results), ``fri.csv`` and
``events.jsonl`` of a run directory and writes

- ``metrics.json``: the metrics of ``simulate`` (:mod:`ballbal.sim.metrics`) over the first
  longest BALANCE stretch (time 0 = its catch, where the trajectory starts), plus under ``run`` the
  counters and the latencies;
- ``ball.png``, ``plate.png``, ``estimate.png``, ``path.png``: the figures of ``simulate``
  (:mod:`ballbal.report.sim_plots`, fed by :class:`RunSeries`, an adapter with the shape of a
  simulation result);
- ``latency.png``: histograms of the two latencies.

The true ball is the virtual rig's ground truth where the frames carry it (never used by the
loop); on the real rig the metrics use the EKF estimate instead, and say so (``ball_source``).

Latencies and host stalls (frame -> FRI command, FRI answer, FRI wake-up): see
:mod:`ballbal.rig.analysis.latency`.

:func:`analyze_run` (``ballbal analyze``) adds the vision delay (thesis 5.3.2; the method, for a
ball fixed to the plate as in the thesis or balanced on it, in
:mod:`ballbal.rig.analysis.delay_measurement`), or says why the run does not determine it (too
little plate motion). Then the simulation overlay (thesis 5.4): the run's experiment simulated from
the ball's state at the catch, over the same time, beside the run.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.errors import UserError
from ballbal.estimation.replay_kernel import STATUS_NAMES
from ballbal.model.state import BALL_POS, POSE, POSE_NAMES, RATE, ACCEL, state_names
from ballbal.rig.analysis.disturbance_report import (compare_with_simulation, comparison_text,
                                                     rig_event_responses)
from ballbal.rig.analysis.latency import STALL_REACH, latencies, percentiles
from ballbal.rig.runtime.journal import (EVENTS_NAME, JOURNAL_NAME, find_journal, read_events,
                                         read_journal)
from ballbal.rig.runtime.journal_parquet import PARQUET_NAME
from ballbal.sim.event_metrics import summarise
from ballbal.sim.metrics import compute_metrics



@dataclasses.dataclass(frozen=True)
class RunData:
    """A run directory read back: the experiment, the journals (DataFrames), the events."""

    directory: Path
    experiment: Any
    steps: Any
    fri: Any
    events: list[dict]
    home: np.ndarray


def load_run(directory: Path) -> RunData:
    """Read a run directory, its step journal from Parquet where there is one (a missing or
    empty journal is a UserError)."""
    import pandas

    from ballbal.config import load_experiment

    directory = Path(directory)
    journal = find_journal(directory)
    if journal is None:
        raise UserError(f"{directory}: not a run directory (no {PARQUET_NAME} or "
                        f"{JOURNAL_NAME})")
    names = [p for p in ("experiment.yaml", "experiment.yml") if (directory / p).is_file()]
    if not names:
        raise UserError(f"{directory}: no experiment.yaml in the run directory")
    experiment = load_experiment(directory / names[0])
    steps = read_journal(journal)
    if steps.empty:
        raise UserError(f"{journal}: no steps journaled")
    fri_path = directory / "fri.csv"
    fri = read_journal(fri_path) if fri_path.is_file() else pandas.DataFrame()
    events = read_events(directory / EVENTS_NAME) if (directory / EVENTS_NAME).is_file() else []
    start = [e for e in events if e.get("message") == "loop start"]
    home = np.array(start[0]["home"] if start else steps[[f"msr_{n}" for n in POSE_NAMES]]
                    .iloc[0].to_numpy(), dtype=float)
    home[3:] = 0.0
    return RunData(directory, experiment, steps, fri, events, home)


def _balance_rows(steps):
    """The rows of the longest BALANCE stretch (the trajectory restarts with every catch)."""
    balance = np.concatenate([[False], (steps["state"] == "BALANCE").to_numpy(), [False]])
    edges = np.flatnonzero(np.diff(balance.astype(int)))
    if not edges.size:
        return steps.iloc[0:0]
    starts, ends = edges[0::2], edges[1::2]
    longest = int(np.argmax(ends - starts))
    return steps.iloc[starts[longest]:ends[longest]]


@dataclasses.dataclass
class RunSeries:
    """A run's BALANCE stretch in the shape of ``sim.closed_loop.SimulationResult`` (the fields
    :func:`ballbal.report.sim_plots.plot_run` reads); one sample per frame, t from the catch."""

    experiment: Any
    t: np.ndarray
    states: np.ndarray
    reference: np.ndarray
    frame_t: np.ndarray
    measurements: np.ndarray
    estimates: np.ndarray
    commands: np.ndarray
    status: np.ndarray
    ball_source: str
    linear_states: None = None

    @property
    def names(self) -> tuple[str, ...]:
        return state_names(self.states.shape[1] == 20)

    def held(self, frame_values: np.ndarray) -> np.ndarray:
        return frame_values


def run_series(run: RunData) -> RunSeries | None:
    """The adapter for the figures and metrics, or None when the run never balanced."""
    rows = _balance_rows(run.steps)
    t0 = float(rows["t"].iloc[0] - rows["t_ref"].iloc[0]) if len(rows) else 0.0
    rows = rows[rows["t_capture"].to_numpy(float) >= t0]  # frames taken since the catch
    if len(rows) < 3:
        return None
    experiment, spin = run.experiment, run.experiment.model_params.has_spin
    names = state_names(spin)
    t = rows["t_capture"].to_numpy(float) - t0
    frame_t = rows["t"].to_numpy(float) - t0
    estimates = rows[[f"hat_{n}" for n in names]].to_numpy(float)
    truth = rows[["true_x_B", "true_y_B"]].to_numpy(float)
    source = "truth"
    if not np.isfinite(truth).all():  # the real rig: the estimate, at its own time
        truth, t, source = estimates[:, BALL_POS], frame_t, "estimate"
    states = np.zeros((len(rows), len(names)))
    pose = rows[[f"msr_{n}" for n in POSE_NAMES]].to_numpy(float) - run.home
    states[:, POSE] = pose
    states[:, RATE] = np.gradient(pose, frame_t, axis=0)
    states[:, ACCEL] = np.gradient(states[:, RATE], frame_t, axis=0)
    states[:, BALL_POS] = truth
    states[:, BALL_POS.stop:BALL_POS.stop + 2] = np.gradient(truth, t, axis=0)
    if spin:
        states[:, -1] = estimates[:, -1]
    reference = experiment.reference.states(t, spin)
    measured = np.column_stack([pose, rows[["meas_x_B", "meas_y_B"]].to_numpy(float)])
    delay = experiment.delay.ball_frames  # a measurement was taken `delay` frames before it came
    measurements = np.full_like(measured, np.nan)
    measurements[:len(rows) - delay] = measured[delay:]
    status = np.array([STATUS_NAMES.index(s) if s in STATUS_NAMES else 0
                       for s in rows["ball_status"]])
    commands = rows[[f"cmd_{n}" for n in POSE_NAMES]].to_numpy(float) - run.home
    return RunSeries(experiment, t, states, reference, frame_t, measurements, estimates,
                     commands, status, source)


def run_metrics(run: RunData, series: RunSeries | None) -> dict[str, Any]:
    """metrics.json: ``simulate``'s metrics over the longest BALANCE stretch, and the run's."""
    lat = latencies(run)
    steps = run.steps
    states = steps["state"].astype(str)
    statuses = steps["ball_status"].astype(str)
    doc: dict[str, Any] = {}
    if series is not None:
        spec = run.experiment.metrics
        plate_ref = series.reference[:, POSE] if run.experiment.trajectory.plate else None
        rejected = {name: int((statuses == name).sum()) for name in ("jump", "innovation")}
        metrics = compute_metrics(series.t, series.states[:, BALL_POS],
                                  series.reference[:, BALL_POS], series.states[:, POSE],
                                  series.states[:, ACCEL], spec, plate_reference=plate_ref,
                                  rejected=rejected)
        doc.update(metrics.to_dict())
        truth = series.states[:, BALL_POS]
        at_arrival = np.column_stack([np.interp(series.frame_t, series.t, truth[:, k])
                                      for k in range(2)])
        error = series.estimates[:, BALL_POS] - at_arrival
        doc["ball_estimation_rms_m"] = (float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
                                        if series.ball_source == "truth" else None)
    responses, source = rig_event_responses(run)
    if responses:
        doc["disturbance_events"] = [r.to_dict() for r in responses]
        doc["disturbance_summary"] = {**summarise(responses), "ball_source": source}
    end = [e for e in run.events if e.get("kind") == "end"]
    transitions = [e for e in run.events if e.get("kind") == "transition"]
    priorities = [e for e in run.events if e.get("message") == "priorities"]
    doc["run"] = {
        "ball_source": series.ball_source if series is not None else None,
        "balanced_s": float(series.frame_t[-1]) if series is not None else 0.0,
        "steps": int(len(steps)), "states": {s: int((states == s).sum()) for s in set(states)},
        "ball_status": {s: int((statuses == s).sum()) for s in set(statuses)},
        "fri_quality_steps": {str(q): int((steps["fri_quality"] == q).sum())
                              for q in sorted(set(steps["fri_quality"]))},
        "transitions": [{k: e[k] for k in ("t", "from", "to", "cause")} for e in transitions],
        "end": end[0] if end else None,
        "priorities": ({k: priorities[0].get(k) for k in ("loop", "loop_realtime", "fri_realtime")}
                       if priorities else None),
        "host_stalls": int(lat["host_stalls"].size),
        "latency": {"frame_to_fri_command": percentiles(lat["frame_to_fri"]),
                    "frame_to_fri_command_without_host_stalls":
                        percentiles(lat["frame_to_fri_clear"]),
                    "loop_arrival_to_command": percentiles(lat["loop"]),
                    "fri_answer": percentiles(lat["fri_answer"]),
                    "fri_wakeup": percentiles(lat["fri_wakeup"])},
    }
    return doc


def report_run(directory: Path, figures: bool = True, echo: bool = True) -> dict[str, Any]:
    """Write metrics.json and the figures of a run directory; print the latencies."""
    run = load_run(directory)
    series = run_series(run)
    doc = run_metrics(run, series)
    (run.directory / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    if figures:
        from ballbal.report.rig_plots import plot_latencies

        lat = latencies(run)
        plot_latencies(lat["frame_to_fri"], lat["fri_answer"], run.directory / "latency.png",
                       run.experiment.name)
        if series is not None:
            from ballbal.report.sim_plots import plot_run

            plot_run(series, run.directory)
    if echo:
        print(latency_text(doc))
    return doc


def latency_text(doc: dict[str, Any]) -> str:
    """The lines ``run`` prints at the end: the ball's error, p50/p99/max of both latencies."""
    lines = []
    run = doc["run"]
    if doc.get("rms_error_m") is not None:
        lines.append(f"ball ({run['ball_source']}): RMS error {1e3 * doc['rms_error_m']:.1f} mm "
                     f"over {run['balanced_s']:.1f} s balanced, on the plate: "
                     f"{'yes' if doc['ball_on_plate'] else 'no'}")
    else:
        lines.append("ball: never balanced")
    for key, label in (("frame_to_fri_command", "frame arrival -> FRI command"),
                       ("frame_to_fri_command_without_host_stalls",
                        f"  (no host stall within {1e3 * STALL_REACH:g} ms)"),
                       ("fri_answer", "FRI answer turnaround"),
                       ("fri_wakeup", "FRI thread wake-up (host)")):
        v = doc["run"]["latency"].get(key, {"n": 0})
        if v["n"]:
            lines.append(f"{label}: p50 {v['p50_ms']:.2f} ms, p99 {v['p99_ms']:.2f} ms, "
                         f"max {v['max_ms']:.2f} ms ({v['n']} samples)")
        else:
            lines.append(f"{label}: no samples")
    counts = ((run.get("end") or {}).get("counts") or {})
    if "mpc_fallbacks" in counts:
        lines.append(f"MPC: {counts['mpc_fallbacks']} of {run['steps']} steps fell back to the "
                     "LQR clipped to the tilt bound (a solve failed or passed its deadline)")
    return "\n".join(lines)


# --- analysis ------------------------------------------------------------------------------------

def vision_delay(run: RunData, max_delay: float = 0.25, step: float = 0.0005) -> dict[str, Any]:
    """The vision delay (s) from the ball in W vs the plate's measured pose
    (:func:`ballbal.rig.analysis.delay_measurement.estimate_delay` on the fused measurements while
    BALANCE), plus the delay the frames' stamps say and the excitation (plate speed RMS, m/s)."""
    from ballbal.rig.analysis.delay_measurement import estimate_delay

    steps = run.steps
    t = steps["t"].to_numpy(float)
    pose = steps[[f"msr_{n}" for n in POSE_NAMES]].to_numpy(float)
    seen = steps[(steps["quality"] == "ok") & (steps["ball_status"] == "fused")
                 & (steps["state"] == "BALANCE")]
    params = run.experiment.model_params
    try:
        found = estimate_delay(t, pose, seen["t"].to_numpy(float),
                               seen[["p_world_x", "p_world_y"]].to_numpy(float), params.ball,
                               params.plate.pivot_depth, max_delay, step)
    except UserError as error:
        raise UserError(f"{run.directory}: {error}") from None
    speed = np.linalg.norm(np.gradient(pose[:, :2], t, axis=0), axis=1)
    stamped = (steps["t"] - steps["t_capture"]).to_numpy(float)
    stamped = stamped[np.isfinite(stamped)]
    return {**found, "stamped_delay_s": float(np.median(stamped)) if stamped.size else None,
            "plate_speed_rms_m_s": float(np.sqrt(np.mean(speed**2)))}


def _run_design(run: RunData) -> Any:
    """The design the run used (its ``design.json``), or None: designed anew."""
    from ballbal.designs import load_design

    design_file = run.directory / "design.json"
    return load_design(design_file) if design_file.is_file() else None


def simulation_overlay(run: RunData) -> dict[str, Any] | None:
    """The run's experiment simulated from the ball's state at the catch, over the BALANCE
    stretch (no camera noise beyond the experiment's); None if the run never balanced."""
    from ballbal.sim.closed_loop import simulate

    series = run_series(run)
    if series is None:
        return None
    experiment = run.experiment
    span = float(series.frame_t[-1])
    initial = {name: float(series.states[0, i]) for i, name in enumerate(series.names)
               if name in ("x_B", "y_B", "dx_B", "dy_B")}
    sim_experiment = dataclasses.replace(
        experiment, initial=initial,
        simulation=dataclasses.replace(experiment.simulation, duration=max(span, 0.1),
                                       linear=False))
    result = simulate(sim_experiment, _run_design(run))
    sim_ball = np.column_stack([np.interp(series.t, result.t, result.states[:, k])
                                for k in (BALL_POS.start, BALL_POS.start + 1)])
    difference = sim_ball - series.states[:, BALL_POS]
    return {"series": series, "simulation": result,
            "ball_rms_difference_m": float(np.sqrt(np.mean(np.sum(difference**2, axis=1))))}


def analyze_run(directory: Path, figures: bool = True) -> dict[str, Any]:
    """``ballbal analyze``: the vision delay and the simulation overlay; writes analysis.json."""
    run = load_run(directory)
    delay = vision_delay(run)
    configured = [e.get("settings", {}).get("latency") for e in run.events
                  if e.get("message") == "virtual rig started"]
    overlay = simulation_overlay(run)
    comparison = compare_with_simulation(run, _run_design(run))
    doc = {"vision_delay_s": delay["delay_s"],
           "vision_delay_undetermined": delay["undetermined"],
           "delay_model": delay["model"], "delay_contrast": delay["contrast"],
           "stamped_delay_s": delay["stamped_delay_s"],
           "configured_delay_s": configured[0] if configured else None,
           "plate_speed_rms_m_s": delay["plate_speed_rms_m_s"],
           "simulation_ball_rms_difference_m": (overlay["ball_rms_difference_m"]
                                                if overlay else None)}
    if comparison is not None:
        doc["disturbance_events"] = [{k: v for k, v in row.items()}
                                     for row in comparison["events"]]
        doc["disturbance_comparison_text"] = comparison_text(comparison)
    (run.directory / "analysis.json").write_text(json.dumps(doc, indent=2) + "\n")
    if figures:
        from ballbal.report.rig_plots import plot_delay, plot_overlay

        if delay["delay_s"] is not None:  # (an undetermined delay has no line to draw)
            plot_delay(delay["lags_s"], delay["cost"], delay["delay_s"],
                       run.directory / "delay.png", run.experiment.name)
        if overlay is not None:
            plot_overlay(overlay["series"], overlay["simulation"], run.directory / "overlay.png",
                         run.experiment.name)
    return doc

