"""``ballbal calibrate``: the commands end to end, and one line with exit code 1 for bad input."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.vision.calib_file import Calibration, load_calibration, save_calibration
from ballbal.vision.system_calibration import marker_positions_world
from ballbal.vision.geometry import PinholeCamera, project
from chessboard_data import chessboard_dir, image_paths

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, ["calibrate", *map(str, args)])


def _assert_one_line_error(result, *words: str) -> None:
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0]
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def stereo_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib") / "rig.yaml"
    result = _run("stereo", chessboard_dir(), "--square-size", "0.025", "--out", out)
    assert result.exit_code == 0, result.output
    return out, result.stdout


def test_stereo_command_writes_the_rig_and_reports(stereo_file):
    out, report = stereo_file
    calibration = load_calibration(out)
    left, right = calibration.stereo_pair()
    assert calibration.world_frame == "camera"
    # 3.33 squares of 25 mm between the cameras.
    assert np.linalg.norm(right.cam_from_world[:3, 3]) == pytest.approx(3.328 * 0.025, rel=0.01)
    assert calibration.errors["stereo_rms_px"] <= 0.5
    assert len(calibration.errors["stereo_per_pair_rms_px"]) == 14
    assert calibration.provenance["square_size_m"] == 0.025
    assert "mean vertical disparity" in report and "baseline 0.083" in report
    assert len(report.splitlines()) <= 25  # one screen


def test_intrinsics_command(tmp_path):
    out = tmp_path / "left.yaml"
    result = _run("intrinsics", *image_paths("left"), "--square-size", "0.025", "--out", out,
                  "--camera", "left")
    assert result.exit_code == 0, result.output
    camera = load_calibration(out).cameras["left"]
    assert camera.camera_matrix[0, 0] == pytest.approx(533.0, rel=0.01)
    assert "RMS 0.1" in result.stdout


def test_square_size_is_required(tmp_path):
    result = _run("intrinsics", *image_paths("left")[:3], "--out", tmp_path / "x.yaml")
    assert result.exit_code == 2 and "--square-size" in result.output


def test_system_command_locates_the_virtual_rig(tmp_path):
    from ballbal.vision.render import PLATE_HOME_WORLD, default_virtual_stereo_rig

    left, right = default_virtual_stereo_rig()
    right_from_left = right.cam_from_world @ left.world_from_cam
    rig = Calibration({"left": PinholeCamera(left.camera_matrix, left.dist_coeffs, left.image_size, np.eye(4)),
                       "right": PinholeCamera(right.camera_matrix, right.dist_coeffs, right.image_size,
                                              right_from_left)},
                      "camera", right_from_left)
    rig_file = save_calibration(tmp_path / "rig.yaml", rig)
    rng = np.random.default_rng(5)
    poses = np.column_stack([np.add(PLATE_HOME_WORLD, rng.uniform(-0.1, 0.1, (12, 3))),
                             rng.uniform(-0.15, 0.15, (12, 2))])
    marker = [0.04, 0.02, 0.01]
    p_world = marker_positions_world(poses, marker)
    table = np.column_stack([poses, project(left, p_world), project(right, p_world)])
    csv = tmp_path / "marker.csv"
    np.savetxt(csv, table, delimiter=",", comments="",
               header="x_P,y_P,z_P,alpha_x,alpha_y,u_left_px,v_left_px,u_right_px,v_right_px")
    out = tmp_path / "rig-robot.yaml"
    result = _run("system", rig_file, csv, "--marker-in-plate", "0.04,0.02,0.01", "--out", out)
    assert result.exit_code == 0, result.output
    located = load_calibration(out)
    assert located.world_frame == "robot"
    got_left, got_right = located.stereo_pair()
    assert np.abs(got_left.cam_from_world - left.cam_from_world).max() < 1e-6
    assert np.abs(got_right.cam_from_world - right.cam_from_world).max() < 1e-6
    assert located.errors["system_rms_px"] < 1e-6
    assert "reprojection RMS 0.000 px" in result.stdout
    # The marker's place on the plate, fitted from a rough start.
    result = _run("system", rig_file, csv, "--marker-in-plate", "0,0,0", "--fit-marker", "--out", out)
    assert result.exit_code == 0, result.output
    assert "marker in P (fitted): +0.0400 +0.0200 +0.0100 m" in result.stdout
    assert load_calibration(out).provenance["marker_in_plate_m"] == pytest.approx(marker, abs=1e-9)


def test_non_image_file(tmp_path):
    bad = tmp_path / "notes.jpg"
    bad.write_text("hello")
    result = _run("intrinsics", *image_paths("left")[:3], bad, "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "notes.jpg: not a readable image")


def test_board_not_found(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    result = _run("intrinsics", image_paths("left")[0], blank, "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "blank.png: no 9x6 chessboard found", "--skip-missing")
    result = _run("intrinsics", *image_paths("left")[:4], "--board", "7x5", "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "no 7x5 chessboard found")


def test_images_without_a_board_can_be_skipped(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    out = tmp_path / "left.yaml"
    result = _run("intrinsics", *image_paths("left")[:4], blank, "--square-size", "0.025",
                  "--skip-missing", "--out", out)
    assert result.exit_code == 0, result.output
    assert "skipped, no board found: blank.png" in result.stdout
    assert load_calibration(out).provenance["skipped_images"] == ["blank.png"]
    assert "over 4 views" in result.stdout


def test_too_few_views(tmp_path):
    result = _run("intrinsics", *image_paths("left")[:2], "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "left camera: 2 usable chessboard view(s); need at least 3")


def test_mismatched_image_sizes(tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(image_paths("left")[3])), (320, 240)))
    result = _run("intrinsics", *image_paths("left")[:3], small, "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "small.png: image size 320x240 differs from 640x480")


def test_unequal_stereo_pairs(tmp_path):
    for path in image_paths("left")[:4] + image_paths("right")[:3]:
        shutil.copy(path, tmp_path / path.name)
    result = _run("stereo", tmp_path, "--square-size", "0.025", "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "4 left images", "3 right images")


def test_bad_board_and_square_size(tmp_path):
    result = _run("intrinsics", image_paths("left")[0], "--board", "9by6", "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "--board '9by6': expected inner corners as COLSxROWS")
    result = _run("intrinsics", image_paths("left")[0], "--square-size", "-1", "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "square size -1.0: must be a positive length in metres")


def test_calibration_file_with_a_missing_field(stereo_file, tmp_path):
    doc = yaml.safe_load(stereo_file[0].read_text())
    del doc["cameras"]["right"]["dist_coeffs"]
    broken = tmp_path / "broken.yaml"
    broken.write_text(yaml.safe_dump(doc))
    csv = tmp_path / "marker.csv"
    csv.write_text("x_W,y_W,z_W,u_left_px,v_left_px,u_right_px,v_right_px\n")
    result = _run("system", broken, csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, f"{broken}: cameras.right.dist_coeffs: missing")


def test_calibration_file_with_a_malformed_field(stereo_file, tmp_path):
    doc = yaml.safe_load(stereo_file[0].read_text())
    doc["cameras"]["left"]["camera_matrix"] = [[1, 2], [3, 4]]
    broken = tmp_path / "broken.yaml"
    broken.write_text(yaml.safe_dump(doc))
    csv = tmp_path / "marker.csv"
    csv.write_text("x_W\n")
    result = _run("system", broken, csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "cameras.left.camera_matrix: must have shape (3, 3), got (2, 2)")


def test_bad_observations_file(stereo_file, tmp_path):
    csv = tmp_path / "marker.csv"
    csv.write_text("x_W,y_W,z_W,u_left_px,v_left_px\n1,2,3,4,5\n")
    result = _run("system", stereo_file[0], csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "missing column(s) u_right_px, v_right_px")
    csv.write_text("x_W,y_W,z_W,u_left_px,v_left_px,u_right_px,v_right_px\n1,2,3,4,5,six,7\n")
    result = _run("system", stereo_file[0], csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "line 2: u_right_px = 'six': not a number")
    result = _run("system", stereo_file[0], csv, "--marker-in-plate", "1,2", "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "--marker-in-plate '1,2': expected three numbers")
    csv.write_text("x_W,y_W,z_W,u_left_px,v_left_px,u_right_px,v_right_px\n1,2,3,4,5,6,7\n")
    result = _run("system", stereo_file[0], csv, "--fit-marker", "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "--fit-marker needs plate poses")
    result = _run("system", stereo_file[0], csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "1 marker observation(s); need at least 4")


def test_observation_rows_of_the_wrong_length_are_refused(stereo_file, tmp_path):
    """A stray cell would shift a row's values into the wrong columns: refused, naming the line."""
    header = "x_W,y_W,z_W,u_left_px,v_left_px,u_right_px,v_right_px\n"
    csv = tmp_path / "marker.csv"
    csv.write_text(header + "1,2,3,4,5,6,7\n\n1,2,3,3,4,5,6,7\n")
    result = _run("system", stereo_file[0], csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, f"{csv}: line 4: 8 cells, expected 7 ({header.strip()})")
    csv.write_text(header + "1,2,3,4,5,6\n")
    result = _run("system", stereo_file[0], csv, "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "line 2: 6 cells, expected 7")
    result = _run("system", stereo_file[0], csv, "--pixel-noise", "0", "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, "--pixel-noise 0: must be a positive number of pixels")


def test_system_command_names_the_rejected_observations(tmp_path):
    from ballbal.vision.render import PLATE_HOME_WORLD, default_virtual_stereo_rig

    left, right = default_virtual_stereo_rig()
    rig_file = save_calibration(tmp_path / "rig.yaml", Calibration(
        {"left": left, "right": right}, "robot", right.cam_from_world @ left.world_from_cam))
    rng = np.random.default_rng(8)
    p_world = np.add(PLATE_HOME_WORLD, rng.uniform(-0.15, 0.15, (20, 3)))
    uv_left = project(left, p_world) + rng.normal(0.0, 0.5, (20, 2))
    uv_right = project(right, p_world) + rng.normal(0.0, 0.5, (20, 2))
    uv_left[4, 1] += 20.0
    uv_right[12, 0] -= 20.0
    csv = tmp_path / "marker.csv"
    np.savetxt(csv, np.column_stack([p_world, uv_left, uv_right]), delimiter=",", comments="",
               header="x_W,y_W,z_W,u_left_px,v_left_px,u_right_px,v_right_px")
    out = tmp_path / "located.yaml"
    result = _run("system", rig_file, csv, "--out", out)
    assert result.exit_code == 0, result.output
    # Observation 4 is on file line 6 (the header is line 1).
    assert "rejected 2 of 40 image observations (> 4.3 sigma = 2.1 px): line 6 left 2" in result.stdout
    assert "line 14 right 19.9 px" in result.stdout
    assert "dof" in result.stdout and "consistent with noise of 0.5 px" in result.stdout
    located = load_calibration(out)
    assert located.provenance["system_rejected"] == ["line 6 left", "line 14 right"]
    assert located.errors["system_rejected"] == 2 and located.errors["system_dof"] == 70
    got_left, _ = located.stereo_pair()
    assert np.linalg.norm(got_left.centre_world - left.centre_world) < 2e-3


def test_a_truncated_image_is_one_line_of_ours(tmp_path, capfd):
    good = cv2.imread(str(image_paths("left")[0]), cv2.IMREAD_GRAYSCALE)
    data = cv2.imencode(".png", good)[1].tobytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(data[: len(data) // 2])
    result = _run("intrinsics", *image_paths("left")[:3], cut, "--square-size", "0.025",
                  "--out", tmp_path / "x.yaml")
    _assert_one_line_error(result, f"{cut}: not a readable image (PNG data broken or cut short after")
    # Nothing from libpng or OpenCV reached the process's own stderr.
    assert capfd.readouterr().err == ""


def test_weak_calibrations_are_reported(tmp_path):
    out = tmp_path / "left.yaml"
    result = _run("intrinsics", *image_paths("left")[:4], "--square-size", "0.025", "--out", out)
    assert result.exit_code == 0, result.output
    assert "warning: left camera: 4 views in the fit; 10 or more" in result.stdout
    assert any("4 views in the fit" in w for w in load_calibration(out).provenance["warnings"])
