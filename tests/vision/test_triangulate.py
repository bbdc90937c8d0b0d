"""Stereo ball measurement against rendered truth: accuracy, flags, covariance, plate frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ballbal.vision.ball_model import load_colour_model
from ballbal.vision.detect import find_ball
from ballbal.vision.geometry import transform_points
from ballbal.vision.render import (
    BallScene,
    SceneLook,
    clutter_texture,
    default_virtual_stereo_rig,
)
from ballbal.vision.scene_samples import random_placement
from ballbal.vision.triangulate import Quality, StereoBallFinder, fuse, to_plate, triangulate
from ballbal.packaged import BALLS_DIR

RADIUS = 0.122
MODEL = BALLS_DIR / "basketball.colour.yaml"


@pytest.fixture(scope="module")
def rig():
    left, right = default_virtual_stereo_rig()
    look = SceneLook()
    floor = clutter_texture(look, np.random.default_rng(7))
    scenes = (BallScene(left, look, floor, np.random.default_rng(8)),
              BallScene(right, look, floor, np.random.default_rng(9)))
    return left, right, scenes, load_colour_model(MODEL)


def _measure(rig, ball, plate, brightness, predicted):
    left, right, scenes, model = rig
    views = [find_ball(s.render(ball, plate, RADIUS, brightness=brightness).image, cam, model,
                       RADIUS, predicted) for s, cam in zip(scenes, (left, right))]
    return views, triangulate(views[0], views[1], left, right)


def test_stereo_finder_is_find_ball_then_triangulate(rig):
    left, right, scenes, model = rig
    ball, plate = random_placement(np.random.default_rng(12), RADIUS, occluded=False)
    images = [s.render(ball, plate, RADIUS).image for s in scenes]
    finder = StereoBallFinder(left, right, model, RADIUS)
    for predicted in (None, ball + 0.02):
        meas = finder.measure(*images, predicted)
        views = [find_ball(im, cam, model, RADIUS, predicted) for im, cam in zip(images, (left, right))]
        np.testing.assert_array_equal(meas.p_world, triangulate(*views, left, right).p_world)
        assert np.linalg.norm(meas.p_world - ball) < 2e-3
    with pytest.raises(ValueError, match="radius_m"):
        StereoBallFinder(left, right, model, 0.0)


@pytest.fixture(scope="module")
def placements(rig):
    """210 random placements, one in three cut by the plate edge, brightness 0.7..1.3."""
    rng = np.random.default_rng(2026)
    out = []
    for i in range(210):
        ball, plate = random_placement(rng, RADIUS, occluded=i % 3 == 0)
        predicted = ball + rng.normal(0.0, 0.02, 3)  # a tracker's prediction, 2 cm off
        _, meas = _measure(rig, ball, plate, rng.uniform(0.7, 1.3), predicted)
        out.append((ball, plate, meas))
    return out


def test_ball_error_below_2_mm_rms_at_1_5_m(placements):
    ok = [(b, m) for b, _, m in placements if m.quality is Quality.OK]
    errors = np.array([m.p_world - b for b, m in ok])
    rms = np.sqrt(np.mean(np.sum(errors**2, axis=1)))
    assert len(ok) >= 0.95 * len(placements)
    assert rms < 2e-3
    assert np.max(np.linalg.norm(errors, axis=1)) < 5e-3


def test_every_gross_error_is_flagged(placements):
    for ball, _, meas in placements:
        assert meas.p_world is not None
        if np.linalg.norm(meas.p_world - ball) > 0.01:
            assert meas.quality is Quality.DISAGREE


def test_covariance_is_honest(placements):
    """Normalised squared errors: chi-square with 3 dof has mean 3; allow model error."""
    nees = [float((m.p_world - b) @ np.linalg.solve(m.cov_world, m.p_world - b))
            for b, _, m in placements if m.quality is Quality.OK]
    assert 0.3 < np.mean(nees) < 12.0


def test_plate_frame_puts_a_resting_ball_one_radius_above_the_plate(placements):
    resting = [(b, p, m) for i, (b, p, m) in enumerate(placements)
               if i % 3 and m.quality is Quality.OK]
    heights = []
    for ball, plate, meas in resting:
        p_plate, cov_plate = to_plate(meas, plate)
        truth = transform_points(np.linalg.inv(plate), ball[None])[0]
        np.testing.assert_allclose(p_plate, truth, atol=5e-3)
        assert cov_plate.shape == (3, 3)
        heights.append(p_plate[2])
    assert np.mean(heights) == pytest.approx(RADIUS, abs=1e-3)


def test_one_camera_lost_gives_a_single_view_estimate(rig):
    left, right, scenes, model = rig
    ball, plate = random_placement(np.random.default_rng(3), RADIUS, occluded=False)
    view = find_ball(scenes[1].render(ball, plate, RADIUS).image, right, model, RADIUS)
    meas = triangulate(None, view, left, right)
    assert meas.quality is Quality.LEFT_LOST
    # depth from the apparent size alone: centimetres along the line of sight, not metres
    assert np.linalg.norm(meas.p_world - ball) < 0.05
    sigmas = np.sqrt(np.linalg.eigvalsh(meas.cov_world))
    assert sigmas[-1] > 5 * sigmas[0]
    assert triangulate(None, None, left, right).quality is Quality.LOST


def test_fuse_is_information_addition():
    cov_a, cov_b = np.diag([1.0, 4.0, 9.0]), np.diag([4.0, 1.0, 9.0])
    p, cov, d2 = fuse(np.zeros(3), cov_a, np.array([1.0, 1.0, 3.0]), cov_b)
    np.testing.assert_allclose(cov, np.diag([0.8, 0.8, 4.5]))
    np.testing.assert_allclose(p, [0.2, 0.8, 1.5])
    assert d2 == pytest.approx(1 / 5 + 1 / 5 + 9 / 18)


def test_views_that_disagree_are_flagged(rig):
    left, right, scenes, model = rig
    ball, plate = random_placement(np.random.default_rng(11), RADIUS, occluded=False)
    views, meas = _measure(rig, ball, plate, 1.0, ball)
    assert meas.quality is Quality.OK
    moved = replace(views[1], centre_cam=views[1].centre_cam + [0.03, 0.0, 0.0])  # 3 cm off
    bad = triangulate(views[0], moved, left, right)
    assert bad.quality is Quality.DISAGREE
    assert bad.mahalanobis2 > 100 * max(meas.mahalanobis2, 1.0)
