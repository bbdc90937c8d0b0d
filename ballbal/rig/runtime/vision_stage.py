"""The loop's vision stage: the ball found in both images of a stereo frame and triangulated.

:class:`Vision` holds the calibrated pair, the ball's colour model and its radius; ``see`` is
all :class:`~ballbal.rig.runtime.loop.RigLoop` asks of it (tests put a fake in its place).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ballbal.vision.detect import find_ball
from ballbal.vision.triangulate import triangulate

if TYPE_CHECKING:
    from ballbal.rig.runtime.loop import StereoFrameLike


@dataclass(frozen=True)
class Vision:
    """The vision stage: the calibrated pair, the ball's colour model and radius.

    :meth:`see` is all the loop asks of it (tests put a fake in its place).
    """

    left_camera: Any
    right_camera: Any
    colour_model: Any
    radius: float

    def _find(self, view: Any, camera: Any, predicted: np.ndarray | None):
        if view is None:
            return None
        found = find_ball(view.image, camera, self.colour_model, self.radius, predicted)
        if found is None and predicted is not None:  # lost in the region of interest
            found = find_ball(view.image, camera, self.colour_model, self.radius)
        return found

    def see(self, frame: StereoFrameLike, predicted_world: np.ndarray | None):
        """(left view, right view, stereo measurement in W) of one frame; the views are None
        where the ball was not found. ``predicted_world`` (3,) centres the regions of interest."""
        left = self._find(frame.left, self.left_camera, predicted_world)
        right = self._find(frame.right, self.right_camera, predicted_world)
        return left, right, triangulate(left, right, self.left_camera, self.right_camera)
