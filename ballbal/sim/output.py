"""Writing a simulated run to ``DIR/<name>/`` (DESIGN.md sect. 8).

Files:

- ``experiment.yaml``: the fully resolved experiment (``config.dump_experiment``).
- ``design.json``: the controller (``designs.save_design``).
- ``trajectory.csv``: one row per output sample; columns

  ``t`` (s); the true states by their names in ``model/state.py`` (``x_P .. alpha_y``, ``dx_P ..``,
  ``ddx_P ..``, ``x_B, y_B, dx_B, dy_B`` (, ``sigma``)); the controller's commands
  ``r_x_P .. r_alpha_y`` (its targets; the robot got them shaped by the command limits);
  the reference ``ref_`` + pose and ball names; the measurements ``meas_`` + output names (what
  the robot and the camera saw at the last control instant, before the delay; empty: dropped);
  the estimates ``est_`` + state names; the linearised twin ``lin_`` + state names and
  ``lin_r_`` + pose names (when simulated); ``frame`` (the control instant the held columns
  belong to) and ``ball_status`` (what the estimator did with the ball measurement that
  arrived at that instant: fused, absent, too_old, jump, innovation).
- ``metrics.json``: the nonlinear run's metrics (``sim.metrics``) at the top level, plus
  ``rolling_contact_holds`` (``contact.ContactCheck``) and ``stable`` (the run completed,
  the ball stayed on the plate and its rolling contact could hold); the twin's metrics under
  ``linear``; under ``run``: completed, end time, estimator counts, the RMS ball estimation
  error, the contact check's numbers, the wall time and the real-time factor, and (with
  ``simulation.command_limits``) ``command_shaping``: the frames in which the FRI limits shaped
  the command, in all and per bound (workspace, tilt, yaw, velocity, acceleration); under
  ``disturbance_events`` each push or placement's response (``sim.event_metrics``: peak
  excursion, recovery into ``metrics.event_band_m``, ball lost) and under
  ``disturbance_summary`` the worst of them.

The trajectory is written by :func:`write_csv`, not pandas: the bytes are those of
``pandas.DataFrame.to_csv(index=False, float_format=CSV_FLOAT_FORMAT)`` (a test compares them),
in a quarter of the time (0.03 s for the embedded default) and without pandas' import (a quarter
of a second of ``simulate``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ballbal.config import dump_experiment
from ballbal.designs import save_design
from ballbal.model.state import BALL_POS, INPUT_NAMES, OUTPUT_NAMES, POSE_NAMES
from ballbal.sim.closed_loop import SimulationResult
from ballbal.sim.contact import FRICTION_COEFFICIENT
from ballbal.sim.event_metrics import EventResponse, event_responses, summarise
from ballbal.estimation.replay_kernel import STATUS_NAMES

if TYPE_CHECKING:
    from ballbal.report.figure_worker import FigureWorker

CSV_FLOAT_FORMAT = "%.9g"


def trajectory_columns(result: SimulationResult) -> dict[str, np.ndarray]:
    """The trajectory table by column (S rows each), columns as in the module docstring."""
    names = result.names
    columns: dict[str, np.ndarray] = {"t": result.t}
    columns.update({name: result.states[:, i] for i, name in enumerate(names)})
    commands = result.held(result.commands)
    columns.update({name: commands[:, i] for i, name in enumerate(INPUT_NAMES)})
    ref_names = POSE_NAMES + ("x_B", "y_B")
    ref_index = list(range(5)) + list(range(BALL_POS.start, BALL_POS.stop))
    columns.update({f"ref_{name}": result.reference[:, j] for name, j in zip(ref_names, ref_index)})
    meas = result.held(result.measurements)
    columns.update({f"meas_{name}": meas[:, i] for i, name in enumerate(OUTPUT_NAMES)})
    est = result.held(result.estimates)
    columns.update({f"est_{name}": est[:, i] for i, name in enumerate(names)})
    if result.linear_states is not None:
        columns.update({f"lin_{name}": result.linear_states[:, i] for i, name in enumerate(names)})
        lin_u = result.held(result.linear_commands)
        columns.update({f"lin_{name}": lin_u[:, i] for i, name in enumerate(INPUT_NAMES)})
    frame = result.held(np.arange(len(result.frame_t)))
    columns["frame"] = frame
    columns["ball_status"] = np.asarray(STATUS_NAMES, dtype=object)[result.status[frame]]
    return columns


def write_csv(columns: dict[str, np.ndarray], path: Path,
              float_format: str = CSV_FLOAT_FORMAT) -> None:
    """Write equally long columns as CSV: a header of the names, then one line per row; floats
    as ``float_format``, NaN as an empty field, integers and strings as they are.

    Names and strings are written unquoted: they must hold no comma, quote or line break."""
    names = list(columns)
    if any(set(str(name)) & set(',"\r\n') for name in names):
        raise ValueError(f"a CSV column name needs quoting: {names}")
    cells, formats = [], []
    missing = np.zeros(len(columns[names[0]]) if names else 0, dtype=bool)  # rows with a NaN
    for name in names:
        column = np.asarray(columns[name])
        kind = column.dtype.kind
        if kind == "f":
            cells.append(column.astype(float))
            formats.append(float_format)
            missing |= np.isnan(cells[-1])
        elif kind in "iu":
            cells.append(column.astype(np.int64))
            formats.append("%d")
        else:
            cells.append(column.astype(str))
            if any(set(value) & set(',"\r\n') for value in set(cells[-1].tolist())):
                raise ValueError(f"{name}: a CSV field needs quoting")
            formats.append("%s")
    row_format = ",".join(formats)
    floats = [i for i, f in enumerate(formats) if f == float_format]
    lines = [",".join(names)]
    for row, gap in zip(zip(*(c.tolist() for c in cells)), missing.tolist()):
        line = row_format % row
        if gap:  # NaN: an empty field, as pandas writes it
            fields = line.split(",")
            for i in floats:
                if row[i] != row[i]:
                    fields[i] = ""
            line = ",".join(fields)
        lines.append(line)
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def ball_estimation_rms(result: SimulationResult) -> float:
    """RMS (m) of the estimate's ball position error at the control instants."""
    index = np.round(result.frame_t / (result.t[1] - result.t[0])).astype(int)
    index = index[index < len(result.t)]
    error = result.estimates[:len(index), BALL_POS] - result.states[index][:, BALL_POS]
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def metrics_document(result: SimulationResult) -> dict[str, Any]:
    """metrics.json as a dict."""
    doc: dict[str, Any] = dict(result.metrics.to_dict())
    end = float(result.t[-1])
    contact = result.contact
    doc["rolling_contact_holds"] = contact.holds
    doc["stable"] = bool(result.completed and result.metrics.ball_on_plate and contact.holds)
    doc["run"] = {
        "completed": result.completed,
        "stopped_because": None if result.completed else "the ball left the plate",
        "end_time_s": end,
        "seed": result.experiment.simulation.seed,
        "ball_measurements": dict(result.counters),
        "outliers_injected": int(result.errors.outlier.sum()),
        "dropouts_injected": int(result.errors.dropout.sum()),
        "ball_estimation_rms_m": ball_estimation_rms(result),
        "min_normal_force_per_mass_m_s2": contact.min_normal,
        "max_friction_ratio": contact.max_friction_ratio,
        "friction_coefficient_assumed": FRICTION_COEFFICIENT,
        "contact_first_violated_at_s": contact.first_violation,
        "wall_time_s": result.wall_time,
        "real_time_factor": end / result.wall_time if result.wall_time > 0 else None,
        "controller": result.experiment.controller.kind,
    }
    if result.mpc_fallbacks is not None:
        doc["run"]["mpc_fallbacks"] = result.mpc_fallbacks
    if result.command_shaping is not None:
        doc["run"]["command_shaping"] = result.command_shaping
    if result.linear_metrics is not None:
        doc["linear"] = result.linear_metrics.to_dict()
    responses = event_responses_of(result)
    doc["disturbance_events"] = [r.to_dict() for r in responses]
    doc["disturbance_summary"] = summarise(responses)
    return doc


