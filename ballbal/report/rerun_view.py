"""Runs in Rerun: ``ballbal view RUN_DIR``, ``simulate --view/--record``, ``run --view/--record``.

Rerun (``rerun-sdk``, the optional extra ``pip install 'ballbal[view]'``) is imported here only,
and only when a command asks for a view: ``import ballbal`` and the other commands never load it
(its import takes ~0.3 s). What is shown is decided by :mod:`ballbal.report.view_frames` (pure);
this module opens a recording (a ``.rrd`` file, or a spawned viewer), logs the static scene and
sends :class:`~ballbal.report.view_frames.ViewFrames` as columns (one ``send_columns`` per entity:
a replay of a 20 s run takes a fraction of a second, where one ``log`` call per row and entity
would take seconds).

One timeline, ``time``: run time in s (a duration), from the run's first row; Rerun's own
``log_time``/``log_tick`` timelines are switched off, so a recording holds no wall-clock time
and a replay of the same run gives the same data.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.errors import UserError
from ballbal.report.view_frames import PLATE_THICKNESS, ViewFrames, circle_outline

APPLICATION_ID = "ballbal"
TIMELINE = "time"
INSTALL_HINT = "pip install 'ballbal[view]'"


def require_rerun() -> Any:
    """The ``rerun`` module, or a UserError saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise UserError(f"the view needs rerun-sdk, which is not installed: {INSTALL_HINT}"
                        ) from None
    return rerun


def _has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_view(record: Path | None, spawn: bool) -> None:
    """Refuse, before a run starts, what :func:`open_recording` would refuse after it (a
    UserError): no rerun-sdk, a recording not named ``.rrd`` or in no directory, a viewer wanted
    where no display is, neither."""
    require_rerun()
    if record is None and not spawn:
        raise UserError("a view needs --record FILE.rrd or a viewer (--view)")
    if record is not None:
        record = Path(record)
        if record.suffix != ".rrd":
            raise UserError(f"--record: {record}: a Rerun recording ends in .rrd")
        if not record.parent.is_dir():
            raise UserError(f"--record: {record.parent}: no such directory")
    if spawn and not _has_display():
        raise UserError("no display to show a viewer on: record instead (--record FILE.rrd) "
                        "and open it where there is one (rerun FILE.rrd)")


def open_recording(name: str, record: Path | None = None, spawn: bool = False) -> Any:
    """A recording stream for run ``name``: saved to ``record`` (``.rrd``) and/or sent to a
    spawned viewer (:func:`check_view` first)."""
    check_view(record, spawn)
    import rerun as rr

    recording = rr.RecordingStream(APPLICATION_ID, recording_id=name)
    rr.set_log_time_enabled(False, recording=recording)
    rr.set_log_tick_enabled(False, recording=recording)
    sinks = []
    if record is not None:
        sinks.append(rr.FileSink(str(record)))
    if spawn:
        recording.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    recording.set_sinks(*sinks)
    return recording


def log_scene(recording: Any, experiment: Any) -> None:
    """The static scene of an experiment: axes (z up), the plate's box, the ball's size."""
    import rerun as rr

    half = experiment.plate.half_size
    recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    recording.log("world/plate", rr.Boxes3D(
        half_sizes=[[half, half, PLATE_THICKNESS / 2]],
        centers=[[0.0, 0.0, experiment.plate.pivot_depth - PLATE_THICKNESS / 2]],
        colors=[[150, 150, 160]]), static=True)
    r = experiment.ball.radius
    recording.log("world/ball", rr.Ellipsoids3D(half_sizes=[[r, r, r]], colors=[[230, 120, 20]],
                                                fill_mode="solid"), static=True)
    recording.log("world/ball/path", rr.LineStrips3D.from_fields(colors=[[230, 120, 20]]),
                  static=True)


