"""Sampled scenes for training, tests and benchmarks: random plate poses with a ball on (or
falling past) the plate, and marked views of a resting ball as ``train-ball`` takes them.

Built on :mod:`ballbal.vision.render`; every draw comes from the caller's seeded generator.
"""

from __future__ import annotations

import cv2
import numpy as np

from ballbal.vision.geometry import project, transform_points
from ballbal.vision.render import BallScene, world_from_plate_home

__all__ = ["marked_views", "random_placement"]


def random_placement(rng: np.random.Generator, radius_m: float, occluded: bool,
                     max_tilt_rad: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A random plate pose near home and a ball on it, or falling past its far edge.

    Returns ``ball_world`` (3,) and ``world_from_plate`` (4, 4). With ``occluded`` the ball is
    falling past the plate's -x edge (the edge away from the cameras): it touches the edge line
    (or is up to 3 cm clear of it) at 20-70 degrees below the plate's surface, so the plate hides
    part of it from the cameras; otherwise it rests on the plate.
    """
    world_from_plate = world_from_plate_home()
    world_from_plate[:3, :3] = cv2.Rodrigues(np.append(rng.uniform(-max_tilt_rad, max_tilt_rad, 2),
                                                       0.0))[0]
    if occluded:
        below = np.deg2rad(rng.uniform(20.0, 70.0))
        reach = radius_m + rng.uniform(0.0, 0.03)
        p_plate = np.array([-0.3 - reach * np.cos(below), rng.uniform(-0.25, 0.25),
                            -reach * np.sin(below)])
    else:
        p_plate = np.append(rng.uniform(-0.3 + radius_m, 0.3 - radius_m, 2), radius_m)
    return transform_points(world_from_plate, p_plate[None])[0], world_from_plate


def marked_views(scenes: list[BallScene], rng: np.random.Generator, n_views: int,
                 radius_m: float) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
    """Raw Bayer views of a resting ball with the circle a user would mark, for ``train-ball``.

    Views cycle through ``scenes`` with brightness from 0.7 to 1.3. Returns the images
    ((h, w) uint8 each) and the marks (x, y, r) px: the projected centre and f R / depth.
    """
    images, marks = [], []
    for i in range(n_views):
        scene = scenes[i % len(scenes)]
        ball, plate = random_placement(rng, radius_m, occluded=False)
        brightness = 0.7 + 0.6 * i / max(n_views - 1, 1)
        images.append(scene.render(ball, plate, radius_m, brightness=brightness).image)
        u, v = project(scene.camera, ball[None])[0]
        depth = transform_points(scene.camera.cam_from_world, ball[None])[0, 2]
        marks.append((float(u), float(v), float(scene.camera.camera_matrix[0, 0] * radius_m / depth)))
    return images, marks
