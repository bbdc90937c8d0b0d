"""Synthetic camera images with known truth: chessboards for calibration, the default virtual rig.

Every image is rendered by inverse mapping: each (super-)sample of a pixel is undistorted into a
ray (OpenCV's lens model, :func:`ballbal.vision.geometry.pixel_rays`), the ray is intersected with
the scene and coloured; supersampling averages the samples of a pixel (anti-aliasing). Pixel
centres sit at integer coordinates, as in OpenCV.

The virtual rig (:func:`default_virtual_stereo_rig`) fixes the frames used by tests and the
virtual cameras: W is the robot base frame, z up; the plate's home pose is
:data:`PLATE_HOME_WORLD` (0.6, 0, 0.5) m, level; both cameras stand about 1.5 m from it on the far
side (+x), 0.45 m apart along y, looking down at the plate centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ballbal.vision.geometry import PinholeCamera, look_at, pixel_rays, project, transform_points

#: Centre of the plate's top surface at the home pose, in W (m).
PLATE_HOME_WORLD = (0.6, 0.0, 0.5)
#: Image size of the Prosilica GC655C, (width, height) px.
GC655C_SIZE = (659, 493)


def world_from_plate_home() -> np.ndarray:
    """(4, 4) the level plate at :data:`PLATE_HOME_WORLD`."""
    out = np.eye(4)
    out[:3, 3] = PLATE_HOME_WORLD
    return out


def default_virtual_stereo_rig() -> tuple[PinholeCamera, PinholeCamera]:
    """The virtual GC655C pair (left, right): f ~ 850 px, mild distortion, baseline 0.45 m.

    The left camera is the one whose image x axis points towards the right camera. Both stand at
    x = 1.6 m, z = 1.6 m (1.49 m from the plate centre), y = -/+0.225 m, and look at the plate
    centre, so the plate (0.6 m wide) fills about half of each image.
    """
    target = np.array(PLATE_HOME_WORLD)
    left = PinholeCamera(
        camera_matrix=np.array([[852.0, 0.0, 331.4], [0.0, 851.0, 243.2], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([-0.12, 0.09, 4e-4, -3e-4, 0.0]),
        image_size=GC655C_SIZE,
        cam_from_world=look_at([1.6, -0.225, 1.6], target),
    )
    right = PinholeCamera(
        camera_matrix=np.array([[846.0, 0.0, 327.9], [0.0, 845.5, 248.1], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([-0.10, 0.07, -2e-4, 5e-4, 0.0]),
        image_size=GC655C_SIZE,
        cam_from_world=look_at([1.6, 0.225, 1.6], target),
    )
    return left, right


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


@dataclass(frozen=True)
class ChessboardImage:
    """A rendered chessboard view and its truth.

    Attributes
    ----------
    image : (height, width) uint8 gray, or (height, width, 3) BGR.
    corners_px : (cols * rows, 2) inner corners, row by row along the board's x axis.
    board_points : (cols * rows, 3) the same corners in the board frame (z = 0), metres.
    world_from_board : (4, 4) board pose.
    camera : the camera that took the view.
    """

    image: np.ndarray
    corners_px: np.ndarray
    board_points: np.ndarray
    world_from_board: np.ndarray
    camera: PinholeCamera


def chessboard_points(pattern: tuple[int, int], square_size_m: float) -> np.ndarray:
    """Inner corners (cols * rows, 3) in the board frame: (i s, j s, 0), i fastest."""
    cols, rows = pattern
    jj, ii = np.mgrid[0:rows, 0:cols]
    return np.stack([ii.ravel(), jj.ravel(), np.zeros(cols * rows)], axis=1) * square_size_m


def render_chessboard(
    camera: PinholeCamera,
    world_from_board: np.ndarray,
    pattern: tuple[int, int] = (9, 6),
    square_size_m: float = 0.03,
    *,
    margin_squares: float = 1.0,
    supersample: int = 3,
    black: float = 0.08,
    white: float = 0.92,
    background: float = 0.4,
    brightness: float = 1.0,
    noise_std_dn: float = 0.0,
    blur_sigma_px: float = 0.0,
    colour: bool = False,
    rng: np.random.Generator | None = None,
) -> ChessboardImage:
    """Render a flat chessboard seen by ``camera``.

    The board has ``pattern`` = (cols, rows) inner corners, so (cols + 1) x (rows + 1) squares of
    ``square_size_m``, framed by a white margin of ``margin_squares`` squares. The board frame has
    its origin at the first inner corner, x along a row, y along a column, z the board normal; the
    square touching the origin at +x, +y is black.

    Parameters
    ----------
    camera : the camera (intrinsics, distortion, ``cam_from_world``).
    world_from_board : (4, 4) board pose in W.
    pattern : inner corners (cols, rows).
    square_size_m : edge of a square, metres.
    margin_squares : white border width, in squares.
    supersample : samples per pixel along each axis (anti-aliasing).
    black, white, background : reflectances in [0, 1] of the squares and of the space behind.
    brightness : factor on all reflectances (lighting).
    noise_std_dn : Gaussian sensor noise, digital numbers (0..255); needs ``rng``.
    blur_sigma_px : Gaussian blur (defocus), pixels; 0 for none.
    colour : BGR (three equal channels) instead of gray.
    rng : seeded generator for the noise.
    """
    if square_size_m <= 0:
        raise ValueError(f"square_size_m must be > 0, got {square_size_m}")
    if noise_std_dn > 0 and rng is None:
        raise ValueError("noise_std_dn > 0 needs a seeded rng")
    cols, rows = pattern
    rays = sample_rays(camera, supersample)
    cam_from_board = camera.cam_from_world @ world_from_board
    x, y, depth = plane_hits(rays, cam_from_board)
    i = np.floor(x / square_size_m)
    j = np.floor(y / square_size_m)
    on_squares = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
    m = margin_squares * square_size_m
    on_board = (
        np.isfinite(depth)
        & (x >= -square_size_m - m) & (x <= cols * square_size_m + m)
        & (y >= -square_size_m - m) & (y <= rows * square_size_m + m)
    )
    black_square = on_squares & ((i + j) % 2 == 0)
    value = np.where(on_board, np.where(black_square, black, white), background)
    image = downsample(value.astype(np.float32), supersample) * (255.0 * brightness)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if noise_std_dn > 0:
        image = image + rng.normal(0.0, noise_std_dn, image.shape).astype(np.float32)
    image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    if colour:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    board_points = chessboard_points(pattern, square_size_m)
    corners = project(camera, transform_points(world_from_board, board_points))
    return ChessboardImage(image, corners, board_points, np.array(world_from_board, float), camera)
