"""The virtual rig's renderer: raw Bayer frames of the ball scene of ``vision/render.py``, fast.

:class:`~ballbal.vision.render.BallScene` is the reference renderer (numpy, ~10 ms per frame
here). The virtual rig must render two frames every 20 ms on a machine that also runs the
simulated KRC, the FRI client and the loop (on 2 cores), so :class:`VirtualCamera` renders the
same scene in a few compiled passes that compute only the Bayer channel each pixel records, and
only where something moves:

* the floor with its clutter, the rays and the sensor noise field are :class:`BallScene`'s own.
  The floor is static: for each of :data:`NOISE_SHIFTS` placements of the noise field the
  finished uint8 floor frame is cached at start, and a frame begins as a copy of one (~10 us);
* the plate (checker-textured rectangle, Lambert shading) is shaded in its region of interest,
  the ball (Lambert-shaded sphere, in depth order with the plate) in its own; both get their
  edge coverage from the signed distance divided by its central-difference gradient, as
  ``BallScene.render`` does without motion blur;
* the passes are float32 loops over planar (structure-of-arrays) rays padded by one pixel, one
  row at a time with unsigned column offsets and without branches, so that LLVM vectorises
  them (numba's wrap-around of negative indices, and ``if``s on the pixel, left the loops
  scalar and 3x slower): the edge coverage is computed everywhere and selected; the plate's
  depth is computed only where the ball is. 0.6 ms per camera frame here (a ball on the
  plate; ``benchmarks/bench_vision.py`` prints it), against 1.7 ms for the scalar passes and
  ~10 ms for the reference. ``tests/rig/test_virtual.py`` checks that the two renderers agree
  to a digital number or two.
"""

from __future__ import annotations

from ballbal._numba import numba
import numpy as np

from ballbal.vision.geometry import PinholeCamera, transform_points
from ballbal.vision.render import BallScene, SceneLook

