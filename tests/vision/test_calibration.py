"""Calibration against real chessboard pairs, and system calibration against synthetic truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballbal.errors import UserError
from ballbal.vision import calibration as cal
from ballbal.vision import system_calibration as syscal
from ballbal.vision.geometry import PinholeCamera, project
from chessboard_data import image_paths
from rig_scenes import rig_over_plate

BOARD = cal.Chessboard((9, 6), 1.0)  # the square size of these images is unknown: 1 unit


@pytest.fixture(scope="module")
def views():
    """Board views of the 14 real pairs: (left views, right views, image size)."""
    left, size = cal.detect_boards(image_paths("left"), BOARD)
    right, size_right = cal.detect_boards(image_paths("right"), BOARD)
    assert size == size_right == (640, 480)
    return left, right, size


@pytest.fixture(scope="module")
def stereo(views):
    left, right, size = views
    return cal.calibrate_stereo(left, right, BOARD, size)


def test_real_pairs_meet_the_accuracy_targets(stereo):
    assert stereo.left.rms_px <= 0.5
    assert stereo.right.rms_px <= 0.5
    assert stereo.rms_px <= 0.5
    assert stereo.mean_vertical_disparity_px <= 0.3
    # Triangulated neighbouring corners lie one square apart: on average and edge by edge (RMS).
    assert abs(np.mean(stereo.spacing_error)) < 0.01
    assert np.sqrt(np.mean(stereo.spacing_error ** 2)) < 0.01
    assert stereo.spacing_error.shape == (14 * (8 * 6 + 9 * 5),)


def test_real_pairs_geometry_is_plausible(stereo):
    # A horizontal rig, cameras nearly parallel: the right camera sits along -x of the left's
    # frame (points shift left in the right image), a few squares away.
    t = stereo.right_from_left[:3, 3]
    assert t[0] < 0 and abs(t[1]) < 0.05 * abs(t[0]) and abs(t[2]) < 0.05 * abs(t[0])
    assert np.degrees(Rotation.from_matrix(stereo.right_from_left[:3, :3]).magnitude()) < 5.0
    assert stereo.per_pair_rms_px.shape == (14, 2)
    assert stereo.left.per_view_rms_px.shape == (14,)
    assert not stereo.flagged and not stereo.left.flagged and not stereo.right.flagged
    left_cam, right_cam = stereo.cameras()
    assert np.allclose(right_cam.cam_from_world, stereo.right_from_left)
    assert np.allclose(left_cam.cam_from_world, np.eye(4))


def test_subpixel_window_suits_the_square_size(views):
    left, _, _ = views
    windows = {v.window_px for v in left}
    # The squares are 32-46 px here, so a fifth of one: 6-9 px, well under the usual 11.
    assert windows <= set(range(5, 10))


def test_fixed_large_window_fits_worse(views, monkeypatch):
    """The 11 x 11 half-window of OpenCV's sample pulls corners near the outer edge off."""
    left, _, size = views
    chosen = cal.calibrate_intrinsics(left, BOARD, size).rms_px
    gray = cal.read_gray(image_paths("left")[1])
    view = cal.find_board(gray, BOARD, "left02.jpg")
    monkeypatch.setattr(cal, "_SUBPIX_HALF_WINDOW_RANGE_PX", (11, 11))
    wide = cal.find_board(gray, BOARD, "left02.jpg")
    assert wide.window_px == 11 and view.window_px < 11
    swapped = [wide if v.name == "left02.jpg" else v for v in left]
    assert cal.calibrate_intrinsics(swapped, BOARD, size).per_view_rms_px[1] > 1.5 * chosen


