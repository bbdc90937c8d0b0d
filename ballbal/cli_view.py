"""``ballbal view``: a finished run in Rerun; and the ``--view``/``--record`` options that
``simulate`` and ``run`` share. Rerun is imported only when a view is asked for."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ballbal.cli_common import report_user_errors

#: ``--record FILE.rrd`` of ``view``, ``simulate`` and ``run``.
RecordOption = Annotated[Optional[Path], typer.Option(
    dir_okay=False, help="Write a Rerun recording (.rrd; needs `pip install 'ballbal[view]'`).")]
#: ``--view`` of ``simulate`` and ``run``.
ViewOption = Annotated[bool, typer.Option(
    "--view", help="Show the run in a Rerun viewer (needs `pip install 'ballbal[view]'`).")]


def register(app: typer.Typer) -> None:
    """Add ``view`` to ``app``."""

    @app.command()
    @report_user_errors
    def view(
        run_dir: Annotated[Path, typer.Argument(
            help="A run directory: `ballbal simulate`'s (trajectory.csv) or `ballbal run`'s "
                 "(journal.csv).")],
        record: RecordOption = None,
    ) -> None:
        """Replay a finished run in Rerun: the plate and the ball in 3-D, measurement, estimate,
        reference and command over time; with --record into a file instead of a viewer."""
        from ballbal.report.rerun_view import view_directory

        kind = view_directory(run_dir, record, spawn=record is None)
        if record is not None:
            print(f"wrote {record} ({kind} {run_dir}; open it with `rerun {record}`)")
