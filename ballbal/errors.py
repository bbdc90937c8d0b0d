"""Errors a user can cause and fix: each prints as one line, never a traceback.

``UserError`` is the base the CLI catches; its ``str`` is the whole message. Library code raises
the most specific subclass so callers can tell a bad file from a bad value.
"""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """A mistake in the user's input (file, key, value): printed as one line, exit code 1."""


class ConfigError(UserError):
    """A bad experiment, ball or calibration file.

    Parameters
    ----------
    file : path of the file (or ``"<defaults>"``).
    key : dotted key path inside the file, e.g. ``"controller.q.x_B"``; empty for the whole file.
    message : what is wrong and what is allowed.
    """

    def __init__(self, file: str | Path, key: str, message: str) -> None:
        self.file = str(file)
        self.key = key
        self.message = message
        where = f"{self.file}: {key}: " if key else f"{self.file}: "
        super().__init__(where + message)