def test_a_spoiled_view_is_flagged_and_left_out(views):
    left, _, size = views
    rng = np.random.default_rng(3)
    bad = cal.BoardView("bad.jpg", left[4].corners_px + rng.normal(0.0, 3.0, (54, 2)), 7)
    spoiled = left[:4] + [bad] + left[5:]
    result = cal.calibrate_intrinsics(spoiled, BOARD, size)
    assert result.flagged == ("bad.jpg",)
    assert result.in_fit == tuple(i != 4 for i in range(14))
    assert result.rms_px <= 0.25  # the refit without it is as good as the clean fit
    assert result.per_view_rms_px[4] > 2.0  # still reported, under the final model


def test_too_few_views(views):
    left, _, size = views
    with pytest.raises(UserError, match="2 usable chessboard view"):
        cal.calibrate_intrinsics(left[:2], BOARD, size, what="left camera")


def test_bad_images(tmp_path):
    text = tmp_path / "notes.jpg"
    text.write_text("not an image")
    with pytest.raises(UserError, match="notes.jpg: not a readable image"):
        cal.read_gray(text)
    with pytest.raises(UserError, match="no such image file"):
        cal.read_gray(tmp_path / "missing.png")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(UserError, match=r"empty.png: not a readable image \(empty file\)"):
        cal.read_gray(empty)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    with pytest.raises(UserError, match="blank.png: no 9x6 chessboard found"):
        cal.detect_boards([blank], BOARD)
    views, _ = cal.detect_boards([blank], BOARD, skip_missing=True)
    assert views == [None]
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((240, 320), 128, np.uint8))
    with pytest.raises(UserError, match="image size 320x240 differs from 640x480"):
        cal.detect_boards([blank, small], BOARD, skip_missing=True)


@pytest.mark.parametrize("extension", [".png", ".tiff", ".bmp"])
def test_cut_short_images_say_so_and_nothing_else(tmp_path, capfd, extension):
    """libpng and libtiff write to the process's stderr; that never reaches the terminal."""
    data = cv2.imencode(extension, np.full((48, 64), 90, np.uint8))[1].tobytes()
    cut = tmp_path / f"cut{extension}"
    cut.write_bytes(data[: len(data) // 2])
    kind = {".png": "PNG", ".tiff": "TIFF", ".bmp": "BMP"}[extension]
    with pytest.raises(UserError, match=rf"cut{extension}: not a readable image \({kind} data broken "
                                        rf"or cut short after {len(data) // 2} bytes"):
        cal.read_gray(cut)
    assert capfd.readouterr().err == ""


def test_raw_bayer_images(tmp_path):
    """A raw RGGB mosaic (as the GC655C delivers) is demosaiced before the board search."""
    from ballbal.vision.render import default_virtual_stereo_rig, render_chessboard

    camera, _ = default_virtual_stereo_rig()
    board = cal.Chessboard((9, 6), 0.05)
    pose = np.eye(4)
    pose[:3, :3] = camera.world_from_cam[:3, :3]
    pose[:3, 3] = camera.centre_world + camera.world_from_cam[:3, :3] @ [-0.2, -0.125, 1.0]
    shot = render_chessboard(camera, pose, board.inner_corners, board.square_size, supersample=2,
                             colour=True)
    mosaic = np.zeros(shot.image.shape[:2], np.uint8)
    for (row, col), channel in zip([(0, 0), (0, 1), (1, 0), (1, 1)], [2, 1, 1, 0]):  # R G / G B
        mosaic[row::2, col::2] = shot.image[row::2, col::2, channel]
    raw = tmp_path / "raw.png"
    cv2.imwrite(str(raw), mosaic)
    view = cal.find_board(cal.read_gray(raw, bayer="RGGB"), board)
    assert view is not None
    assert np.sqrt(np.mean(np.sum((view.corners_px - shot.corners_px) ** 2, axis=1))) < 0.3
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), shot.image)
    with pytest.raises(UserError, match="colour.png: a raw RGGB mosaic must be one 8-bit channel, got 3"):
        cal.read_gray(colour, bayer="RGGB")
    with pytest.raises(UserError, match="Bayer pattern 'RGB'"):
        cal.read_gray(raw, bayer="RGB")


