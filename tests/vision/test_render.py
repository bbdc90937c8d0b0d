"""Rendered images against their own truth: chessboard corners found by OpenCV, the virtual rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ballbal.vision.geometry import project
from ballbal.vision.render import (
    PLATE_HOME_WORLD,
    default_virtual_stereo_rig,
    render_chessboard,
)


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    return cv2.Rodrigues(np.array([rx, ry, rz]))[0]


def _board_in_front(camera, distance_m, angles, shift=(0.0, 0.0), pattern=(9, 6), square=0.03):
    """world_from_board (4, 4) of a board whose centre lies ``distance_m`` ahead of the camera."""
    cols, rows = pattern
    centre_board = np.array([(cols - 1) * square / 2, (rows - 1) * square / 2, 0.0])
    cam_from_board = np.eye(4)
    cam_from_board[:3, :3] = _rotation(*angles)
    cam_from_board[:3, 3] = np.array([shift[0], shift[1], distance_m]) - cam_from_board[:3, :3] @ centre_board
    return camera.world_from_cam @ cam_from_board


def _found_corners(image, pattern):
    found, corners = cv2.findChessboardCorners(image, pattern)
    assert found
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), criteria).reshape(-1, 2)


def _match_order(found, truth):
    """OpenCV may list the corners from either end; compare with the order that fits."""
    errors = [np.linalg.norm(f - truth, axis=1) for f in (found, found[::-1])]
    return min(errors, key=lambda e: e.mean())


@pytest.mark.parametrize(
    ("angles", "shift", "noise"),
    [((0.1, -0.2, 0.05), (0.0, 0.0), 0.0), ((-0.35, 0.3, 0.4), (0.08, -0.05), 2.0),
     ((0.5, 0.1, -0.3), (-0.1, 0.06), 1.0)],
)
def test_chessboard_corners_found_where_truth_says(angles, shift, noise):
    camera = default_virtual_stereo_rig()[0]
    pose = _board_in_front(camera, 0.7, angles, shift)
    view = render_chessboard(camera, pose, (9, 6), 0.03, noise_std_dn=noise,
                             rng=np.random.default_rng(1))
    assert view.image.shape == (493, 659) and view.image.dtype == np.uint8
    errors = _match_order(_found_corners(view.image, (9, 6)), view.corners_px)
    assert errors.mean() < 0.1
    assert errors.max() < 0.25


def test_distortion_moves_corners_like_opencv():
    camera = default_virtual_stereo_rig()[1]
    pose = _board_in_front(camera, 0.6, (0.2, 0.2, 0.0), (0.05, 0.03))
    view = render_chessboard(camera, pose, colour=True)
    rvec = cv2.Rodrigues((camera.cam_from_world @ pose)[:3, :3])[0]
    tvec = (camera.cam_from_world @ pose)[:3, 3]
    expected = cv2.projectPoints(view.board_points, rvec, tvec, camera.camera_matrix,
                                 camera.dist_coeffs)[0].reshape(-1, 2)
    np.testing.assert_allclose(view.corners_px, expected, atol=1e-6)
    assert view.image.shape == (493, 659, 3)
    gray = cv2.cvtColor(view.image, cv2.COLOR_BGR2GRAY)
    assert _match_order(_found_corners(gray, (9, 6)), view.corners_px).mean() < 0.15


def test_rig_looks_at_the_plate_from_about_1_5_m():
    left, right = default_virtual_stereo_rig()
    assert np.linalg.norm(left.centre_world - right.centre_world) == pytest.approx(0.45)
    for camera in (left, right):
        assert np.linalg.norm(camera.centre_world - PLATE_HOME_WORLD) == pytest.approx(1.49, abs=0.02)
        uv = project(camera, np.array([PLATE_HOME_WORLD]))[0]
        assert np.linalg.norm(uv - camera.camera_matrix[:2, 2]) < 1.0
    # the left camera's image x axis points at the right camera
    right_in_left = (left.cam_from_world @ np.append(right.centre_world, 1.0))[:3]
    assert right_in_left[0] > 0.4
