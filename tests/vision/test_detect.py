"""Ball finding in one camera against rendered truth: perspective-correct centre, no ghosts."""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from ballbal.vision.ball_model import load_colour_model
from ballbal.vision.detect import DetectorParams, find_ball
from ballbal.vision.geometry import project, transform_points
from ballbal.vision.sphere_fit import consensus_cone, cone_residuals, fit_cone
from ballbal.vision.render import (
    BallScene,
    SceneLook,
    clutter_texture,
    default_virtual_stereo_rig,
    world_from_plate_home,
)
from ballbal.vision.scene_samples import random_placement
from ballbal.packaged import BALLS_DIR

RADIUS = 0.122
MODEL = load_colour_model(BALLS_DIR / "basketball.colour.yaml")


@pytest.fixture(scope="module")
def scene():
    camera = default_virtual_stereo_rig()[0]
    look = SceneLook()
    return camera, BallScene(camera, look, clutter_texture(look, np.random.default_rng(11)),
                             np.random.default_rng(12))


def _true_centre_cam(camera, ball):
    return transform_points(camera.cam_from_world, ball[None])[0]


def test_centre_is_the_image_of_the_sphere_centre_not_of_the_blob(scene):
    camera, render = scene
    ball = np.array([0.78, -0.2, 0.5 + RADIUS])  # well off the optical axis
    image = render.render(ball, world_from_plate_home(), RADIUS).image
    view = find_ball(image, camera, MODEL, RADIUS)
    truth_px = project(camera, ball[None])[0]
    assert np.linalg.norm(view.centre_px - truth_px) < 0.2
    # the silhouette's own centre is off by more than a pixel here
    mask = MODEL.probability_map(cv2.cvtColor(image, cv2.COLOR_BayerRGGB2BGR)) > 127
    rows, cols = np.nonzero(mask)
    assert np.linalg.norm([cols.mean() - truth_px[0], rows.mean() - truth_px[1]]) > 1.0
    error = view.centre_cam - _true_centre_cam(camera, ball)
    axis = view.centre_cam / np.linalg.norm(view.centre_cam)
    lateral = error - (error @ axis) * axis
    assert np.linalg.norm(lateral) < 0.3e-3
    assert abs(error @ axis) < 0.03  # depth from the apparent size alone
    assert view.radius_px == pytest.approx(camera.camera_matrix[0, 0] * RADIUS
                                           / np.linalg.norm(_true_centre_cam(camera, ball)), rel=0.02)


def test_region_of_interest_and_whole_image_agree(scene):
    camera, render = scene
    ball, plate = random_placement(np.random.default_rng(5), RADIUS, occluded=False)
    image = render.render(ball, plate, RADIUS, brightness=0.8).image
    whole = find_ball(image, camera, MODEL, RADIUS)
    tracked = find_ball(image, camera, MODEL, RADIUS, predicted_world=ball + [0.03, -0.02, 0.01])
    np.testing.assert_allclose(tracked.centre_px, whole.centre_px, atol=0.05)


def test_bgr_input_works_too(scene):
    camera, render = scene
    ball, plate = random_placement(np.random.default_rng(6), RADIUS, occluded=False)
    image = render.render(ball, plate, RADIUS, bayer=False).image
    view = find_ball(image, camera, MODEL, RADIUS, bayer=False)
    assert np.linalg.norm(view.centre_px - project(camera, ball[None])[0]) < 0.3


def test_ball_cut_by_the_plate_edge_is_still_found(scene):
    camera, render = scene
    rng = np.random.default_rng(8)
    errors, inliers = [], []
    for _ in range(10):
        ball, plate = random_placement(rng, RADIUS, occluded=True)
        view = find_ball(render.render(ball, plate, RADIUS).image, camera, MODEL, RADIUS, ball)
        if view is not None:
            errors.append(np.linalg.norm(view.centre_px - project(camera, ball[None])[0]))
            inliers.append(view.n_inliers)
    assert len(errors) >= 8
    assert np.median(errors) < 0.3
    # the plate really hides a good part of the silhouette
    assert np.median(inliers) < 0.8 * DetectorParams().n_rays


