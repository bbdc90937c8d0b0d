"""The virtual rig's cameras: raw Bayer frames of the ball scene of ``vision/render.py``, fast.

:class:`~ballbal.vision.render.BallScene` is the reference renderer (numpy, ~50 ms per frame
here: the plate's region covers half the image). A camera of the virtual rig must deliver two
frames every 20 ms next to the simulated KRC, so :class:`VirtualCamera` renders the same scene in
one compiled pass that computes only the Bayer channel each pixel records:

* the floor with its clutter, the sensor noise field and the rays are :class:`BallScene`'s own
  (cached at start), so both renderers share camera model, lens distortion and look;
* per frame, the plate (checker-textured rectangle, Lambert shading, edge coverage from the signed
  distance divided by its per-pixel gradient) and the ball (Lambert-shaded sphere, coverage the
  same way, in depth order with the plate) are shaded inside their regions of interest, exactly
  as ``BallScene.render`` does without motion blur. ``tests/rig/test_virtual.py`` checks that
  the two renderers agree to a digital number or two.
"""

from __future__ import annotations

import numba
import numpy as np

from ballbal.vision.geometry import PinholeCamera, transform_points
from ballbal.vision.render import BallScene, SceneLook

# fast maths without 'nnan'/'ninf': the code tests for inf (no plate hit)
_jit = numba.njit(cache=True, nogil=True, error_model="numpy",
                  fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})
#: m: the half-width of the band around an edge where coverage is computed (pixels span < 5 mm).
_EDGE_BAND = 0.01


@_jit
def _bayer_channel(i, j):
    """BGR channel index recorded by pixel (row i, col j) of an RGGB mosaic."""
    if i & 1 == 0:
        return 2 if j & 1 == 0 else 1
    return 1 if j & 1 == 0 else 0


@_jit
def _plate_hit(rays, i, j, rot, o):
    """Plate coordinates x, y (m) and ray depth of pixel (i, j)'s ray; depth inf: no hit.

    ``o`` (3,) holds the camera centre's plate coordinates negated (origin @ rot)."""
    rx, ry, rz = rays[i, j, 0], rays[i, j, 1], rays[i, j, 2]
    ax = rx * rot[0, 0] + ry * rot[1, 0] + rz * rot[2, 0]
    ay = rx * rot[0, 1] + ry * rot[1, 1] + rz * rot[2, 1]
    az = rx * rot[0, 2] + ry * rot[1, 2] + rz * rot[2, 2]
    depth = o[2] / az if az != 0.0 else np.inf
    if not depth > 0.0:
        return -o[0], -o[1], np.inf
    return depth * ax - o[0], depth * ay - o[1], depth


@_jit
def _plate_signed(rays, i, j, rot, o, half):
    """Signed rectangle function max(|x| - hx, |y| - hy) of pixel (i, j), clamped to the image."""
    i = min(max(i, 0), rays.shape[0] - 1)
    j = min(max(j, 0), rays.shape[1] - 1)
    x, y, _ = _plate_hit(rays, i, j, rot, o)
    return max(abs(x) - half[0], abs(y) - half[1])


@_jit
def _ball_signed(rays, i, j, centre, c2, radius):
    """Signed silhouette function (ray's distance from the centre - radius) of pixel (i, j)."""
    i = min(max(i, 0), rays.shape[0] - 1)
    j = min(max(j, 0), rays.shape[1] - 1)
    proj = rays[i, j, 0] * centre[0] + rays[i, j, 1] * centre[1] + rays[i, j, 2] * centre[2]
    return np.sqrt(max(c2 - proj * proj, 0.0)) - radius


@_jit
def _coverage(value, right, left, down, up):
    """Area fraction inside an edge: 0.5 - signed / |central gradient|, clipped to [0, 1]."""
    gx, gy = 0.5 * (right - left), 0.5 * (down - up)
    scale = max(np.sqrt(gx * gx + gy * gy), 1e-12)
    return min(max(0.5 - value / scale, 0.0), 1.0)


