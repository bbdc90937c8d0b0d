"""Core commands: ``design`` (and ``simulate``, registered by ``cli_sim``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ballbal.cli_common import (BallOption, ExperimentArgument, check_out_directory,
                                report_user_errors)
from ballbal.errors import UserError


def load_experiment_or_default(experiment: Path | None, ball: str | None, demo: bool = False):
    """The experiment file if given, else the embedded default for ``ball`` (basketball):
    the plain defaults, or with ``demo`` the displaced rolling ball of ``simulate``."""
    if experiment is not None:
        if ball is not None:
            raise UserError("give an experiment file or --ball, not both")
        from ballbal.packaged import find_experiment
        from ballbal.yaml_files import read_yaml

        experiment = find_experiment(experiment)
        data = read_yaml(experiment)  # a hostile file is refused before the model is imported
        from ballbal.config import experiment_from_mapping

        return experiment_from_mapping(data, str(experiment))
    from ballbal.config import default_experiment, demo_experiment

    return (demo_experiment if demo else default_experiment)(ball or "basketball")


def run_design(experiment_path: Path | None, ball: str | None, out: Path) -> Path:
    """Design the LQR of an experiment; write design.json, design.txt and poles.png."""
    check_out_directory(out)
    experiment = load_experiment_or_default(experiment_path, ball)  # checked before the imports
    check_out_directory(out / experiment.name)
    from ballbal.control.design import DesignError, design_experiment
    from ballbal.designs import design_report, save_design
    from ballbal.report.plots import plot_poles

    try:
        design = design_experiment(experiment)
    except DesignError as error:
        raise UserError(f"{experiment.source}: controller: {error}") from None
    directory = out / experiment.name
    path = save_design(design, directory / "design.json")
    report = design_report(design, experiment.name)
    (directory / "design.txt").write_text(report)
    plot_poles(design.poles, design.kind == "discrete", f"{experiment.name}: closed-loop poles",
               directory / "poles.png")
    print(report, end="")
    print(f"wrote {path}, {directory / 'design.txt'}, {directory / 'poles.png'}")
    return path


def register(app: typer.Typer) -> None:
    """Add the core commands to ``app``."""

    @app.command()
    @report_user_errors
    def design(
        experiment: ExperimentArgument = None,
        ball: BallOption = None,
        out: Annotated[Path, typer.Option(help="Where to write the design.")] = Path("runs"),
    ) -> None:
        """Design the LQR controller of an experiment: gains, poles, report, design file."""
        run_design(experiment, ball, out)

    @app.command()
    def version() -> None:
        """Print the ballbal version."""
        from ballbal import __version__

        print(__version__)
