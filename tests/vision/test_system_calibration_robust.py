"""System calibration with gross errors: a robust first fit finds them, the least-squares fit of
the rest is the clean optimum, and the chi^2 check judges the residuals against the pixel noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballbal.errors import UserError
from ballbal.vision import system_calibration as syscal
from ballbal.vision.geometry import invert_rigid, project
from rig_scenes import rig_over_plate

NOISE_PX = 0.3
OUTLIER_PX = 20.0


@pytest.fixture(scope="module")
def scene():
    """A rig 1.5 m from the plate, a marker at 40 known positions, pixels with 0.3 px noise."""
    plate = np.array([0.6, 0.0, 0.5])
    left, right = rig_over_plate(plate)
    rng = np.random.default_rng(7)
    p_world = plate + rng.uniform([-0.15, -0.15, -0.1], [0.15, 0.15, 0.1], (40, 3))
    uv_l = project(left, p_world) + rng.normal(0.0, NOISE_PX, (40, 2))
    uv_r = project(right, p_world) + rng.normal(0.0, NOISE_PX, (40, 2))
    clean = syscal.calibrate_system(left, right, uv_l, uv_r, p_world, robust=False,
                                    pixel_noise_px=NOISE_PX)
    return left, right, p_world, uv_l, uv_r, clean


def _pose_error(a_from_w: np.ndarray, b_from_w: np.ndarray) -> tuple[float, float]:
    """(distance between the optical centres in m, rotation between the poses in deg)."""
    centre = np.linalg.norm(invert_rigid(a_from_w)[:3, 3] - invert_rigid(b_from_w)[:3, 3])
    angle = Rotation.from_matrix(a_from_w[:3, :3] @ b_from_w[:3, :3].T).magnitude()
    return float(centre), float(np.degrees(angle))


def _with_outliers(uv_l: np.ndarray, uv_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixels with two gross errors of 20 px: observation 9 in the left image (diagonal),
    observation 23 in the right image (along u)."""
    bad_l, bad_r = uv_l.copy(), uv_r.copy()
    bad_l[9] += OUTLIER_PX * np.array([1.0, -1.0]) / np.sqrt(2.0)
    bad_r[23, 0] += OUTLIER_PX
    return bad_l, bad_r


def test_gaussian_data_give_the_least_squares_optimum(scene):
    left, right, p_world, uv_l, uv_r, clean = scene
    robust = syscal.calibrate_system(left, right, uv_l, uv_r, p_world, pixel_noise_px=NOISE_PX)
    assert not robust.rejected.any() and robust.rejected.shape == (40, 2)
    centre, angle = _pose_error(robust.cam_left_from_world, clean.cam_left_from_world)
    assert centre < 1e-7 and angle < 1e-6
    # 160 residuals, 6 parameters: chi^2 / dof near 1 at the true noise.
    assert robust.dof == 154
    assert 0.73 < robust.chi2 / robust.dof < 1.32
    assert "consistent with noise of 0.3 px" in robust.chi2_verdict


def test_two_gross_outliers_are_rejected_and_named(scene):
    left, right, p_world, uv_l, uv_r, clean = scene
    bad_l, bad_r = _with_outliers(uv_l, uv_r)
    plain = syscal.calibrate_system(left, right, bad_l, bad_r, p_world, robust=False,
                                    pixel_noise_px=NOISE_PX)
    robust = syscal.calibrate_system(left, right, bad_l, bad_r, p_world, pixel_noise_px=NOISE_PX)
    # Plain least squares is pulled by millimetres and tenths of a degree, and chi^2 says so.
    plain_centre, plain_angle = _pose_error(plain.cam_left_from_world, clean.cam_left_from_world)
    assert plain_centre > 3e-3 and plain_angle > 0.2
    assert "residuals larger than noise" in plain.chi2_verdict
    # The robust fit stays at the clean optimum and names both outliers.
    centre, angle = _pose_error(robust.cam_left_from_world, clean.cam_left_from_world)
    assert centre < 1e-3 and angle < 0.05
    assert robust.rejected_observations == [(9, "left"), (23, "right")]
    assert np.linalg.norm(robust.residuals_px[9, 0]) > 15.0  # still reported
    assert robust.dof == 150
    assert "consistent with noise" in robust.chi2_verdict
    assert robust.rms_px < 1.2 * NOISE_PX < robust.max_px


def test_too_small_a_pixel_noise_is_refused_or_judged(scene):
    left, right, p_world, uv_l, uv_r, _ = scene
    # At 0.05 px, noise of 0.3 px is mostly "gross": the data or sigma are wrong.
    with pytest.raises(UserError, match=r"image observations are more than 4\.3 sigma off .*pixel noise 0\.05 px"):
        syscal.calibrate_system(left, right, uv_l, uv_r, p_world, pixel_noise_px=0.05)
    # At 3 px, the residuals are far smaller than assumed.
    loose = syscal.calibrate_system(left, right, uv_l, uv_r, p_world, pixel_noise_px=3.0)
    assert "residuals smaller than noise of 3 px; the pixels scatter by 0.3" in loose.chi2_verdict
    with pytest.raises(UserError, match="pixel noise -1"):
        syscal.calibrate_system(left, right, uv_l, uv_r, p_world, pixel_noise_px=-1.0)


def test_chi2_verdict_bounds():
    assert "consistent" in syscal.chi2_verdict(100.0, 100, 0.5)
    assert "larger than noise of 0.5 px; the pixels scatter by 1 px" in syscal.chi2_verdict(400.0, 100, 0.5)
    assert "smaller" in syscal.chi2_verdict(50.0, 100, 0.5)
    assert "no degrees of freedom" in syscal.chi2_verdict(0.0, 0, 0.5)
