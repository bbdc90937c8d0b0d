"""Ball finding + triangulation of one 659x493 Bayer stereo pair: ballbal vs HSV + HoughCircles.

Both run on one core (the process is pinned to one CPU; OpenCV, BLAS and numba limited to one
thread) on the same rendered pairs (virtual rig, ball at ~1.5 m, brightness 0.7..1.3, a quarter
of the placements cut by the plate edge); each pair is rendered just before it is measured, so
the caches are as cold as after a camera's frame arrives. Printed: CPU time per pair (median,
99th percentile, best), 3-D error (RMS and 95th percentile over the pairs found in both cameras;
their share), and the ratios. On a shared machine the best time is the closer to an idle core.

    python benchmarks/bench_vision.py [--pairs N]

The peer is the usual recipe: demosaic the whole image, HSV threshold around the ball's hue,
``cv2.HoughCircles`` on the blurred mask, the circle centres undistorted and triangulated with
``cv2.triangulatePoints``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ballbal.vision.ball_model import load_colour_model  # noqa: E402
from ballbal.rig.virtual.render import VirtualCamera  # noqa: E402
from ballbal.vision.render import (  # noqa: E402
    BallScene,
    SceneLook,
    clutter_texture,
    default_virtual_stereo_rig,
)
from ballbal.vision.scene_samples import random_placement  # noqa: E402
from ballbal.vision.triangulate import Quality, StereoBallFinder  # noqa: E402
from ballbal.packaged import BALLS_DIR

RADIUS = 0.122
MODEL_PATH = BALLS_DIR / "basketball.colour.yaml"


def hough_centre(raw: np.ndarray, camera, look: SceneLook):
    """The peer, one camera: pixel (2,) of the best Hough circle of an HSV mask, or None."""
    bgr = cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR)
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    ball_hsv = cv2.cvtColor(np.uint8([[np.array(look.ball_bgr) * 255]]), cv2.COLOR_BGR2HSV)[0, 0]
    hue = int(ball_hsv[0])
    mask = cv2.inRange(hsv, (max(hue - 8, 0), 120, 30), (min(hue + 8, 179), 255, 255))
    mask = cv2.GaussianBlur(mask, (9, 9), 2)
    f = camera.camera_matrix[0, 0]
    circles = cv2.HoughCircles(mask, cv2.HOUGH_GRADIENT, dp=1, minDist=100, param1=100,
                               param2=20, minRadius=int(f * RADIUS / 2.5),
                               maxRadius=int(f * RADIUS / 0.8))
    return None if circles is None else circles[0, 0, :2].astype(float)


def hough_stereo(raw_l, raw_r, left, right, look):
    """The peer, both cameras: centre (3,) in W by linear triangulation, or None."""
    uv_l, uv_r = hough_centre(raw_l, left, look), hough_centre(raw_r, right, look)
    if uv_l is None or uv_r is None:
        return None
    pts = []
    for uv, cam in ((uv_l, left), (uv_r, right)):
        pts.append(cv2.undistortPoints(uv.reshape(1, 1, 2), cam.camera_matrix,
                                       cam.dist_coeffs).reshape(2, 1))
    p4 = cv2.triangulatePoints(left.cam_from_world[:3], right.cam_from_world[:3], *pts)
    return (p4[:3] / p4[3]).ravel()


def ours_stereo(raw_l, raw_r, finder, predicted):
    """ballbal, both cameras: centre (3,) in W, or None unless both views agree (a pair with
    one camera lost counts as not found, as for the peer)."""
    measurement = finder.measure(raw_l, raw_r, predicted)
    return measurement.p_world if measurement.quality is Quality.OK else None


def _timed(fn, *args):
    """Result and CPU time of ``fn(*args)``: single-threaded, so on an idle core the wall time,
    and unlike the wall time not inflated by other processes on a shared machine."""
    start = time.process_time()
    out = fn(*args)
    return out, time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=200)
    n_pairs = parser.parse_args().pairs
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    left, right = default_virtual_stereo_rig()
    look = SceneLook()
    floor = clutter_texture(look, np.random.default_rng(1))
    scenes = (BallScene(left, look, floor, np.random.default_rng(2)),
              BallScene(right, look, floor, np.random.default_rng(3)))
    finder = StereoBallFinder(left, right, load_colour_model(MODEL_PATH), RADIUS)
    rng = np.random.default_rng(4)
    warm = [s.render(*random_placement(rng, RADIUS, occluded=False), RADIUS).image for s in scenes]
    ours_stereo(*warm, finder, None)  # loads the compiled kernels: not part of a frame's time
    cameras = [VirtualCamera(c, look, floor, np.random.default_rng(k))
               for k, c in enumerate((left, right), start=5)]
    for camera in cameras:  # loads the compiled passes
        camera.render(*random_placement(rng, RADIUS, occluded=False), RADIUS)
    rows = {"ours (tracking ROI)": [], "ours (lost: whole image)": [], "HSV + HoughCircles": []}
    render_s, virtual_s = [], []
    for i in range(n_pairs):
        ball, plate = random_placement(rng, RADIUS, occluded=i % 4 == 0)
        brightness = rng.uniform(0.7, 1.3)
        (raw_l, raw_r), dt = _timed(lambda: [s.render(ball, plate, RADIUS, brightness=brightness)
                                             .image for s in scenes])
        render_s.append(dt / 2)
        _, dt = _timed(lambda: [c.render(ball, plate, RADIUS) for c in cameras])
        virtual_s.append(dt / 2)
        predicted = ball + rng.normal(0.0, 0.02, 3)
        for name, fn, args in (
            ("ours (tracking ROI)", ours_stereo, (raw_l, raw_r, finder, predicted)),
            ("ours (lost: whole image)", ours_stereo, (raw_l, raw_r, finder, None)),
            ("HSV + HoughCircles", hough_stereo, (raw_l, raw_r, left, right, look)),
        ):
            p, dt = _timed(fn, *args)
            rows[name].append((dt, None if p is None else np.linalg.norm(p - ball)))

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"{n_pairs} rendered 659x493 Bayer stereo pairs, ball at ~1.5 m, one core (CPU {cpu}), "
          f"load average {load}")
    print(f"render, per camera frame: the reference (numpy) median {1e3 * np.median(render_s):.2f}"
          f" ms; the virtual rig's cameras median {1e3 * np.median(virtual_s):.2f} ms, p99 "
          f"{1e3 * np.percentile(virtual_s, 99):.2f} ms (target 2 ms)")
    summary = {}
    for name, results in rows.items():
        times = np.array([t for t, _ in results])
        errors = np.array([e for _, e in results if e is not None])
        found = len(errors) / len(results)
        rms = float(np.sqrt(np.mean(errors**2))) if len(errors) else float("nan")
        p95 = float(np.percentile(errors, 95)) if len(errors) else float("nan")
        summary[name] = (np.median(times), rms)
        print(f"{name:26s} median {1e3 * np.median(times):5.2f} ms, p99 "
              f"{1e3 * np.percentile(times, 99):5.2f}, best {1e3 * times.min():5.2f}   "
              f"found {100 * found:5.1f} %   "
              f"3-D error RMS {1e3 * rms:5.2f} mm, 95 % {1e3 * p95:5.2f} mm")
    ours_t, ours_rms = summary["ours (tracking ROI)"]
    peer_t, peer_rms = summary["HSV + HoughCircles"]
    print(f"ratio peer/ours: time {peer_t / ours_t:.1f}x, 3-D RMS error {peer_rms / ours_rms:.1f}x")


if __name__ == "__main__":
    main()
