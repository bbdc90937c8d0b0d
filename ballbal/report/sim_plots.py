"""Figures of a simulated run, in the thesis' style: blue = linearised model, red dashed = nonlinear.

``plot_run(result, directory)`` writes

- ``ball.png``: ball position and velocity in P over time, with the reference;
- ``plate.png``: plate pose over time with the commands r (thin) and the reference (dotted);
- ``estimate.png``: camera measurements (accepted dots, rejected crosses) vs the EKF estimate and
  the truth;
- ``path.png``: the ball's path in the plate's x-y plane vs its reference, with the plate edge.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ballbal.model.state import INPUT_NAMES, POSE_NAMES, unit  # noqa: E402
from ballbal.estimation.replay_kernel import FUSED, JUMP, INNOVATION  # noqa: E402

LINEAR = dict(color="tab:blue", lw=1.2, label="linearised")
NONLINEAR = dict(color="tab:red", lw=1.2, ls="--", label="nonlinear")
REFERENCE = dict(color="k", lw=0.8, ls=":", label="reference")


def _time_plot(result: Any, names: tuple[str, ...], path: Path, title: str,
               commands: bool = False) -> Path:
    index = {name: i for i, name in enumerate(result.names)}
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.9 * len(names) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    held_u = result.held(result.commands) if commands else None
    for ax, name in zip(axes, names):
        i = index[name]
        if result.linear_states is not None:
            ax.plot(result.t, result.linear_states[:, i], **LINEAR)
        ax.plot(result.t, result.states[:, i], **NONLINEAR)
        ax.plot(result.t, result.reference[:, i], **REFERENCE)
        if held_u is not None and name in POSE_NAMES:
            ax.plot(result.t, held_u[:, POSE_NAMES.index(name)], color="0.45", lw=0.6,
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _estimate_plot(result: Any, path: Path, title: str) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True)
    status = result.status
    arrival = {int(k) for k in np.flatnonzero(np.isin(status, (JUMP, INNOVATION)))}
    delay = result.experiment.delay.ball_frames
    rejected = np.zeros(len(result.frame_t), dtype=bool)
    for k in arrival:
        if k - delay >= 0:
            rejected[k - delay] = True
    for ax, j, name in zip(axes, (5, 6), ("x_B", "y_B")):
        column = result.names.index(name)
        meas = result.measurements[:, j]
        ax.plot(result.frame_t[~rejected], meas[~rejected], ".", color="tab:green", ms=2.5,
                label="camera (accepted)")
        if rejected.any():
            ax.plot(result.frame_t[rejected], meas[rejected], "x", color="tab:orange", ms=4,
                    label="camera (rejected)")
        ax.plot(result.t, result.states[:, column], **NONLINEAR | {"label": "true (nonlinear)"})
        ax.step(result.frame_t, result.estimates[:, column], where="post", color="k", lw=1.0,
                label="EKF estimate")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, lw=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fused = int(np.sum(status == FUSED))
    fig.suptitle(f"{title}: measurement vs estimate ({fused} fused, "
                 f"{int(rejected.sum())} rejected)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _path_plot(result: Any, path: Path, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    half = result.experiment.plate.half_size
    ax.plot([-half, half, half, -half, -half], [-half, -half, half, half, -half], color="0.5",
            lw=0.8, label="plate edge")
    if result.linear_states is not None:
        ax.plot(result.linear_states[:, 15], result.linear_states[:, 16], **LINEAR)
    ax.plot(result.states[:, 15], result.states[:, 16], **NONLINEAR)
    ax.plot(result.reference[:, 15], result.reference[:, 16], **REFERENCE)
    ax.plot(result.states[0, 15], result.states[0, 16], "o", color="tab:red", ms=4, label="start")
    ax.set_aspect("equal")
    extent = max(0.05, 1.15 * float(np.nanmax(np.abs(np.concatenate(
        [result.states[:, 15:17].ravel(), result.reference[:, 15:17].ravel()])))))
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_xlabel("x_B [m]")
    ax.set_ylabel("y_B [m]")
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{title}: ball path in P", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(result: Any, directory: Path) -> list[Path]:
    """Write the run's figures into ``directory``; returns their paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    title = result.experiment.name
    return [
        _time_plot(result, ("x_B", "y_B", "dx_B", "dy_B"), directory / "ball.png",
                   f"{title}: ball in P (blue linearised, red dashed nonlinear)"),
        _time_plot(result, POSE_NAMES, directory / "plate.png",
                   f"{title}: plate pose, command and reference", commands=True),
        _estimate_plot(result, directory / "estimate.png", title),
        _path_plot(result, directory / "path.png", title),
    ]
