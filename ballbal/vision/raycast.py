"""Rays through pixels and what they hit: the shared machinery of ballbal's renderers.

Pixel centres sit at integer coordinates, as in OpenCV. Rays are unit vectors in the camera
frame with lens distortion removed (:func:`ballbal.vision.geometry.pixel_rays`).
"""

from __future__ import annotations

import numpy as np

from ballbal.vision.geometry import PinholeCamera, pixel_rays

_RAY_CACHE: dict[tuple, np.ndarray] = {}


def sample_rays(camera: PinholeCamera, supersample: int) -> np.ndarray:
    """Unit rays (height * s, width * s, 3) float32 in the camera frame, s = ``supersample``.

    Sample (i, j) of pixel (u, v) lies at (u + (j + 0.5) / s - 0.5, v + (i + 0.5) / s - 0.5).
    Cached per intrinsics, so repeated renders of one camera only pay for the scene.
    """
    key = (camera.camera_matrix.tobytes(), camera.dist_coeffs.tobytes(), camera.image_size,
           supersample)
    if key not in _RAY_CACHE:
        width, height = camera.image_size
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        us = (np.arange(width)[:, None] + offsets[None, :]).reshape(-1)
        vs = (np.arange(height)[:, None] + offsets[None, :]).reshape(-1)
        uu, vv = np.meshgrid(us, vs)
        rays = pixel_rays(camera, np.stack([uu.ravel(), vv.ravel()], axis=1))
        if len(_RAY_CACHE) >= 4:
            _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
        _RAY_CACHE[key] = rays.astype(np.float32).reshape(len(vs), len(us), 3)
    return _RAY_CACHE[key]


def downsample(samples: np.ndarray, supersample: int) -> np.ndarray:
    """Box-average supersampled values (h * s, w * s, ...) to pixels (h, w, ...)."""
    h, w = samples.shape[0] // supersample, samples.shape[1] // supersample
    shaped = samples.reshape(h, supersample, w, supersample, *samples.shape[2:])
    return shaped.mean(axis=(1, 3))


def plane_hits(rays_cam: np.ndarray, cam_from_plane: np.ndarray) -> tuple[np.ndarray, ...]:
    """Where rays (..., 3) from the camera centre meet the z = 0 plane of a frame.

    Returns
    -------
    x, y : (...) plane coordinates of the hits, metres.
    depth : (...) ray parameter t of the hit (distance, the rays being unit); inf when the
        plane is behind the camera or parallel to the ray.
    """
    rot, origin = cam_from_plane[:3, :3].astype(np.float32), cam_from_plane[:3, 3]
    along = rays_cam @ rot  # components of each ray along the plane's axes
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.float32(origin @ rot[:, 2]) / along[..., 2]
    depth = np.where(depth > 0, depth, np.inf).astype(np.float32)
    finite = np.where(np.isfinite(depth), depth, 0.0)
    o = origin @ rot
    return finite * along[..., 0] - o[0], finite * along[..., 1] - o[1], depth


def edge_coverage(signed: np.ndarray) -> np.ndarray:
    """Analytic anti-aliasing: area fraction (h, w) inside an edge from its signed function.

    ``signed`` (h, w) is negative inside; divided by its gradient per pixel it becomes the signed
    distance in pixels, and a box filter of one pixel over a straight edge gives the ramp below.
    """
    gy, gx = np.gradient(signed)
    scale = np.maximum(np.hypot(gx, gy), 1e-12)
    return np.clip(0.5 - signed / scale, 0.0, 1.0)
