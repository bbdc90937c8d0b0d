"""Camera calibration: intrinsics from chessboard views, the stereo pair, and the rig relative
to the robot's world frame W (system calibration, thesis A.2).

The recipe is OpenCV's (``findChessboardCorners`` -> ``cornerSubPix`` -> ``calibrateCamera`` ->
``stereoCalibrate`` -> ``stereoRectify``) with three changes:

- the square size (metres) is required, never defaulted to 1, so every length comes out in metres;
- the sub-pixel window is chosen per view from the board's square size in pixels
  (``SUBPIX_WINDOW_FRACTION`` of it): the usual fixed 11 x 11 half-window reaches past the board's
  outer edge on boards of ~30 px squares and pulls corners pixels off; a fifth of a square gave
  the lowest reprojection error on OpenCV's 9 x 6 sample pairs (0.15: 0.195 px, 0.2: 0.185 px,
  0.25: 0.188 px, fixed 11: 0.41 px, left camera);
- views whose RMS exceeds ``outlier_factor`` times the median are flagged and the fit is repeated
  without them (their errors under the final model are still reported);
- a fit the views do not determine (K's formal error, a distortion no lens has, the RMS) is
  refused, a weak one (few views, little of the image covered) warned about
  (``calibration_checks``);
- a board whose corner grid maps onto itself when turned (always by 180 deg, by 90 deg if square)
  may be listed from opposite ends by the two cameras: each pair's right corners are put in the
  order whose stereo geometry agrees with the other pairs' (``align_corner_orders``).

System calibration: a marker on the plate, moved to known robot poses, is seen by both cameras;
the rig's pose (and, if asked, the marker's place on the plate) is the least-squares fit of the
reprojection residuals, started from stereo triangulation and a rigid (Kabsch) alignment.

Shapes: corners ``(n_corners, 2)`` pixels; board points ``(n_corners, 3)`` metres in the board
frame; transforms ``(4, 4)``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ballbal.errors import UserError
from ballbal.vision import calibration_checks as checks
from ballbal.vision.geometry import PinholeCamera, invert_rigid, rigid_transform

SUBPIX_WINDOW_FRACTION = 0.2
_SUBPIX_HALF_WINDOW_RANGE_PX = (2, 11)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
_FIND_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
MIN_VIEWS = 3
#: Raw sensor layouts, named in GenICam order (``RGGB``: R at row 0, column 0).
BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
#: Leading bytes of the image formats named in an unreadable file's message.
_FORMAT_SIGNATURES = ((b"\x89PNG", "PNG"), (b"\xff\xd8", "JPEG"), (b"BM", "BMP"),
                      (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"))
#: Two pairs agree on the stereo geometry when their right_from_left differ by less than this:
#: rotation angle (rad) plus translation difference over the baseline.
ORDER_AGREEMENT = 0.1


@dataclass(frozen=True)
class Chessboard:
    """A chessboard target.

    Attributes
    ----------
    inner_corners : (columns, rows) of inner corners, as ``patternSize`` of OpenCV.
    square_size : side of one square, metres (> 0).
    """

    inner_corners: tuple[int, int]
    square_size: float

    def __post_init__(self) -> None:
        cols, rows = (int(n) for n in self.inner_corners)
        if cols < 2 or rows < 2:
            raise UserError(f"board: inner corners {cols}x{rows}: need at least 2x2")
        if not (np.isfinite(self.square_size) and self.square_size > 0):
            raise UserError(f"board: square size {self.square_size}: must be a positive length in metres")
        object.__setattr__(self, "inner_corners", (cols, rows))
        object.__setattr__(self, "square_size", float(self.square_size))

    @property
    def points(self) -> np.ndarray:
        """(n_corners, 3) float32 corner positions in the board frame, metres (z = 0), row-major."""
        cols, rows = self.inner_corners
        grid = np.zeros((rows * cols, 3), np.float32)
        grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * self.square_size
        return grid

    @property
    def label(self) -> str:
        """``"9x6"``: the inner-corner count as written on the command line."""
        return f"{self.inner_corners[0]}x{self.inner_corners[1]}"


@dataclass(frozen=True)
class BoardView:
    """The board found in one image: ``corners_px`` (n_corners, 2), refined with a half-window of
    ``window_px`` pixels; ``name`` is the image's file name."""

    name: str
    corners_px: np.ndarray
    window_px: int


