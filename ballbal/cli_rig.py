"""Rig commands: ``run`` (the real-time loop on the virtual or the real rig) and ``analyze``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from ballbal.cli_common import check_out_directory, experiment_argument, report_user_errors
from ballbal.cli_view import RecordOption, ViewOption


def register(app: typer.Typer) -> None:
    """Add ``run`` and ``analyze`` to ``app``."""

    @app.command()
    @report_user_errors
    def run(
        experiment: Annotated[Optional[Path], experiment_argument(
            "Experiment YAML, or a shipped experiment's name (default: the basketball).")] = None,
        rig: Annotated[str, typer.Option(help="virtual (starts the virtual rig) or real.")] = "virtual",
        duration: Annotated[Optional[float], typer.Option(
            help="Run this long, s (default: the experiment's simulation.duration).")] = None,
        out: Annotated[Path, typer.Option(help="Where run directories go.")] = Path("runs"),
        design: Annotated[Optional[Path], typer.Option(
            exists=True, dir_okay=False,
            help="Design file from `ballbal design` (default: design now).")] = None,
        calibration: Annotated[Optional[Path], typer.Option(
            exists=True, dir_okay=False,
            help="Stereo calibration in the robot's frame (default: the virtual rig's).")] = None,
        krc_address: Annotated[Optional[str], typer.Option(help="The KRC's IP (real rig).")] = None,
        camera_left: Annotated[Optional[str], typer.Option(
            help="Left camera: OpenCV index/URL, a video file or a folder of images (real rig); "
                 "a recording replays at its capture times (timestamps.csv beside the images, "
                 "names ending in _t<seconds>, or the controller's rate).")] = None,
        camera_right: Annotated[Optional[str], typer.Option(help="Right camera (real rig).")] = None,
        colour_model: Annotated[Optional[Path], typer.Option(
            dir_okay=False, help="The ball's colour model (default: the experiment's "
                                 "vision.colour_model, else balls/<ball>.colour.yaml).")] = None,
        i_understand_the_robot_moves: Annotated[bool, typer.Option(
            "--i-understand-the-robot-moves",
            help="Required for --rig real (unless --shadow).")] = False,
        shadow: Annotated[bool, typer.Option(
            "--shadow", help="Never command: the KRC stays in monitor mode and the plate where "
                             "it is; the commands the controller would send are journaled.",
        )] = False,
        lockstep: Annotated[bool, typer.Option(
            "--lockstep", help="The virtual rig keeps its own clock and waits for the loop: as "
                               "fast as the host computes, the same run for a seed (virtual "
                               "rig only).")] = False,
        status: Annotated[bool, typer.Option(help="Live status line on stderr.")] = True,
        figures: Annotated[bool, typer.Option(help="Write the figures at the end.")] = True,
        record: RecordOption = None,
        view: ViewOption = False,
    ) -> None:
        """Balance the ball: camera -> EKF -> LQR -> supervisor -> FRI, journaled; Ctrl-C levels
        the plate and stops. Prints the latencies and writes metrics and figures at the end."""
        check_out_directory(out)
        viewer = None
        if record is not None or view:  # logged off the loop's thread (rig.runtime.live_view)
            from ballbal.rig.runtime.live_view import LiveView

            viewer = LiveView(record, view)
        from ballbal.rig.runtime.run import execute_run

        try:
            outcome = execute_run(experiment, rig=rig, duration=duration, out=out,
                                  design_path=design, calibration_path=calibration,
                                  krc_address=krc_address, camera_left=camera_left,
                                  camera_right=camera_right, colour_model=colour_model,
                                  confirm=i_understand_the_robot_moves, shadow=shadow,
                                  status=status, figures=figures, lockstep=lockstep,
                                  viewer=viewer)
        except KeyboardInterrupt:  # before the loop ran: nothing was commanded yet
            print("error: interrupted while starting the run", file=sys.stderr)
            raise typer.Exit(code=130) from None
        ending = "plate levelled" if outcome.stopped_cleanly else "plate NOT levelled"
        print(f"run ended ({outcome.reason}; {ending}); wrote {outcome.directory}")
        if viewer is not None:
            c = viewer.counts
            print(f"view: {c['logged']} of {c['offered']} steps logged ({c['dropped']} dropped), "
                  f"{c['images']} images" + (f"; wrote {record}" if record else ""))
        if not outcome.stopped_cleanly:
            raise typer.Exit(code=1)

    @app.command()
    @report_user_errors
    def analyze(
        run_dir: Annotated[Path, typer.Argument(
            exists=True, file_okay=False, help="A run directory written by `ballbal run`.")],
        figures: Annotated[bool, typer.Option(help="Write delay.png and overlay.png.")] = True,
    ) -> None:
        """Vision delay (ball in W vs the plate, thesis 5.3.2) and simulation vs experiment."""
        from ballbal.rig.analysis.analyze import analyze_run

        doc = analyze_run(run_dir, figures=figures)
        reason = doc.pop("vision_delay_undetermined", None)
        comparison = doc.pop("disturbance_comparison_text", None)
        doc.pop("disturbance_events", None)
        for key, value in doc.items():
            if key == "vision_delay_s" and reason:
                value = f"undetermined ({reason})"
            print(f"{key}: {value if value is None or isinstance(value, str) else f'{value:.4g}'}")
        if comparison is not None:
            print(comparison)