def test_board_needs_a_real_square_size():
    with pytest.raises(UserError, match="positive length in metres"):
        cal.Chessboard((9, 6), 0.0)
    assert cal.Chessboard((9, 6), 0.025).points[1, 0] == pytest.approx(0.025)


# --- system calibration on synthetic data --------------------------------------------------------

@pytest.fixture(scope="module")
def marker_scene():
    """A rig 1.5 m from the plate and a marker on the plate at 40 random robot poses."""
    plate = np.array([0.6, 0.0, 0.5])
    left, right = rig_over_plate(plate)
    rng = np.random.default_rng(7)
    poses = np.column_stack([
        plate + rng.uniform([-0.15, -0.15, -0.1], [0.15, 0.15, 0.1], (40, 3)),
        rng.uniform(-0.2, 0.2, (40, 2)),
    ])
    p_world = syscal.marker_positions_world(poses, [0.05, -0.03, 0.01])
    return left, right, p_world


def _rotation_error_deg(a_from_b: np.ndarray, c_from_b: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(a_from_b[:3, :3] @ c_from_b[:3, :3].T).magnitude()))


def test_marker_positions_follow_the_plate_pose():
    # alpha_y > 0 lowers the plate's +x edge: a marker at +x in P goes down in W.
    p = syscal.marker_positions_world(np.array([[0.0, 0.0, 0.5, 0.0, 0.1]]), [0.2, 0.0, 0.0])
    assert p[0, 2] == pytest.approx(0.5 - 0.2 * np.sin(0.1))
    # alpha_x > 0 raises the +y edge.
    p = syscal.marker_positions_world(np.array([[0.0, 0.0, 0.5, 0.1, 0.0]]), [0.0, 0.2, 0.0])
    assert p[0, 2] == pytest.approx(0.5 + 0.2 * np.sin(0.1))


def test_system_calibration_recovers_the_rig_pose(marker_scene):
    left, right, p_world = marker_scene
    # The stereo calibration knows the rig only up to its pose: W = the left camera.
    right_from_left = right.cam_from_world @ left.world_from_cam
    rig_left = PinholeCamera(left.camera_matrix, left.dist_coeffs, left.image_size, np.eye(4))
    rig_right = PinholeCamera(right.camera_matrix, right.dist_coeffs, right.image_size, right_from_left)
    result = syscal.calibrate_system(rig_left, rig_right, project(left, p_world),
                                  project(right, p_world), p_world)
    assert np.linalg.norm(result.cam_left_from_world[:3, 3] - left.cam_from_world[:3, 3]) < 1e-3
    assert np.linalg.norm(result.cam_right_from_world[:3, 3] - right.cam_from_world[:3, 3]) < 1e-3
    assert _rotation_error_deg(result.cam_left_from_world, left.cam_from_world) < 0.1
    assert result.rms_px < 1e-6
    assert result.residuals_px.shape == (40, 2, 2)
    assert result.point_error.max() < 1e-6


def test_system_calibration_reports_residuals_of_noisy_data(marker_scene):
    left, right, p_world = marker_scene
    rng = np.random.default_rng(11)
    noise_px = 0.3
    uv_l = project(left, p_world) + rng.normal(0.0, noise_px, (40, 2))
    uv_r = project(right, p_world) + rng.normal(0.0, noise_px, (40, 2))
    result = syscal.calibrate_system(left, right, uv_l, uv_r, p_world)
    # 160 residuals minus 6 parameters: the RMS is close to the pixel noise.
    assert 0.7 * noise_px < result.rms_px < 1.1 * noise_px
    assert result.max_px > result.rms_px
    assert np.linalg.norm(result.cam_left_from_world[:3, 3] - left.cam_from_world[:3, 3]) < 5e-3
    assert _rotation_error_deg(result.cam_left_from_world, left.cam_from_world) < 0.3
    # 0.3 px at 1.5 m, f = 850 px, baseline 0.45 m: ~0.5 mm across, Z^2 sigma / (f B) ~ 2.5 mm deep.
    assert 1e-3 < np.sqrt(np.mean(result.point_error ** 2)) < 4e-3


