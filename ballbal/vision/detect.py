"""Find the ball in one camera image: colour probability, silhouette, sphere fit with known radius.

Steps, in a region of interest around the predicted position (the whole image when lost):

1. the colour model gives a probability map at half resolution, straight from the raw Bayer
   2 x 2 cells (no demosaicing);
2. the largest connected blob above 0.5 is the ball candidate; only a crop around it is
   demosaiced, at full resolution;
3. sub-pixel silhouette points along rays from the blob's centroid: coarsely where the
   probability falls through 0.5, finely where the full-resolution colour is half-way between
   the ball's and the background's (the 50 % coverage point);
4. the points are undistorted into unit rays e_i; the cone through them (axis a, half angle
   theta: e_i . a = cos theta) is found by consensus of ray triplets, then by linear least
   squares on the agreeing rays, trimmed of rays that do not fit (a silhouette cut by the plate
   edge or the image border); the sphere of known radius R tangent to that cone has its centre
   at c = a R / sin(theta) (:mod:`ballbal.vision.sphere_fit`). The centre of a sphere's image is
   not the image of its centre; fitting the cone gives the centre itself, the cone's axis, and a
   depth from the cone's opening angle.

The result is the centre in the camera frame with a covariance (3, 3): narrow across the line of
sight, wide along it (the depth from one view rests on the apparent size).
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import cv2
import numpy as np

from ballbal.vision.ball_model import ColourModel
from ballbal.vision.geometry import PinholeCamera
from ballbal.vision.silhouette import largest_blob, silhouette_points
from ballbal.vision.sphere_fit import robust_sphere_fit, unit_rays


_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class DetectorParams:
    """Tuning of :func:`find_ball`.

    Attributes
    ----------
    roi_scale : half size of the region of interest in predicted image radii.
    roi_margin_px : added to the half size.
    min_area_px : smallest blob that may be the ball, full-resolution pixels.
    n_rays : silhouette points sampled around the blob.
    edge_window_px : the fine edge lies half-way between the colours this far inside and
        outside the coarse edge (wide enough for demosaicing blur and a coarse error).
    edge_noise_floor_px : lower bound on the silhouette noise used in the covariance.
    edge_bias_px : systematic silhouette shift (colour mixing at the edge) allowed for in the
        covariance along the line of sight.
    max_rms_px : a fit worse than this is no ball.
    min_inlier_fraction : at least this share of the rays must fit the sphere.
    consensus_tol_px : silhouette points this close to a hypothesised cone support it.
    trim_sigmas : points beyond this many robust sigmas are dropped.
    depth_range_m : plausible distances of the ball from the camera.
    """

    roi_scale: float = 1.4
    roi_margin_px: float = 16.0
    min_area_px: int = 40
    n_rays: int = 64
    edge_window_px: float = 4.0
    edge_noise_floor_px: float = 0.3
    edge_bias_px: float = 0.3
    max_rms_px: float = 0.8
    min_inlier_fraction: float = 0.3
    consensus_tol_px: float = 1.5
    trim_sigmas: float = 3.0
    depth_range_m: tuple[float, float] = (0.3, 6.0)

    def __post_init__(self) -> None:
        if self.roi_scale <= 1 or self.n_rays < 8 or self.min_area_px < 1:
            raise ValueError("roi_scale must be > 1, n_rays >= 8, min_area_px >= 1")
        if not 0 < self.min_inlier_fraction <= 1 or self.max_rms_px <= 0:
            raise ValueError("min_inlier_fraction must be in (0, 1], max_rms_px > 0")


@dataclass(frozen=True)
class BallView:
    """The ball as seen by one camera.

    Attributes
    ----------
    centre_cam : (3,) sphere centre in the camera frame, metres.
    cov_cam : (3, 3) its covariance.
    centre_px : (2,) the projection of the centre (not the centre of the silhouette).
    radius_px : apparent radius, pixels (focal length times the cone's half angle).
    rms_px : silhouette fit residual, pixels.
    n_inliers : silhouette points used.
    """

    centre_cam: np.ndarray
    cov_cam: np.ndarray
    centre_px: np.ndarray
    radius_px: float
    rms_px: float
    n_inliers: int


def _project_cam(camera: PinholeCamera, p_cam: np.ndarray) -> np.ndarray:
    """Pixel (2,) of a camera-frame point (3,): OpenCV's C projection (the per-frame hot path;
    it equals :func:`ballbal.vision.geometry.project`)."""
    uv, _ = cv2.projectPoints(p_cam.reshape(1, 1, 3), _ZERO3, _ZERO3, camera.camera_matrix,
                              camera.dist_coeffs)
    return uv.reshape(2)


def _pixel_rays(camera: PinholeCamera, uv_px: np.ndarray) -> np.ndarray:
    """Unit rays (n, 3) through pixels (n, 2): OpenCV's C undistortion (the per-frame hot path;
    it agrees with :func:`ballbal.vision.geometry.pixel_rays` to ~1e-6 px)."""
    xy = cv2.undistortPoints(uv_px.reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs)
    return unit_rays(xy.reshape(-1, 2))


def region_of_interest(camera: PinholeCamera, p_world: np.ndarray, radius_m: float,
                       params: DetectorParams) -> tuple[int, int, int, int] | None:
    """(row0, row1, col0, col1) around the image of a ball at ``p_world`` (3,), even corners.

    None when the ball would be behind the camera or outside the image.
    """
    p_cam = camera.cam_from_world[:3, :3] @ np.asarray(p_world, float) + camera.cam_from_world[:3, 3]
    if p_cam[2] <= radius_m:
        return None
    u, v = _project_cam(camera, p_cam)
    half = params.roi_scale * camera.camera_matrix[0, 0] * radius_m / p_cam[2] + params.roi_margin_px
    w, h = camera.image_size
    c0, c1 = max(int(u - half) & ~1, 0), min(int(u + half + 2) & ~1, w & ~1)
    r0, r1 = max(int(v - half) & ~1, 0), min(int(v + half + 2) & ~1, h & ~1)
    if c1 - c0 < 8 or r1 - r0 < 8:
        return None
    return r0, r1, c0, c1


def _colour_stage(region: np.ndarray, model: ColourModel, bayer: bool):
    """Half-resolution probability map (h / 2, w / 2) of an even-sized region, and a function
    giving the full-resolution BGR (h1 - h0, w1 - w0, 3) of the crop [h0:h1, w0:w1] (even
    corners) of the region."""
    if bayer:
        if region.ndim != 2:
            raise ValueError(f"a Bayer image must be (h, w), got {region.shape}")
        return model.probability_map_bayer(region), lambda r0, r1, c0, c1: cv2.cvtColor(
            region[r0:r1, c0:c1], cv2.COLOR_BayerRGGB2BGR)
    if region.ndim != 3 or region.shape[2] != 3:
        raise ValueError(f"a BGR image must be (h, w, 3), got {region.shape}")
    half = cv2.resize(region, (region.shape[1] // 2, region.shape[0] // 2),
                      interpolation=cv2.INTER_AREA)
    return model.probability_map(half), lambda r0, r1, c0, c1: np.ascontiguousarray(
        region[r0:r1, c0:c1])


def _crop_around(box: tuple[int, int, int, int], margin: int, width: int, height: int):
    """(row0, row1, col0, col1), even, of a half-resolution box (x, y, w, h) in full-resolution
    pixels, grown by ``margin`` and kept inside a width x height region."""
    x, y, w, h = box
    c0, c1 = max((2 * x - margin) & ~1, 0), min((2 * (x + w) + margin + 1) & ~1, width)
    r0, r1 = max((2 * y - margin) & ~1, 0), min((2 * (y + h) + margin + 1) & ~1, height)
    return r0, r1, c0, c1


def find_ball(
    image: np.ndarray,
    camera: PinholeCamera,
    model: ColourModel,
    radius_m: float,
    predicted_world: np.ndarray | None = None,
    *,
    bayer: bool = True,
    params: DetectorParams = DetectorParams(),
) -> BallView | None:
    """The ball in one image, or None when no blob fits a sphere of ``radius_m``.

    Parameters
    ----------
    image : (h, w) uint8 raw RGGB Bayer, or (h, w, 3) uint8 BGR with ``bayer=False``.
    camera : the camera that took it.
    model : the ball's colour.
    radius_m : the ball's radius.
    predicted_world : (3,) where the ball is expected, W; the search covers a region of
        interest around its image (``params.roi_scale`` apparent radii). None, or a prediction
        outside the image, searches the whole image.
    bayer : ``image`` is raw RGGB (:data:`ballbal.vision.render.BAYER_PATTERN`); only a crop
        around the ball's silhouette is demosaiced.
    params : tuning.

    Raises
    ------
    ValueError : the image's size is not the camera's, or its channels do not match ``bayer``.
    """
    w, h = camera.image_size
    if image.shape[:2] != (h, w):
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]}, the camera's is {w}x{h}")
    roi = None if predicted_world is None else region_of_interest(
        camera, predicted_world, radius_m, params)
    r0, r1, c0, c1 = (0, h & ~1, 0, w & ~1) if roi is None else roi
    prob_half, colour_of = _colour_stage(image[r0:r1, c0:c1], model, bayer)
    blob = largest_blob(prob_half, max(params.min_area_px // 4, 1))
    if blob is None:
        return None
    centre, radius = 2.0 * blob[0] + 0.5, 2.0 * blob[1]
    size = (c1 - c0, r1 - r0)
    # the fine window reaches edge_window_px beyond a coarse edge that the smoothing may put
    # 2 px outside the blob; a few more pixels keep the demosaicing's crop border away
    crop = _crop_around(blob[2], int(np.ceil(params.edge_window_px)) + 8, *size)
    pts = silhouette_points(prob_half, colour_of(*crop), (crop[2], crop[0]), size, centre,
                            radius, params.n_rays, params.edge_window_px)
    if len(pts) < params.min_inlier_fraction * params.n_rays:
        return None
    rays = _pixel_rays(camera, pts + np.array([c0, r0], dtype=float))
    f = float(camera.camera_matrix[0, 0])
    fit = robust_sphere_fit(rays, radius_m, params.consensus_tol_px / f, params.trim_sigmas,
                            params.edge_noise_floor_px / f)
    if fit is None:
        return None
    c, keep, rms_m, unit_covariance = fit
    n_inliers = int(keep.sum())
    dist = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    rms_px = rms_m * f / dist
    if (n_inliers < params.min_inlier_fraction * params.n_rays or rms_px > params.max_rms_px
            or not params.depth_range_m[0] <= dist <= params.depth_range_m[1] or c[2] <= 0):
        return None
    sigma_m = max(rms_px, params.edge_noise_floor_px) * dist / f
    cov = (sigma_m**2 * n_inliers / max(n_inliers - 3, 1)) * unit_covariance
    # a uniform silhouette shift b (rad) moves the centre along the line of sight by
    # dD = D^2 cos(theta) / R * b, theta the cone's half angle
    half_angle = math.asin(min(radius_m / dist, 1.0))
    shift = dist * math.cos(half_angle) / radius_m * (params.edge_bias_px / f)  # per metre of c
    cov += shift**2 * np.outer(c, c)
    return BallView(c, cov, _project_cam(camera, c), f * half_angle, rms_px, n_inliers)
