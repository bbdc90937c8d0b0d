"""Two views of the ball -> its centre in W with a covariance, then in the plate frame.

Each camera's sphere fit (:mod:`ballbal.vision.detect`) already is a 3-D estimate with a
covariance that is narrow across that camera's line of sight and wide along it. Two such
Gaussians are fused by information addition,

    Sigma = (Sigma_l^-1 + Sigma_r^-1)^-1,   p = Sigma (Sigma_l^-1 p_l + Sigma_r^-1 p_r),

which is the linearised joint fit of one sphere to both silhouettes: the narrow directions of
the two views cross, as in ray triangulation, and the known radius adds the apparent size. The
views disagree when the Mahalanobis distance of p_l - p_r under Sigma_l + Sigma_r exceeds a
chi-square gate (3 degrees of freedom).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from ballbal._numba import numba
import numpy as np

from ballbal.vision.ball_model import ColourModel
from ballbal.vision.detect import BallView, DetectorParams, find_ball
from ballbal.vision.geometry import PinholeCamera

#: chi-square, 3 degrees of freedom, 99.9 %.
CHI2_3DOF_999 = 16.27


class Quality(str, Enum):
    """What a stereo measurement rests on."""

    OK = "ok"
    LEFT_LOST = "left_lost"
    RIGHT_LOST = "right_lost"
    LOST = "lost"
    DISAGREE = "disagree"


@dataclass(frozen=True)
class BallMeasurement:
    """The ball centre measured by the stereo pair.

    Attributes
    ----------
    p_world : (3,) centre in W, metres; None when lost.
    cov_world : (3, 3) its covariance; None when lost.
    quality : see :class:`Quality`. With one camera lost the estimate comes from the other
        alone (its depth from the apparent size, hence a wide covariance); when the views
        disagree, it is the fused value and the caller decides (gate or drop).
    mahalanobis2 : squared Mahalanobis distance between the two views (0 with fewer than two).
    """

    p_world: np.ndarray | None
    cov_world: np.ndarray | None
    quality: Quality
    mahalanobis2: float = 0.0


def view_in_world(view: BallView, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Centre (3,) and covariance (3, 3) of one camera's estimate, in W."""
    rot, t = camera.cam_from_world[:3, :3], camera.cam_from_world[:3, 3]
    return (view.centre_cam - t) @ rot, rot.T @ view.cov_cam @ rot


@numba.njit(cache=True, nogil=True)
def _fuse_kernel(p_a, cov_a, p_b, cov_b):
    info_a, info_b = np.linalg.inv(cov_a), np.linalg.inv(cov_b)
    cov = np.linalg.inv(info_a + info_b)
    cov = 0.5 * (cov + cov.T)
    p = cov @ (info_a @ p_a + info_b @ p_b)
    diff = p_a - p_b
    d2 = diff @ np.linalg.solve(cov_a + cov_b, diff)
    return p, cov, d2


def fuse(p_a: np.ndarray, cov_a: np.ndarray, p_b: np.ndarray, cov_b: np.ndarray):
    """Information-weighted mean (3,), covariance (3, 3) and squared Mahalanobis distance of
    two estimates (3,) with covariances (3, 3). Compiled: it runs for every stereo pair."""
    p, cov, d2 = _fuse_kernel(*(np.ascontiguousarray(a, dtype=np.float64)
                                for a in (p_a, cov_a, p_b, cov_b)))
    return p, cov, float(d2)


def triangulate(
    left: BallView | None,
    right: BallView | None,
    left_camera: PinholeCamera,
    right_camera: PinholeCamera,
    gate_chi2: float = CHI2_3DOF_999,
) -> BallMeasurement:
    """Fuse the two views (either may be None) into a :class:`BallMeasurement` in W."""
    if left is None and right is None:
        return BallMeasurement(None, None, Quality.LOST)
    if left is None or right is None:
        view, camera = (right, right_camera) if left is None else (left, left_camera)
        p, cov = view_in_world(view, camera)
        return BallMeasurement(p, cov, Quality.LEFT_LOST if left is None else Quality.RIGHT_LOST)
    p_l, cov_l = view_in_world(left, left_camera)
    p_r, cov_r = view_in_world(right, right_camera)
    p, cov, d2 = fuse(p_l, cov_l, p_r, cov_r)
    return BallMeasurement(p, cov, Quality.OK if d2 <= gate_chi2 else Quality.DISAGREE, d2)


def to_plate(measurement: BallMeasurement, world_from_plate: np.ndarray):
    """Centre (3,) and covariance (3, 3) in the plate frame P, given the plate pose (4, 4).

    The plate pose is taken as exact (its error is the robot's, far below the camera's).
    """
    if measurement.p_world is None:
        return None, None
    rot = world_from_plate[:3, :3]
    p_plate = rot.T @ (measurement.p_world - world_from_plate[:3, 3])
    return p_plate, rot.T @ measurement.cov_world @ rot


@dataclass(frozen=True)
class StereoBallFinder:
    """Ball finding in both cameras and triangulation: one call per stereo pair.

    Attributes
    ----------
    left_camera, right_camera : the calibrated pair.
    model : the ball's colour.
    radius_m : the ball's radius.
    params : detector tuning.
    bayer : frames are raw RGGB Bayer (else BGR).
    """

    left_camera: PinholeCamera
    right_camera: PinholeCamera
    model: ColourModel
    radius_m: float
    params: DetectorParams = DetectorParams()
    bayer: bool = True

    def __post_init__(self) -> None:
        if self.radius_m <= 0:
            raise ValueError(f"radius_m must be > 0, got {self.radius_m}")

    def measure(self, left_image: np.ndarray, right_image: np.ndarray,
                predicted_world: np.ndarray | None = None) -> BallMeasurement:
        """The ball in a stereo pair ((h, w) raw or (h, w, 3) BGR each); ``predicted_world``
        (3,), e.g. the estimator's prediction, narrows the search; None searches everywhere."""
        views = [find_ball(image, camera, self.model, self.radius_m, predicted_world,
                           bayer=self.bayer, params=self.params)
                 for image, camera in ((left_image, self.left_camera),
                                       (right_image, self.right_camera))]
        return triangulate(views[0], views[1], self.left_camera, self.right_camera)