def test_system_calibration_fits_the_marker_on_the_plate(marker_scene):
    """The marker's place on the plate need not be known: tilted poses determine it."""
    left, right, _ = marker_scene
    rng = np.random.default_rng(2)
    poses = np.column_stack([np.add([0.6, 0.0, 0.5], rng.uniform(-0.1, 0.1, (30, 3))),
                             rng.uniform(-0.25, 0.25, (30, 2))])
    marker = np.array([0.05, -0.03, 0.01])
    p_world = syscal.marker_positions_world(poses, marker)
    uv_l, uv_r = project(left, p_world), project(right, p_world)
    result = syscal.calibrate_system(left, right, uv_l, uv_r, plate_poses=poses,
                                  marker_in_plate=(0.0, 0.0, 0.0), fit_marker=True)
    assert np.linalg.norm(result.marker_in_plate - marker) < 1e-6
    assert np.linalg.norm(result.cam_left_from_world[:3, 3] - left.cam_from_world[:3, 3]) < 1e-6
    # Without fitting, the wrong marker guess shows up in the residuals (cm on the plate, px here):
    # most observations are gross errors at 0.5 px of noise, and the fit is refused.
    with pytest.raises(UserError, match=r"of 60 image observations are more than 4.3 sigma off"):
        syscal.calibrate_system(left, right, uv_l, uv_r, plate_poses=poses)
    wrong = syscal.calibrate_system(left, right, uv_l, uv_r, plate_poses=poses, robust=False)
    assert wrong.rms_px > 1.0 and wrong.point_error.max() > 0.01
    assert "residuals larger than noise of 0.5 px" in wrong.chi2_verdict
    # Level poses cannot tell the marker's offset from the rig's position.
    level = poses.copy()
    level[:, 3:] = 0.0
    p_level = syscal.marker_positions_world(level, marker)
    with pytest.raises(UserError, match="tilt the plate about both axes"):
        syscal.calibrate_system(left, right, project(left, p_level), project(right, p_level),
                             plate_poses=level, fit_marker=True)


def test_system_calibration_rejects_degenerate_input(marker_scene):
    left, right, p_world = marker_scene
    line = np.outer(np.linspace(0, 0.2, 6), [1.0, 0.0, 0.0]) + [0.6, 0.0, 0.5]
    with pytest.raises(UserError, match="lie on a line"):
        syscal.calibrate_system(left, right, project(left, line), project(right, line), line)
    with pytest.raises(UserError, match="need at least 4"):
        syscal.calibrate_system(left, right, project(left, p_world[:3]), project(right, p_world[:3]),
                             p_world[:3])


# --- rendered chessboards with known truth -------------------------------------------------------

def _boards_facing_the_rig(left, right, board: cal.Chessboard, n: int, rng) -> list[np.ndarray]:
    """``n`` board poses (4, 4) 0.9-1.4 m in front of the rig, tilted up to ~30 deg, spread over
    the common field of view."""
    from ballbal.vision.render import PLATE_HOME_WORLD

    mid = 0.5 * (left.centre_world + right.centre_world)
    view = np.subtract(PLATE_HOME_WORLD, mid)
    view /= np.linalg.norm(view)
    side = np.cross(view, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, view)
    cols, rows = board.inner_corners
    centre_board = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * board.square_size
    poses = []
    for _ in range(n):
        distance = rng.uniform(0.9, 1.4)
        target = mid + distance * (view + rng.uniform(-0.12, 0.12) * side + rng.uniform(-0.08, 0.08) * up)
        normal = target - mid
        normal /= np.linalg.norm(normal)
        x = np.cross([0.0, 0.0, 1.0], normal)
        x /= np.linalg.norm(x)
        rot = np.column_stack([x, np.cross(normal, x), normal]) @ Rotation.from_rotvec(
            rng.uniform(-0.5, 0.5, 3) * [1.0, 1.0, 0.3]).as_matrix()
        pose = np.eye(4)
        pose[:3, :3] = rot
        pose[:3, 3] = target - rot @ centre_board
        poses.append(pose)
    return poses


