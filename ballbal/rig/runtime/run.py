"""``ballbal run``: set up a rig (virtual or real), run the loop, journal it, report it.

:func:`execute_run` is everything ``run`` does, with keyword arguments (the CLI only parses):

1. load the experiment, the design (``--design`` must match the experiment: refused otherwise)
   or design it now, the stereo calibration (located in the robot's frame), the ball's colour
   model (:func:`colour_model_file`);
2. create the run directory (``runs/<name>-<UTC>/``) with copies of the experiment, calibration
   and design; open the step journal (``journal.csv``, ``journal.parquet`` or both, by
   ``rig.journal_format``), the FRI journal and the event log;
3. bind the FRI client's UDP port; for the virtual rig start its process
   (:func:`~ballbal.rig.virtual.process.start_virtual_rig`) sending to that port, and read its
   camera link; for the real rig, the KRC at ``krc_address`` and the two camera sources
   (:mod:`~ballbal.rig.runtime.camera_pairs`, opened first: a bad source ends the run before
   anything starts; a recording plays at its capture times, held while the loop is set up, and the
   run ends with it);
4. start the FRI thread (tapped, see :class:`~ballbal.rig.runtime.loop.FriTap`), wait for command
   mode, run the loop (:func:`~ballbal.rig.runtime.loop.drive`) with the live status line; Ctrl-C
   (SIGINT) or SIGTERM asks the supervisor to level the plate and stop;
5. always, also after an error: back to monitor mode, FRI thread stopped, journals closed, the
   virtual rig stopped; then the report (:func:`ballbal.rig.analysis.analyze.report_run`).

``lockstep`` (``--lockstep``, virtual rig only): the rig keeps a virtual clock and waits for the
loop (:mod:`ballbal.rig.virtual.lockstep`); the run creates that clock first and gives it to the FRI
client's process, the rig, the camera link reader, the loop, ``drive`` and the events, and its
set-up waits count the rig's frames instead of wall time: a run is the same for a seed, on a
quiet host or a loaded one.

The real rig needs ``confirm=True`` (``--i-understand-the-robot-moves``) and refuses the virtual
rig's calibration: a real KRC is never commanded from a calibration of cameras that do not exist.
A ``shadow`` run commands nothing (the KRC stays in monitor mode) and needs no confirmation: it
shows what a controller would do, on the real cameras and the real robot's poses.
"""

from __future__ import annotations

import dataclasses
import gc
import signal
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.errors import UserError
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.rig.runtime import priority
from ballbal.rig.runtime.settings import check_krc_address
from ballbal.rig.runtime.supervisor import State
from ballbal.robot.realtime import is_realtime, raised_priority

RIGS = ("virtual", "real")
#: The step journal's columns whose Parquet type is not their first value's: the loop journals
#: its flags as 0/1 (the CSV's form), Parquet keeps them as bools.
STEP_JOURNAL_TYPES = {name: "bool" for name in ("frame_ok", "seen_left", "seen_right",
                                                 "commanding")}


@dataclasses.dataclass
class DriveResult:
    """How a drive ended: steps taken, wall time (s), whether the plate ended levelled
    (STOPPED) and why the run ended."""

    steps: int
    duration: float
    stopped_cleanly: bool
    reason: str


