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

import functools
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from ballbal.vision.ball_model import ColourModel
from ballbal.vision.geometry import PinholeCamera
from ballbal.vision.sphere_fit import robust_sphere_fit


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
    uv, _ = cv2.projectPoints(p_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3),
                              camera.camera_matrix, camera.dist_coeffs)
    return uv.reshape(2)


def _pixel_rays(camera: PinholeCamera, uv_px: np.ndarray) -> np.ndarray:
    """Unit rays (n, 3) through pixels (n, 2): OpenCV's C undistortion (the per-frame hot path;
    it agrees with :func:`ballbal.vision.geometry.pixel_rays` to ~1e-6 px)."""
    xy = cv2.undistortPoints(uv_px.reshape(-1, 1, 2), camera.camera_matrix,
                             camera.dist_coeffs).reshape(-1, 2)
    rays = np.empty((len(xy), 3))
    rays[:, :2], rays[:, 2] = xy, 1.0
    return rays / np.sqrt(np.einsum("ij,ij->i", rays, rays))[:, None]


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


def _largest_blob(prob: np.ndarray, min_area: int):
    """The largest blob of ``prob`` (h, w) > 127: centroid (2,), equivalent radius and bounding
    box (x, y, width, height), or None when none has ``min_area`` pixels."""
    _, mask = cv2.threshold(prob, 127, 1, cv2.THRESH_BINARY)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8,
                                                              ltype=cv2.CV_16U)
    if n < 2:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, width, height, area = (int(v) for v in stats[best])
    if area < min_area:
        return None
    return centroids[best], max(np.sqrt(area / np.pi), max(width, height) / 2.0), (x, y, width, height)


@numba.njit(cache=True, nogil=True)
def _bilinear(image, x, y):
    """Bilinear sample of a one-channel ``image`` (h, w) at (x, y), clamped to the border."""
    h, w = image.shape
    x = min(max(x, 0.0), w - 1.001)
    y = min(max(y, 0.0), h - 1.001)
    i, j = int(y), int(x)
    fy, fx = y - i, x - j
    top = (1 - fx) * image[i, j] + fx * image[i, j + 1]
    return top + fy * ((1 - fx) * image[i + 1, j] + fx * image[i + 1, j + 1] - top)


