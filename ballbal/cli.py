"""The ``ballbal`` command line: thin commands that parse, load, call one function, report.

Commands live in modules of their own (``cli_*.py``), each exposing ``register(app)``; this file
only assembles them.
"""

from __future__ import annotations

import gc
import importlib

import typer

from ballbal.cli_common import OneLineErrorsGroup

app = typer.Typer(
    cls=OneLineErrorsGroup,
    name="ballbal",
    help="Balance a ball on a plate: design, simulate, calibrate cameras, run the rig.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: rich's formatter alone takes longer to import than typer
)


@app.callback()
def _root() -> None:
    """Balance a ball on a plate: design, simulate, calibrate cameras, run the rig."""


# One entry per command module; each module defines ``register(app: typer.Typer) -> None``.
_COMMAND_MODULES = [
    "ballbal.cli_core",
    "ballbal.cli_sim",
    "ballbal.cli_sweep",
    "ballbal.cli_tune",
    "ballbal.cli_robot",
    "ballbal.cli_vision_calib",
    "ballbal.cli_vision_ball",
    "ballbal.cli_virtual_rig",
    "ballbal.cli_rig",
    "ballbal.cli_identify",
    "ballbal.cli_doctor",
    "ballbal.cli_view",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main() -> None:
    """Console-script entry point (and ``python -m ballbal``)."""
    try:
        app()
    finally:
        # At exit the interpreter runs the cycle collector over every object left, the kernels',
        # scipy's and matplotlib's too: 0.15-0.25 s of a warm `simulate`. Frozen, they are
        # freed by the OS; the exit still runs exit handlers, flushes and closes the streams.
        gc.freeze()