def silence_opencv_logging() -> None:
    """Keep OpenCV's own log lines (``[ WARN:0@...] ...``) off the terminal: ballbal reports."""
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


@contextmanager
def _c_stderr_collected() -> Iterator[list[str]]:
    """Collect what C libraries (libpng, libtiff, OpenCV) write to file descriptor 2 meanwhile,
    instead of letting it reach the terminal; the lines are in the list once the block ends."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())


def _unreadable_reason(data: np.ndarray, messages: list[str]) -> str:
    """Why ``data`` (the file's bytes) did not decode, for the user: format and the decoder's
    own complaint (libpng's, say), if any."""
    if not data.size:
        return "empty file"
    head = data[:4].tobytes()
    kind = next((name for magic, name in _FORMAT_SIGNATURES if head.startswith(magic)), None)
    if kind is None:
        return "no known image format: expected PNG, JPEG, BMP, TIFF, ..."
    detail = next((m.split("error:", 1)[-1].strip() for m in messages if m and not m.startswith("[")), "")
    return f"{kind} data broken or cut short after {data.size} bytes" + (f": {detail}" if detail else "")


def read_gray(path: Path, bayer: str | None = None) -> np.ndarray:
    """(height, width) uint8 grey image of ``path``, demosaiced first if it is a raw ``bayer``
    mosaic (one of ``BAYER_PATTERNS``, GenICam order); ``UserError`` if it is not a readable image.
    The decoders' messages never reach the terminal: the error says what they found."""
    path = Path(path)
    if bayer is not None and bayer not in BAYER_PATTERNS:
        raise UserError(f"Bayer pattern {bayer!r}: must be one of {', '.join(BAYER_PATTERNS)}")
    if not path.is_file():
        raise UserError(f"{path}: no such image file")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as error:
        raise UserError(f"{path}: not a readable image ({error.strerror or error.__class__.__name__})") from None
    flag = cv2.IMREAD_GRAYSCALE if bayer is None else cv2.IMREAD_UNCHANGED
    image = None
    with _c_stderr_collected() as messages:
        if data.size:
            image = cv2.imdecode(data, flag)
    if image is None:
        raise UserError(f"{path}: not a readable image ({_unreadable_reason(data, messages)})")
    if bayer is not None:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise UserError(f"{path}: a raw {bayer} mosaic must be one 8-bit channel, got "
                            f"{image.shape[2] if image.ndim == 3 else 1} channel(s) of {image.dtype}")
        image = cv2.cvtColor(image, getattr(cv2, f"COLOR_Bayer{bayer}2GRAY"))
    return image


def subpixel_half_window_px(corners_px: np.ndarray, board: Chessboard) -> int:
    """Half-window for ``cornerSubPix``: a fraction of the smaller median square side (pixels)
    along the rows and the columns of the detected ``corners_px`` (n_corners, 2)."""
    cols, rows = board.inner_corners
    grid = corners_px.reshape(rows, cols, 2)
    along_rows = np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2))
    along_cols = np.median(np.linalg.norm(np.diff(grid, axis=0), axis=2))
    lo, hi = _SUBPIX_HALF_WINDOW_RANGE_PX
    return int(np.clip(round(SUBPIX_WINDOW_FRACTION * min(along_rows, along_cols)), lo, hi))


def find_board(gray: np.ndarray, board: Chessboard, name: str = "") -> BoardView | None:
    """The board in a grey image (height, width), with sub-pixel corners; None if not found."""
    found, corners = cv2.findChessboardCorners(gray, board.inner_corners, flags=_FIND_FLAGS)
    if not found:
        return None
    window = subpixel_half_window_px(corners.reshape(-1, 2), board)
    refined = cv2.cornerSubPix(gray, corners, (window, window), (-1, -1), _SUBPIX_CRITERIA)
    return BoardView(name=name, corners_px=refined.reshape(-1, 2).astype(np.float64), window_px=window)


