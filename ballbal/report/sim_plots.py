"""Figures of a simulated run, in the thesis' style: blue = linearised model, red dashed = nonlinear.

``plot_run(result, directory)`` writes (``draw_figures(data, directory, names)`` any of them,
from the run's :class:`~ballbal.report.figure_data.RunFigures`)

- ``ball.png``: ball position and velocity in P over time, with the reference;
- ``plate.png``: plate pose over time with the commands r (thin) and the reference (dotted);
- ``estimate.png``: camera measurements (accepted dots, rejected crosses) vs the EKF estimate and
  the truth;
- ``path.png``: the ball's path in the plate's x-y plane vs its reference, with the plate edge.

``ballbal simulate`` has them drawn by ``report.figure_worker`` while it writes its other files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ballbal.model.state import INPUT_NAMES, POSE_NAMES, unit  # noqa: E402
from ballbal.report.figure_data import FIGURE_NAMES, RunFigures, run_figures  # noqa: E402

LINEAR = dict(color="tab:blue", lw=1.2, label="linearised")
NONLINEAR = dict(color="tab:red", lw=1.2, ls="--", label="nonlinear")
REFERENCE = dict(color="k", lw=0.8, ls=":", label="reference")
#: PNG at zlib level 1, not 6: the same pixels in 10 % larger files, encoded in 50 ms instead of
#: 80 (a figure of ``simulate``; drawing it takes 0.2-0.3 s)
SAVE = dict(dpi=110, pil_kwargs={"compress_level": 1})


def _time_plot(data: RunFigures, names: tuple[str, ...], path: Path, title: str,
               commands: bool = False) -> Path:
    index = {name: i for i, name in enumerate(data.names)}
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.9 * len(names) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    held_u = data.commands if commands else None
    for ax, name in zip(axes, names):
        i = index[name]
        if data.linear_states is not None:
            ax.plot(data.t, data.linear_states[:, i], **LINEAR)
        ax.plot(data.t, data.states[:, i], **NONLINEAR)
        ax.plot(data.t, data.reference[:, i], **REFERENCE)
        if held_u is not None and name in POSE_NAMES:
            ax.plot(data.t, held_u[:, POSE_NAMES.index(name)], color="0.45", lw=0.6,
                    label=f"command {INPUT_NAMES[POSE_NAMES.index(name)]}")
        ax.set_ylabel(f"{name} [{unit(name)}]")
        ax.grid(True, lw=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    # fixed margins (inches), not tight_layout: it draws the figure once more to measure it
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=1.15 / width, right=1 - 0.15 / width, bottom=0.5 / height,
                        top=1 - 0.4 / height, hspace=0.12)
    fig.align_ylabels(axes)
    fig.savefig(path, **SAVE)
    plt.close(fig)
    return path


def _estimate_plot(data: RunFigures, path: Path, title: str) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True)
    rejected = data.rejected
    for ax, j, name in zip(axes, (0, 1), ("x_B", "y_B")):
        column = data.names.index(name)
        meas = data.ball_measurements[:, j]
        ax.plot(data.frame_t[~rejected], meas[~rejected], ".", color="tab:green", ms=2.5,
                label="camera (accepted)")
        if rejected.any():
            ax.plot(data.frame_t[rejected], meas[rejected], "x", color="tab:orange", ms=4,
                    label="camera (rejected)")
        ax.plot(data.t, data.states[:, column], **NONLINEAR | {"label": "true (nonlinear)"})
        ax.step(data.frame_t, data.ball_estimates[:, j], where="post", color="k", lw=1.0,
                label="EKF estimate")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, lw=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title}: measurement vs estimate ({data.fused} fused, "
                 f"{int(rejected.sum())} rejected)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, **SAVE)
    plt.close(fig)
    return path


def _path_plot(data: RunFigures, path: Path, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    half = data.plate_half_size
    ax.plot([-half, half, half, -half, -half], [-half, -half, half, half, -half], color="0.5",
            lw=0.8, label="plate edge")
    if data.linear_states is not None:
        ax.plot(data.linear_states[:, 15], data.linear_states[:, 16], **LINEAR)
    ax.plot(data.states[:, 15], data.states[:, 16], **NONLINEAR)
    ax.plot(data.reference[:, 15], data.reference[:, 16], **REFERENCE)
    ax.plot(data.states[0, 15], data.states[0, 16], "o", color="tab:red", ms=4, label="start")
    ax.set_aspect("equal")
    extent = max(0.05, 1.15 * float(np.nanmax(np.abs(np.concatenate(
        [data.states[:, 15:17].ravel(), data.reference[:, 15:17].ravel()])))))
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_xlabel("x_B [m]")
    ax.set_ylabel("y_B [m]")
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{title}: ball path in P", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, **SAVE)
    plt.close(fig)
    return path


_FIGURES: dict[str, Callable[[RunFigures, Path], Path]] = {
    "ball.png": lambda data, path: _time_plot(
        data, ("x_B", "y_B", "dx_B", "dy_B"), path,
        f"{data.title}: ball in P (blue linearised, red dashed nonlinear)"),
    "plate.png": lambda data, path: _time_plot(
        data, POSE_NAMES, path, f"{data.title}: plate pose, command and reference", commands=True),
    "estimate.png": lambda data, path: _estimate_plot(data, path, data.title),
    "path.png": lambda data, path: _path_plot(data, path, data.title),
}


def draw_figures(data: RunFigures, directory: Path,
                 names: tuple[str, ...] = FIGURE_NAMES) -> list[Path]:
    """Write the figures ``names`` (of :data:`~ballbal.report.figure_data.FIGURE_NAMES`) of a
    run into ``directory``; returns their paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return [_FIGURES[name](data, directory / name) for name in names]


def plot_run(result: Any, directory: Path) -> list[Path]:
    """Write the run's figures into ``directory``; returns their paths."""
    return draw_figures(run_figures(result), directory)
