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


# --- ball scenes -----------------------------------------------------------------------------

from ballbal.vision.geometry import transform_points  # noqa: E402
from ballbal.vision.render import (  # noqa: E402
    BallScene,
    SceneLook,
    clutter_texture,
    world_from_plate_home,
)
from ballbal.vision.scene_samples import random_placement  # noqa: E402

RADIUS = 0.122


@pytest.fixture(scope="module")
def quiet_scene():
    camera = default_virtual_stereo_rig()[0]
    look = SceneLook(noise_std_dn=0.0, clutter_count=0)
    return camera, BallScene(camera, look, clutter_texture(look, np.random.default_rng(0)),
                             np.random.default_rng(1))


def _limb_pixels(camera, ball_world, scale=1.0, n=24):
    """Pixels (n, 2) of the sphere's limb seen from the camera, the cone scaled by ``scale``."""
    c = transform_points(camera.cam_from_world, ball_world[None])[0]
    d = np.linalg.norm(c)
    axis = c / d
    half = np.arcsin(RADIUS / d) * scale
    u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rays = np.cos(half) * axis + np.sin(half) * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    return project(camera, transform_points(camera.world_from_cam, rays))


def _sample(image, uv):
    return cv2.remap(image.astype(np.float32), uv[:, 0:1].astype(np.float32),
                     uv[:, 1:2].astype(np.float32), cv2.INTER_LINEAR)[:, 0]


def test_ball_silhouette_is_where_the_tangent_cone_projects(quiet_scene):
    camera, _ = quiet_scene
    flat = SceneLook(noise_std_dn=0.0, clutter_count=0, ambient=1.0, diffuse=0.0)
    scene = BallScene(camera, flat, clutter_texture(flat, np.random.default_rng(0)),
                      np.random.default_rng(1))
    ball = np.array([0.7, 0.12, 0.5 + RADIUS])
    image = scene.render(ball, world_from_plate_home(), RADIUS, bayer=False).image
    inside = _sample(image, _limb_pixels(camera, ball, 0.96))
    outside = _sample(image, _limb_pixels(camera, ball, 1.04))
    on_limb = _sample(image, _limb_pixels(camera, ball, 1.0))
    # red channel: the ball's is far above the plate's; at the limb, half-way (coverage 1/2)
    share = (on_limb[:, 2] - outside[:, 2]) / (inside[:, 2] - outside[:, 2])
    assert np.median(np.abs(share - 0.5)) < 0.05  # the plate checker behind perturbs a few
    assert np.all(np.abs(share - 0.5) < 0.25)
    assert np.all(inside[:, 2] > outside[:, 2] + 30)


def test_plate_edge_is_where_projection_puts_it(quiet_scene):
    camera, scene = quiet_scene
    plate = world_from_plate_home()
    image = scene.render(None, plate, RADIUS, bayer=False).image[..., 1]
    edge = transform_points(plate, np.array([[0.3, y, 0.0] for y in np.linspace(-0.2, 0.2, 9)]))
    inward = transform_points(plate, np.array([[0.29, y, 0.0] for y in np.linspace(-0.2, 0.2, 9)]))
    outward = transform_points(plate, np.array([[0.31, y, 0.0] for y in np.linspace(-0.2, 0.2, 9)]))
    values = [_sample(image, project(camera, p)) for p in (inward, edge, outward)]
    assert np.all(np.abs(values[0] - values[2]) > 20)
    share = (values[1] - values[2]) / (values[0] - values[2])
    assert np.all(np.abs(share - 0.5) < 0.25)


def test_plate_hides_a_ball_behind_its_edge(quiet_scene):
    camera, scene = quiet_scene
    plate = world_from_plate_home()
    below = np.deg2rad(45.0)  # touching the far edge, 45 degrees below the surface
    ball = transform_points(plate, np.array([[-0.3 - RADIUS * np.cos(below), 0.0,
                                              -RADIUS * np.sin(below)]]))[0]
    with_ball = scene.render(ball, plate, RADIUS, bayer=False).image.astype(int)
    without = scene.render(None, plate, RADIUS, bayer=False).image.astype(int)
    on_plate = project(camera, transform_points(plate, np.array([[-0.29, 0.0, 0.0]])))[0]
    u, v = np.rint(on_plate).astype(int)
    np.testing.assert_array_equal(with_ball[v, u], without[v, u])  # plate in front
    top = project(camera, ball[None] + [0.0, 0.0, 0.9 * RADIUS])[0]
    u, v = np.rint(top).astype(int)
    assert with_ball[v, u, 2] - without[v, u, 2] > 40  # the ball's top shows


def test_bayer_is_the_rggb_sampling_of_bgr(quiet_scene):
    _, scene = quiet_scene
    ball, plate = random_placement(np.random.default_rng(4), RADIUS, occluded=False)
    bgr = scene.render(ball, plate, RADIUS, bayer=False).image
    raw = scene.render(ball, plate, RADIUS, bayer=True).image
    assert raw.shape == bgr.shape[:2]
    np.testing.assert_array_equal(raw[0::2, 0::2], bgr[0::2, 0::2, 2])
    np.testing.assert_array_equal(raw[1::2, 1::2], bgr[1::2, 1::2, 0])
    np.testing.assert_array_equal(raw[0::2, 1::2], bgr[0::2, 1::2, 1])


def test_brightness_scales_the_image_and_motion_blur_smears_the_ball(quiet_scene):
    camera, scene = quiet_scene
    ball = np.array([0.6, 0.0, 0.5 + RADIUS])
    plate = world_from_plate_home()
    base = scene.render(ball, plate, RADIUS, bayer=False).image.astype(float)
    dim = scene.render(ball, plate, RADIUS, bayer=False, brightness=0.7).image.astype(float)
    lit = base > 20
    assert np.median(dim[lit] / base[lit]) == pytest.approx(0.7, abs=0.02)
    blurred = scene.render(ball, plate, RADIUS, bayer=False, velocity_world=[0.0, 2.0, 0.0],
                           exposure_s=0.02).image
    mask_sharp = base[..., 2] - base[..., 0] > 15  # any coverage at all
    mask_blur = blurred[..., 2].astype(int) - blurred[..., 0] > 15
    width = lambda m: np.ptp(np.nonzero(m.any(axis=0))[0])  # noqa: E731
    extent = camera.camera_matrix[0, 0] * 0.04 / 1.5  # 4 cm of travel at 1.5 m, in pixels
    assert width(mask_blur) > width(mask_sharp) + 0.5 * extent


def test_same_seeds_same_images():
    camera = default_virtual_stereo_rig()[1]
    look = SceneLook()
    images = []
    for _ in range(2):
        scene = BallScene(camera, look, clutter_texture(look, np.random.default_rng(5)),
                          np.random.default_rng(6))
        ball, plate = random_placement(np.random.default_rng(7), RADIUS, occluded=True)
        images.append(scene.render(ball, plate, RADIUS).image)
    np.testing.assert_array_equal(images[0], images[1])