def detect_boards(paths: Sequence[Path], board: Chessboard, skip_missing: bool = False,
                  bayer: str | None = None) -> tuple[list[BoardView | None], tuple[int, int]]:
    """Read (see ``read_gray``) and search every image; return one view per path (None where
    skipped) and the common image size (width, height). ``UserError`` on an unreadable image, a
    size that differs from the first image's, or a board not found (unless ``skip_missing``)."""
    views: list[BoardView | None] = []
    size: tuple[int, int] | None = None
    for path in paths:
        gray = read_gray(path, bayer)
        this_size = (gray.shape[1], gray.shape[0])
        if size is None:
            size = this_size
        elif this_size != size:
            raise UserError(f"{path}: image size {this_size[0]}x{this_size[1]} differs from "
                            f"{size[0]}x{size[1]} of {Path(paths[0]).name}; all views must share one size")
        view = find_board(gray, board, Path(path).name)
        if view is None and not skip_missing:
            raise UserError(f"{path}: no {board.label} chessboard found (check the board's inner "
                            "corner count, or skip such images with --skip-missing)")
        views.append(view)
    if size is None:
        raise UserError("no images given")
    return views, size


@dataclass(frozen=True)
class IntrinsicsResult:
    """One camera's intrinsics and how well they fit.

    Attributes
    ----------
    camera_matrix : (3, 3) K, pixels.
    dist_coeffs : (5,) k1, k2, p1, p2, k3.
    image_size : (width, height), pixels.
    rms_px : RMS reprojection error over the views kept in the fit.
    view_names : (n_views,) names of all views.
    per_view_rms_px : (n_views,) RMS of each view under the final model (flagged ones included).
    flagged : names of the views left out of the final fit.
    in_fit : (n_views,) False for the flagged views.
    std_px : (4,) formal standard deviations of fx, fy, cx, cy, pixels.
    warnings : what makes this calibration weaker than it should be (``calibration_checks``).
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    view_names: tuple[str, ...]
    per_view_rms_px: np.ndarray
    flagged: tuple[str, ...] = field(default=())
    in_fit: tuple[bool, ...] = field(default=())
    std_px: np.ndarray = field(default_factory=lambda: np.zeros(4))
    warnings: tuple[str, ...] = field(default=())

    def camera(self, cam_from_world: np.ndarray | None = None) -> PinholeCamera:
        """This camera as a ``PinholeCamera`` (the camera frame is W unless a pose is given)."""
        pose = np.eye(4) if cam_from_world is None else cam_from_world
        return PinholeCamera(self.camera_matrix, self.dist_coeffs, self.image_size, pose)


def _view_rms_px(board: Chessboard, view: BoardView, k: np.ndarray, dist: np.ndarray,
                 rvec: np.ndarray | None = None, tvec: np.ndarray | None = None) -> float:
    """RMS reprojection error (pixels) of one view; the board pose is solved if not given."""
    if rvec is None or tvec is None:
        _, rvec, tvec = cv2.solvePnP(board.points, view.corners_px, k, dist)
    uv, _ = cv2.projectPoints(board.points, rvec, tvec, k, dist)
    return float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - view.corners_px) ** 2, axis=1))))


def calibrate_intrinsics(views: Sequence[BoardView], board: Chessboard, image_size: tuple[int, int],
                         outlier_factor: float = 3.0, what: str = "camera") -> IntrinsicsResult:
    """K and distortion of one camera from its board views (``cv2.calibrateCamera``).

    Views with per-view RMS > ``outlier_factor`` x median are flagged and the fit is repeated
    without them, provided at least ``MIN_VIEWS`` remain. ``UserError`` if the fit fails a check
    that refuses (``calibration_checks``); the checks that warn are in ``warnings``.
    """
    views = list(views)
    if len(views) < MIN_VIEWS:
        raise UserError(f"{what}: {len(views)} usable chessboard view(s); need at least {MIN_VIEWS} "
                        "at different tilts and distances")

    def fit(subset: list[BoardView]) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        rms, k, dist, _, _, std, *_ = cv2.calibrateCameraExtended(
            [board.points] * len(subset), [v.corners_px.astype(np.float32) for v in subset],
            image_size, None, None)
        return float(rms), k, dist.reshape(-1)[:5], std.reshape(-1)[:4]

    rms, k, dist, std = fit(views)
    per_view = np.array([_view_rms_px(board, v, k, dist) for v in views])
    spoiling = per_view > outlier_factor * float(np.median(per_view))
    if spoiling.any() and (~spoiling).sum() >= MIN_VIEWS:
        rms, k, dist, std = fit([v for v, bad in zip(views, spoiling) if not bad])
        per_view = np.array([_view_rms_px(board, v, k, dist) for v in views])
    else:
        spoiling[:] = False
    corners = np.concatenate([v.corners_px for v, bad in zip(views, spoiling) if not bad])
    findings = (checks.rms_findings(rms, what) + checks.determination_findings(k, std, what)
                + checks.distortion_findings(k, dist, image_size, corners, what)
                + checks.view_findings(int((~spoiling).sum()), corners, image_size, what))
    _refuse_if_any(findings)
    flagged = tuple(v.name for v, bad in zip(views, spoiling) if bad)
    return IntrinsicsResult(k, dist, tuple(image_size), rms, tuple(v.name for v in views), per_view,
                            flagged, tuple(not b for b in spoiling), std, checks.warnings_of(findings))


def _refuse_if_any(findings: Sequence[checks.Finding]) -> None:
    """``UserError`` naming every refusing finding, if there is one."""
    reason = checks.refusal(findings)
    if reason is not None:
        raise UserError(f"calibration refused: {reason}")


@dataclass(frozen=True)
class StereoResult:
    """A calibrated stereo pair.

    Attributes
    ----------
    left, right : each camera's own intrinsic calibration.
    right_from_left : (4, 4) rigid transform from the left camera frame to the right's, metres.
    rms_px : stereo RMS reprojection error over the pairs kept.
    pair_names : (n_pairs,) ``"left.jpg|right.jpg"`` names.
    per_pair_rms_px : (n_pairs, 2) RMS of each pair in the left and right image.
    flagged : pairs left out of the final stereo fit.
    rectify_left, rectify_right : (3, 3) rectifying rotations; proj_left, proj_right (3, 4).
    mean_vertical_disparity_px : mean |v_left - v_right| of all corners after rectification.
    spacing_error : (n_edges,) triangulated length of every board edge between neighbouring
        corners divided by the square size, minus 1.
    reordered : pairs whose right corners were listed from the board's other end (or side) and
        were put in the left view's order.
    pair_baselines : (n_pairs,) each pair's own baseline (from each camera's board pose), metres.
    warnings : the stereo fit's weaknesses (each camera's are in ``left`` and ``right``).
    """

    left: IntrinsicsResult
    right: IntrinsicsResult
    right_from_left: np.ndarray
    rms_px: float
    pair_names: tuple[str, ...]
    per_pair_rms_px: np.ndarray
    flagged: tuple[str, ...]
    rectify_left: np.ndarray
    rectify_right: np.ndarray
    proj_left: np.ndarray
    proj_right: np.ndarray
    mean_vertical_disparity_px: float
    spacing_error: np.ndarray
    reordered: tuple[str, ...] = field(default=())
    pair_baselines: np.ndarray = field(default_factory=lambda: np.zeros(0))
    warnings: tuple[str, ...] = field(default=())

    @property
    def baseline(self) -> float:
        """Distance between the optical centres, metres."""
        return float(np.linalg.norm(self.right_from_left[:3, 3]))

    def cameras(self) -> tuple[PinholeCamera, PinholeCamera]:
        """Both cameras, W being the left camera's frame (until a system calibration)."""
        return self.left.camera(np.eye(4)), self.right.camera(self.right_from_left)