def send_frames(recording: Any, frames: ViewFrames) -> None:
    """Send every entity of ``frames`` on the ``time`` timeline (see the module docstring)."""
    import rerun as rr

    def send(path: str, time: np.ndarray, columns: Any) -> None:
        if len(time):
            recording.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=time)],
                                   columns=columns)

    plate = frames.plate
    send("world/plate", plate.time, rr.Transform3D.columns(
        translation=plate.values[:, :3], mat3x3=plate.values[:, 3:].reshape(-1, 3, 3)))
    send("world/ball", frames.ball.time, rr.Ellipsoids3D.columns(centers=frames.ball.values))
    if frames.path:
        send("world/ball/path", frames.ball.time, rr.LineStrips3D.columns(
            strips=frames.path).partition([1] * len(frames.path)))
    for path, series in frames.scalars.items():
        send(path, series.time, rr.Scalars.columns(scalars=series.values))
    for path, (time, texts) in frames.texts.items():
        send(path, time, rr.TextLog.columns(text=texts))
    for path, series in frames.pixels.items():
        send(path, series.time, rr.Points2D.columns(positions=series.values))
    for path, series in frames.circles.items():
        send(path, series.time, rr.LineStrips2D.columns(
            strips=[circle_outline(*row) for row in series.values]
        ).partition([1] * len(series.values)))


def close(recording: Any) -> None:
    """Flush the recording to its sinks and close it (the ``.rrd`` is complete after this)."""
    recording.flush()
    recording.disconnect()


def show(name: str, experiment: Any, frames: ViewFrames, record: Path | None,
         spawn: bool) -> None:
    """Open a recording, log the scene and ``frames``, close it."""
    recording = open_recording(name, record, spawn)
    try:
        log_scene(recording, experiment)
        send_frames(recording, frames)
    finally:
        close(recording)


def show_simulation(result: Any, record: Path | None, spawn: bool) -> None:
    """A simulated run (``sim.closed_loop.SimulationResult``) after the fact, from the columns
    ``trajectory.csv`` is written from."""
    from ballbal.report.view_frames import from_trajectory
    from ballbal.sim.output import trajectory_columns

    experiment = result.experiment
    show(experiment.name, experiment,
         from_trajectory(trajectory_columns(result), experiment.model_params), record, spawn)


def view_directory(directory: Path, record: Path | None, spawn: bool) -> str:
    """Replay a run directory: ``simulate``'s (``trajectory.csv``) or ``run``'s
    (``journal.csv``); returns what it was. A directory that is neither is a UserError."""
    from ballbal.report import view_frames

    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"{directory}: no such run directory")
    if (directory / "trajectory.csv").is_file():
        import pandas

        from ballbal.config import load_experiment

        if not (directory / "experiment.yaml").is_file():
            raise UserError(f"{directory}: no experiment.yaml in the run directory")
        experiment = load_experiment(directory / "experiment.yaml")
        table = pandas.read_csv(directory / "trajectory.csv")
        if table.empty:
            raise UserError(f"{directory / 'trajectory.csv'}: no rows")
        columns = {name: table[name].to_numpy() for name in table.columns}
        frames = view_frames.from_trajectory(columns, experiment.model_params)
        kind = "simulation"
    elif (directory / "journal.csv").is_file():
        from ballbal.rig.analysis.analyze import load_run

        run = load_run(directory)
        experiment = run.experiment
        columns = {name: run.steps[name].to_numpy() for name in run.steps.columns}
        frames = view_frames.from_journal(columns, experiment.model_params, run.home)
        kind = "rig run"
    else:
        raise UserError(f"{directory}: not a run directory (no trajectory.csv from `ballbal "
                        f"simulate`, no journal.csv from `ballbal run`)")
    show(directory.name, experiment, frames, record, spawn)
    return kind


def recorded_rows(path: Path) -> dict[str, int]:
    """Entity path (without the leading ``/``) -> rows on the ``time`` timeline of a ``.rrd``
    recording, read back with Rerun's chunk reader (``rerun.chunk.RrdReader``): what a
    recording holds, for checks and tests."""
    require_rerun()
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        if TIMELINE in chunk.timeline_names:
            name = chunk.entity_path.lstrip("/")
            rows[name] = rows.get(name, 0) + chunk.num_rows
    return rows