@_jit
def _render(rays, background, noise, dy, dx, plate_roi, rot, o, half, plate_k,
            ball_roi, centre, radius, ball_bgr, light, shade_k, out):
    """One Bayer frame into ``out`` (h, w) uint8; ``background`` (h, w) is the floor in DN
    of the recorded channel (see the module docstring)."""
    h, w = out.shape
    for i in range(h):
        for j in range(w):
            v = background[i, j] + noise[dy + i, dx + j] + 0.5
            out[i, j] = np.uint8(min(max(v, 0.0), 255.0))
    pr0, pr1, pc0, pc1 = plate_roi
    br0, br1, bc0, bc1 = ball_roi
    has_plate, has_ball = pr1 > pr0, br1 > br0
    r0 = min(pr0 if has_plate else h, br0 if has_ball else h)
    r1 = max(pr1 if has_plate else 0, br1 if has_ball else 0)
    c0 = min(pc0 if has_plate else w, bc0 if has_ball else w)
    c1 = max(pc1 if has_plate else 0, bc1 if has_ball else 0)
    plate_gray, texture_k, plate_shade = plate_k
    ambient, diffuse = shade_k
    c2 = centre[0] ** 2 + centre[1] ** 2 + centre[2] ** 2
    for i in range(r0, r1):
        for j in range(c0, c1):
            ch = _bayer_channel(i, j)
            base = background[i, j] * (1.0 / 255.0)
            p_cov, p_col, p_depth = 0.0, 0.0, np.inf
            if has_plate and pr0 <= i < pr1 and pc0 <= j < pc1:
                x, y, p_depth = _plate_hit(rays, i, j, rot, o)
                if np.isfinite(p_depth):
                    signed = max(abs(x) - half[0], abs(y) - half[1])
                    if signed < -_EDGE_BAND:
                        p_cov = 1.0
                    elif signed < _EDGE_BAND:
                        p_cov = _coverage(signed, _plate_signed(rays, i, j + 1, rot, o, half),
                                          _plate_signed(rays, i, j - 1, rot, o, half),
                                          _plate_signed(rays, i + 1, j, rot, o, half),
                                          _plate_signed(rays, i - 1, j, rot, o, half))
                    # the reference's sign(sin(pi x / t) sin(pi y / t)): + where floor(x / t)
                    # and floor(y / t) have the same parity (texture_k = 1 / t)
                    parity = (int(np.floor(texture_k * x)) + int(np.floor(texture_k * y))) & 1
                    p_col = plate_gray * plate_shade * (0.94 if parity else 1.06)
            b_cov, b_col, b_depth = 0.0, 0.0, np.inf
            if has_ball and br0 <= i < br1 and bc0 <= j < bc1:
                signed = _ball_signed(rays, i, j, centre, c2, radius)
                if signed < -_EDGE_BAND:
                    b_cov = 1.0
                elif signed < _EDGE_BAND:
                    b_cov = _coverage(signed, _ball_signed(rays, i, j + 1, centre, c2, radius),
                                      _ball_signed(rays, i, j - 1, centre, c2, radius),
                                      _ball_signed(rays, i + 1, j, centre, c2, radius),
                                      _ball_signed(rays, i - 1, j, centre, c2, radius))
            if b_cov > 0.0:  # (with no ball coverage the depth order changes nothing)
                rx, ry, rz = rays[i, j, 0], rays[i, j, 1], rays[i, j, 2]
                proj = rx * centre[0] + ry * centre[1] + rz * centre[2]
                perp = np.sqrt(max(c2 - proj * proj, 0.0))
                b_depth = proj - np.sqrt(max(radius * radius - perp * perp, 0.0))
                nx, ny, nz = b_depth * rx - centre[0], b_depth * ry - centre[1], b_depth * rz - centre[2]
                norm = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-9)
                lam = (nx * light[0] + ny * light[1] + nz * light[2]) / norm
                b_col = b_cov * (ambient + diffuse * max(lam, 0.0)) * ball_bgr[ch]
            if b_cov == 0.0 and p_cov == 0.0:
                continue  # the floor, as drawn above
            if b_depth < p_depth:
                value = b_col + (1.0 - b_cov) * (base + p_cov * (p_col - base))
            else:
                under_ball = b_col + (1.0 - b_cov) * base
                value = under_ball + p_cov * (p_col - under_ball)
            v = value * 255.0 + noise[dy + i, dx + j]
            out[i, j] = np.uint8(min(max(v + 0.5, 0.0), 255.0))


