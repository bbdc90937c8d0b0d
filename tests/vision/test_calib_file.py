"""The calibration file: round trip, and one clear line for every kind of mistake."""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from ballbal.errors import ConfigError
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.vision.calib_file import (
    FORMAT_VERSION, Calibration, calibration_to_dict, load_calibration, save_calibration,
    write_virtual_rig_calibration,
)
from ballbal.vision.geometry import PinholeCamera


def _pose(rotvec, t) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    out[:3, 3] = t
    return out


@pytest.fixture
def rig() -> tuple[PinholeCamera, PinholeCamera]:
    k = np.array([[851.5, 0.2, 331.4], [0.0, 850.9, 243.2], [0.0, 0.0, 1.0]])
    left_from_world = _pose([2.0, 0.3, -0.4], [0.1, 0.9, 1.7])
    right_from_left = _pose([0.01, -0.3, 0.02], [-0.45, 0.003, 0.06])
    left = PinholeCamera(k, np.array([-0.12, 0.09, 4e-4, -3e-4, 0.01]), (659, 493), left_from_world)
    right = PinholeCamera(k * [[1.01], [0.99], [1]], np.array([-0.1, 0.07, 0, 5e-4, 0.0]), (659, 493),
                          right_from_left @ left_from_world)
    return left, right


def _stereo(left, right) -> Calibration:
    return Calibration({"left": left, "right": right}, "robot",
                       right.cam_from_world @ left.world_from_cam,
                       provenance={"command": "ballbal calibrate stereo", "images": ["a.png", "b.png"],
                                   "square_size_m": 0.025},
                       errors={"stereo_rms_px": 0.2, "left_per_view_rms_px": [0.1, 0.2]})


def test_round_trip_keeps_every_number(tmp_path, rig):
    path = save_calibration(tmp_path / "sub" / "rig.yaml", _stereo(*rig))
    loaded = load_calibration(path)
    left, right = loaded.stereo_pair(path)
    for got, want in zip((left, right), rig):
        np.testing.assert_array_equal(got.camera_matrix, want.camera_matrix)
        np.testing.assert_array_equal(got.dist_coeffs, want.dist_coeffs)
        np.testing.assert_array_equal(got.cam_from_world, want.cam_from_world)
        assert got.image_size == (659, 493)
    assert loaded.world_frame == "robot"
    assert loaded.errors["left_per_view_rms_px"] == [0.1, 0.2]
    assert loaded.provenance["square_size_m"] == 0.025
    assert "created_utc" in loaded.provenance
    assert path.read_text().startswith(f"# ballbal calibration, format version {FORMAT_VERSION}")


def test_single_camera_file(tmp_path, rig):
    path = save_calibration(tmp_path / "left.yaml", Calibration({"left": rig[0]}))
    loaded = load_calibration(path)
    assert list(loaded.cameras) == ["left"] and loaded.right_from_left is None
    with pytest.raises(ConfigError, match="a stereo rig needs cameras 'left' and 'right'"):
        loaded.stereo_pair(path)


def test_virtual_rig_writer(tmp_path, rig):
    path = write_virtual_rig_calibration(tmp_path / "virtual-rig.yaml", *rig)
    left, right = load_calibration(path).stereo_pair()
    np.testing.assert_allclose(right.cam_from_world, rig[1].cam_from_world, atol=1e-12)


