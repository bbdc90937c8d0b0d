"""Core commands: ``design`` and ``simulate``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the core commands to ``app``."""

    @app.command()
    def version() -> None:
        """Print the ballbal version."""
        from ballbal import __version__

        print(__version__)