_NO_ROI = np.zeros(4, np.int64)


class VirtualCamera:
    """Raw Bayer frames (:data:`~ballbal.vision.render.BAYER_PATTERN`) of one virtual camera.

    Parameters
    ----------
    camera : the camera (from the shipped calibration).
    look : appearance of the scene.
    floor : a texture from :func:`~ballbal.vision.render.clutter_texture` (same for both cameras).
    rng : seeded generator for the sensor noise.
    """

    def __init__(self, camera: PinholeCamera, look: SceneLook, floor,
                 rng: np.random.Generator) -> None:
        self.scene = BallScene(camera, look, floor, rng)
        self.camera, self.look, self._rng = camera, look, rng
        self._rays = np.ascontiguousarray(self.scene.rays, dtype=np.float32)
        background = self.scene.background
        raw = np.empty(background.shape[:2])  # the Bayer channel each pixel records, in DN
        raw[0::2, 0::2] = background[0::2, 0::2, 2]
        raw[0::2, 1::2] = background[0::2, 1::2, 1]
        raw[1::2, 0::2] = background[1::2, 0::2, 1]
        raw[1::2, 1::2] = background[1::2, 1::2, 0]
        self._background = (raw * 255.0).astype(np.float32)
        self._noise = np.ascontiguousarray(self.scene.noise, dtype=np.float32)
        self._light = (camera.cam_from_world[:3, :3] @ look.light_unit_world).astype(float)
        self._half = np.array(look.plate_size_m, float) / 2
        width, height = camera.image_size
        self._size = (width, height)

    def _roi(self, p_world: np.ndarray, reach_m: float) -> np.ndarray:
        """(4,) int rows r0, r1, cols c0, c1 of the pixels holding points (n, 3) +- ``reach_m``
        (the reference renderer's region of interest)."""
        roi = self.scene._roi(p_world, reach_m)
        if roi is None:
            return _NO_ROI
        rows, cols = roi
        return np.array([rows.start, rows.stop, cols.start, cols.stop], np.int64)

    def render(self, ball_world: np.ndarray | None, world_from_plate: np.ndarray,
               radius_m: float, out: np.ndarray | None = None) -> np.ndarray:
        """One frame (height, width) uint8 Bayer; ``ball_world`` (3,) or None, plate (4, 4)."""
        width, height = self._size
        out = np.empty((height, width), np.uint8) if out is None else out
        hx, hy = self._half
        corners = transform_points(world_from_plate, np.array(
            [[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]]))
        plate_roi = self._roi(corners, 0.0)
        cam_from_plate = self.camera.cam_from_world @ world_from_plate
        rot = np.ascontiguousarray(cam_from_plate[:3, :3])
        o = cam_from_plate[:3, 3] @ rot  # the camera centre's plate coordinates, negated
        look = self.look
        plate_shade = look.ambient + look.diffuse * abs(float(cam_from_plate[:3, 2] @ self._light))
        if ball_world is None:
            ball_roi, centre = _NO_ROI, np.zeros(3)
        else:
            ball_world = np.asarray(ball_world, float)
            ball_roi = self._roi(ball_world[None], radius_m)
            centre = transform_points(self.camera.cam_from_world, ball_world[None])[0]
        dy, dx = (int(v) for v in self._rng.integers(0, 16, 2))
        _render(self._rays, self._background, self._noise, dy, dx, plate_roi, rot,
                o, self._half,
                np.array([look.plate_gray, 1.0 / look.plate_texture_m, plate_shade]),
                ball_roi, centre, float(radius_m), np.asarray(look.ball_bgr, float), self._light,
                np.array([look.ambient, look.diffuse]), out)
        return out
