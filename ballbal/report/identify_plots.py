"""The figure of ``ballbal identify``: measured vs modelled plate pose per axis, and residuals."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_identification(sample_time: np.ndarray, measured: np.ndarray, modelled: np.ndarray,
                        command_time: np.ndarray, command: np.ndarray, fits: Sequence[Any],
                        path: Path, title: str) -> Path:
    """Per axis (rows): the command, the measured and the modelled pose (left) and measured
    minus modelled (right), in mm or mrad.

    Parameters
    ----------
    sample_time : (m,) times of the measured poses, s (any origin; shown from the first).
    measured, modelled : (m, 5) measured pose and the identified model's, m and rad.
    command_time : (n,) start times of the FRI cycles, s (same clock).
    command : (n, 5) the commanded pose per cycle, m and rad.
    fits : per axis an object with ``axis``, ``unit``, ``identified``, ``fitted``, ``reason``,
        ``fitted_poles``, ``delay``, ``rms`` (:class:`ballbal.rig.analysis.identify.AxisFit`).
    path : the PNG to write. title : the figure's title.
    """
    t0 = float(command_time[0]) if len(command_time) else float(sample_time[0])
    ts, tc = np.asarray(sample_time) - t0, np.asarray(command_time) - t0
    fig, axes = plt.subplots(len(fits), 2, figsize=(12, 2.1 * len(fits)), sharex=True,
                             squeeze=False, gridspec_kw={"width_ratios": (3, 1.3)})
    for i, fit in enumerate(fits):
        scale, shown = (1e3, "mm") if fit.unit == "m" else (1e3, "mrad")
        left, right = axes[i]
        left.plot(tc, scale * command[:, i], color="0.65", lw=0.6, label="commanded")
        left.plot(ts, scale * measured[:, i], ".", color="tab:blue", ms=1.5, label="measured")
        left.plot(ts, scale * modelled[:, i], color="tab:red", lw=0.8, label="model")
        if fit.fitted:
            p = ", ".join(f"{v:.1f}" for v in fit.fitted_poles)
            verdict = "identified" if fit.identified else "not trusted"
            text = (f"{fit.axis}: poles [{p}] rad/s, delay {1e3 * fit.delay:.1f} ms, "
                    f"rms {scale * fit.rms:.3f} {shown} ({verdict})")
        else:
            text = f"{fit.axis}: {fit.reason}; the experiment's poles, no delay"
        left.set_title(text, fontsize=8, loc="left")
        left.set_ylabel(f"{fit.axis} [{shown}]")
        left.ticklabel_format(axis="y", useOffset=False)
        left.grid(True, lw=0.3)
        right.plot(ts, scale * (measured[:, i] - modelled[:, i]), ".", color="tab:purple",
                   ms=1.5)
        right.set_ylabel(f"measured - model [{shown}]", fontsize=8)
        right.grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right", markerscale=4)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{title}: robot inner loop, measured vs identified model", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
