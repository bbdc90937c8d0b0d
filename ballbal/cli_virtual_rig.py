"""``ballbal virtual-rig``: the simulated KRC, the ball and the virtual cameras as one process."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ballbal.cli_common import experiment_argument, report_user_errors
from ballbal.errors import UserError


def register(app: typer.Typer) -> None:
    """Add ``virtual-rig`` to ``app``."""

    @app.command("virtual-rig")
    @report_user_errors
    def virtual_rig(
        experiment: Annotated[Optional[Path], experiment_argument(
            "Experiment YAML (ball, plate, robot poles), or a shipped experiment's name; "
            "default: the basketball.")] = None,
        fri_port: Annotated[int, typer.Option(help="UDP port the KRC binds (0: any free).")] = 49939,
        client_port: Annotated[int, typer.Option(help="FRI client's UDP port on 127.0.0.1.")] = 49938,
        camera_link: Annotated[Optional[str], typer.Option(
            help="Shared-memory name of the camera link (default: ballbal-rig-<pid>).")] = None,
        control_port: Annotated[int, typer.Option(
            help="UDP port of the JSON control socket (0: any free).")] = 0,
        duration: Annotated[float, typer.Option(help="Stop after this many seconds.")] = 3600.0,
        seed: Annotated[Optional[int], typer.Option(help="Seed of noise and faults.")] = None,
        settings: Annotated[Optional[Path], typer.Option(
            exists=True, dir_okay=False,
            help="YAML mapping of the rig settings (the keys of an experiment's rig.virtual).")] = None,
        settings_json: Annotated[Optional[str], typer.Option(
            help="The rig settings as a JSON object (overrides --settings).", hidden=True)] = None,
        parent_pid: Annotated[Optional[int], typer.Option(
            help="Stop when this process dies (default: the parent).", hidden=True)] = None,
        lockstep: Annotated[bool, typer.Option(
            "--lockstep", help="Keep a virtual clock and wait for the client: each FRI packet "
                               "after the answer to the last, each camera frame after the "
                               "loop's step on the last (deterministic for a seed); its clock starts "
                               "when a loop attaches to the camera link, --duration counts "
                               "its time.")] = False,
        clock: Annotated[Optional[str], typer.Option(
            help="The lockstep clock to run on (shared memory; default: a new one, named in "
                 "the ready line).", hidden=True)] = None,
    ) -> None:
        """Run the virtual rig: FRI on 127.0.0.1, ball physics, two cameras on a camera link."""
        import dataclasses

        from ballbal.config import default_experiment, load_experiment, read_yaml
        from ballbal.rig.virtual.process import serve_virtual_rig
        from ballbal.rig.virtual.rig import settings_from_mapping

        loaded = load_experiment(experiment) if experiment else default_experiment()
        if settings_json is not None:
            try:
                mapping = json.loads(settings_json)
            except json.JSONDecodeError as error:
                raise UserError(f"--settings-json: not JSON: {error}") from None
            rig_settings = settings_from_mapping(mapping, "--settings-json", "")
        elif settings is not None:
            rig_settings = settings_from_mapping(read_yaml(settings), str(settings), "")
        else:
            rig_settings = settings_from_mapping(None)
        if seed is not None:
            rig_settings = dataclasses.replace(rig_settings, seed=seed)
        result = serve_virtual_rig(loaded, rig_settings, fri_port=fri_port, client_port=client_port,
                                   camera_link=camera_link, control_port=control_port,
                                   duration=duration, parent_pid=parent_pid,
                                   lockstep=lockstep, clock=clock)
        print("virtual rig stopped " + json.dumps(result), flush=True)

