"""Design files (JSON) and the design report: the I/O around ``control.design``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.control.design import Design
from ballbal.errors import ConfigError
from ballbal.yaml_files import read_text
from ballbal.model.state import INPUT_NAMES, state_names

#: ``kind`` of a design: discrete (dlqr on the ZOH model) or continuous (lqr).
DESIGN_KINDS = ("discrete", "continuous")


def save_design(design: Design, path: Path) -> Path:
    """Write the design file; returns its path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(design.to_dict(), indent=2) + "\n")
    return path


def load_design(path: Path) -> Design:
    """Read a design file; a missing, unreadable or malformed file is a one-line ConfigError."""
    text = read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise ConfigError(path, "", f"not a design file: {error}") from None
    except RecursionError:
        raise ConfigError(path, "", "not a design file: nested too deeply") from None
    if not isinstance(data, dict):
        raise ConfigError(path, "", "not a design file (expected a JSON object)")
    _check_poles(data.get("poles", []), path)
    try:
        design = Design.from_dict(data)
    except KeyError as error:
        raise ConfigError(path, str(error.args[0]), "missing") from None
    except (TypeError, ValueError, AttributeError) as error:
        key, _, message = str(error).partition(": ")
        raise ConfigError(path, key if message else "", message or key) from None
    _check_design(design, path)
    return design


def _check_poles(poles: Any, path: Path) -> None:
    """``poles`` is a list of [real, imaginary] pairs of numbers."""
    def pair(item: Any) -> bool:
        return (isinstance(item, list) and len(item) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item))

    if not isinstance(poles, list) or not all(map(pair, poles)):
        raise ConfigError(path, "poles", "must be a list of [real, imaginary] pairs of numbers")


def _check_design(design: Design, path: Path) -> None:
    """What ``Design.from_dict`` takes on trust: the rate, the kind, finite numbers, the ball."""
    if not (math.isfinite(design.sample_time) and design.sample_time > 0):
        raise ConfigError(path, "sample_time_s", f"must be a finite period > 0 s, got "
                                                 f"{design.sample_time!r}")
    if design.kind not in DESIGN_KINDS:
        raise ConfigError(path, "kind", f"{design.kind!r} is not one of {', '.join(DESIGN_KINDS)}")
    if design.integral_gain is not None and not np.all(np.isfinite(design.integral_gain)):
        raise ConfigError(path, "integral_gain", "must hold finite numbers only")
    if not np.all(np.isfinite(design.poles)):
        raise ConfigError(path, "poles", "must hold finite numbers only")
    for key in ("radius", "mass", "inertia"):
        value = design.ball.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(path, f"ball.{key}", f"must be a number > 0, got {value!r}")
    if not isinstance(design.ball.get("name"), str):
        raise ConfigError(path, "ball.name", "must be a string")


def check_design_matches(design: Design, experiment_hash: str, path: Path) -> None:
    """Refuse a design made for another experiment (ball, plate, model, robot or controller)."""
    if design.experiment_hash != experiment_hash:
        raise ConfigError(path, "experiment_hash",
                          f"design {design.experiment_hash} was made for another experiment "
                          f"(this one: {experiment_hash}); run `ballbal design` again")


def design_report(design: Design, title: str) -> str:
    """A one-screen text report: gains, poles with frequency, damping and time constant."""
    names = state_names(design.n_states == 20)
    lines = [f"LQR design for {title}", "=" * (15 + len(title)),
             f"ball {design.ball['name']}: r {design.ball['radius']} m, m {design.ball['mass']} kg, "
             f"I {design.ball['inertia']} kg m^2; model {design.variant}; plate {design.plate['shape']}",
             f"{design.kind} design at {1 / design.sample_time:g} Hz; "
             f"closed loop {'stable' if design.stable() else 'UNSTABLE'}"]
    lines += [f"note: {note}" for note in design.notes]
    lines.append("")
    lines.append("gain K (rows: inputs; columns: states with non-zero gain)")
    used = [j for j in range(design.n_states) if np.any(np.abs(design.gain[:, j]) > 1e-9)]
    lines.append(" " * 11 + "".join(f"{names[j]:>10}" for j in used))
    for i, name in enumerate(INPUT_NAMES):
        lines.append(f"{name:>11}" + "".join(f"{design.gain[i, j]:10.3g}" for j in used))
    if design.integral_gain is not None:
        lines.append("integral gain K_i on [int x_B, int y_B]:")
        for i, name in enumerate(INPUT_NAMES):
            lines.append(f"{name:>11}" + "".join(f"{v:10.3g}" for v in design.integral_gain[i]))
    lines.append("")
    lines.append("slowest closed-loop poles   freq [Hz]   damping   time const [s]")
    table = sorted(design.pole_table(), key=lambda row: -row["time_constant_s"])
    for row in table[:10]:
        pole = complex(row["real"], row["imag"])
        lines.append(f"  {pole.real:9.4f}{pole.imag:+9.4f}j   {row['frequency_hz']:8.3f}"
                     f"   {row['damping']:7.3f}   {row['time_constant_s']:10.3f}")
    return "\n".join(lines) + "\n"
