"""A window in which the user marks the ball: clicks on its outline, image by image.

Used by ``ballbal train-ball`` when no marks are given and a display exists. Each image opens in
a matplotlib window (an interactive backend: Tk, Qt, GTK, ...); the user clicks three or more
points on the ball's outline (right click takes the last one back) and presses Enter. The circle
through the points is fitted by the caller. Without a display the caller gets the reason as one
line instead of a window.
"""

from __future__ import annotations

import os
import sys

import numpy as np


def no_display_reason() -> str | None:
    """Why no window can be opened here (one phrase), or None when one can."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are not set)"
    return None


def _interactive_pyplot():
    """pyplot on an interactive backend, or None when matplotlib finds none."""
    import matplotlib.pyplot as plt
    from matplotlib.backends import BackendFilter, backend_registry

    non_interactive = backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE)
    return None if plt.get_backend().lower() in non_interactive else plt


def click_outlines(images: list[np.ndarray], names: list[str]) -> list[np.ndarray] | None:
    """Clicked outline points (k, 2), x and y in pixels, per BGR image (h, w, 3) uint8.

    ``names`` (one per image) title the windows. None when matplotlib has no interactive
    backend (no GUI toolkit installed).
    """
    plt = _interactive_pyplot()
    if plt is None:
        return None
    clicked = []
    for number, (image, name) in enumerate(zip(images, names), start=1):
        fig, ax = plt.subplots(figsize=(9, 7))
        ax.imshow(image[:, :, ::-1], interpolation="nearest")
        ax.set_title(f"{name} ({number}/{len(images)}): click 3 or more points on the ball's "
                     "outline,\nright click takes one back, Enter accepts", fontsize=10)
        ax.set_axis_off()
        fig.tight_layout()
        points = fig.ginput(n=-1, timeout=0, show_clicks=True)
        plt.close(fig)
        clicked.append(np.array(points, dtype=float).reshape(-1, 2))
    return clicked