@pytest.fixture(scope="module")
def rendered():
    """Rendered stereo views (sensor noise 2 DN) of a 9x6 board of 5 cm squares by the virtual
    rig, and the stereo calibration from the (at least 9 of 11) pairs where both find the board."""
    from ballbal.vision.render import default_virtual_stereo_rig, render_chessboard

    left, right = default_virtual_stereo_rig()
    board = cal.Chessboard((9, 6), 0.05)
    rng = np.random.default_rng(1)
    pairs = []
    for i, pose in enumerate(_boards_facing_the_rig(left, right, board, 11, rng)):
        shots = [render_chessboard(camera, pose, board.inner_corners, board.square_size,
                                   supersample=2, noise_std_dn=2.0, rng=rng) for camera in (left, right)]
        found = [cal.find_board(shot.image, board, f"{side}{i:02d}")
                 for shot, side in zip(shots, ("left", "right"))]
        if None not in found:
            pairs.append(found)
    assert len(pairs) >= 9, f"the board was found in only {len(pairs)} of 11 rendered pairs"
    result = cal.calibrate_stereo([a for a, _ in pairs], [b for _, b in pairs], board, left.image_size)
    return left, right, result


def test_rendered_views_recover_focal_length_and_baseline(rendered):
    left, right, result = rendered
    for truth, fit in ((left, result.left), (right, result.right)):
        for axis in (0, 1):
            f_true = truth.camera_matrix[axis, axis]
            assert abs(fit.camera_matrix[axis, axis] / f_true - 1.0) < 0.005
    right_from_left = right.cam_from_world @ left.world_from_cam
    assert abs(result.baseline - np.linalg.norm(right_from_left[:3, 3])) < 1e-3
    assert np.linalg.norm(result.right_from_left[:3, 3] - right_from_left[:3, 3]) < 5e-3
    assert _rotation_error_deg(result.right_from_left, right_from_left) < 0.3  # ~ c_x error / f
    assert result.rms_px < 0.3


def test_a_pair_not_taken_at_one_instant_is_flagged(views, stereo):
    """Each view fits its camera, but left05 with right06 is not a stereo pair."""
    left, right, size = views
    mixed = right[:4] + [right[5]] + right[5:]
    result = cal.calibrate_stereo(left, mixed, BOARD, size)
    assert result.flagged == ("left05.jpg|right06.jpg",)
    assert result.per_pair_rms_px[4, 1] > 10 * np.median(result.per_pair_rms_px[:, 1])
    assert np.allclose(result.right_from_left[:3, 3], stereo.right_from_left[:3, 3], atol=0.02)
    assert result.rms_px <= 0.3


def test_a_view_flagged_by_its_camera_stays_out_of_the_stereo_fit(views):
    left, right, size = views
    rng = np.random.default_rng(4)
    bad = cal.BoardView("bad.jpg", left[2].corners_px + rng.normal(0.0, 3.0, (54, 2)), 7)
    result = cal.calibrate_stereo(left[:2] + [bad] + left[3:], right, BOARD, size)
    assert result.left.flagged == ("bad.jpg",)
    assert result.flagged == ("bad.jpg|right03.jpg",)
    assert result.rms_px <= 0.3


# --- boards listed from opposite ends by the two cameras -----------------------------------------

def _relisted(view: cal.BoardView) -> cal.BoardView:
    """The view with its corners listed from the board's other end (the board turned 180 deg)."""
    return cal.BoardView(view.name, view.corners_px[::-1].copy(), view.window_px)