def test_no_ball_no_detection(scene):
    camera, _ = scene
    look = SceneLook()
    rng = np.random.default_rng(9)
    for seed in range(12):
        render = BallScene(camera, look, clutter_texture(look, np.random.default_rng(100 + seed)),
                           np.random.default_rng(seed))
        _, plate = random_placement(rng, RADIUS, occluded=False)
        image = render.render(None, plate, RADIUS, brightness=rng.uniform(0.7, 1.3)).image
        assert find_ball(image, camera, MODEL, RADIUS) is None
        assert find_ball(image, camera, MODEL, RADIUS, predicted_world=plate[:3, 3]) is None


def test_bad_images_are_refused(scene):
    camera, _ = scene
    with pytest.raises(ValueError, match="image is 100x80, the camera's is 659x493"):
        find_ball(np.zeros((80, 100), np.uint8), camera, MODEL, RADIUS)
    with pytest.raises(ValueError, match="Bayer image must be"):
        find_ball(np.zeros((493, 659, 3), np.uint8), camera, MODEL, RADIUS)
    with pytest.raises(ValueError, match="roi_scale"):
        DetectorParams(roi_scale=0.5)


def test_cone_fit_recovers_a_sphere_exactly():
    centre = np.array([0.1, -0.05, 1.4])
    axis = centre / np.linalg.norm(centre)
    half = np.arcsin(RADIUS / np.linalg.norm(centre))
    u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    phi = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    rays = (np.cos(half) * axis + np.sin(half) * (np.cos(phi)[:, None] * u
                                                  + np.sin(phi)[:, None] * v))
    fitted_axis, fitted_half = fit_cone(rays[:15])  # a third of the silhouette is enough
    c = fitted_axis * RADIUS / np.sin(fitted_half)
    np.testing.assert_allclose(c, centre, atol=1e-9)
    res, _ = cone_residuals(c, rays, RADIUS)
    assert np.max(np.abs(res)) < 1e-12
    inliers, found_axis, found_half = consensus_cone(rays, 1e-6)
    assert inliers.all()
    np.testing.assert_allclose(found_axis, axis, atol=1e-12)
    assert found_half == pytest.approx(half)


def test_pixel_rays_undo_projection_and_match_opencv():
    from ballbal.vision import detect
    from ballbal.vision.geometry import pixel_rays, undistort_normalized

    camera = default_virtual_stereo_rig()[1]
    uv = np.random.default_rng(0).uniform((0, 0), camera.image_size, (200, 2))
    rays = pixel_rays(camera, uv)
    assert rays.shape == (200, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    back = project(camera, transform_points(camera.world_from_cam, 1.7 * rays))
    np.testing.assert_allclose(back, uv, atol=1e-9)
    np.testing.assert_allclose(detect._pixel_rays(camera, uv), rays, atol=1e-8)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.camera_matrix, np.zeros(5)).reshape(-1, 2)
    np.testing.assert_allclose(undistort_normalized(xy, np.zeros(5)), xy)


def test_shipped_gymnastic_model_finds_the_gymnastic_ball():
    """The gymnastic ball (r = 0.085 m), rendered in its model's colour: found to a fraction of
    a pixel, and neither it nor the basketball model mistakes the other ball for its own."""
    balls = BALLS_DIR
    model = load_colour_model(balls / "gymnastic.colour.yaml")
    radius = 0.085
    camera = default_virtual_stereo_rig()[1]
    look = SceneLook(ball_bgr=model.albedo_bgr())
    render = BallScene(camera, look, clutter_texture(look, np.random.default_rng(31)),
                       np.random.default_rng(32))
    rng = np.random.default_rng(33)
    errors = []
    for i in range(6):
        ball, plate = random_placement(rng, radius, occluded=i % 3 == 0)
        image = render.render(ball, plate, radius, brightness=rng.uniform(0.7, 1.3)).image
        view = find_ball(image, camera, model, radius, ball + rng.normal(0.0, 0.02, 3))
        errors.append(np.linalg.norm(view.centre_px - project(camera, ball[None])[0]))
        assert find_ball(image, camera, MODEL, radius) is None
    assert np.median(errors) < 0.3 and max(errors) < 0.6
    assert find_ball(render.render(None, plate, radius).image, camera, model, radius) is None


def test_albedo_of_the_basketball_model_is_the_rendered_orange():
    np.testing.assert_allclose(MODEL.albedo_bgr(), SceneLook().ball_bgr, atol=0.01)
