"""A rig run's disturbance events: each one's response, and the same scenario simulated beside it.

The virtual rig applies the experiment's ``disturbances`` events at their times from the
scenario's start, which ``ballbal run`` gives when its loop is ready (the event log's
"scenario start" note; an older run: the rig's start, ``t0`` of "virtual rig started"); the
journal's clock is the same monotonic clock, so an event happened at ``start + time`` of the
journal. Each event's
response (:mod:`ballbal.sim.event_metrics`) is measured on the frames' capture times with the
virtual rig's true ball (the EKF's estimate on a real rig, which has no truth).

:func:`compare_with_simulation` simulates the same experiment (``simulate``: its plant,
noise, delays and events, the estimator started from the cameras) and sets its responses
beside the rig's, event for event: the differences of peak excursion (relative) and recovery
time (s) are what ``ballbal analyze`` prints.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ballbal.disturbances import Push
from ballbal.sim.event_metrics import EventResponse, event_responses


def rig_time_zero(events: list[dict]) -> float | None:
    """The scenario's start on the journal's clock, or None (a real rig)."""
    for event in events:
        if event.get("message") == "scenario start":
            return float(event["t"])
    for event in events:
        if event.get("message") == "virtual rig started" and event.get("t0") is not None:
            return float(event["t0"])
    return None


def rig_event_responses(run: Any) -> tuple[tuple[EventResponse, ...], str]:
    """(responses, ball source ``truth`` | ``estimate``) of a run's disturbance events; none
    on a real rig (its events are not scheduled by ballbal)."""
    t0 = rig_time_zero(run.events)
    experiment = run.experiment
    if t0 is None or not experiment.disturbances.events:
        return (), "none"
    steps = run.steps
    truth = steps[["true_x_B", "true_y_B"]].to_numpy(float)
    if np.isfinite(truth).any():
        t, ball, source = steps["t_capture"].to_numpy(float), truth, "truth"
    else:
        t, ball, source = steps["t"].to_numpy(float), steps[["hat_x_B", "hat_y_B"]].to_numpy(
            float), "estimate"
    keep = np.isfinite(t)
    reference = steps[["ref_x_B", "ref_y_B"]].to_numpy(float)
    events = [(t0 + e.time, "push" if isinstance(e, Push) else "placement")
              for e in experiment.disturbances.events]
    responses = event_responses(t[keep] - t0, ball[keep], reference[keep],
                                [(time - t0, kind) for time, kind in events],
                                experiment.metrics.event_band_m,
                                experiment.metrics.plate_half_size)
    return responses, source


def compare_with_simulation(run: Any, design: Any = None) -> dict[str, Any] | None:
    """The rig's events against the same experiment simulated; None without events."""
    from ballbal.sim.closed_loop import simulate
    from ballbal.sim.output import event_responses_of

    rig, source = rig_event_responses(run)
    if not rig:
        return None
    experiment = run.experiment
    end = float(rig[-1].time + rig[-1].window)
    sim_experiment = _replace_duration(experiment, max(end, 0.1))
    result = simulate(sim_experiment, design)
    simulated = event_responses_of(result)
    rows = []
    for r, s in zip(rig, simulated):
        rows.append({"time_s": r.time, "kind": r.kind, "rig": r.to_dict(), "simulation": s.to_dict(),
                     "peak_excursion_ratio": (r.peak_excursion / s.peak_excursion
                                              if math.isfinite(r.peak_excursion)
                                              and s.peak_excursion > 0 else None),
                     "recovery_difference_s": (r.recovery_time - s.recovery_time
                                               if r.recovered and s.recovered else None)})
    return {"ball_source": source, "events": rows, "simulation": result}


def comparison_text(comparison: dict[str, Any]) -> str:
    """One line per event: rig and simulation peak excursion and recovery, their difference."""
    lines = [f"disturbance events, rig ({comparison['ball_source']}) vs simulation "
             "(peak excursion, back within the band):"]
    for row in comparison["events"]:
        rig, sim = row["rig"], row["simulation"]
        line = (f"  {row['time_s']:6.2f} s {row['kind']:<9} rig {_peak(rig)} {_back(rig)}"
                f" | simulation {_peak(sim)} {_back(sim)}")
        if row["peak_excursion_ratio"] is not None:
            line += f" | peak x{row['peak_excursion_ratio']:.2f}"
        if row["recovery_difference_s"] is not None:
            line += f", recovery {row['recovery_difference_s']:+.2f} s"
        lines.append(line)
    return "\n".join(lines)


def _peak(doc: dict[str, Any]) -> str:
    value = doc["peak_excursion_m"]
    return "LOST" if value is None else f"{1e3 * value:5.1f} mm"


def _back(doc: dict[str, Any]) -> str:
    value = doc["recovery_time_s"]
    return "never" if value is None else f"{value:4.2f} s"


def _replace_duration(experiment: Any, duration: float) -> Any:
    import dataclasses

    return dataclasses.replace(experiment, simulation=dataclasses.replace(
        experiment.simulation, duration=duration, linear=False))
