"""The plate poses the robot measured, kept with their times to be read at any past instant.

The loop puts the ball seen in a frame into the plate frame with the plate's pose at the
frame's capture time, which lies between two FRI feedback samples (one per step):
:meth:`PoseHistory.at` interpolates linearly between them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PoseHistory"]

_HISTORY = 256  # samples kept (one per step): 5 s at 50 Hz


class PoseHistory:
    """The last :data:`_HISTORY` measured plate poses with their times, for interpolation.

    Samples sit in time order in one buffer of twice that length (slid back when full), so
    :meth:`at` is one binary search and one blend, not a reordering per call."""

    def __init__(self) -> None:
        self._t = np.empty(2 * _HISTORY)
        self._pose = np.empty((2 * _HISTORY, 5))
        self._start = self._end = 0

    def add(self, t: float, pose: np.ndarray) -> None:
        if self._end and t <= self._t[self._end - 1]:
            return
        if self._end == len(self._t):  # slide the newest _HISTORY - 1 to the front
            keep = slice(self._end - _HISTORY + 1, self._end)
            self._t[:_HISTORY - 1], self._pose[:_HISTORY - 1] = self._t[keep], self._pose[keep]
            self._start, self._end = 0, _HISTORY - 1
        self._t[self._end], self._pose[self._end] = t, pose
        self._end += 1
        self._start = max(self._start, self._end - _HISTORY)

    def at(self, t: float) -> np.ndarray | None:
        """(5,) pose at ``t`` (linear interpolation; the nearest end outside), None if empty."""
        start, end = self._start, self._end
        if end == start:
            return None
        k = start + int(np.searchsorted(self._t[start:end], t))
        if k == start:
            return self._pose[start].copy()
        if k == end:
            return self._pose[end - 1].copy()
        t0, t1 = self._t[k - 1], self._t[k]
        return self._pose[k - 1] + ((t - t0) / (t1 - t0)) * (self._pose[k] - self._pose[k - 1])