def calibrate_stereo(left_views: Sequence[BoardView], right_views: Sequence[BoardView],
                     board: Chessboard, image_size: tuple[int, int],
                     outlier_factor: float = 3.0) -> StereoResult:
    """Intrinsics of each camera, then R, T between them (intrinsics fixed), then rectification.

    ``left_views[i]`` and ``right_views[i]`` are the same instant; the right corners are put in
    the left's order first (``align_corner_orders``). ``UserError`` if a check refuses.
    """
    if len(left_views) != len(right_views):
        raise UserError(f"stereo: {len(left_views)} left views but {len(right_views)} right views")
    left = calibrate_intrinsics(left_views, board, image_size, outlier_factor, "left camera")
    right = calibrate_intrinsics(right_views, board, image_size, outlier_factor, "right camera")
    names = [f"{a.name}|{b.name}" for a, b in zip(left_views, right_views)]
    right_views, reordered = align_corner_orders(left_views, right_views, board, left, right)
    pairs = list(zip(left_views, right_views))

    def fit(subset: list[tuple[BoardView, BoardView]]):
        out = cv2.stereoCalibrateExtended(
            [board.points] * len(subset), [a.corners_px.astype(np.float32) for a, _ in subset],
            [b.corners_px.astype(np.float32) for _, b in subset], left.camera_matrix,
            left.dist_coeffs, right.camera_matrix, right.dist_coeffs, image_size, None, None,
            flags=cv2.CALIB_FIX_INTRINSIC)
        return float(out[0]), rigid_transform(out[5], out[6])

    # Pairs with a view flagged by either camera's fit stay out; then pairs that spoil the stereo
    # fit (e.g. two frames not taken at the same instant) are flagged in turn.
    kept = [i for i in range(len(pairs)) if left.in_fit[i] and right.in_fit[i]]
    if len(kept) < MIN_VIEWS:
        raise UserError(f"stereo: {len(kept)} pairs left without flagged views; need at least {MIN_VIEWS}")
    rms, right_from_left = fit([pairs[i] for i in kept])
    per_pair = _pair_errors(pairs, board, left, right, right_from_left)
    worst = per_pair.max(axis=1)
    spoiling = [i for i in kept if worst[i] > outlier_factor * float(np.median(worst[kept]))]
    if spoiling and len(kept) - len(spoiling) >= MIN_VIEWS:
        kept = [i for i in kept if i not in spoiling]
        rms, right_from_left = fit([pairs[i] for i in kept])
        per_pair = _pair_errors(pairs, board, left, right, right_from_left)
    flagged = [names[i] for i in range(len(pairs)) if i not in kept]
    kept = [pairs[i] for i in kept]
    r1, r2, p1, p2, *_ = cv2.stereoRectify(
        left.camera_matrix, left.dist_coeffs, right.camera_matrix, right.dist_coeffs, image_size,
        right_from_left[:3, :3], right_from_left[:3, 3:], alpha=0)
    vdisp, spacing = _rectified_checks(kept, board, left, right, (r1, r2, p1, p2))
    pair_baselines = np.array([np.linalg.norm(_right_from_left_of(board, a, b, left, right)[:3, 3])
                               for a, b in pairs])
    in_fit = [i for i, n in enumerate(names) if n not in flagged]
    findings = (checks.rms_findings(rms, "stereo") + checks.baseline_findings(
        pair_baselines[in_fit], [names[i] for i in in_fit], float(np.linalg.norm(right_from_left[:3, 3]))))
    _refuse_if_any(findings)
    return StereoResult(left, right, right_from_left, rms, tuple(names), per_pair, tuple(flagged),
                        r1, r2, p1, p2, vdisp, spacing, tuple(names[i] for i in reordered),
                        pair_baselines, checks.warnings_of(findings))


