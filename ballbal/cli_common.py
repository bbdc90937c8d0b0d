"""What every command shares: user errors become one line on stderr and exit code 1, usage
errors (a bad option, a missing file) one line and exit code 2; ``--out`` checked up front."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, Optional, ParamSpec, TypeVar

import typer
from typer._click.exceptions import MissingParameter, NoArgsIsHelpError
from typer.core import TyperArgument, TyperGroup
from typer.exceptions import TyperException

from ballbal.errors import UserError

P = ParamSpec("P")
T = TypeVar("T")


def report_user_errors(command: Callable[P, T]) -> Callable[P, T]:
    """Wrap a typer command: a ``UserError`` prints ``error: <message>`` and exits with code 1."""

    @functools.wraps(command)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> T:
        try:
            return command(*args, **kwargs)
        except UserError as error:
            print(f"error: {error}", file=sys.stderr)
            raise typer.Exit(code=1) from None

    return wrapper


def progress_bar(label: str):
    """A rich progress bar on stderr and the callback that advances it (fraction 0..1)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn(label), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                        TimeElapsedColumn(), transient=True, console=Console(stderr=True))
    task = progress.add_task(label, total=1.0)
    return progress, (lambda fraction: progress.update(task, completed=fraction))


def experiment_file(value: Path | None) -> Path | None:
    """An experiment argument: the file given, else the shipped experiment it names
    (:func:`ballbal.packaged.find_experiment`); neither is a usage error."""
    if value is None:
        return None
    from ballbal.packaged import find_experiment, shipped_experiments

    found = find_experiment(value)
    if found.is_dir():
        raise typer.BadParameter(f"{value} is a directory, expected an experiment file")
    if not found.exists():
        names = ", ".join(name.removesuffix(".yaml") for name in shipped_experiments())
        raise typer.BadParameter(f"file {str(value)!r} does not exist, nor is it a shipped "
                                 f"experiment ({names})")
    return found


def experiment_argument(help_text: str) -> Any:
    """The ``typer.Argument`` of an experiment file (see :func:`experiment_file`)."""
    return typer.Argument(callback=experiment_file, help=help_text)


#: The optional experiment argument of ``design``, ``simulate`` and ``run``.
ExperimentArgument = Annotated[Optional[Path], experiment_argument(
    "Experiment YAML, or a shipped experiment's name (default: the embedded default).")]

#: The ball preset of the embedded default experiment.
BallOption = Annotated[Optional[str], typer.Option(help="Ball preset for the default experiment.")]


class OneLineErrorsGroup(TyperGroup):
    """The ``ballbal`` command group: a usage error (an unknown option, a value out of range, a
    missing file) prints ``error: --option: what is wrong`` as one line on stderr, exit code 2,
    instead of a usage box; ``ballbal`` alone prints the help."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except NoArgsIsHelpError as error:
            error.show()
            sys.exit(error.exit_code)
        except TyperException as error:
            print(f"error: {usage_message(error)}", file=sys.stderr)
            sys.exit(error.exit_code)
        except typer.Abort:
            print("error: aborted", file=sys.stderr)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def usage_message(error: TyperException) -> str:
    """``--runs: must be >= 1``-style text of a usage error: the parameter, then the problem."""
    param = getattr(error, "param", None)
    if param is None:
        return _sentence(error.format_message()).replace("'", "")
    name = (param.name or "").upper() if isinstance(param, TyperArgument) else max(param.opts, key=len)
    if isinstance(error, MissingParameter):
        return f"{name}: missing (required)"
    return f"{name}: {_sentence(error.message)}"


def _sentence(text: str) -> str:
    """One line, no final full stop, lower case first."""
    text = " ".join(text.split()).rstrip(".")
    return text[:1].lower() + text[1:]


def check_out_directory(out: Path | None, option: str = "--out") -> None:
    """Refuse, before any work, an output directory that is a file or cannot be created
    (a file on its path, no permission to write where it would go)."""
    if out is None:
        return
    if out.exists():
        if not out.is_dir():
            raise UserError(f"{option}: {out} is a file, expected a directory (it may not "
                            "exist yet)")
        if not os.access(out, os.W_OK | os.X_OK):
            raise UserError(f"{option}: {out}: no permission to write into it")
        return
    parent = _existing_ancestor(out)
    if not parent.is_dir():
        raise UserError(f"{option}: {out} cannot be created: {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{option}: {out} cannot be created: no permission to write into "
                        f"{parent}")


def check_out_file(out: Path, option: str = "--out") -> None:
    """Refuse, before any work, an output file that is a directory or whose directory cannot
    be created."""
    if out.is_dir():
        raise UserError(f"{option}: {out} is a directory, expected a file name")
    parent = _existing_ancestor(out)
    if not parent.is_dir():
        raise UserError(f"{option}: {out} cannot be created: {parent} is a file")
    check_out_directory(out.parent, option)


def _existing_ancestor(path: Path) -> Path:
    """The nearest folder (or file) above ``path`` that exists."""
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    return parent
