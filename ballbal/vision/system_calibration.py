"""System calibration (thesis A.2): the stereo rig relative to the robot's world frame W.

A marker (or the ball) on the plate is moved to known robot poses; its pixels in both cameras
and its positions in W (from the poses) give the rig's pose by least squares on the
reprojection errors, optionally with the marker's place on the plate.

Gross errors (a reflection taken for the marker, a wrong row) are found by a first fit under a
robust loss (soft-L1 with its knee at the assumed pixel noise sigma): an image observation whose
residual length exceeds ``OUTLIER_SIGMAS`` sigma is rejected, and the final fit is plain least
squares on the rest, so data without gross errors give exactly the least-squares optimum. The
fit's consistency is judged by chi^2 = sum (r / sigma)^2 over the residuals kept against its
degrees of freedom (residuals minus parameters).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_distribution

from ballbal.errors import UserError
from ballbal.model.ball import rotation
from ballbal.vision.geometry import PinholeCamera, project, rigid_transform, transform_points

#: Pixel noise of a marker's centre assumed unless told, pixels (one axis).
PIXEL_NOISE_PX = 0.5
#: An image observation is rejected when its residual length exceeds this many sigma: the
#: chi^2 (2 dof) tail of 1e-4, so ~1 in 10^4 good observations is lost.
OUTLIER_SIGMAS = float(np.sqrt(chi2_distribution.isf(1e-4, 2)))
#: More rejected than this share of the image observations: the data or sigma are wrong.
MAX_REJECTED_SHARE = 0.25
#: chi^2 outside its central 99 % interval: residuals inconsistent with sigma.
CHI2_CONFIDENCE = 0.99
CAMERA_NAMES = ("left", "right")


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
    rms_px : RMS of the residuals in the fit; max_px : largest residual length of all.
    point_error : (n_obs,) distance (m) between the triangulated marker and its known position.
    rejected : (n_obs, 2) True where an image observation [observation, camera] was rejected.
    pixel_noise_px : the assumed pixel noise sigma.
    chi2 : sum of (residual / sigma)^2 over the fit; dof : its degrees of freedom.
    """

    cam_left_from_world: np.ndarray
    cam_right_from_world: np.ndarray
    marker_in_plate: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    max_px: float
    point_error: np.ndarray
    rejected: np.ndarray
    pixel_noise_px: float
    chi2: float
    dof: int

    @property
    def rejected_observations(self) -> list[tuple[int, str]]:
        """(observation index, camera name) of every rejected image observation."""
        return [(int(i), CAMERA_NAMES[c]) for i, c in zip(*np.nonzero(self.rejected))]

    @property
    def chi2_verdict(self) -> str:
        """Whether the residuals kept are what noise of ``pixel_noise_px`` gives: one phrase."""
        return chi2_verdict(self.chi2, self.dof, self.pixel_noise_px)