_jit = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=True, boundscheck=False)
_F = np.float32
#: m: the half-width of the band around an edge where coverage is computed (pixels span < 5 mm).
_EDGE_BAND = _F(0.01)
#: Placements (row, col offsets) of the sensor noise field, one cached floor frame each.
NOISE_SHIFTS = tuple((5 * (k // 4), 5 * (k % 4)) for k in range(16))
_NO_ROI = np.zeros(4, np.int64)
# unsigned column offsets: with signed ones numba wraps negative indices around, and the
# branches that takes keep LLVM from vectorising the loops over a row (3x slower)
_U1, _U2 = np.uint64(1), np.uint64(2)


@_jit
def _plate_pass(rx, ry, rz, box, k, signed, colour):
    """Into the padded (h + 2, w + 2) buffers, for the image pixels of ``box`` (r0, r1, c0, c1)
    grown by one: the plate's signed rectangle function max(|x| - hx, |y| - hy) (m; 1e3 where
    the plate's plane is behind the camera) and its shaded checker value.

    ``k`` (17,) float32: cam_from_plate rotation (column-major), the camera centre's plate
    coordinates negated (3), half sizes (2), 1 / checker size, the two checker values.
    """
    r00, r10, r20, r01, r11, r21, r02, r12, r22, o0, o1, o2, hx, hy, tk, even, odd = k
    for i in range(box[0], box[1] + 2):
        x_row, y_row, z_row, s_row, c_row = rx[i], ry[i], rz[i], signed[i], colour[i]
        for j in range(np.uint64(box[2]), np.uint64(box[3]) + _U2):
            x_, y_, z_ = x_row[j], y_row[j], z_row[j]
            ax = x_ * r00 + y_ * r10 + z_ * r20
            ay = x_ * r01 + y_ * r11 + z_ * r21
            az = x_ * r02 + y_ * r12 + z_ * r22
            d = o2 / az
            x, y = d * ax - o0, d * ay - o1
            s = max(abs(x) - hx, abs(y) - hy)
            s_row[j] = s if d > _F(0.0) else _F(1e3)
            # the reference's sign(sin(pi x / t) sin(pi y / t)): + where floor(x / t) and
            # floor(y / t) have the same parity
            n = np.floor(tk * x) + np.floor(tk * y)
            c_row[j] = odd if n - _F(2.0) * np.floor(_F(0.5) * n) > _F(0.5) else even


@_jit
def _ball_pass(rx, ry, rz, box, centre, signed):
    """The ball's signed silhouette function (ray's distance from the centre - radius, m) into
    the padded buffer ``signed`` for the image pixels of ``box`` grown by one.
    ``centre`` (4,) float32: the ball's centre in the camera frame and its radius."""
    cx, cy, cz, radius = centre
    c2 = cx * cx + cy * cy + cz * cz
    for i in range(box[0], box[1] + 2):
        x_row, y_row, z_row, s_row = rx[i], ry[i], rz[i], signed[i]
        for j in range(np.uint64(box[2]), np.uint64(box[3]) + _U2):
            proj = x_row[j] * cx + y_row[j] * cy + z_row[j] * cz
            s_row[j] = np.sqrt(max(c2 - proj * proj, _F(0.0))) - radius


@_jit
def _coverage(north, row, south, j):
    """Area fraction inside an edge at image column ``j`` of a row of a padded signed buffer
    (``row``, the rows above and below it ``north`` and ``south``): 1 or 0 beyond
    ``_EDGE_BAND`` of the edge, else 0.5 - s / |central gradient|, clipped. Computed
    everywhere and selected (no branch: the loops that call it are vectorised)."""
    v = row[j + _U1]
    gx = _F(0.5) * (row[j + _U2] - row[j])
    gy = _F(0.5) * (south[j + _U1] - north[j + _U1])
    edge = min(max(_F(0.5) - v / max(np.sqrt(gx * gx + gy * gy), _F(1e-12)), _F(0.0)), _F(1.0))
    return _F(1.0) if v < -_EDGE_BAND else (_F(0.0) if v > _EDGE_BAND else edge)


@_jit
def _expose(value, noise):
    """Radiance in [0, 1] plus noise (DN) -> uint8."""
    return np.uint8(min(max(value * _F(255.0) + noise + _F(0.5), _F(0.0)), _F(255.0)))


@_jit
def _plate_composite(floor, noise, dy, dx, box, signed, colour, out):
    """The plate over the floor (``floor`` (h, w) float32 in [0, 1]) in ``box`` of ``out``."""
    for i in range(box[0], box[1]):
        north, row, south, c_row = signed[i], signed[i + 1], signed[i + 2], colour[i + 1]
        f_row, n_row, o_row = floor[i], noise[dy + i, dx:], out[i]
        for j in range(np.uint64(box[2]), np.uint64(box[3])):
            base = f_row[j]
            value = base + _coverage(north, row, south, j) * (c_row[j + _U1] - base)
            o_row[j] = _expose(value, n_row[j])


@_jit
def _ball_composite(rx, ry, rz, floor, noise, dy, dx, box, p_signed, p_colour, plate_k,
                    b_signed, centre, k, out):
    """The ball over or under the plate in ``box`` of ``out`` (pixels it does not cover keep
    their value). ``k`` (8,) float32: ambient, diffuse, the light direction in the camera
    frame (3), the ball's albedo in R, G, B. ``centre`` as in :func:`_ball_pass`, ``plate_k``
    as in :func:`_plate_pass` (the plate's depth is computed here, where the ball is)."""
    cx, cy, cz, radius = centre
    r02, r12, r22, o2 = plate_k[6], plate_k[7], plate_k[8], plate_k[11]
    ambient, diffuse, lx, ly, lz = k[0], k[1], k[2], k[3], k[4]
    c2 = cx * cx + cy * cy + cz * cz
    for i in range(box[0], box[1]):
        # RGGB: R at (even, even), B at (odd, odd), G elsewhere
        a_even, a_odd = (k[5], k[6]) if i % 2 == 0 else (k[6], k[7])
        x_row, y_row, z_row = rx[i + 1], ry[i + 1], rz[i + 1]
        b_north, b_row, b_south = b_signed[i], b_signed[i + 1], b_signed[i + 2]
        p_north, p_row, p_south = p_signed[i], p_signed[i + 1], p_signed[i + 2]
        c_row, f_row, n_row, o_row = p_colour[i + 1], floor[i], noise[dy + i, dx:], out[i]
        for j in range(np.uint64(box[2]), np.uint64(box[3])):  # branch-free: vectorised
            b_cov = _coverage(b_north, b_row, b_south, j)
            p_cov = _coverage(p_north, p_row, p_south, j)
            x_, y_, z_ = x_row[j + _U1], y_row[j + _U1], z_row[j + _U1]
            proj = x_ * cx + y_ * cy + z_ * cz
            perp2 = max(c2 - proj * proj, _F(0.0))
            b_depth = proj - np.sqrt(max(radius * radius - perp2, _F(0.0)))
            nx, ny, nz = b_depth * x_ - cx, b_depth * y_ - cy, b_depth * z_ - cz
            lam = (nx * lx + ny * ly + nz * lz) / max(np.sqrt(nx * nx + ny * ny + nz * nz),
                                                      _F(1e-9))
            albedo = a_even if j % _U2 == 0 else a_odd
            b_col = b_cov * (ambient + diffuse * max(lam, _F(0.0))) * albedo
            base, p_col = f_row[j], c_row[j + _U1]
            ball_first = b_col + (_F(1.0) - b_cov) * (base + p_cov * (p_col - base))
            under_ball = b_col + (_F(1.0) - b_cov) * base
            plate_first = under_ball + p_cov * (p_col - under_ball)
            p_depth = o2 / (x_ * r02 + y_ * r12 + z_ * r22)  # (<= 0: behind the camera)
            value = ball_first if b_depth < p_depth or p_depth <= _F(0.0) else plate_first
            exposed = _expose(value, n_row[j])
            o_row[j] = o_row[j] if b_cov == _F(0.0) else exposed  # not the ball's: kept


@_jit
def _box(cam_from_points, points, kmat, dist, width, height, reach):
    """(4,) int64 rows r0, r1, cols c0, c1 of the pixels holding ``points`` (n, 3) +- ``reach``
    (m), the points given in a frame that ``cam_from_points`` (4, 4) maps into the camera's;
    all zero when empty or when a point is within ``reach`` of the camera's plane. The
    reference renderer's region of interest (``BallScene._roi``) in float64, without its numpy
    calls' overhead. ``kmat`` (3, 3) the intrinsics, ``dist`` (5,) OpenCV's k1, k2, p1, p2, k3."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    u0, u1, v0, v1 = np.inf, -np.inf, np.inf, -np.inf
    for n in range(points.shape[0]):
        m, q = cam_from_points, points[n]
        px = m[0, 0] * q[0] + m[0, 1] * q[1] + m[0, 2] * q[2] + m[0, 3]
        py = m[1, 0] * q[0] + m[1, 1] * q[1] + m[1, 2] * q[2] + m[1, 3]
        pz = m[2, 0] * q[0] + m[2, 1] * q[1] + m[2, 2] * q[2] + m[2, 3]
        if pz <= reach:
            return np.zeros(4, np.int64)
        x, y = px / pz, py / pz
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        u = kmat[0, 0] * xd + kmat[0, 1] * yd + kmat[0, 2]
        v = kmat[1, 1] * yd + kmat[1, 2]
        grow = kmat[0, 0] * reach * 1.3 / pz + 3.0
        u0, u1 = min(u0, u - grow), max(u1, u + grow)
        v0, v1 = min(v0, v - grow), max(v1, v + grow)
    box = np.zeros(4, np.int64)
    c0, c1 = int(max(np.floor(u0), 0.0)), int(min(np.ceil(u1) + 1.0, width))
    r0, r1 = int(max(np.floor(v0), 0.0)), int(min(np.ceil(v1) + 1.0, height))
    if c0 < c1 and r0 < r1:
        box[0], box[1], box[2], box[3] = r0, r1, c0, c1
    return box


def _union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4,) bounding box (r0, r1, c0, c1) of two boxes, either possibly empty."""
    boxes = [x for x in (a, b) if x[1] > x[0]]
    if not boxes:
        return _NO_ROI
    return np.array([min(x[0] for x in boxes), max(x[1] for x in boxes),
                     min(x[2] for x in boxes), max(x[3] for x in boxes)], np.int64)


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
        padded = np.pad(self.scene.rays, ((1, 1), (1, 1), (0, 0)), mode="edge")
        self._rays = tuple(np.ascontiguousarray(padded[..., k], np.float32) for k in range(3))
        background = self.scene.background
        raw = np.empty(background.shape[:2], np.float32)  # the channel each pixel records
        raw[0::2, 0::2] = background[0::2, 0::2, 2]
        raw[0::2, 1::2] = background[0::2, 1::2, 1]
        raw[1::2, 0::2] = background[1::2, 0::2, 1]
        raw[1::2, 1::2] = background[1::2, 1::2, 0]
        self._floor = raw
        self._noise = np.ascontiguousarray(self.scene.noise, dtype=np.float32)
        height, width = raw.shape
        self._floor_frames = [
            np.clip(raw * 255.0 + self._noise[dy:dy + height, dx:dx + width] + 0.5, 0, 255)
            .astype(np.uint8) for dy, dx in NOISE_SHIFTS]
        self._light = camera.cam_from_world[:3, :3] @ look.light_unit_world
        self._half = hx, hy = np.array(look.plate_size_m, float) / 2
        self._corners = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]])
        self._size = (width, height)
        self._buffers = tuple(np.zeros((height + 2, width + 2), np.float32) for _ in range(3))
        b, g, r = look.ball_bgr
        self._ball_k = np.array([look.ambient, look.diffuse, *self._light, r, g, b], np.float32)

    def _roi(self, cam_from_points: np.ndarray, points: np.ndarray, reach_m: float) -> np.ndarray:
        """(4,) int rows r0, r1, cols c0, c1 of the pixels holding points (n, 3) +- ``reach_m``
        (the reference renderer's region of interest, :func:`_box`)."""
        camera = self.camera
        return _box(cam_from_points, points, camera.camera_matrix, camera.dist_coeffs,
                    *self._size, reach_m)

    def render(self, ball_world: np.ndarray | None, world_from_plate: np.ndarray,
               radius_m: float, out: np.ndarray | None = None) -> np.ndarray:
        """One frame (height, width) uint8 Bayer; ``ball_world`` (3,) or None, plate (4, 4)."""
        shift = int(self._rng.integers(len(NOISE_SHIFTS)))
        dy, dx = NOISE_SHIFTS[shift]
        if out is None:
            out = self._floor_frames[shift].copy()
        else:
            out[:] = self._floor_frames[shift]
        hx, hy = self._half
        cam_from_world = self.camera.cam_from_world
        cam_from_plate = cam_from_world @ world_from_plate
        plate_box = self._roi(cam_from_plate, self._corners, 0.0)
        ball_box = _NO_ROI
        if ball_world is not None:
            ball_world = np.asarray(ball_world, float)
            ball_box = self._roi(cam_from_world, ball_world[None], radius_m)
        box = _union(plate_box, ball_box)
        if box[1] <= box[0]:
            return out
        look = self.look
        rot = cam_from_plate[:3, :3]
        o = cam_from_plate[:3, 3] @ rot  # the camera centre's plate coordinates, negated
        shade = look.plate_gray * (look.ambient
                                   + look.diffuse * abs(float(rot[:, 2] @ self._light)))
        plate_k = np.array([*rot.ravel(order="F"), *o, hx, hy, 1.0 / look.plate_texture_m,
                            1.06 * shade, 0.94 * shade], np.float32)
        p_signed, p_colour, b_signed = self._buffers
        floor, noise = self._floor, self._noise
        _plate_pass(*self._rays, box, plate_k, p_signed, p_colour)
        if plate_box[1] > plate_box[0]:
            _plate_composite(floor, noise, dy, dx, plate_box, p_signed, p_colour, out)
        if ball_box[1] > ball_box[0]:
            centre = np.append(cam_from_world[:3, :3] @ ball_world + cam_from_world[:3, 3],
                               radius_m).astype(np.float32)
            _ball_pass(*self._rays, ball_box, centre, b_signed)
            _ball_composite(*self._rays, floor, noise, dy, dx, ball_box, p_signed, p_colour,
                            plate_k, b_signed, centre, self._ball_k, out)
        return out