def drive(loop: Any, reader: Any, duration: float, *, tap: Any = None,
          fri_journal: Any = None, status: Any = None,
          should_stop: Callable[[], bool] = lambda: False,
          on_step: Callable[[Any], None] | None = None, stop_timeout: float = 15.0,
          clock: Callable[[], float] = time.monotonic) -> DriveResult:
    """Run ``loop`` (a :class:`~ballbal.rig.runtime.loop.RigLoop`) on ``reader``'s frames for
    ``duration`` s or until ``should_stop()``, then level the plate (supervisor stop) and
    return once it is STOPPED (or after ``stop_timeout``). If the KRC leaves command mode
    under the loop (its own safety stop: lost answers, a limit, an interpolation error), the
    run ends at once with that reason: the robot holds its pose, nothing can level the plate.

    Each iteration takes the newest frame (older unread ones are skipped: they would only add
    latency), or steps without one when none came within ``settings.frame_timeout``; a frame
    already waiting at the start is dropped (it came while the loop was being set up, and its
    latency would be the set-up's), so the first step takes the next one; then
    appends the FRI answers of the tap (``rows(start) -> (end, rows)``, see
    ``rig/runtime/fri_tap``) to ``fri_journal`` and refreshes ``status``.
    """
    start = clock()
    timeout = loop.settings.frame_timeout
    tap_index = tap.written if tap is not None else 0
    stopping_since: float | None = None
    reason = "duration reached"
    reader.latest()
    while True:
        frame = reader.read(timeout)
        if frame is not None:
            frame = reader.latest() or frame
        state = loop.step(frame)
        if tap is not None and fri_journal is not None:
            tap_index, rows = tap.rows(tap_index)
            for row in rows.tolist():
                fri_journal.append(row)
        if status is not None:
            status.update(loop.last, loop.counts, lambda: _turnaround(loop.fri))
        if on_step is not None:
            on_step(loop)
        now = clock()
        if loop.command_lost is not None:  # nothing to level with: the KRC holds the robot
            return DriveResult(loop.steps, now - start, False, loop.command_lost)
        if stopping_since is None and (now - start >= duration or should_stop()):
            if now - start < duration:
                reason = "stop requested"
            loop.supervisor.stop()
            stopping_since = now
        if stopping_since is not None and (state is State.STOPPED
                                           or now - stopping_since > stop_timeout):
            return DriveResult(loop.steps, now - start, state is State.STOPPED, reason)


def _turnaround(fri: Any) -> tuple[float, float, int] | None:
    """The FRI answer's p50 and p99 (s) and the FRI thread's hold-ups, for the status line."""
    stats = fri.statistics()
    return None if stats is None else (stats.turnaround_p50, stats.turnaround_p99,
                                       stats.held_up)


@dataclasses.dataclass(frozen=True)
class RunInputs:
    """What a run was started with (paths resolved, the experiment loaded)."""

    experiment: Any
    experiment_path: Path | None
    design: Any
    design_path: Path | None
    calibration_path: Path
    cameras: tuple[Any, Any]
    colour_model: Any
    colour_model_path: Path


def load_inputs(experiment_path: Path | None, design_path: Path | None,
                calibration_path: Path | None, rig: str,
                colour_model_path: Path | None = None) -> RunInputs:
    """Load and cross-check experiment, design, calibration and colour model (UserError); the
    colour model is ``colour_model_path`` (``--colour-model``) if given, else see
    :func:`colour_model_file`."""
    from ballbal.config import default_experiment, find_experiment, load_experiment
    from ballbal.control.design import DesignError, design_experiment
    from ballbal.designs import check_design_matches, load_design
    from ballbal.vision.ball_model import load_colour_model
    from ballbal.vision.calib_file import load_calibration, load_stereo_rig

    if rig not in RIGS:
        raise UserError(f"--rig: {rig!r}; allowed: {', '.join(RIGS)}")
    if experiment_path:
        experiment_path = find_experiment(experiment_path)
    experiment = load_experiment(experiment_path) if experiment_path else default_experiment()
    if design_path is not None:
        design = load_design(design_path)
        check_design_matches(design, experiment.design_hash, design_path)
    else:
        try:
            design = design_experiment(experiment)
        except DesignError as error:
            raise UserError(f"{experiment.source}: controller: {error}") from None
    calibration = Path(calibration_path or VIRTUAL_RIG_CALIBRATION)
    cameras = load_stereo_rig(calibration)
    if rig == "real":
        command = str(load_calibration(calibration).provenance.get("command", ""))
        if calibration.resolve() == VIRTUAL_RIG_CALIBRATION.resolve() or "virtual rig" in command:
            raise UserError(f"{calibration}: this is the virtual rig's calibration; the real rig "
                            f"needs --calibration from `ballbal calibrate system`")
    colour_file = colour_model_file(experiment, colour_model_path)
    return RunInputs(experiment, Path(experiment_path) if experiment_path else None, design,
                     Path(design_path) if design_path else None, calibration, cameras,
                     load_colour_model(colour_file), colour_file)


