"""Figures of a rig run (``ballbal run`` / ``ballbal analyze``): latency histograms, the vision
delay's cost curve, the simulation vs experiment overlay (thesis 5.4)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ballbal.model.state import BALL_POS  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_latencies(frame_to_fri: np.ndarray, fri_answer: np.ndarray, path: Path,
                   title: str) -> Path:
    """Histograms (log counts) of frame -> FRI command and FRI answer times, both in s, with
    their p50 and p99 marked."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, values, label in ((axes[0], frame_to_fri, "frame arrival -> FRI command"),
                              (axes[1], fri_answer, "FRI answer turnaround")):
        values = 1e3 * np.asarray(values, dtype=float)
        values = values[np.isfinite(values)]
        if values.size:
            ax.hist(values, bins=60, color="tab:blue", log=True)
            for q, style in ((50, "--"), (99, ":")):
                v = np.percentile(values, q)
                ax.axvline(v, color="k", ls=style, lw=0.9, label=f"p{q} {v:.2f} ms")
            ax.legend(fontsize=7)
        ax.set_xlabel(f"{label} [ms]")
        ax.set_ylabel("count")
        ax.grid(True, lw=0.3)
    fig.suptitle(f"{title}: latencies", fontsize=10)
    return _save(fig, path)


def plot_delay(lags: np.ndarray, cost: np.ndarray, estimate: float, path: Path,
               title: str) -> Path:
    """The delay search: frame-to-frame motion of ball minus delayed plate vs the lag."""
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot(1e3 * np.asarray(lags), np.asarray(cost) * 1e6, color="tab:blue")
    ax.axvline(1e3 * estimate, color="tab:red", ls="--", label=f"delay {1e3 * estimate:.1f} ms")
    ax.set_xlabel("lag [ms]")
    ax.set_ylabel("spread of ball - delayed plate [mm^2]")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: vision delay (ball in W vs delayed plate)", fontsize=10)
    return _save(fig, path)


def plot_overlay(series: Any, simulation: Any, path: Path, title: str) -> Path:
    """Ball x_B, y_B and plate y_P, alpha_x, alpha_y of the run (red) and of its simulation
    (blue), over the time since the catch."""
    rows = (("x_B", BALL_POS.start, "m"), ("y_B", BALL_POS.start + 1, "m"), ("y_P", 1, "m"),
            ("alpha_x", 3, "rad"), ("alpha_y", 4, "rad"))
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 9), sharex=True)
    for ax, (name, index, unit) in zip(axes, rows):
        ax.plot(simulation.t, simulation.states[:, index], color="tab:blue", lw=1.0,
                label="simulation")
        ax.plot(series.t, series.states[:, index], color="tab:red", lw=1.0, ls="--",
                label=f"experiment ({series.ball_source})" if index >= BALL_POS.start
                else "experiment (measured)")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, lw=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time since the catch [s]")
    fig.suptitle(f"{title}: simulation vs experiment", fontsize=10)
    return _save(fig, path)
