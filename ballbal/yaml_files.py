"""Reading YAML files with one-line errors: the one place that turns I/O and syntax problems
into ``ConfigError`` (experiments, ball presets, calibration files)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ballbal.errors import ConfigError


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file; unreadable files, syntax errors and empty files are ConfigErrors."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(path, "", f"cannot read: {error}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(path, "", f"YAML syntax error at {where}{problem}") from None
    if data is None:
        raise ConfigError(path, "", "the file is empty")
    return data
