"""What every command shares: user errors become one line on stderr and exit code 1."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Optional, ParamSpec, TypeVar

import typer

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


#: The optional experiment argument of ``design``, ``simulate`` and ``run``.
ExperimentArgument = Annotated[Optional[Path], typer.Argument(
    exists=True, dir_okay=False, help="Experiment YAML (default: the embedded default).")]

#: The ball preset of the embedded default experiment.
BallOption = Annotated[Optional[str], typer.Option(help="Ball preset for the default experiment.")]
