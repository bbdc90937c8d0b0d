"""Camera geometry, pure numpy: pinhole cameras with OpenCV's distortion model, projection,
frames. No cv2 here, so the math can be tested and reused without OpenCV.

Frames live in names: ``cam_from_world`` (4, 4) maps homogeneous points of W into the camera
frame (x right, y down, z forward, OpenCV's convention); points ``p_world`` (n, 3); pixels
``uv_px`` (n, 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """One calibrated camera.

    Attributes
    ----------
    camera_matrix : (3, 3) intrinsics K, pixels.
    dist_coeffs : (5,) OpenCV distortion k1, k2, p1, p2, k3.
    image_size : (width, height) in pixels.
    cam_from_world : (4, 4) rigid transform from W to the camera frame, metres.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    cam_from_world: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=float)
        d = np.asarray(self.dist_coeffs, dtype=float).reshape(-1)
        t = np.asarray(self.cam_from_world, dtype=float)
        if k.shape != (3, 3):
            raise ValueError(f"camera_matrix must be (3, 3), got {k.shape}")
        if d.shape != (5,):
            raise ValueError(f"dist_coeffs must have 5 entries, got {d.shape}")
        if t.shape != (4, 4):
            raise ValueError(f"cam_from_world must be (4, 4), got {t.shape}")
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "cam_from_world", t)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def world_from_cam(self) -> np.ndarray:
        """(4, 4) inverse of ``cam_from_world``."""
        return invert_rigid(self.cam_from_world)

    @property
    def centre_world(self) -> np.ndarray:
        """(3,) the optical centre in W."""
        return self.world_from_cam[:3, 3]


def invert_rigid(a_from_b: np.ndarray) -> np.ndarray:
    """Inverse (4, 4) of a rigid transform (4, 4)."""
    rot = a_from_b[:3, :3]
    out = np.eye(4)
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ a_from_b[:3, 3]
    return out


def rigid_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform from a rotation (3, 3) and a translation (3,)."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return out


def transform_points(a_from_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Points (n, 3) in frame b mapped into frame a by the (4, 4) transform ``a_from_b``."""
    p_b = np.asarray(p_b, dtype=float)
    return p_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def distort_normalized(xy: np.ndarray, dist_coeffs: np.ndarray) -> np.ndarray:
    """OpenCV's radial-tangential distortion of normalized image points (n, 2) -> (n, 2)."""
    k1, k2, p1, p2, k3 = dist_coeffs
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project(camera: PinholeCamera, p_world: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) of world points (n, 3), with distortion (matches ``cv2.projectPoints``)."""
    p_cam = transform_points(camera.cam_from_world, np.atleast_2d(p_world))
    xy = p_cam[:, :2] / p_cam[:, 2:3]
    xy_d = distort_normalized(xy, camera.dist_coeffs)
    k = camera.camera_matrix
    u = k[0, 0] * xy_d[:, 0] + k[0, 1] * xy_d[:, 1] + k[0, 2]
    v = k[1, 1] * xy_d[:, 1] + k[1, 2]
    return np.stack([u, v], axis=1)


def undistort_normalized(
    xy_d: np.ndarray, dist_coeffs: np.ndarray, iterations: int = 4
) -> np.ndarray:
    """Inverse of :func:`distort_normalized`: distorted normalized points (n, 2) -> (n, 2).

    Newton's method on the 2x2 Jacobian of the distortion, starting from the distorted point;
    for the mild lenses of machine-vision cameras four steps reach ~1e-13.
    """
    k1, k2, p1, p2, k3 = dist_coeffs
    xy_d = np.asarray(xy_d, dtype=float)
    xd, yd = xy_d[:, 0], xy_d[:, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        j_xx = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
        j_yy = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
        j_xy = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
        det = j_xx * j_yy - j_xy * j_xy
        x = x - (j_yy * fx - j_xy * fy) / det
        y = y - (j_xx * fy - j_xy * fx) / det
    return np.stack([x, y], axis=1)


def pixel_rays(camera: PinholeCamera, uv_px: np.ndarray) -> np.ndarray:
    """Unit rays (n, 3) in the camera frame through pixels (n, 2), distortion removed."""
    k = camera.camera_matrix
    uv_px = np.asarray(uv_px, dtype=float)
    y_d = (uv_px[:, 1] - k[1, 2]) / k[1, 1]
    x_d = (uv_px[:, 0] - k[0, 2] - k[0, 1] * y_d) / k[0, 0]
    xy = undistort_normalized(np.stack([x_d, y_d], axis=1), camera.dist_coeffs)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def look_at(eye_world: np.ndarray, target_world: np.ndarray, up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``cam_from_world`` (4, 4) of a camera at ``eye_world`` (3,) looking at ``target_world`` (3,).

    OpenCV axes: z forward, x right, y down; image "up" is as close to ``up_world`` as possible.
    """
    eye = np.asarray(eye_world, dtype=float)
    forward = np.asarray(target_world, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up_world, dtype=float))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([right, down, forward], axis=1)
    world_from_cam[:3, 3] = eye
    return invert_rigid(world_from_cam)
