"""The checks that refuse a degenerate calibration or warn about a weak one, each with its numbers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ballbal.errors import UserError
from ballbal.vision import calibration as cal
from ballbal.vision import calibration_checks as checks

BOARD = cal.Chessboard((9, 6), 1.0)
K = np.array([[530.0, 0.0, 320.0], [0.0, 530.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
LENS = np.array([-0.28, 0.07, 0.0, 0.0, 0.06])  # like the real left camera's


def _views(rvecs, tvecs, rng, noise_px: float = 0.1) -> list[cal.BoardView]:
    """Board views (9 x 6 corners of 1 unit) projected by K and LENS at the given poses."""
    out = []
    for i, (rvec, tvec) in enumerate(zip(rvecs, tvecs)):
        uv, _ = cv2.projectPoints(BOARD.points, np.asarray(rvec, float), np.asarray(tvec, float), K, LENS)
        out.append(cal.BoardView(f"v{i}", uv.reshape(-1, 2) + rng.normal(0.0, noise_px, (54, 2)), 5))
    return out


def test_fronto_parallel_boards_in_the_centre_are_refused():
    """All boards parallel to the image, small, in the middle: K and the lens are not determined
    (OpenCV returns f ~ 2500 px for 530 and k3 ~ 1e4 without complaint)."""
    rng = np.random.default_rng(0)
    tvecs = [[-4 + rng.uniform(-0.5, 0.5), -2.5 + rng.uniform(-0.5, 0.5), 15.0] for _ in range(5)]
    with pytest.raises(UserError, match=r"calibration refused: left camera: K is not determined by "
                                        r"the views \(std fx [0-9.]+ fy [0-9.]+ cx [0-9.]+ cy [0-9.]+ px, "
                                        r"up to [0-9.]+ % of f = [0-9.]+ px; refused above 5 %\)"):
        cal.calibrate_intrinsics(_views(np.zeros((5, 3)), tvecs, rng), BOARD, SIZE, what="left camera")


def test_tilted_boards_over_the_image_pass():
    rng = np.random.default_rng(1)
    rvecs = rng.uniform(-0.4, 0.4, (12, 3))
    tvecs = [[-4 + rng.uniform(-5, 5), -2.5 + rng.uniform(-3.5, 3.5), 11.0] for _ in range(12)]
    result = cal.calibrate_intrinsics(_views(rvecs, tvecs, rng), BOARD, SIZE)
    assert result.warnings == ()
    assert result.camera_matrix[0, 0] == pytest.approx(530.0, rel=0.01)
    assert result.std_px.shape == (4,) and np.all(result.std_px < 0.01 * 530.0)


def test_implausible_distortion_is_refused_with_its_numbers():
    corners = np.array([[320.0, 240.0], [600.0, 450.0]])
    assert checks.distortion_findings(K, LENS, SIZE, corners, "left camera") == []
    wild = checks.distortion_findings(K, [-0.3, 0.1, 0.0, 0.0, 5e5], SIZE, corners, "left camera")
    assert len(wild) == 1 and wild[0].refuse
    assert "k3 +5e+05" in wild[0].message and "outside the physical 0.5..1.5" in wild[0].message
    assert "where corners were seen" in wild[0].message
    # The same polynomial trouble only beyond the corners seen: a warning that says so.
    centre_only = np.array([[320.0, 240.0], [360.0, 270.0]])
    folding = checks.distortion_findings(K, [-0.3, 0.0, 0.0, 0.0, -2.0], SIZE, centre_only, "left camera")
    assert len(folding) == 1 and not folding[0].refuse
    assert "beyond the corners seen" in folding[0].message
    decentred = checks.distortion_findings(K, [-0.28, 0.07, 0.2, 0.0, 0.0], SIZE, corners, "right camera")
    assert [f.refuse for f in decentred] == [True] and "p1 +0.2" in decentred[0].message


def test_rms_thresholds():
    assert checks.rms_findings(0.2, "stereo") == []
    warned = checks.rms_findings(0.8, "stereo")
    assert not warned[0].refuse and "0.8 px exceeds 0.5 px" in warned[0].message
    refused = checks.rms_findings(219.0, "stereo")
    assert refused[0].refuse and "219 px exceeds 2 px" in refused[0].message
    assert checks.refusal(warned) is None and checks.refusal(refused + warned) == refused[0].message
    assert checks.warnings_of(refused + warned) == (warned[0].message,)


def test_determination_thresholds():
    assert checks.determination_findings(K, [0.4, 0.4, 0.4, 0.5], "c") == []
    weak = checks.determination_findings(K, [10.0, 9.0, 2.0, 2.0], "c")
    assert not weak[0].refuse and "poorly determined" in weak[0].message and "1.9 %" in weak[0].message
    assert checks.determination_findings(K, [100.0, 90.0, 2.0, 2.0], "c")[0].refuse


def test_coverage_and_view_count():
    assert checks.coverage_fraction(np.array([[10.0, 10.0], [12.0, 11.0]]), SIZE) == pytest.approx(1 / 48)
    grid = np.stack(np.meshgrid(np.arange(8) * 80 + 40, np.arange(6) * 80 + 40), axis=-1).reshape(-1, 2)
    assert checks.coverage_fraction(grid, SIZE) == 1.0
    assert checks.view_findings(12, grid, SIZE, "c") == []
    found = checks.view_findings(4, grid[:10], SIZE, "left camera")
    assert [f.refuse for f in found] == [False, False]
    assert "4 views in the fit; 10 or more" in found[0].message
    assert "cover 10 of 48 image cells (21 % < 50 %)" in found[1].message


def test_a_pair_with_an_inconsistent_baseline_is_named():
    names = ["a|a", "b|b", "c|c"]
    assert checks.baseline_findings(np.array([0.083, 0.084, 0.0825]), names, 0.0832) == []
    found = checks.baseline_findings(np.array([0.083, 0.095, 0.0825]), names, 0.0832)
    assert len(found) == 1 and not found[0].refuse
    assert "b|b 0.095 m (+14.2 %)" in found[0].message and "a|a" not in found[0].message