def colour_model_file(experiment: Any, option: Path | None = None) -> Path:
    """The ball's colour model file: ``option`` (``--colour-model``), else the experiment's
    ``vision.colour_model`` (relative to the experiment file), else ``balls/<ball>.colour.yaml``
    beside the ball preset; a file that is not there is a one-line UserError."""
    from ballbal.packaged import BALLS_DIR, find_ball_preset
    from ballbal.vision.ball_model import colour_model_path

    if option is not None:
        path, where = Path(option), "--colour-model"
    elif experiment.vision.colour_model is not None:
        base = Path(experiment.source).parent if experiment.source != "<defaults>" else Path()
        path, where = base / experiment.vision.colour_model, f"{experiment.source}: vision.colour_model"
    else:
        preset = find_ball_preset(experiment.ball.name)
        path = colour_model_path(preset or BALLS_DIR / f"{experiment.ball.name}.yaml")
        if not path.is_file():
            raise UserError(f"{path}: no colour model for the ball {experiment.ball.name!r}; run "
                            f"`ballbal train-ball` first, or name one with vision.colour_model "
                            f"or --colour-model")
        return path
    if not path.is_file():
        raise UserError(f"{where}: {path}: no such file; a colour model from `ballbal "
                        f"train-ball` is needed")
    return path


def _open_cameras(left: str, right: str, tolerance: float, period: float) -> Any:
    """The real rig's two camera sources (a recording plays at one frame per controller step
    where it gives no capture times) as the loop's frame reader; it starts reading (a
    recording playing) when the loop first asks for a frame."""
    from ballbal.rig.runtime.camera_pairs import StereoCameraReader
    from ballbal.vision.sources import open_stereo_sources

    return StereoCameraReader(*open_stereo_sources(left, right, 1.0 / period), tolerance, period)


@dataclasses.dataclass
class RunOutcome:
    """Where the run went and how it ended."""

    directory: Path
    reason: str
    stopped_cleanly: bool
    report: dict[str, Any]


