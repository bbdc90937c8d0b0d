"""System calibration (thesis A.2): the stereo rig relative to the robot's world frame W.

A marker (or the ball) on the plate is moved to known robot poses; its pixels in both cameras
and its positions in W (from the poses) give the rig's pose by least squares on the
reprojection errors, optionally with the marker's place on the plate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ballbal.errors import UserError
from ballbal.model.ball import rotation
from ballbal.vision.geometry import PinholeCamera, project, rigid_transform, transform_points


def world_from_plate(plate_pose: np.ndarray) -> np.ndarray:
    """(4, 4) plate -> world for a pose q = [x_P, y_P, z_P, alpha_x, alpha_y] (5,);
    R = R_y(alpha_y) @ R_x(alpha_x) (DESIGN.md section 3)."""
    x, y, z, alpha_x, alpha_y = np.asarray(plate_pose, dtype=float)
    return rigid_transform(rotation(alpha_x, alpha_y), [x, y, z])


def marker_positions_world(plate_poses: np.ndarray, marker_in_plate: np.ndarray) -> np.ndarray:
    """(n, 3) marker positions in W for plate poses (n, 5) and the marker's position (3,) in P."""
    marker = np.asarray(marker_in_plate, dtype=float).reshape(1, 3)
    return np.vstack([transform_points(world_from_plate(q), marker) for q in plate_poses])


@dataclass(frozen=True)
class SystemResult:
    """The stereo rig located in W.

    Attributes
    ----------
    cam_left_from_world, cam_right_from_world : (4, 4) the cameras' poses.
    marker_in_plate : (3,) the marker in P, as given or as fitted.
    residuals_px : (n_obs, 2, 2) reprojection residual [camera (left, right), (u, v)].
    rms_px : RMS of all residuals; max_px : largest residual length.
    point_error : (n_obs,) distance (m) between the triangulated marker and its known position.
    """

    cam_left_from_world: np.ndarray
    cam_right_from_world: np.ndarray
    marker_in_plate: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    max_px: float
    point_error: np.ndarray


def _kabsch(p_a: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """(4, 4) rigid ``a_from_b`` that best maps points p_b (n, 3) onto p_a (n, 3)."""
    ca, cb = p_a.mean(axis=0), p_b.mean(axis=0)
    u, _, vt = np.linalg.svd((p_b - cb).T @ (p_a - ca))
    rot = vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
    return rigid_transform(rot, ca - rot @ cb)


def _triangulate(left: PinholeCamera, right: PinholeCamera, uv_left: np.ndarray,
                 uv_right: np.ndarray) -> np.ndarray:
    """(n, 3) points in W seen at pixels (n, 2) in both cameras (linear, after undistortion)."""
    rays = [cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.camera_matrix, cam.dist_coeffs).reshape(-1, 2).T
            for cam, uv in ((left, uv_left), (right, uv_right))]
    hom = cv2.triangulatePoints(left.cam_from_world[:3], right.cam_from_world[:3], *rays)
    return (hom[:3] / hom[3]).T


def calibrate_system(left: PinholeCamera, right: PinholeCamera, uv_left_px: np.ndarray,
                     uv_right_px: np.ndarray, p_world: np.ndarray | None = None, *,
                     plate_poses: np.ndarray | None = None,
                     marker_in_plate: Sequence[float] = (0.0, 0.0, 0.0),
                     fit_marker: bool = False) -> SystemResult:
    """Locate the rig in W from a marker seen at ``uv_left_px`` / ``uv_right_px`` (n, 2).

    The marker is either at known positions ``p_world`` (n, 3), or on the plate at
    ``marker_in_plate`` (3,) in P while the plate is at ``plate_poses`` (n, 5) from the robot;
    ``fit_marker`` also estimates ``marker_in_plate`` (the poses must then include tilts). The
    cameras' stereo geometry stays as calibrated: minimises the squared reprojection errors in
    both images over ``cam_left_from_world`` (rotation vector, translation) and the marker.
    """
    uv_l = np.asarray(uv_left_px, dtype=float).reshape(-1, 2)
    uv_r = np.asarray(uv_right_px, dtype=float).reshape(-1, 2)
    if (p_world is None) == (plate_poses is None):
        raise ValueError("give either p_world or plate_poses")
    if p_world is not None:
        plates = np.tile(np.eye(4), (len(np.reshape(p_world, (-1, 3))), 1, 1))
        plates[:, :3, 3] = np.reshape(p_world, (-1, 3))
        marker_in_plate = (0.0, 0.0, 0.0)
    else:
        plates = np.stack([world_from_plate(q) for q in np.reshape(plate_poses, (-1, 5))])

    def points(marker: np.ndarray) -> np.ndarray:
        return plates[:, :3, :3] @ marker + plates[:, :3, 3]

    marker0 = np.asarray(marker_in_plate, dtype=float).reshape(3)
    if not (len(plates) == len(uv_l) == len(uv_r)):
        raise UserError("system calibration: marker positions and pixel observations differ in count")
    if len(plates) < 4:
        raise UserError(f"system calibration: {len(plates)} marker observation(s); need at least 4")
    if np.linalg.matrix_rank(points(marker0) - points(marker0).mean(axis=0), tol=1e-3) < 2:
        raise UserError("system calibration: the marker positions lie on a line; move the plate "
                        "to poses that span a plane or a volume")
    right_from_left = right.cam_from_world @ left.world_from_cam

    def cameras(pose: np.ndarray) -> tuple[PinholeCamera, PinholeCamera]:
        return (PinholeCamera(left.camera_matrix, left.dist_coeffs, left.image_size, pose),
                PinholeCamera(right.camera_matrix, right.dist_coeffs, right.image_size,
                              right_from_left @ pose))

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        marker = x[6:] if fit_marker else marker0
        return rigid_transform(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6]), marker

    def residuals(x: np.ndarray) -> np.ndarray:
        pose, marker = unpack(x)
        cam_l, cam_r = cameras(pose)
        p = points(marker)
        return np.concatenate([(project(cam_l, p) - uv_l).ravel(), (project(cam_r, p) - uv_r).ravel()])

    start = _kabsch(_triangulate(*cameras(np.eye(4)), uv_l, uv_r), points(marker0))
    x0 = np.concatenate([Rotation.from_matrix(start[:3, :3]).as_rotvec(), start[:3, 3],
                         marker0 if fit_marker else []])
    solution = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    singular = np.linalg.svd(solution.jac, compute_uv=False)
    if singular[-1] < 1e-6 * singular[0]:
        raise UserError("system calibration: the poses do not determine the rig"
                        + (" and the marker; tilt the plate about both axes" if fit_marker else ""))
    pose, marker = unpack(solution.x)
    cam_l, cam_r = cameras(pose)
    res = solution.fun.reshape(2, -1, 2).transpose(1, 0, 2)
    error = np.linalg.norm(_triangulate(cam_l, cam_r, uv_l, uv_r) - points(marker), axis=1)
    return SystemResult(cam_l.cam_from_world, cam_r.cam_from_world, np.array(marker, dtype=float), res,
                        float(np.sqrt(np.mean(res ** 2))), float(np.linalg.norm(res, axis=2).max()),
                        error)
