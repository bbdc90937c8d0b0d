"""``ballbal doctor``: the checks of :mod:`ballbal.doctor` before a run, one line each."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ballbal.cli_common import ExperimentArgument, report_user_errors
from ballbal.errors import UserError


def doctor_request(experiment_path: Path | None, krc_address: str | None,
                   krc_port: int | None, client_port: int | None, camera_left: str | None,
                   camera_right: str | None, calibration: Path | None):
    """The :class:`~ballbal.doctor.DoctorRequest` of the options over the experiment's ``rig:``
    section (the embedded default without one); bad options are one-line UserErrors."""
    from ballbal.config import default_experiment, load_experiment
    from ballbal.doctor import DoctorRequest
    from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
    from ballbal.rig.runtime.settings import check_krc_address

    if krc_address is not None:
        check_krc_address(krc_address)
    if (camera_left is None) != (camera_right is None):
        raise UserError("--camera-left/--camera-right: give both cameras or neither")
    experiment = load_experiment(experiment_path) if experiment_path else default_experiment()
    fri, cameras = experiment.rig.fri, experiment.rig.cameras
    return DoctorRequest(
        client_host=fri.client_host,
        client_port=fri.client_port if client_port is None else client_port,
        krc_host=krc_address, krc_port=fri.krc_port if krc_port is None else krc_port,
        camera_left=camera_left or cameras.left, camera_right=camera_right or cameras.right,
        calibration=calibration or VIRTUAL_RIG_CALIBRATION,
        frame_rate_hz=experiment.controller.rate_hz)


def register(app: typer.Typer) -> None:
    """Add ``doctor`` to ``app``."""

    @app.command()
    @report_user_errors
    def doctor(
        experiment: ExperimentArgument = None,
        krc_address: Annotated[Optional[str], typer.Option(
            help="The KRC's IP: wait 2 s for its FRI packet and judge it.")] = None,
        krc_port: Annotated[Optional[int], typer.Option(
            min=1, max=65535, help="The KRC's UDP port (default: rig.fri.krc_port, else any).")
        ] = None,
        client_port: Annotated[Optional[int], typer.Option(
            min=0, max=65535, help="The FRI client's UDP port (default: rig.fri.client_port).")
        ] = None,
        camera_left: Annotated[Optional[str], typer.Option(
            help="Left camera: OpenCV index/URL, a video file or a folder of images "
                 "(default: rig.cameras.left).")] = None,
        camera_right: Annotated[Optional[str], typer.Option(help="Right camera.")] = None,
        calibration: Annotated[Optional[Path], typer.Option(
            exists=True, dir_okay=False,
            help="Stereo calibration in the robot's frame (default: the virtual rig's).")] = None,
    ) -> None:
        """Check the host, the FRI link, the cameras and the calibration before a run: one line
        per check (ok / warn / FAIL, what was found, the fix); exit code 1 if any failed."""
        from ballbal.doctor import diagnose, failed, format_table

        checks = diagnose(doctor_request(experiment, krc_address, krc_port, client_port,
                                         camera_left, camera_right, calibration))
        print(format_table(checks))
        if failed(checks):
            raise typer.Exit(code=1)