def _mutations():
    """(description, change to the document, key in the message, words in the message)."""
    def drop(*keys):
        def f(doc):
            node = doc
            for k in keys[:-1]:
                node = node[k]
            del node[keys[-1]]
        return f

    def set_(value, *keys):
        def f(doc):
            node = doc
            for k in keys[:-1]:
                node = node[k]
            node[keys[-1]] = value
        return f

    nan_k = [[float("nan"), 0, 300], [0, 800, 200], [0, 0, 1]]
    skewed = np.eye(4).tolist()
    skewed[0][1] = 0.5
    return [
        ("missing version", drop("version"), "version", "missing"),
        ("missing camera matrix", drop("cameras", "left", "camera_matrix"),
         "cameras.left.camera_matrix", "missing"),
        ("missing stereo", drop("stereo"), "stereo", "missing"),
        ("wrong version", set_(7, "version"), "version", "not supported"),
        ("unknown key", set_(1, "cameras", "left", "focal"), "cameras.left.focal", "unknown key"),
        ("short dist", set_([0.1, 0.2], "cameras", "right", "dist_coeffs"),
         "cameras.right.dist_coeffs", r"shape \(5,\)"),
        ("text matrix", set_("eye", "cameras", "left", "camera_matrix"),
         "cameras.left.camera_matrix", "must"),
        ("nan", set_(nan_k, "cameras", "left", "camera_matrix"), "cameras.left.camera_matrix", "finite"),
        ("not rigid", set_(skewed, "cameras", "left", "cam_from_world"),
         "cameras.left.cam_from_world", "rotation"),
        ("bad image size", set_([659.5, 493], "image_size"), "image_size", "whole numbers"),
        ("bad world frame", set_("table", "world_frame"), "world_frame", "robot, camera"),
        ("stereo disagrees", set_([0.3, 0, 0], "stereo", "right_from_left_translation"),
         "stereo", "disagrees"),
        ("bad error value", set_({"a": 1}, "errors", "stereo_rms_px"), "errors.stereo_rms_px", "must be numbers"),
        ("cameras not a mapping", set_([1, 2], "cameras"), "cameras", "mapping"),
    ]


@pytest.mark.parametrize("what, change, key, words", _mutations(), ids=[m[0] for m in _mutations()])
def test_malformed_fields_give_one_line(tmp_path, rig, what, change, key, words):
    doc = copy.deepcopy(calibration_to_dict(_stereo(*rig)))
    change(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as info:
        load_calibration(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: ")
    assert re.search(words, message)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_calibration(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("version: 1\ncameras: [unclosed\n")
    with pytest.raises(ConfigError, match=r"YAML syntax error at line \d+, column \d+"):
        load_calibration(broken)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="the file is empty"):
        load_calibration(empty)


def test_shipped_virtual_rig_file_matches_the_virtual_cameras():
    """``ballbal/data/calib/virtual-rig.yaml`` is the exact virtual rig; regenerate it after changing the rig:
    ``python -c "from ballbal.vision.render import default_virtual_stereo_rig as r;
    from ballbal.vision.calib_file import write_virtual_rig_calibration as w;
    w('ballbal/data/calib/virtual-rig.yaml', *r())"``."""
    from pathlib import Path

    from ballbal.vision.render import default_virtual_stereo_rig

    shipped = load_calibration(VIRTUAL_RIG_CALIBRATION)
    assert shipped.world_frame == "robot"
    for got, want in zip(shipped.stereo_pair(), default_virtual_stereo_rig()):
        np.testing.assert_allclose(got.camera_matrix, want.camera_matrix, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.dist_coeffs, want.dist_coeffs, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.cam_from_world, want.cam_from_world, rtol=0, atol=1e-12)
        assert got.image_size == want.image_size


def test_the_rig_loop_needs_cameras_located_in_the_robot_frame(tmp_path, rig):
    from ballbal.vision.calib_file import load_stereo_rig

    stereo = _stereo(*rig)
    robot = save_calibration(tmp_path / "robot.yaml", stereo)
    left, right = load_stereo_rig(robot)
    np.testing.assert_array_equal(right.cam_from_world, rig[1].cam_from_world)
    camera_only = Calibration(stereo.cameras, "camera", stereo.right_from_left)
    path = save_calibration(tmp_path / "camera.yaml", camera_only)
    with pytest.raises(ConfigError, match=r"world_frame: is 'camera'.*calibrate system"):
        load_stereo_rig(path)
    assert load_stereo_rig(path, in_robot_frame=False)[0].image_size == (659, 493)
