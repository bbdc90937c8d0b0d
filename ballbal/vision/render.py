"""Synthetic camera images with known truth: ball scenes, chessboards, the default virtual rig.

Images are rendered by inverse mapping: each pixel is undistorted into a ray (OpenCV's lens
model, :mod:`ballbal.vision.raycast`), the ray is intersected with the scene and coloured.
Chessboards (:mod:`ballbal.vision.chessboard_render`, re-exported here) are anti-aliased by
supersampling. Ball scenes are anti-aliased analytically: the ball's silhouette and the plate's
edges get the area coverage of a one-pixel box filter from their signed distance
(:func:`~ballbal.vision.raycast.edge_coverage`), which costs one sample per pixel, so a 659 x 493
frame takes a few milliseconds; the floor with its clutter is cached, per frame only the plate
and the ball's region of interest are shaded. Pixel centres sit at integer coordinates.

The virtual rig (:func:`default_virtual_stereo_rig`) fixes the frames used by tests and the
virtual cameras: W is the robot base frame, z up; the plate's home pose is
:data:`PLATE_HOME_WORLD` (0.6, 0, 0.5) m, level; both cameras stand about 1.5 m from it on the far
side (+x), 0.45 m apart along y, looking down at the plate centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ballbal.vision.ball_model import chroma_rg
from ballbal.vision.chessboard_render import (  # noqa: F401  (re-exported: part of this interface)
    ChessboardImage,
    chessboard_points,
    render_chessboard,
)
from ballbal.vision.geometry import PinholeCamera, look_at, project, transform_points
from ballbal.vision.raycast import downsample, edge_coverage, plane_hits, sample_rays  # noqa: F401


#: Centre of the plate's top surface at the home pose, in W (m).
PLATE_HOME_WORLD = (0.6, 0.0, 0.5)
#: Image size of the Prosilica GC655C, (width, height) px.
GC655C_SIZE = (659, 493)


def world_from_plate_home() -> np.ndarray:
    """(4, 4) the level plate at :data:`PLATE_HOME_WORLD`."""
    out = np.eye(4)
    out[:3, 3] = PLATE_HOME_WORLD
    return out


def default_virtual_stereo_rig() -> tuple[PinholeCamera, PinholeCamera]:
    """The virtual GC655C pair (left, right): f ~ 850 px, mild distortion, baseline 0.45 m.

    The left camera is the one whose image x axis points towards the right camera. Both stand at
    x = 1.6 m, z = 1.6 m (1.49 m from the plate centre), y = -/+0.225 m, and look at the plate
    centre, so the plate (0.6 m wide) fills about half of each image.
    """
    target = np.array(PLATE_HOME_WORLD)
    left = PinholeCamera(
        camera_matrix=np.array([[852.0, 0.0, 331.4], [0.0, 851.0, 243.2], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([-0.12, 0.09, 4e-4, -3e-4, 0.0]),
        image_size=GC655C_SIZE,
        cam_from_world=look_at([1.6, -0.225, 1.6], target),
    )
    right = PinholeCamera(
        camera_matrix=np.array([[846.0, 0.0, 327.9], [0.0, 845.5, 248.1], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([-0.10, 0.07, -2e-4, 5e-4, 0.0]),
        image_size=GC655C_SIZE,
        cam_from_world=look_at([1.6, 0.225, 1.6], target),
    )
    return left, right


# --- ball scenes -----------------------------------------------------------------------------

#: Raw sensor layout of rendered Bayer images: GenICam ``BayerRG8``, R at (row 0, col 0), G at
#: (0, 1) and (1, 0), B at (1, 1). Demosaic with ``cv2.COLOR_BayerRGGB2BGR``.
BAYER_PATTERN = "RGGB"


@dataclass(frozen=True)
class SceneLook:
    """Appearance of a ball scene; colours are BGR reflectances in [0, 1].

    Attributes
    ----------
    ball_bgr : (3,) ball albedo (default: a basketball's orange).
    plate_gray : plate albedo; the plate carries a faint checker texture of ``plate_texture_m``.
    plate_size_m : (length along the plate's x, width along y) of the plate rectangle.
    ambient, diffuse : Lambert shading, intensity = ambient + diffuse * max(0, n . l).
    light_dir_world : (3,) direction towards the light, W.
    floor_z_m : height of the floor plane in W; it carries the clutter.
    clutter_count : random shapes on the floor; their colours keep a chroma distance of at least
        ``clutter_min_chroma_distance`` (normalized rg) from the ball, so the scene has no
        ball-coloured clutter.
    noise_std_dn : Gaussian sensor noise, digital numbers.
    """

    ball_bgr: tuple[float, float, float] = (0.10, 0.32, 0.78)
    plate_gray: float = 0.55
    plate_size_m: tuple[float, float] = (0.6, 0.6)
    plate_texture_m: float = 0.05
    ambient: float = 0.35
    diffuse: float = 0.6
    light_dir_world: tuple[float, float, float] = (0.3, -0.2, 1.0)
    floor_z_m: float = 0.0
    clutter_count: int = 60
    clutter_min_chroma_distance: float = 0.08
    noise_std_dn: float = 2.0

    def __post_init__(self) -> None:
        if not all(0.0 <= c <= 1.0 for c in self.ball_bgr):
            raise ValueError(f"ball_bgr must lie in [0, 1], got {self.ball_bgr}")
        if min(self.plate_size_m) <= 0 or self.plate_texture_m <= 0:
            raise ValueError("plate_size_m and plate_texture_m must be > 0")
        if self.ambient < 0 or self.diffuse < 0 or self.noise_std_dn < 0:
            raise ValueError("ambient, diffuse and noise_std_dn must be >= 0")

    @property
    def light_unit_world(self) -> np.ndarray:
        """(3,) unit vector towards the light."""
        v = np.asarray(self.light_dir_world, dtype=float)
        return v / np.linalg.norm(v)


def clutter_texture(look: SceneLook, rng: np.random.Generator, texel_m: float = 0.004,
                    extent_m: tuple[float, float, float, float] = (-1.0, 3.0, -2.0, 2.0)):
    """Floor texture (h, w, 3) float32 BGR of random discs, boxes and triangles, seeded.

    Returns the texture and ``(x_min, y_min, texel_m)`` so that texel (row, col) covers the
    floor point x = x_min + col * texel_m, y = y_min + row * texel_m.
    """
    x0, x1, y0, y1 = extent_m
    w, h = int((x1 - x0) / texel_m), int((y1 - y0) / texel_m)
    texture = np.empty((h, w, 3), np.float32)
    texture[:] = (0.35, 0.38, 0.40)
    ball_rg = chroma_rg(np.asarray(look.ball_bgr))[0]
    drawn = 0
    while drawn < look.clutter_count:
        colour = rng.uniform(0.05, 0.95, 3)
        if np.linalg.norm(chroma_rg(colour)[0] - ball_rg) < look.clutter_min_chroma_distance:
            continue
        drawn += 1
        centre = rng.uniform((0, 0), (w, h))
        size = rng.uniform(0.03, 0.25) / texel_m
        kind = rng.integers(3)
        c = tuple(float(v) for v in colour)
        if kind == 0:
            cv2.circle(texture, tuple(int(v) for v in centre), int(size / 2), c, -1, cv2.LINE_AA)
        else:
            n = 4 if kind == 1 else 3
            angles = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / n
            pts = centre + 0.5 * size * np.stack([np.cos(angles), np.sin(angles)], axis=1)
            cv2.fillPoly(texture, [np.rint(pts).astype(np.int32)], c, cv2.LINE_AA)
    return texture, (x0, y0, texel_m)


def _plate_texture(look: SceneLook, texel_m: float = 0.002):
    """Plate texture (h, w, 2) float32 (albedo * alpha, alpha) with a transparent 2-texel rim,
    and the (3, 3) map from texel (col, row, 1) to plate (x, y, 1).

    The rim makes bilinear sampling put alpha = 1/2 exactly on the plate's edge.
    """
    nx, ny = (int(round(s / texel_m)) for s in look.plate_size_m)
    x = (np.arange(nx) + 0.5) * texel_m - look.plate_size_m[0] / 2
    y = (np.arange(ny) + 0.5) * texel_m - look.plate_size_m[1] / 2
    k = np.pi / look.plate_texture_m
    checker = np.sign(np.sin(k * y)[:, None] * np.sin(k * x)[None, :])
    texture = np.zeros((ny + 4, nx + 4, 2), np.float32)
    texture[2:-2, 2:-2, 0] = look.plate_gray * (1.0 + 0.06 * checker)
    texture[2:-2, 2:-2, 1] = 1.0
    plate_from_texel = np.array([[texel_m, 0.0, -look.plate_size_m[0] / 2 + (0.5 - 2) * texel_m],
                                 [0.0, texel_m, -look.plate_size_m[1] / 2 + (0.5 - 2) * texel_m],
                                 [0.0, 0.0, 1.0]])
    return texture, plate_from_texel


@dataclass(frozen=True)
class BallImage:
    """One rendered camera image of a ball scene, with its truth.

    Attributes
    ----------
    image : (height, width, 3) uint8 BGR, or (height, width) uint8 raw Bayer (:data:`BAYER_PATTERN`).
    ball_world : (3,) ball centre in W, or None for a scene without ball.
    radius_m : ball radius.
    world_from_plate : (4, 4) plate pose.
    camera : the camera.
    """

    image: np.ndarray
    ball_world: np.ndarray | None
    radius_m: float
    world_from_plate: np.ndarray
    camera: PinholeCamera


class BallScene:
    """One camera's view of a floor with clutter, a plate and a ball; the floor is cached.

    Parameters
    ----------
    camera : the camera.
    look : appearance.
    floor : a texture from :func:`clutter_texture`; pass the same one to both cameras of a rig.
    rng : seeded generator for the sensor noise.
    """

    def __init__(self, camera: PinholeCamera, look: SceneLook, floor, rng: np.random.Generator):
        self.camera, self.look, self.rng = camera, look, rng
        self.rays = sample_rays(camera, 1)
        world_from_cam = camera.world_from_cam
        texture, (x0, y0, texel) = floor
        cam_from_floor = camera.cam_from_world.copy()
        cam_from_floor[:3, 3] += cam_from_floor[:3, :3] @ np.array([0.0, 0.0, look.floor_z_m])
        x, y, depth = plane_hits(self.rays, cam_from_floor)
        map_x = ((x - x0) / texel - 0.5).astype(np.float32)
        map_y = ((y - y0) / texel - 0.5).astype(np.float32)
        floor_img = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0.5, 0.5, 0.5))
        shade = look.ambient + look.diffuse * max(0.0, look.light_unit_world[2])
        floor_img = np.where(np.isfinite(depth)[..., None], floor_img * shade, 0.6)
        self.background = floor_img.astype(np.float32)
        self.light_cam = (camera.cam_from_world[:3, :3] @ look.light_unit_world).astype(np.float32)
        h, w = self.background.shape[:2]
        self.noise = rng.normal(0.0, look.noise_std_dn, (h + 16, w + 16)).astype(np.float32)
        del world_from_cam
        # where each pixel would be without distortion: the plate is drawn there by a homography
        k = camera.camera_matrix
        z = self.rays[..., 2]
        self.ideal = np.stack([k[0, 0] * self.rays[..., 0] / z + k[0, 1] * self.rays[..., 1] / z
                               + k[0, 2], k[1, 1] * self.rays[..., 1] / z + k[1, 2]],
                              axis=-1).astype(np.float32)
        self.plate_texture, self.plate_from_texel = _plate_texture(look)

    def _roi(self, p_world: np.ndarray, reach_m: float) -> tuple[slice, slice] | None:
        """Pixel box (rows, cols) holding the images of points (n, 3) grown by ``reach_m``."""
        p_cam = transform_points(self.camera.cam_from_world, p_world)
        if np.any(p_cam[:, 2] <= reach_m):
            return None
        uv = project(self.camera, p_world)
        grow = self.camera.camera_matrix[0, 0] * reach_m * 1.3 / p_cam[:, 2] + 3.0
        w, h = self.camera.image_size
        c0 = int(max(np.floor(np.min(uv[:, 0] - grow)), 0))
        c1 = int(min(np.ceil(np.max(uv[:, 0] + grow)) + 1, w))
        r0 = int(max(np.floor(np.min(uv[:, 1] - grow)), 0))
        r1 = int(min(np.ceil(np.max(uv[:, 1] + grow)) + 1, h))
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _plate_layer(self, roi, world_from_plate, light_cam):
        """Premultiplied plate colour (h, w) and coverage (h, w) inside ``roi``.

        Each pixel's undistorted position goes through the homography undistorted pixel ->
        texel, and the texture is sampled there: lens distortion without a ray per pixel,
        anti-aliased by bilinear sampling of the texture's alpha.
        """
        cam_from_plate = self.camera.cam_from_world @ world_from_plate
        ideal_from_texel = (self.camera.camera_matrix @ cam_from_plate[:3][:, [0, 1, 3]]
                            @ self.plate_from_texel)
        ideal = self.ideal[roi]
        texel = cv2.perspectiveTransform(ideal.reshape(-1, 1, 2), np.linalg.inv(ideal_from_texel))
        layer = cv2.remap(self.plate_texture, texel.reshape(ideal.shape), None, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        shade = self.look.ambient + self.look.diffuse * abs(float(cam_from_plate[:3, 2] @ light_cam))
        return layer[..., 0] * np.float32(shade), layer[..., 1]

    def _ball_layer(self, roi, centre_cam, radius_m, light_cam):
        """Ball colour (h, w, 3) premultiplied by coverage, coverage (h, w), depth (h, w).

        Per ray e: b = e . c, distance of the ray from the centre d = sqrt(|c|^2 - b^2), the hit
        at depth b - sqrt(R^2 - d^2); rays that miss (the anti-aliased rim) use the closest
        point. The normal (p - c) / max(d, R) never needs a 3-vector per pixel for Lambert:
        n . l = (depth (e . l) - c . l) / max(d, R).
        """
        rays = self.rays[roi]
        centre = centre_cam.astype(np.float32)
        b = rays @ centre
        perp = np.sqrt(np.maximum(float(centre @ centre) - b * b, 0.0))
        coverage = edge_coverage(perp - radius_m)
        depth = b - np.sqrt(np.maximum(radius_m * radius_m - perp * perp, 0.0))
        n_dot_l = (depth * (rays @ light_cam) - float(centre @ light_cam)) / np.maximum(perp, radius_m)
        shade = coverage * (self.look.ambient + self.look.diffuse * np.maximum(n_dot_l, 0.0))
        return shade[..., None] * np.asarray(self.look.ball_bgr, np.float32), coverage, depth

    def _composite(self, frame, roi, plate, ball):
        """Shade ``roi`` of ``frame`` (h, w, 3): the ball over or under the ``plate`` layer.

        ``plate`` = (premultiplied colour (h, w), coverage (h, w), depth (h, w)) in ``roi``;
        ``ball`` = (centres in the camera frame (n_sub, 3), radius, light in the camera frame).
        """
        base = self.background[roi]
        p_col, p_cov, p_depth = (a[..., None] for a in plate)
        centres, radius_m, light_cam = ball
        b_col = np.zeros_like(base)
        b_cov = np.zeros(base.shape[:2] + (1,), np.float32)
        b_depth = np.zeros(base.shape[:2] + (1,), np.float32)
        for c in centres:  # motion blur: average the ball over the exposure
            col, cov, depth = self._ball_layer(roi, c, radius_m, light_cam)
            b_col += col / len(centres)
            b_cov += cov[..., None] / len(centres)
            b_depth += depth[..., None] / len(centres)
        under_plate = base * (1.0 - p_cov) + p_col
        plate_in_front = (b_depth > p_depth) & (p_cov > 0) & (b_cov > 0)
        if not plate_in_front.any():
            frame[roi] = b_col + (1.0 - b_cov) * under_plate
            return
        ball_first = b_col + (1.0 - b_cov) * under_plate
        plate_first = (b_col + (1.0 - b_cov) * base) * (1.0 - p_cov) + p_col
        frame[roi] = np.where(plate_in_front, plate_first, ball_first)

    def render(
        self,
        ball_world: np.ndarray | None,
        world_from_plate: np.ndarray,
        radius_m: float = 0.122,
        *,
        brightness: float = 1.0,
        light_dir_world: np.ndarray | None = None,
        velocity_world: np.ndarray | None = None,
        exposure_s: float = 0.0,
        bayer: bool = True,
    ) -> BallImage:
        """Render one frame.

        Parameters
        ----------
        ball_world : (3,) ball centre in W at mid-exposure; None for no ball.
        world_from_plate : (4, 4) plate pose; the plate is the z = 0 rectangle of that frame.
        radius_m : ball radius.
        brightness : factor on all light (lighting changes); 1 is nominal.
        light_dir_world : (3,) direction towards the light for ball and plate; None: the look's.
        velocity_world : (3,) ball velocity for motion blur over ``exposure_s``.
        exposure_s : exposure time; with a velocity, the ball is averaged over 8 positions.
        bayer : raw :data:`BAYER_PATTERN` mosaic (h, w) instead of BGR (h, w, 3).
        """
        light = self.look.light_unit_world if light_dir_world is None else (
            np.asarray(light_dir_world, float) / np.linalg.norm(light_dir_world))
        light_cam = (self.camera.cam_from_world[:3, :3] @ light).astype(np.float32)
        frame = self.background.copy()
        w, h = self.camera.image_size
        plate_col = np.zeros((h, w), np.float32)
        plate_cov = np.zeros((h, w), np.float32)
        hx, hy = self.look.plate_size_m[0] / 2, self.look.plate_size_m[1] / 2
        corners = transform_points(world_from_plate, np.array(
            [[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]]))
        roi = self._roi(corners, 0.0)
        if roi is not None:
            plate_col[roi], plate_cov[roi] = self._plate_layer(roi, world_from_plate, light_cam)
            frame[roi] = frame[roi] * (1.0 - plate_cov[roi][..., None]) + plate_col[roi][..., None]
        if ball_world is not None:
            ball_world = np.asarray(ball_world, dtype=float)
            n_sub = 8 if (velocity_world is not None and exposure_s > 0) else 1
            offsets = np.zeros((1, 3)) if n_sub == 1 else (
                np.outer((np.arange(n_sub) + 0.5) / n_sub - 0.5, velocity_world) * exposure_s)
            path = ball_world + offsets
            roi = self._roi(path, radius_m)
            if roi is not None:
                _, _, depth = plane_hits(self.rays[roi], self.camera.cam_from_world @ world_from_plate)
                centres = transform_points(self.camera.cam_from_world, path)
                self._composite(frame, roi, (plate_col[roi], plate_cov[roi], depth),
                                (centres, radius_m, light_cam))
        image = self._expose(frame, brightness, bayer)
        return BallImage(image, ball_world, radius_m, np.array(world_from_plate, float),
                         self.camera)

    def _expose(self, frame: np.ndarray, brightness: float, bayer: bool) -> np.ndarray:
        """Linear radiance (h, w, 3) -> uint8 image with noise, BGR or Bayer."""
        h, w = frame.shape[:2]
        dy, dx = self.rng.integers(0, 16, 2)
        noise = self.noise[dy:dy + h, dx:dx + w]
        if bayer:
            raw = np.empty((h, w), np.float32)
            raw[0::2, 0::2] = frame[0::2, 0::2, 2]
            raw[0::2, 1::2] = frame[0::2, 1::2, 1]
            raw[1::2, 0::2] = frame[1::2, 0::2, 1]
            raw[1::2, 1::2] = frame[1::2, 1::2, 0]
            out = cv2.scaleAdd(raw, 255.0 * brightness, noise)
        else:
            out = cv2.scaleAdd(frame, 255.0 * brightness, cv2.merge([noise, noise[::-1], noise[:, ::-1]]))
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)