@numba.njit(cache=True, nogil=True)
def _bilinear3(image, x, y, out):
    """Bilinear sample into ``out`` (3,) of a colour ``image`` (h, w, 3) at an inside (x, y)."""
    i, j = int(y), int(x)
    fy, fx = y - i, x - j
    w00, w01, w10, w11 = (1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx
    for ch in range(3):
        out[ch] = (w00 * image[i, j, ch] + w01 * image[i, j + 1, ch]
                   + w10 * image[i + 1, j, ch] + w11 * image[i + 1, j + 1, ch])


@numba.njit(cache=True, nogil=True)
def _coverage_share(bgr, x, y, outer, diff, inv_contrast2, colour):
    """Where the colour at (x, y) lies between ``outer`` (0) and ``outer + diff`` (1)."""
    _bilinear3(bgr, x, y, colour)
    share = 0.0
    for ch in range(3):
        share += (colour[ch] - outer[ch]) * diff[ch]
    return share * inv_contrast2


@numba.njit(cache=True, nogil=True)
def _coarse_edge(smooth_half, hx, hy, dx, dy, r_start, r_stop):
    """First radius (half-resolution pixels) in [r_start, r_stop] at which the smoothed
    probability falls through one half along a ray, -1 if none: steps of 2 px, then 0.5 px
    inside the step that crossed, linear interpolation in the last one."""
    step, sub = 2.0, 0.5
    previous = _bilinear(smooth_half, hx + dx * r_start, hy + dy * r_start)
    if previous < 127.5:
        return -1.0
    r = r_start
    while r < r_stop:
        value = _bilinear(smooth_half, hx + dx * (r + step), hy + dy * (r + step))
        if value < 127.5:
            for _ in range(4):
                value = _bilinear(smooth_half, hx + dx * (r + sub), hy + dy * (r + sub))
                if value < 127.5:
                    return r + sub * (previous - 127.5) / max(previous - value, 1e-6)
                previous, r = value, r + sub
            return r  # rounding: the crossing is at the step's end
        previous, r = value, r + step
    return -1.0


@numba.njit(cache=True, nogil=True)
def _silhouette_kernel(smooth_half, bgr, origin_x, origin_y, width, height, cx, cy, radius,
                       dirs, window_px, min_contrast_dn, out):
    """Fills ``out`` (n, 3) with x, y, valid (1/0) per ray; see :func:`silhouette_points`."""
    hx, hy = (cx - 0.5) / 2.0, (cy - 0.5) / 2.0  # centre in half-resolution pixels
    fine_step = 0.25
    n_fine = int(2.0 * window_px / fine_step) + 1
    stride = 4 if (n_fine - 1) % 4 == 0 else 1  # fine samples per 1 px scan step
    crop_h, crop_w = bgr.shape[0], bgr.shape[1]
    inner, outer, diff, colour = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(dirs.shape[0]):
        dx, dy = dirs[k, 0], dirs[k, 1]
        out[k, 2] = 0.0
        coarse = 2.0 * _coarse_edge(smooth_half, hx, hy, dx, dy, 0.1 * radius, 0.8 * radius + 2.0)
        if coarse < 0:
            continue
        # the fine window in the colour crop's pixels; rays whose window leaves the crop are out
        x0, y0 = cx - origin_x + dx * (coarse - window_px), cy - origin_y + dy * (coarse - window_px)
        x1, y1 = x0 + dx * 2.0 * window_px, y0 + dy * 2.0 * window_px
        if not (0.0 <= min(x0, x1) and max(x0, x1) < crop_w - 1.001
                and 0.0 <= min(y0, y1) and max(y0, y1) < crop_h - 1.001):
            continue
        # inside and outside colour: the mean of the two samples at each end of the window
        _bilinear3(bgr, x0, y0, inner)
        _bilinear3(bgr, x0 + dx * fine_step, y0 + dy * fine_step, colour)
        for ch in range(3):
            inner[ch] = 0.5 * (inner[ch] + colour[ch])
        _bilinear3(bgr, x1, y1, outer)
        _bilinear3(bgr, x1 - dx * fine_step, y1 - dy * fine_step, colour)
        contrast2 = 0.0
        for ch in range(3):
            outer[ch] = 0.5 * (outer[ch] + colour[ch])
            diff[ch] = inner[ch] - outer[ch]
            contrast2 += diff[ch] * diff[ch]
        if contrast2 < min_contrast_dn * min_contrast_dn:
            continue
        inv_c2 = 1.0 / contrast2
        # the first fine sample below one half: scan every ``stride`` samples, then step in
        share_prev = _coverage_share(bgr, x0, y0, outer, diff, inv_c2, colour)
        if share_prev < 0.5:
            continue
        m_prev, found = 0, -1
        for m in range(stride, n_fine, stride):
            t = m * fine_step
            share = _coverage_share(bgr, x0 + dx * t, y0 + dy * t, outer, diff, inv_c2, colour)
            if share < 0.5:
                for mm in range(m_prev + 1, m + 1):
                    if mm < m:
                        tt = mm * fine_step
                        s = _coverage_share(bgr, x0 + dx * tt, y0 + dy * tt, outer, diff,
                                            inv_c2, colour)
                    else:
                        s = share
                    if s < 0.5:
                        found = mm - 1 + (share_prev - 0.5) / max(share_prev - s, 1e-9)
                        break
                    share_prev = s
                break
            m_prev, share_prev = m, share
        if found < 0:
            continue
        fine = coarse - window_px + found * fine_step
        x, y = cx + dx * fine, cy + dy * fine
        if 4.0 < x < width - 5.0 and 4.0 < y < height - 5.0:
            out[k, 0], out[k, 1], out[k, 2] = x, y, 1.0


@functools.lru_cache(maxsize=8)
def _directions(n: int) -> np.ndarray:
    """Unit image directions (n, 2) evenly around a circle."""
    angles = np.arange(n) * (2.0 * np.pi / n)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def silhouette_points(prob_half: np.ndarray, bgr: np.ndarray, origin: tuple[int, int],
                      size: tuple[int, int], centre: np.ndarray, radius: float, n_rays: int,
                      window_px: float = 4.0, min_contrast_dn: float = 12.0) -> np.ndarray:
    """Sub-pixel silhouette points (k, 2) along ``n_rays`` rays from a blob's ``centre`` (2,).

    Coordinates are full-resolution pixels of a region of ``size`` (width, height) whose
    probability map at half resolution is ``prob_half`` (pixel i centred at 2 i + 0.5);
    ``bgr`` (h, w, 3) is the colour of a crop of that region whose corner is at ``origin``
    (x, y). Coarse: where the smoothed probability first falls through one half, from 0.2 to
    1.6 radii. Fine: where the colour is half-way between the colours ``window_px`` inside and
    outside the coarse edge (projected on their difference, located to a quarter pixel) -- the
    50 % coverage point, free of the colour model's threshold. Points near the region's border
    (a cut silhouette), whose window leaves the crop, or with too little contrast are left out.
    Compiled: this walk along the rays is the detector's inner loop.
    """
    out = np.empty((n_rays, 3))
    _silhouette_kernel(cv2.blur(prob_half, (3, 3)), bgr, float(origin[0]), float(origin[1]),
                       float(size[0]), float(size[1]), float(centre[0]), float(centre[1]),
                       float(radius), _directions(n_rays), float(window_px),
                       float(min_contrast_dn), out)
    return out[out[:, 2] > 0, :2]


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
    blob = _largest_blob(prob_half, max(params.min_area_px // 4, 1))
    if blob is None:
        return None
    centre, radius = 2.0 * blob[0] + 0.5, 2.0 * blob[1]
    size = (c1 - c0, r1 - r0)
    crop = _crop_around(blob[2], int(np.ceil(params.edge_window_px)) + 8, *size)
    pts = silhouette_points(prob_half, colour_of(*crop), (crop[2], crop[0]), size, centre,
                            radius, params.n_rays, params.edge_window_px)
    if len(pts) < params.min_inlier_fraction * params.n_rays:
        return None
    rays = _pixel_rays(camera, pts + np.array([c0, r0], dtype=float))
    f = camera.camera_matrix[0, 0]
    fit = robust_sphere_fit(rays, radius_m, params.consensus_tol_px / f, params.trim_sigmas,
                            params.edge_noise_floor_px / f)
    if fit is None:
        return None
    c, keep, res, jac = fit
    dist = float(np.linalg.norm(c))
    rms_px = float(np.sqrt(np.mean(res**2)) * f / dist)
    if (keep.sum() < params.min_inlier_fraction * params.n_rays or rms_px > params.max_rms_px
            or not params.depth_range_m[0] <= dist <= params.depth_range_m[1] or c[2] <= 0):
        return None
    sigma_m = max(rms_px, params.edge_noise_floor_px) * dist / f
    dof = max(len(res) - 3, 1)
    cov = sigma_m**2 * len(res) / dof * np.linalg.inv(jac.T @ jac)
    # a uniform silhouette shift b (rad) moves the centre along the line of sight by
    # dD = D^2 cos(theta) / R * b, theta the cone's half angle
    half_angle = np.arcsin(min(radius_m / dist, 1.0))
    axis = c / dist
    shift = dist**2 * np.cos(half_angle) / radius_m * (params.edge_bias_px / f)
    cov = cov + shift**2 * np.outer(axis, axis)
    centre_px = _project_cam(camera, c)
    return BallView(c, cov, centre_px, float(f * half_angle), rms_px, int(keep.sum()))