def test_a_pair_seen_turned_in_one_camera_is_kept(views, stereo):
    """right07's corners listed from the other end: the pair's RMS was 184 px and it was dropped;
    its corners are relisted and it fits like the others."""
    left, right, size = views
    turned = right[:6] + [_relisted(right[6])] + right[7:]
    result = cal.calibrate_stereo(left, turned, BOARD, size)
    assert result.reordered == ("left07.jpg|right07.jpg",)
    assert not result.flagged
    assert result.per_pair_rms_px[6].max() < 0.5
    assert result.rms_px == pytest.approx(stereo.rms_px, rel=1e-6)
    assert np.allclose(result.right_from_left, stereo.right_from_left, atol=1e-6)
    # Every right view turned: the other order is the consistent one, for all pairs alike.
    everything = cal.calibrate_stereo(left, [_relisted(v) for v in right], BOARD, size)
    assert len(everything.reordered) == 14 and not everything.flagged
    assert np.allclose(everything.right_from_left, stereo.right_from_left, atol=1e-6)


def test_corner_orders_are_the_grid_symmetries():
    points = cal.Chessboard((4, 3), 1.0).points
    centre = points.mean(axis=0)
    orders = cal.corner_orders(cal.Chessboard((4, 3), 1.0))
    assert len(orders) == 2 and np.array_equal(orders[0], np.arange(12))
    # Relisting by 180 deg is the grid turned about its centre.
    assert np.allclose(points[orders[1]] - centre, -(points - centre))
    square = cal.Chessboard((3, 3), 1.0)
    assert len(cal.corner_orders(square)) == 4
    for order in cal.corner_orders(square):
        turned = square.points[order] - square.points.mean(axis=0)
        assert np.allclose(np.linalg.norm(turned, axis=1),
                           np.linalg.norm(square.points - square.points.mean(axis=0), axis=1))


def test_rendered_symmetric_board_with_an_upside_down_camera():
    """A 9x7 board looks the same turned by 180 deg, so OpenCV lists its corners by how the board
    lies in the image: with the right camera mounted upside down most pairs' lists run opposite
    ways (which ones, the rendering's truth tells); each such pair is relisted, none dropped."""
    from ballbal.vision.render import default_virtual_stereo_rig, render_chessboard

    left, right = default_virtual_stereo_rig()
    upside_down = PinholeCamera(right.camera_matrix, right.dist_coeffs, right.image_size,
                                np.diag([-1.0, -1.0, 1.0, 1.0]) @ right.cam_from_world)
    board = cal.Chessboard((9, 7), 0.04)
    rng = np.random.default_rng(5)
    pairs, opposite = [], []
    for i, pose in enumerate(_boards_facing_the_rig(left, upside_down, board, 6, rng)):
        shots = [render_chessboard(camera, pose, board.inner_corners, board.square_size,
                                   supersample=2, noise_std_dn=2.0, rng=rng) for camera in (left, upside_down)]
        found = [cal.find_board(shot.image, board, f"{side}{i:02d}") for shot, side in zip(shots, "lr")]
        if None in found:
            continue
        forwards = [np.abs(v.corners_px - shot.corners_px).max() < 1.0 for v, shot in zip(found, shots)]
        backwards = [np.abs(v.corners_px[::-1] - shot.corners_px).max() < 1.0
                     for v, shot in zip(found, shots)]
        assert backwards == [not f for f in forwards]  # each list runs one way or the other
        pairs.append(found)
        if forwards[0] != forwards[1]:
            opposite.append(f"l{i:02d}|r{i:02d}")
    assert len(pairs) >= 5 and 0 < len(opposite) < len(pairs)
    result = cal.calibrate_stereo([a for a, _ in pairs], [b for _, b in pairs], board, left.image_size)
    assert result.reordered == tuple(opposite) and not result.flagged
    truth = upside_down.cam_from_world @ left.world_from_cam
    assert np.linalg.norm(result.right_from_left[:3, 3] - truth[:3, 3]) < 5e-3
    assert _rotation_error_deg(result.right_from_left, truth) < 0.3
    assert result.rms_px < 0.3