def _cam_from_board(board: Chessboard, corners_px: np.ndarray, camera: IntrinsicsResult) -> np.ndarray:
    """(4, 4) board pose in a camera from its corners (n_corners, 2), by ``solvePnP``."""
    _, rvec, tvec = cv2.solvePnP(board.points, corners_px, camera.camera_matrix, camera.dist_coeffs)
    return rigid_transform(cv2.Rodrigues(rvec)[0], tvec)


def _right_from_left_of(board: Chessboard, left_view: BoardView, right_view: BoardView,
                        left: IntrinsicsResult, right: IntrinsicsResult) -> np.ndarray:
    """(4, 4) the stereo geometry one pair implies on its own: each camera's board pose."""
    return (_cam_from_board(board, right_view.corners_px, right)
            @ invert_rigid(_cam_from_board(board, left_view.corners_px, left)))


def corner_orders(board: Chessboard) -> list[np.ndarray]:
    """Index arrays (n_corners,) that relist the corners as if the board were turned onto itself:
    as found, turned 180 deg, and for a square grid turned by 90 and 270 deg. ``corners[order]``
    is again a valid list for ``board.points``."""
    cols, rows = board.inner_corners
    index = np.arange(rows * cols).reshape(rows, cols)
    turned = [index, index[::-1, ::-1]] + ([np.rot90(index), np.rot90(index, 3)] if cols == rows else [])
    return [t.ravel() for t in turned]


