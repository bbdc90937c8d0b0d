"""Chessboard views with lens distortion and known corners, for calibration tests.

Each supersample of a pixel is undistorted into a ray, intersected with the board plane and
coloured; the samples of a pixel are averaged (anti-aliasing).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ballbal.vision.geometry import PinholeCamera, project, transform_points
from ballbal.vision.raycast import downsample, plane_hits, sample_rays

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
