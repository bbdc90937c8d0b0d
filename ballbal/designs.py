"""Design files (JSON) and the design report: the I/O around ``control.design``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ballbal.control.design import Design
from ballbal.errors import ConfigError
from ballbal.model.state import INPUT_NAMES, state_names


def save_design(design: Design, path: Path) -> Path:
    """Write the design file; returns its path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(design.to_dict(), indent=2) + "\n")
    return path


def load_design(path: Path) -> Design:
    """Read a design file; a missing, unreadable or malformed file is a one-line ConfigError."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(path, "", "no such design file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ConfigError(path, "", f"not a design file: {error}") from None
    if not isinstance(data, dict):
        raise ConfigError(path, "", "not a design file (expected a JSON object)")
    try:
        return Design.from_dict(data)
    except KeyError as error:
        raise ConfigError(path, str(error.args[0]), "missing") from None
    except (TypeError, ValueError) as error:
        key, _, message = str(error).partition(": ")
        raise ConfigError(path, key if message else "", message or key) from None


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