def _geometry_distance(a_from_b: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) + translation difference / baseline between a (4, 4) stereo geometry
    and each of ``candidates`` (..., 4, 4)."""
    rot = np.einsum("...ij,kj->...ik", candidates[..., :3, :3], a_from_b[:3, :3])
    angle = np.arccos(np.clip((np.trace(rot, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))
    scale = max(float(np.linalg.norm(a_from_b[:3, 3])), 1e-12)
    return angle + np.linalg.norm(candidates[..., :3, 3] - a_from_b[:3, 3], axis=-1) / scale


def align_corner_orders(left_views: Sequence[BoardView], right_views: Sequence[BoardView],
                        board: Chessboard, left: IntrinsicsResult,
                        right: IntrinsicsResult) -> tuple[list[BoardView], list[int]]:
    """The right views with their corners in the order consistent with the left views, and the
    indices of the pairs that were relisted.

    A board turned onto itself (``corner_orders``) fits each camera equally well, but only the
    order both cameras share gives the rig's one stereo geometry. For every pair and every order
    of its right corners the geometry the pair implies (``right_from_board @ board_from_left``) is
    a candidate; the candidate that the most pairs agree with (within ``ORDER_AGREEMENT``,
    the pairs as found winning ties) is the rig's, and each pair takes its order nearest to it.
    A pair none of whose orders agrees (not one instant, say) keeps its order; the stereo fit
    flags it.
    """
    orders = corner_orders(board)
    left_from_board = [_cam_from_board(board, a.corners_px, left) for a in left_views]
    candidates = np.array([[_cam_from_board(board, b.corners_px[order], right) @ invert_rigid(lb)
                            for order in orders] for b, lb in zip(right_views, left_from_board)])
    best, best_support = None, (-1, 0.0)
    for candidate in candidates.transpose(1, 0, 2, 3).reshape(-1, 4, 4):  # orders as found first
        nearest = _geometry_distance(candidate, candidates).min(axis=1)
        support = (int(np.sum(nearest < ORDER_AGREEMENT)), -float(np.sum(np.minimum(nearest, 1.0))))
        if support > best_support:
            best, best_support = candidate, support
    distance = _geometry_distance(best, candidates)
    choice = np.where(distance.min(axis=1) < ORDER_AGREEMENT, distance.argmin(axis=1), 0)
    aligned = [view if o == 0 else BoardView(view.name, view.corners_px[orders[o]], view.window_px)
               for view, o in zip(right_views, choice)]
    return aligned, [i for i, o in enumerate(choice) if o != 0]


def _pair_errors(pairs, board: Chessboard, left: IntrinsicsResult, right: IntrinsicsResult,
                 right_from_left: np.ndarray) -> np.ndarray:
    """(n_pairs, 2) RMS per pair with the board pose solved in the left camera."""
    out = np.empty((len(pairs), 2))
    for i, (a, b) in enumerate(pairs):
        left_from_board = _cam_from_board(board, a.corners_px, left)
        right_from_board = right_from_left @ left_from_board
        out[i, 0] = _view_rms_px(board, a, left.camera_matrix, left.dist_coeffs,
                                 cv2.Rodrigues(left_from_board[:3, :3])[0], left_from_board[:3, 3])
        out[i, 1] = _view_rms_px(board, b, right.camera_matrix, right.dist_coeffs,
                                 cv2.Rodrigues(right_from_board[:3, :3])[0], right_from_board[:3, 3])
    return out


def _rectified_checks(pairs, board: Chessboard, left: IntrinsicsResult, right: IntrinsicsResult,
                      rect) -> tuple[float, np.ndarray]:
    """Mean vertical disparity (px) after rectification, and triangulated edge lengths / square - 1."""
    r1, r2, p1, p2 = rect
    cols, rows = board.inner_corners
    vdisp, spacing = [], []
    for a, b in pairs:
        ua = cv2.undistortPoints(a.corners_px.reshape(-1, 1, 2), left.camera_matrix,
                                 left.dist_coeffs, R=r1, P=p1).reshape(-1, 2)
        ub = cv2.undistortPoints(b.corners_px.reshape(-1, 1, 2), right.camera_matrix,
                                 right.dist_coeffs, R=r2, P=p2).reshape(-1, 2)
        vdisp.append(np.abs(ua[:, 1] - ub[:, 1]))
        hom = cv2.triangulatePoints(p1, p2, ua.T, ub.T)
        grid = (hom[:3] / hom[3]).T.reshape(rows, cols, 3)
        for axis in (0, 1):
            spacing.append(np.linalg.norm(np.diff(grid, axis=axis), axis=2).ravel())
    return float(np.mean(np.concatenate(vdisp))), np.concatenate(spacing) / board.square_size - 1.0
