"""The simulated measurement errors of a run: camera noise, outliers, dropouts, robot noise.

``draw_errors`` draws every error of a run up front from one seeded generator in a fixed
order, so a seed gives the same run bit for bit (``simulate`` and every engine of ``batch``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class MeasurementErrors:
    """The drawn measurement errors of one run, per frame (F frames).

    Attributes
    ----------
    ball : (F, 2) camera error of x_B, y_B (noise plus outliers), m.
    outlier : (F,) bool frames with an outlier.
    dropout : (F,) bool frames without a ball measurement.
    robot : (F, 5) error of the measured plate pose, m and rad.
    start_ball : (2,) camera error of the measurement the estimator starts from
        (``simulation.estimator_start: measurement``), m; drawn after the others, so that the
        per-frame errors of a seed do not depend on it.
    """

    ball: np.ndarray
    outlier: np.ndarray
    dropout: np.ndarray
    robot: np.ndarray
    start_ball: np.ndarray = field(default_factory=lambda: np.zeros(2))


def draw_errors(noise: Any, n_frames: int, rng: np.random.Generator) -> MeasurementErrors:
    """Measurement errors for ``n_frames`` frames from the ``noise`` settings, in a fixed order."""
    ball = rng.normal(0.0, noise.ball_std, (n_frames, 2))
    outlier = rng.random(n_frames) < noise.outlier_rate
    angle = rng.uniform(0.0, 2 * np.pi, n_frames)
    hit = np.flatnonzero(outlier)
    ball[hit, 0] += noise.outlier_magnitude * np.cos(angle[hit])
    ball[hit, 1] += noise.outlier_magnitude * np.sin(angle[hit])
    dropout = rng.random(n_frames) < noise.dropout_rate
    robot = rng.normal(0.0, noise.robot_std, (n_frames, 5))
    start_ball = rng.normal(0.0, noise.ball_std, 2)
    return MeasurementErrors(ball, outlier, dropout, robot, start_ball)
