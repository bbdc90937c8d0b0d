"""The files ballbal ships and where it looks for a user's own: ball presets, experiments, the
virtual rig's calibration.

The shipped files are package data (``ballbal/data/``: ``balls/``, ``experiments/``,
``calib/``), found through :mod:`importlib.resources`, so that a wheel or a shared install
runs the embedded default from any directory. A user's own files come first:

* a ball preset ``NAME`` (``ball: NAME``, ``--ball NAME``): ``./balls/NAME.yaml`` in the current
  directory, then the shipped ``balls/NAME.yaml``; its colour model lies beside it
  (``NAME.colour.yaml``);
* an experiment ``PATH``: ``PATH`` as given (relative to the current directory), then the
  shipped experiment of that name (``experiments/push.yaml``, ``push.yaml`` and ``push`` all
  name the shipped ``push.yaml``).
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

#: The package's data folder.
DATA_DIR = Path(str(importlib.resources.files("ballbal").joinpath("data")))
#: The shipped ball presets and their colour models.
BALLS_DIR = DATA_DIR / "balls"
#: The shipped experiments.
EXPERIMENTS_DIR = DATA_DIR / "experiments"
#: The calibration of the virtual rig's two cameras.
VIRTUAL_RIG_CALIBRATION = DATA_DIR / "calib" / "virtual-rig.yaml"


def ball_preset_dirs() -> list[Path]:
    """Where ball presets are looked for, in order: ``./balls``, then the shipped ones."""
    local = Path.cwd() / "balls"
    return [local, BALLS_DIR] if local.is_dir() and local.resolve() != BALLS_DIR.resolve() \
        else [BALLS_DIR]


def find_ball_preset(name: str) -> Path | None:
    """The preset file of ball ``name`` (the first in :func:`ball_preset_dirs`), or None."""
    for folder in ball_preset_dirs():
        path = folder / f"{name}.yaml"
        if path.is_file():
            return path
    return None


def ball_presets() -> list[str]:
    """Names of every ball preset found (the user's and the shipped ones)."""
    return sorted({p.stem for folder in ball_preset_dirs() for p in folder.glob("*.yaml")
                   if "." not in p.stem})


def find_experiment(path: str | Path) -> Path:
    """``path`` if it exists, else the shipped experiment it names, else ``path`` (whose
    reader then reports it missing)."""
    given = Path(path)
    if given.exists() or given.is_absolute():
        return given
    parts = given.parts[1:] if given.parts[:1] == ("experiments",) else given.parts
    if not parts:
        return given
    shipped = EXPERIMENTS_DIR.joinpath(*parts)
    if shipped.suffix != ".yaml":
        shipped = shipped.with_name(shipped.name + ".yaml")
    return shipped if shipped.is_file() else given


def shipped_experiments() -> list[str]:
    """File names of the shipped experiments."""
    return sorted(p.name for p in EXPERIMENTS_DIR.glob("*.yaml"))
