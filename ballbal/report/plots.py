"""Design figures: closed-loop poles. (matplotlib is imported only in ``ballbal/report``.)"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_poles(poles: np.ndarray, discrete: bool, title: str, path: Path) -> Path:
    """Pole plot: the unit circle for a discrete design, the imaginary axis for a continuous one."""
    poles = np.asarray(poles, dtype=complex)
    fig, ax = plt.subplots(figsize=(5.5, 5))
    if discrete:
        theta = np.linspace(0, 2 * np.pi, 400)
        ax.plot(np.cos(theta), np.sin(theta), color="0.6", lw=0.8, label="unit circle")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-1.1, 1.1)
        ax.set_aspect("equal")
    else:
        ax.axvline(0, color="0.6", lw=0.8)
    ax.plot(poles.real, poles.imag, "x", color="C3", ms=8, mew=1.5, label="closed-loop poles")
    ax.set_xlabel("real part" + ("" if discrete else " [1/s]"))
    ax.set_ylabel("imaginary part" + ("" if discrete else " [rad/s]"))
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