def chi2_verdict(chi2: float, dof: int, pixel_noise_px: float) -> str:
    """``chi2`` of ``dof`` degrees of freedom at noise ``pixel_noise_px`` judged against the central
    ``CHI2_CONFIDENCE`` interval of the chi^2 distribution: consistent, or which way it is off and
    the noise it implies."""
    if dof <= 0:
        return "no degrees of freedom left to judge the fit"
    tail = (1.0 - CHI2_CONFIDENCE) / 2.0
    low, high = chi2_distribution.ppf(tail, dof), chi2_distribution.isf(tail, dof)
    implied = pixel_noise_px * np.sqrt(chi2 / dof)
    head = f"chi2 {chi2:.1f} for {dof} dof (ratio {chi2 / dof:.2f}, {100 * CHI2_CONFIDENCE:g} % interval " \
           f"{low / dof:.2f}..{high / dof:.2f})"
    if chi2 > high:
        return (f"{head}: residuals larger than noise of {pixel_noise_px:g} px; the pixels scatter by "
                f"{implied:.2g} px or the model (stereo calibration, poses, marker) is off")
    if chi2 < low:
        return (f"{head}: residuals smaller than noise of {pixel_noise_px:g} px; the pixels scatter by "
                f"{implied:.2g} px")
    return f"{head}: consistent with noise of {pixel_noise_px:g} px"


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
                     fit_marker: bool = False, pixel_noise_px: float = PIXEL_NOISE_PX,
                     robust: bool = True) -> SystemResult:
    """Locate the rig in W from a marker seen at ``uv_left_px`` / ``uv_right_px`` (n, 2).

    The marker is either at known positions ``p_world`` (n, 3), or on the plate at
    ``marker_in_plate`` (3,) in P while the plate is at ``plate_poses`` (n, 5) from the robot;
    ``fit_marker`` also estimates ``marker_in_plate`` (the poses must then include tilts). The
    cameras' stereo geometry stays as calibrated: minimises the squared reprojection errors in
    both images over ``cam_left_from_world`` (rotation vector, translation) and the marker.
    With ``robust``, image observations more than ``OUTLIER_SIGMAS`` x ``pixel_noise_px`` off
    under a soft-L1 fit are rejected first (module docstring); ``UserError`` if more than
    ``MAX_REJECTED_SHARE`` of them are.
    """
    uv_l = np.asarray(uv_left_px, dtype=float).reshape(-1, 2)
    uv_r = np.asarray(uv_right_px, dtype=float).reshape(-1, 2)
    if (p_world is None) == (plate_poses is None):
        raise ValueError("give either p_world or plate_poses")
    if not (np.isfinite(pixel_noise_px) and pixel_noise_px > 0):
        raise UserError(f"pixel noise {pixel_noise_px}: must be a positive number of pixels")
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

    def all_residuals(x: np.ndarray) -> np.ndarray:
        """(n_obs, 2, 2) residual [observation, camera, (u, v)], pixels."""
        pose, marker = unpack(x)
        cam_l, cam_r = cameras(pose)
        p = points(marker)
        return np.stack([project(cam_l, p) - uv_l, project(cam_r, p) - uv_r], axis=1)

    def fit(x_start: np.ndarray, kept: np.ndarray, loss: str):
        def residuals(x: np.ndarray) -> np.ndarray:
            return all_residuals(x)[kept].ravel()
        if loss == "linear":
            return least_squares(residuals, x_start, method="lm", xtol=1e-12, ftol=1e-12)
        return least_squares(residuals, x_start, method="trf", loss=loss, f_scale=pixel_noise_px,
                             xtol=1e-12, ftol=1e-12)

    start = _kabsch(_triangulate(*cameras(np.eye(4)), uv_l, uv_r), points(marker0))
    x0 = np.concatenate([Rotation.from_matrix(start[:3, :3]).as_rotvec(), start[:3, 3],
                         marker0 if fit_marker else []])
    kept = np.ones((len(plates), 2), bool)
    if robust:
        x0 = fit(x0, kept, "soft_l1").x
        kept = _inliers(all_residuals(x0), pixel_noise_px)
    solution = fit(x0, kept, "linear")
    if robust:  # the rejection judged again at the least-squares optimum of the inliers
        again = _inliers(all_residuals(solution.x), pixel_noise_px)
        if not np.array_equal(again, kept):
            kept = again
            solution = fit(solution.x, kept, "linear")
    rejected = ~kept
    if rejected.sum() > MAX_REJECTED_SHARE * rejected.size:
        raise UserError(f"system calibration: {rejected.sum()} of {rejected.size} image observations "
                        f"are more than {OUTLIER_SIGMAS:.1f} sigma off the fit (sigma = pixel noise "
                        f"{pixel_noise_px:g} px; at most {100 * MAX_REJECTED_SHARE:g} % may be); is the "
                        "pixel noise larger, or are the marker positions or the stereo calibration wrong?")
    singular = np.linalg.svd(solution.jac, compute_uv=False)
    if singular[-1] < 1e-6 * singular[0]:
        raise UserError("system calibration: the poses do not determine the rig"
                        + (" and the marker; tilt the plate about both axes" if fit_marker else ""))
    pose, marker = unpack(solution.x)
    cam_l, cam_r = cameras(pose)
    res = all_residuals(solution.x)
    error = np.linalg.norm(_triangulate(cam_l, cam_r, uv_l, uv_r) - points(marker), axis=1)
    in_fit = res[kept]
    chi2 = float(np.sum((in_fit / pixel_noise_px) ** 2))
    return SystemResult(cam_l.cam_from_world, cam_r.cam_from_world, np.array(marker, dtype=float), res,
                        float(np.sqrt(np.mean(in_fit ** 2))), float(np.linalg.norm(res, axis=2).max()),
                        error, rejected, float(pixel_noise_px), chi2, in_fit.size - len(solution.x))


def _inliers(residuals_px: np.ndarray, pixel_noise_px: float) -> np.ndarray:
    """(n_obs, 2) True where the residual (n_obs, 2, 2) is within ``OUTLIER_SIGMAS`` sigma."""
    return np.linalg.norm(residuals_px, axis=2) <= OUTLIER_SIGMAS * pixel_noise_px