def event_responses_of(result: SimulationResult) -> tuple[EventResponse, ...]:
    """The loop's answer to each disturbance event of a simulated run (``sim.event_metrics``)."""
    spec = result.experiment.metrics
    events = [(e.frame * result.design.sample_time, e.kind) for e in result.events]
    return event_responses(result.t, result.states[:, BALL_POS], result.reference[:, BALL_POS],
                           events, spec.event_band_m, spec.plate_half_size)


def write_run(result: SimulationResult, out: Path, figures: bool = True,
              worker: FigureWorker | None = None) -> Path:
    """Write the run's files into ``out/<experiment name>/``; returns that directory.

    With a ``worker`` (``report.figure_worker``, started on ``report.sim_plots``) the figures
    are drawn there, two processes side by side, while the other files are written; without
    one, here, last."""
    directory = Path(out) / result.experiment.name
    directory.mkdir(parents=True, exist_ok=True)
    if figures and worker is not None:
        from ballbal.report.figure_data import FIGURE_GROUPS, run_figures

        data = run_figures(result)
        worker.submit("draw_figures", [(data, directory, group) for group in FIGURE_GROUPS])
    (directory / "experiment.yaml").write_text(dump_experiment(result.experiment))
    save_design(result.design, directory / "design.json")
    write_csv(trajectory_columns(result), directory / "trajectory.csv")
    (directory / "metrics.json").write_text(json.dumps(metrics_document(result), indent=2) + "\n")
    if figures and worker is not None:
        worker.wait()
    elif figures:
        from ballbal.report.sim_plots import plot_run

        plot_run(result, directory)
    return directory
