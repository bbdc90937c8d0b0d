"""Find the ball in one camera image: colour probability, silhouette, sphere fit with known radius.

Steps, in a region of interest around the predicted position (the whole image when lost):

1. raw Bayer is demosaiced in the region only (full resolution, and one pixel per 2 x 2 cell);
   the colour model gives a probability map at half resolution;
2. the largest connected blob above 0.5 is the ball candidate;
3. sub-pixel silhouette points along rays from the blob's centroid: coarsely where the
   probability falls through 0.5, finely where the full-resolution colour is half-way between
   the ball's and the background's (the 50 % coverage point);
4. the points are undistorted into unit rays e_i; the cone through them (axis a, half angle
   theta: e_i . a = cos theta) is found by consensus of ray triplets, then by linear least
   squares on the agreeing rays, trimmed of rays that do not fit (a silhouette cut by the plate
   edge or the image border); the sphere of known radius R tangent to that cone has its centre
   at c = a R / sin(theta). The centre of a sphere's image is not the image of its centre; fitting
   the cone gives the centre itself, the cone's axis, and a depth from the cone's opening angle.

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
    c0, c1 = max(int(u - half) & ~1, 0), min(int(u + half + 2) & ~1, w)
    r0, r1 = max(int(v - half) & ~1, 0), min(int(v + half + 2) & ~1, h)
    if c1 - c0 < 8 or r1 - r0 < 8:
        return None
    return r0, r1, c0, c1


def _largest_blob(prob: np.ndarray, min_area: int):
    """Centroid (2,) and equivalent radius of the largest blob of ``prob`` (h, w) > 127."""
    _, mask = cv2.threshold(prob, 127, 1, cv2.THRESH_BINARY)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = stats[best, cv2.CC_STAT_AREA]
    if area < min_area:
        return None
    extent = max(stats[best, cv2.CC_STAT_WIDTH], stats[best, cv2.CC_STAT_HEIGHT]) / 2.0
    return centroids[best], max(np.sqrt(area / np.pi), extent)


@numba.njit(cache=True, nogil=True)
def _bilinear(image, x, y, channel):
    """Bilinear sample of ``image`` (h, w) or (h, w, c) at (x, y), clamped to the border."""
    h, w = image.shape[0], image.shape[1]
    x = min(max(x, 0.0), w - 1.001)
    y = min(max(y, 0.0), h - 1.001)
    i, j = int(y), int(x)
    fy, fx = y - i, x - j
    if image.ndim == 2:
        a, b = image[i, j], image[i, j + 1]
        c, d = image[i + 1, j], image[i + 1, j + 1]
    else:
        a, b = image[i, j, channel], image[i, j + 1, channel]
        c, d = image[i + 1, j, channel], image[i + 1, j + 1, channel]
    return (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)


@numba.njit(cache=True, nogil=True)
def _silhouette_kernel(smooth_half, bgr, cx, cy, radius, dirs, window_px, min_contrast_dn, out):
    """Fills ``out`` (n, 3) with x, y, valid (1/0) per ray; see :func:`silhouette_points`."""
    hx, hy = (cx - 0.5) / 2.0, (cy - 0.5) / 2.0  # centre in half-resolution pixels
    step, fine_step = 0.5, 0.25
    n_coarse = int((0.7 * radius + 2.0) / step)  # 0.2 to 1.6 radii, in half-resolution pixels
    n_fine = int(2.0 * window_px / fine_step) + 1
    h, w = bgr.shape[0], bgr.shape[1]
    colours = np.empty((n_fine, 3))
    for k in range(dirs.shape[0]):
        dx, dy = dirs[k, 0], dirs[k, 1]
        out[k, 2] = 0.0
        # coarse: the smoothed probability falls through one half
        r = 0.1 * radius
        previous = _bilinear(smooth_half, hx + dx * r, hy + dy * r, 0)
        if previous < 127.5:
            continue
        coarse = -1.0
        for _ in range(n_coarse):
            value = _bilinear(smooth_half, hx + dx * (r + step), hy + dy * (r + step), 0)
            if value < 127.5:
                coarse = 2.0 * (r + step * (previous - 127.5) / max(previous - value, 1e-6))
                break
            previous, r = value, r + step
        if coarse < 0:
            continue
        # fine: the colour half-way between inside and outside
        for m in range(n_fine):
            rr = coarse - window_px + m * fine_step
            for ch in range(3):
                colours[m, ch] = _bilinear(bgr, cx + dx * rr, cy + dy * rr, ch)
        contrast2 = 0.0
        diff = np.empty(3)
        for ch in range(3):
            diff[ch] = 0.5 * (colours[0, ch] + colours[1, ch] - colours[-1, ch] - colours[-2, ch])
            contrast2 += diff[ch] * diff[ch]
        if contrast2 < min_contrast_dn * min_contrast_dn:
            continue
        share_prev = 0.0
        for m in range(n_fine):
            share = 0.0
            for ch in range(3):
                outer = 0.5 * (colours[-1, ch] + colours[-2, ch])
                share += (colours[m, ch] - outer) * diff[ch]
            share /= contrast2
            if m == 0:
                if share < 0.5:
                    break
            elif share < 0.5:
                frac = (share_prev - 0.5) / max(share_prev - share, 1e-9)
                fine = coarse - window_px + (m - 1 + frac) * fine_step
                x, y = cx + dx * fine, cy + dy * fine
                if 4.0 < x < w - 5.0 and 4.0 < y < h - 5.0:
                    out[k, 0], out[k, 1], out[k, 2] = x, y, 1.0
                break
            share_prev = share


@functools.lru_cache(maxsize=8)
def _directions(n: int) -> np.ndarray:
    """Unit image directions (n, 2) evenly around a circle."""
    angles = np.arange(n) * (2.0 * np.pi / n)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def silhouette_points(prob_half: np.ndarray, bgr: np.ndarray, centre: np.ndarray,
                      radius: float, n_rays: int, window_px: float = 4.0,
                      min_contrast_dn: float = 12.0) -> np.ndarray:
    """Sub-pixel silhouette points (k, 2) along ``n_rays`` rays from a blob's ``centre`` (2,).

    ``centre`` and ``radius`` are in full-resolution pixels of ``bgr``; ``prob_half`` is the
    probability map at half resolution (see :func:`to_bgr`).
    Coarse: where the smoothed probability first falls through one half (bilinear samples
    every pixel from 0.2 to 1.6 radii). Fine: where the colour of ``bgr`` (h, w, 3) is
    half-way between the colours ``window_px`` inside and outside the coarse edge (projected on
    their difference; samples every quarter pixel) -- the 50 % coverage point, free of the
    colour model's threshold. Points near the border (a cut silhouette) or with too little
    contrast are left out. Compiled: this walk along the rays is the detector's inner loop.
    """
    out = np.empty((n_rays, 3))
    _silhouette_kernel(cv2.blur(prob_half, (3, 3)), bgr, float(centre[0]), float(centre[1]),
                       float(radius), _directions(n_rays), float(window_px),
                       float(min_contrast_dn), out)
    return out[out[:, 2] > 0, :2]


@numba.njit(cache=True, nogil=True)
def _consensus_kernel(rays, triplets, tol_rad, inliers):
    """Best hypothesis of :func:`consensus_cone`: fills ``inliers`` (n,), returns axis, half.

    The tips of unit rays on a cone around the origin lie on a circle: the normal of the plane
    through three tips is the axis, its distance from the origin the cosine of the half angle.
    """
    n = rays.shape[0]
    best_score, best = -(10**9), np.zeros(4)  # axis x, y, z, half angle
    for t in range(triplets.shape[0]):
        i0, i1, i2 = triplets[t, 0], triplets[t, 1], triplets[t, 2]
        px, py, pz = rays[i1, 0] - rays[i0, 0], rays[i1, 1] - rays[i0, 1], rays[i1, 2] - rays[i0, 2]
        qx, qy, qz = rays[i2, 0] - rays[i0, 0], rays[i2, 1] - rays[i0, 1], rays[i2, 2] - rays[i0, 2]
        ax, ay, az = py * qz - pz * qy, pz * qx - px * qz, px * qy - py * qx
        norm = max(np.sqrt(ax * ax + ay * ay + az * az), 1e-12)
        ax, ay, az = ax / norm, ay / norm, az / norm
        cos_half = ax * rays[i0, 0] + ay * rays[i0, 1] + az * rays[i0, 2]
        if cos_half < 0:
            ax, ay, az, cos_half = -ax, -ay, -az, -cos_half
        half = np.arccos(min(cos_half, 1.0))
        outer, inner = np.cos(half + tol_rad), np.cos(max(half - tol_rad, 0.0))
        score = 0
        for i in range(n):
            cosine = rays[i, 0] * ax + rays[i, 1] * ay + rays[i, 2] * az
            if cosine < outer:
                score -= 2
            elif cosine < inner:
                score += 1
        if score > best_score:
            best_score = score
            best[0], best[1], best[2], best[3] = ax, ay, az, half
    outer, inner = np.cos(best[3] + tol_rad), np.cos(max(best[3] - tol_rad, 0.0))
    for i in range(n):
        cosine = rays[i, 0] * best[0] + rays[i, 1] * best[1] + rays[i, 2] * best[2]
        inliers[i] = outer <= cosine < inner
    return best


@functools.lru_cache(maxsize=64)
def _triplets(n: int) -> np.ndarray:
    """Evenly spread index triplets (k, 3) into n rays ordered around a silhouette."""
    spacings = sorted({max(n // 8, 1), max(n // 5, 1), max(n // 3, 1)})
    i = np.arange(n)
    return np.concatenate([np.stack([i, (i + s) % n, (i + 2 * s) % n], axis=1) for s in spacings])


def consensus_cone(rays: np.ndarray, tol_rad: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Inlier mask (n,), axis (3,) and half angle of the cone most rays (n, 3) agree on.

    The rays are ordered around the silhouette. Hypotheses come from evenly spread triplets of
    rays (the cone through three rays is exact); a ray within ``tol_rad`` of a hypothesis' cone
    supports it, a ray inside it costs nothing (an occluder or the image border may cut the
    silhouette), a ray outside it counts twice against it. Compiled: every hypothesis meets
    every ray.
    """
    inliers = np.empty(len(rays), np.bool_)
    best = _consensus_kernel(np.ascontiguousarray(rays, dtype=np.float64),
                             _triplets(len(rays)), float(tol_rad), inliers)
    return inliers, best[:3], float(best[3])