def execute_run(experiment_path: Path | None = None, *, rig: str = "virtual",
                duration: float | None = None, out: Path = Path("runs"),
                design_path: Path | None = None, calibration_path: Path | None = None,
                krc_address: str | None = None, camera_left: str | None = None,
                camera_right: str | None = None, colour_model: Path | None = None,
                confirm: bool = False,
                shadow: bool = False, status: bool = True, figures: bool = True,
                on_step: Callable[[Any], None] | None = None,
                on_rig_ready: Callable[[Any], None] | None = None,
                lockstep: bool = False, viewer: Any = None) -> RunOutcome:
    """Run the loop on a rig and write the run directory; see the module docstring.

    ``on_rig_ready(handle)`` is called with the virtual rig's handle once it runs, and
    ``on_step(loop)`` after every step (tests inject faults with them). ``shadow``: never ask
    for command mode and never hand the FRI session a target (see
    :class:`~ballbal.rig.runtime.loop.RigLoop`): the robot holds still, so the real rig needs no
    ``confirm`` then. ``viewer``: a :class:`~ballbal.rig.runtime.live_view.LiveView` fed the
    journal's rows and the frames (``run --view/--record``), or None.
    """
    from ballbal.rig.analysis import analyze
    from ballbal.rig.runtime.fri_process import FriProcess
    from ballbal.rig.runtime.fri_tap import FRI_COLUMNS
    from ballbal.rig.runtime.journal import Journal, RunDirectory
    from ballbal.rig.runtime.loop import RigLoop, journal_columns, warm_up
    from ballbal.rig.runtime.status import StatusLine
    from ballbal.rig.runtime.vision_stage import Vision

    if lockstep and rig != "virtual":
        raise UserError("--lockstep: only with --rig virtual")
    if rig == "real":
        if not (confirm or shadow):
            raise UserError("--rig real moves the robot: add --i-understand-the-robot-moves "
                            "(or run --shadow: the robot stays in monitor mode)")
        if not krc_address:
            raise UserError("--rig real needs --krc-address (the KRC's IP address)")
        check_krc_address(krc_address)
    elif krc_address is not None:
        raise UserError("--krc-address: only with --rig real (the virtual rig's KRC is on "
                        "127.0.0.1)")
    inputs = load_inputs(experiment_path, design_path, calibration_path, rig, colour_model)
    experiment = inputs.experiment
    settings = experiment.rig
    virtual_settings = _virtual_settings(experiment) if rig == "virtual" else None
    duration = experiment.simulation.duration if duration is None else duration
    if not duration > 0:
        raise UserError(f"--duration: {duration} s; must be > 0")
    if rig == "real":
        camera_left = camera_left or settings.cameras.left
        camera_right = camera_right or settings.cameras.right
        if not (camera_left and camera_right):
            raise UserError("--rig real needs --camera-left and --camera-right (or rig.cameras)")
        cameras = _open_cameras(camera_left, camera_right, settings.cameras.pair_tolerance,
                                inputs.design.sample_time)
    with ExitStack() as opened:  # the cameras, closed if the run ends before it starts
        if rig == "real":
            opened.callback(cameras.close)
        warm_up(experiment, inputs.design.sample_time)  # compile before anything runs in real time
        opened.pop_all()
    import cv2

    cv2.setNumThreads(1)  # a thread pool per call costs more than it gains on small regions
    files = {"experiment": inputs.experiment_path, "calibration": inputs.calibration_path,
             "design": inputs.design_path, "colour_model": inputs.colour_model_path}
    run_dir = RunDirectory(out, experiment.name, {k: v for k, v in files.items() if v})
    if inputs.experiment_path is None:  # the embedded default, resolved
        from ballbal.config import dump_experiment
        (run_dir.path / "experiment.yaml").write_text(dump_experiment(experiment))
    if inputs.design_path is None:
        from ballbal.designs import save_design
        save_design(inputs.design, run_dir.path / "design.json")
    fri = settings.fri
    host = fri.client_host if rig == "real" else "127.0.0.1"
    port = fri.client_port if rig == "real" else 0
    stop_requested = threading.Event()
    result = None
    with ExitStack() as stack:
        if rig == "real":
            reader = cameras
            stack.callback(reader.close)
        virtual_clock = None
        if lockstep:
            from ballbal.rig.virtual.lockstep import LockstepClock

            virtual_clock = stack.enter_context(LockstepClock())
        clock = time.monotonic if virtual_clock is None else virtual_clock.now
        try:
            client = FriProcess((host, port), (krc_address or fri.krc_host, fri.krc_port),
                                settings.limits, ramp_time=fri.ramp_time,
                                clock=virtual_clock.name if virtual_clock else None)
        except OSError as error:
            raise UserError(f"rig.fri.client_port: cannot bind {host}:{port}: {error}") from None
        stack.callback(client.stop)
        sync = {"sync_priority": priority.SYNC}  # beside the real-time loop thread
        events = stack.enter_context(run_dir.open_events(**sync))
        # flushed on the run's clock: a killed lockstep run loses its last virtual second at most
        journal = stack.enter_context(run_dir.open_journal(
            journal_columns(experiment.model_params.has_spin),
            journal_format=settings.journal_format, types=STEP_JOURNAL_TYPES, clock=clock,
            **sync))
        if viewer is not None:  # its rows offered to the view too, never waiting for it
            journal = viewer.tee(journal)
        fri_journal = stack.enter_context(Journal(run_dir.path / "fri.csv", FRI_COLUMNS,
                                                  clock=clock, **sync))
        if rig == "virtual":
            from ballbal.rig.virtual.camera_link import CameraLinkReader
            from ballbal.rig.virtual.process import start_virtual_rig

            handle = start_virtual_rig(experiment, virtual_settings,
                                       client_port=client.port,
                                       duration=duration + 120.0, lockstep=lockstep,
                                       clock=virtual_clock.name if virtual_clock else None)
            stack.callback(handle.stop)
            events.note(clock(), "virtual rig started", pid=handle.pid,
                        fri_port=handle.fri_port, t0=handle.t0, clock=handle.clock,
                        settings=dataclasses.asdict(virtual_settings))
            if on_rig_ready is not None:
                on_rig_ready(handle)
            # (a lockstep rig's clock starts when its reader attaches)
            reader = CameraLinkReader(handle.camera_link_name, clock=clock,
                                      stall_timeout=LOCKSTEP_STALL if lockstep else None)
            stack.callback(reader.close)

        def wait_for(predicate: Callable[[Any], bool], timeout: float) -> bool:
            return _wait_for_feedback(client, reader if lockstep else None, clock, predicate,
                                      timeout)

        if not wait_for(lambda f: True, fri.command_timeout):
            raise UserError(f"no FRI packet from the KRC within {fri.command_timeout:g} s")
        vision = Vision(*inputs.cameras, inputs.colour_model, experiment.ball.radius)
        first = reader.read(2.0)
        if rig == "real":  # a recording waits while the loop is set up
            reader.pause()
        seen = None
        if first is not None:  # the first calls of the vision stage are slow: not in the loop
            seen = vision.see(first, None)[2].p_world  # the whole image, then its region of
            if seen is None:  # no ball yet (the virtual rig puts it down at the scenario's
                feedback = client.feedback()  # start): a region around the plate's centre
                seen = (np.asarray(feedback.msr_pose[:3], dtype=float)
                        + [0.0, 0.0, experiment.ball.radius] if feedback is not None else None)
            vision.see(first, seen)                     # interest (None: the whole again)
        loop = RigLoop(experiment, inputs.design, vision, client, settings, journal,
                       events, clock=clock, shadow=shadow)
        if viewer is not None:  # its thread started here: at the loop's normal priority
            stack.enter_context(viewer.running(experiment, loop.home, run_dir.path.name, note=(
                lambda **counts: events.note(clock(), "view", **counts))))
        if shadow:
            events.note(clock(), "shadow: the KRC stays in monitor mode, nothing is "
                        "commanded")
        else:
            client.request_command_mode()
            stack.callback(_leave_command_mode, client, wait_for)
            if not wait_for(lambda f: f.refusal is not None or (
                    f.commanding and client.start_frame is not None), fri.command_timeout):
                raise UserError(f"the KRC did not enter command mode within "
                                f"{fri.command_timeout:g} s (FRI quality must be PERFECT)")
            refusal = client.feedback().refusal
            if refusal is not None:
                raise UserError(f"command mode refused: {refusal}")
            events.note(clock(), "command mode", start_frame=client.start_frame)
        if rig == "virtual":  # the ball's pushes and placements count from now
            try:
                answer = handle.control({"scenario": "start"})
            except (OSError, TimeoutError) as error:
                raise UserError(f"the virtual rig did not start its scenario: {error}") from None
            events.note(clock(), "scenario start", rig_time=answer.get("t"))
            _warm_vision_on_the_ball(vision, reader, clock)
        line = StatusLine(rate_hz=settings.status_rate_hz) if status else None
        previous = {sig: signal.signal(sig, lambda *_: stop_requested.set())
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        loop_priority = stack.enter_context(_raised_priority())
        events.note(clock(), "priorities", fri_realtime=client.realtime,
                    loop=loop_priority, loop_realtime=is_realtime(loop_priority))
        gc.collect()  # the start-up heap out of the collector's reach: a full collection
        gc.freeze()   # of it would stop the loop for tens of milliseconds
        stack.callback(gc.unfreeze)
        try:
            recording_ended = lambda: getattr(reader, "ended", False)  # noqa: E731
            if rig == "real":
                reader.resume()
            result = drive(loop, reader if viewer is None else viewer.tap(reader), duration,
                           tap=client.tap, fri_journal=fri_journal,
                           status=line, on_step=on_step, clock=clock,
                           should_stop=lambda: stop_requested.is_set() or recording_ended())
            if result.reason == "stop requested" and not stop_requested.is_set():
                result.reason = "the cameras' recording ended"
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if line is not None:
                line.close()
            stats = client.statistics()
            events.write({"t": clock(), "kind": "end",
                          "reason": result.reason if result else "error",
                          "counts": loop.counts,
                          "fri": dataclasses.asdict(stats) if stats is not None else None,
                          "rig": _rig_status(handle) if rig == "virtual" else None,
                          "cameras": getattr(reader, "counts", None)})
    report = analyze.report_run(run_dir.path, figures=figures)
    return RunOutcome(run_dir.path, result.reason, result.stopped_cleanly, report)


def _warm_vision_on_the_ball(vision: Any, reader: Any, clock: Callable[[], float],
                             wait: float = 0.5) -> None:
    """Run the vision stage on the first frame that shows the ball (the virtual rig puts it
    down at the scenario's start, after the first warm-up saw an empty plate), so that the
    kernels of a found ball (its outline) load now and not in the real-time loop; gives up
    after ``wait`` s of the run's ``clock``."""
    end = clock() + wait
    while clock() < end:
        frame = reader.read(0.1)
        if frame is not None:
            found = vision.see(frame, None)[2].p_world  # the whole image, then its region
            if found is not None:
                vision.see(frame, found)
                return


def _leave_command_mode(client: Any, wait_for: Callable[..., bool]) -> None:
    """Ask the KRC for monitor mode and give it half a second to get there."""
    client.request_monitor_mode()
    wait_for(lambda feedback: not feedback.commanding, 0.5)


#: s of wall time a lockstep run's reader waits for a frame before it ends the run: the rig
#: stopped (it waits for the loop, or at most ``lockstep.ANSWER_TIMEOUT`` for an FRI answer).
LOCKSTEP_STALL = 30.0


def _wait_for_feedback(client: Any, reader: Any, clock: Callable[[], float],
                       predicate: Callable[[Any], bool], timeout: float) -> bool:
    """``client.wait_for(predicate, timeout)``; with a lockstep rig's ``reader``, by frames:
    each read tells the rig that the loop's side is done with the last frame, and the rig goes
    on to the next (20 ms of virtual time) and waits there, so the predicate is checked at
    determined times only, once per frame (never before the first: until it comes, the rig
    runs on its own), ``timeout`` s of ``clock`` at most."""
    if reader is None:
        return client.wait_for(predicate, timeout)
    deadline = clock() + timeout
    while True:
        reader.read(timeout)
        feedback = client.feedback()
        if feedback is not None and predicate(feedback):
            return True
        if clock() >= deadline:
            return False


def _raised_priority() -> Any:
    """The loop thread's scheduling while the run lasts (:mod:`ballbal.rig.runtime.priority`):
    SCHED_FIFO :data:`~ballbal.rig.runtime.priority.LOOP` when permitted, else nice -10 and one
    log line; a context manager yielding what it got."""
    return raised_priority("ballbal run: the loop thread", realtime=priority.LOOP,
                                    nice=-10)


def _rig_status(handle: Any) -> dict[str, Any] | None:
    try:
        return handle.status()
    except (OSError, TimeoutError, ValueError):
        return None


def _virtual_settings(experiment: Any) -> Any:
    """The experiment's ``rig.virtual`` section as the virtual rig's settings, its cameras'
    rate and latency resolved against the experiment, as journaled (ConfigError)."""
    from ballbal.rig.virtual.rig import settings_from_mapping

    settings = settings_from_mapping(experiment.rig.virtual or None, experiment.source,
                                     "rig.virtual").following(experiment)
    return dataclasses.replace(settings, hold_scenario=True)  # started by the loop
