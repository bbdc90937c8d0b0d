"""``ballbal identify RUN_DIR [--write EXPERIMENT]``: the robot's inner loop identified from a run.

Thin: read the run (:func:`ballbal.rig.analysis.identify.read_run`), take the experiment's poles as
the start and the fallback, identify (:func:`ballbal.rig.analysis.identify.identify`), print the
table, write ``identify.json`` and ``identify.png`` into the run directory and, with ``--write``,
the identified axes' poles into an experiment's ``robot.axis_poles``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ballbal.cli_common import report_user_errors
from ballbal.errors import ConfigError, UserError

REPORT_NAME = "identify.json"
FIGURE_NAME = "identify.png"


def prior_robot(run_dir: Path, write: Path | None) -> tuple[Any, str]:
    """The robot section to start from: the run's experiment, else the ``--write`` file's,
    else the defaults; and where it came from."""
    from ballbal.config import load_experiment
    from ballbal.experiment_sections import RobotSection

    for path in (run_dir / "experiment.yaml", run_dir / "experiment.yml", write):
        if path is not None and path.is_file():
            return load_experiment(path).robot, str(path)
    return RobotSection(), "the defaults"


def write_robot_poles(path: Path, axis_poles: dict[str, tuple[float, float, float]]) -> None:
    """Set ``robot.axis_poles.<axis>`` of the experiment file ``path`` for each axis given
    (rad/s), keeping every other key; the result is validated before it replaces the file.
    PyYAML round trip: comments and the original layout are not kept."""
    from ballbal.config import experiment_from_mapping
    from ballbal.yaml_files import dump_yaml, read_yaml

    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(path, "", "expected a mapping of sections")
    robot = data.get("robot") if data.get("robot") is not None else {}
    if not isinstance(robot, dict):
        raise ConfigError(path, "robot", "expected a mapping (poles, axis_poles)")
    axes = robot.get("axis_poles") if robot.get("axis_poles") is not None else {}
    if not isinstance(axes, dict):
        raise ConfigError(path, "robot.axis_poles", "expected a mapping of axis -> 3 poles")
    axes.update({name: [round(float(p), 3) for p in poles] for name, poles in axis_poles.items()})
    robot["axis_poles"] = axes
    data["robot"] = robot
    experiment_from_mapping(data, str(path))  # a ConfigError names the file and the key
    text = dump_yaml(data)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(text)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def table(identification: Any) -> str:
    """The result per axis, one line each, after a header: poles +- their uncertainty (rad/s),
    the gains' largest relative standard error, delay +- its standard error, residual RMS,
    variance explained, and the verdict."""
    import numpy as np

    lines = [f"{'axis':<8} {'poles p1 <= p2 <= p3 [rad/s]':^41}  {'gains':>7}  "
             f"{'delay [ms]':^14}  {'rms':>11}  {'explained':>9}  result"]
    for fit in identification.axes:
        shown = "mm" if fit.unit == "m" else "mrad"
        if fit.fitted:
            poles = "  ".join(f"{p:7.2f} +-{s:5.2f}" for p, s in
                              zip(fit.fitted_poles, fit.poles_std))
            numbers = (f"{poles}  {100 * np.max(fit.gains_std / fit.gains):5.2f} %  "
                       f"{1e3 * fit.delay:6.2f} +-{1e3 * fit.delay_std:5.2f}  "
                       f"{1e3 * fit.rms:6.3f} {shown:<4}  {100 * fit.explained:7.3f} %")
        else:
            numbers = f"{'':41}  {'':7}  {'':14}  {'':11}  {'':9}"
        if fit.identified:
            result = f"identified ({fit.structure})"
        else:
            kept = ", ".join(f"{p:g}" for p in fit.poles)
            result = f"kept the experiment's [{kept}]: {fit.reason}"
        lines.append(f"{fit.axis:<8} {numbers}  {result}")
    return "\n".join(lines)


def run_identify(run_dir: Path, write: Path | None = None, command: str = "fri",
                 max_delay: float = 0.1, figures: bool = True) -> Any:
    """Everything ``identify`` does (see the module docstring); returns the identification."""
    import numpy as np

    from ballbal.rig.analysis.identify import COMMAND_SOURCES, identify, modelled, read_run

    if command not in COMMAND_SOURCES:
        raise UserError(f"--command: {command!r}; allowed: {', '.join(COMMAND_SOURCES)}")
    if not 0 < max_delay <= 1.0:
        raise UserError(f"--max-delay: {max_delay} s; allowed: (0, 1] s")
    if not run_dir.is_dir():
        raise UserError(f"{run_dir}: no such run directory")
    if write is not None:
        from ballbal.config import load_experiment

        if not write.is_file():
            raise UserError(f"{write}: no such experiment file (--write changes an existing one)")
        load_experiment(write)  # a broken file is reported before the fit, not after
    record = read_run(run_dir, command)
    robot, source = prior_robot(run_dir, write)
    identification = identify(record, np.array(robot.table, dtype=float), max_delay=max_delay)
    print(f"{run_dir}: {record.duration:.2f} s of FRI cycles of {1e3 * record.period:.3f} ms, "
          f"{len(record.sample_index)} measured poses; command from "
          f"{'fri.csv' if command == 'fri' else 'the journal (the loop target)'}; "
          f"start and fallback: the poles of {source}")
    print(table(identification))
    written = [run_dir / REPORT_NAME]
    try:
        written[0].write_text(json.dumps(identification.to_dict(), indent=2) + "\n")
        if figures:
            from ballbal.report.identify_plots import plot_identification

            written.append(plot_identification(
                record.sample_time, record.measured, modelled(record, identification),
                record.command_time, record.command, identification.axes,
                run_dir / FIGURE_NAME, run_dir.name))
    except OSError as error:
        raise UserError(f"{run_dir}: cannot write the results: {error}") from None
    print("wrote " + ", ".join(map(str, written)))
    if write is not None:
        poles = identification.axis_poles
        if poles:
            try:
                write_robot_poles(write, poles)
            except OSError as error:
                raise UserError(f"{write}: cannot write: {error}") from None
            print(f"wrote robot.axis_poles of {', '.join(poles)} into {write} (comments and "
                  f"layout are not kept); design again: a design file made before is refused "
                  f"for it")
        else:
            print(f"no axis identified: {write} left unchanged")
    return identification


def register(app: typer.Typer) -> None:
    """Add ``identify`` to ``app``."""

    @app.command()
    @report_user_errors
    def identify(
        run_dir: Annotated[Path, typer.Argument(
            help="A run directory written by `ballbal run` (fri.csv, and journal.parquet or "
                 "journal.csv).")],
        write: Annotated[Optional[Path], typer.Option(
            "--write", dir_okay=False,
            help="Experiment YAML to write the identified axes' poles into "
                 "(robot.axis_poles; every other key kept, but comments and layout are "
                 "lost: a PyYAML round trip).")] = None,
        command: Annotated[str, typer.Option(
            help="fri: the command the KRC received (fri.csv, after the FRI session's "
                 "limits); journal: the loop's target, as the model's input r.")] = "fri",
        max_delay: Annotated[float, typer.Option(
            help="Upper bound on the command -> pose delay, s.")] = 0.1,
        figures: Annotated[bool, typer.Option(help="Write identify.png.")] = True,
    ) -> None:
        """Identify the robot's inner loop from a run: per axis three real poles and a
        command -> pose delay, fitted to the measured pose (an axis that did not move keeps
        the experiment's poles). Prints a table; writes identify.json and identify.png into
        the run directory."""
        run_identify(run_dir, write, command, max_delay, figures)