def fit_cone(rays: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares cone (axis (3,), half angle) around the origin through unit rays (n, 3).

    On a cone e . a = cos(theta) for every ray e, linear in w = a / cos(theta): solve
    E w = 1 in the least-squares sense (the plane through the rays' tips on the unit sphere).
    """
    w = np.linalg.solve(rays.T @ rays, rays.sum(axis=0))
    norm = float(np.sqrt(w @ w))
    return w / norm, float(np.arccos(min(1.0 / norm, 1.0)))


def cone_residuals(c: np.ndarray, rays: np.ndarray, radius_m: float):
    """Residuals (n,) |c x e_i| - R in metres and their Jacobian (n, 3) at a centre c (3,).

    The Jacobian row is the unit vector from the ray towards c.
    """
    perp = c - (rays @ c)[:, None] * rays
    dist = np.sqrt(np.einsum("ij,ij->i", perp, perp))
    return dist - radius_m, perp / np.maximum(dist, 1e-12)[:, None]


def robust_sphere_fit(rays: np.ndarray, radius_m: float, tol_rad: float, trim_sigmas: float,
                      floor_rad: float):
    """Consensus cone, then least squares on its inliers, re-trimmed at ``trim_sigmas`` sigmas.

    Returns the sphere centre (3,) (on the cone's axis, at R / sin(theta)), the inlier mask
    (n,), and the residuals (k,) and Jacobian (k, 3) of :func:`cone_residuals` at the inliers;
    None with fewer than 6 inliers.
    """
    keep, axis, half = consensus_cone(rays, tol_rad)
    for _ in range(4):
        if keep.sum() < 6:
            return None
        axis, half = fit_cone(rays[keep])
        offset = np.arccos(np.clip(rays @ axis, -1.0, 1.0)) - half
        sigma = max(1.4826 * float(np.median(np.abs(offset[keep]))), floor_rad)
        new_keep = np.abs(offset) < trim_sigmas * sigma
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    if keep.sum() < 6:
        return None
    c = axis * radius_m / max(np.sin(half), 1e-9)
    res, jac = cone_residuals(c, rays[keep], radius_m)
    return c, keep, res, jac


def to_bgr(image: np.ndarray, bayer: bool) -> tuple[np.ndarray, np.ndarray]:
    """Full- and half-resolution BGR ((h, w, 3), (h / 2, w / 2, 3)) of a region of an image.

    ``image`` is a raw RGGB mosaic (h, w) with even h, w and an even offset, or BGR (h, w, 3).
    Half resolution takes one 2 x 2 Bayer cell per pixel (R, mean of the Gs, B), whose centre
    is at full-resolution coordinate 2 i + 0.5.
    """
    if bayer:
        if image.ndim != 2:
            raise ValueError(f"a Bayer image must be (h, w), got {image.shape}")
        h, w = image.shape[0] & ~1, image.shape[1] & ~1
        image = image[:h, :w]
        green = cv2.addWeighted(image[0::2, 1::2], 0.5, image[1::2, 0::2], 0.5, 0.0)
        half = cv2.merge([np.ascontiguousarray(image[1::2, 1::2]), green,
                          np.ascontiguousarray(image[0::2, 0::2])])
        return cv2.cvtColor(image, cv2.COLOR_BayerRGGB2BGR), half
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"a BGR image must be (h, w, 3), got {image.shape}")
    h, w = image.shape[0] & ~1, image.shape[1] & ~1
    image = image[:h, :w]
    return image, cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)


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
    bayer : ``image`` is raw RGGB (:data:`ballbal.vision.render.BAYER_PATTERN`); only the
        region of interest is demosaiced.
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
    r0, r1, c0, c1 = (0, h, 0, w) if roi is None else roi
    bgr, bgr_half = to_bgr(image[r0:r1, c0:c1], bayer)
    prob_half = model.probability_map(bgr_half)
    blob = _largest_blob(prob_half, max(params.min_area_px // 4, 1))
    if blob is None:
        return None
    pts = silhouette_points(prob_half, bgr, 2.0 * blob[0] + 0.5,
                            2.0 * blob[1], params.n_rays, params.edge_window_px)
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
