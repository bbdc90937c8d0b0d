"""Synthetic cameras for the system-calibration tests."""

from __future__ import annotations

import numpy as np

from ballbal.vision.geometry import PinholeCamera, invert_rigid

#: Intrinsics of the synthetic cameras (f = 850 px) and their image size.
CAMERA_MATRIX = np.array([[850.0, 0.0, 330.0], [0.0, 850.0, 245.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (659, 493)


def camera_at(eye, target, k: np.ndarray = CAMERA_MATRIX) -> PinholeCamera:
    """A camera at ``eye`` (3,) in W looking at ``target`` (3,), image up ~ +z of W, with mild
    distortion."""
    forward = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.column_stack([right, np.cross(forward, right), forward])
    world_from_cam[:3, 3] = eye
    return PinholeCamera(k, np.array([-0.1, 0.08, 3e-4, -2e-4, 0.0]), IMAGE_SIZE,
                         invert_rigid(world_from_cam))


def rig_over_plate(plate=(0.6, 0.0, 0.5)) -> tuple[PinholeCamera, PinholeCamera]:
    """Two cameras 0.45 m apart, 1.5 m from the plate centre ``plate`` (3,), looking at it."""
    return camera_at([1.6, -0.225, 1.6], plate), camera_at([1.6, 0.225, 1.6], plate)
