"""``ballbal calibrate intrinsics|stereo|system``: cameras from chessboard images, then the rig
relative to the robot. Each command validates its inputs, calls the calibration, writes the
calibration file (``ballbal.vision.calib_file``) and prints a one-screen report."""

from __future__ import annotations

import csv
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ballbal.cli_common import check_out_file, report_user_errors
from ballbal.errors import UserError

if TYPE_CHECKING:
    import numpy as np

BoardOption = Annotated[str, typer.Option("--board", help="Inner corners COLSxROWS, e.g. 9x6.")]
SquareOption = Annotated[float, typer.Option("--square-size", help="Side of one square, metres (required).")]
OutlierOption = Annotated[float, typer.Option(
    "--outlier-factor", help="Flag and drop views whose RMS exceeds this factor x the median.")]
SkipOption = Annotated[bool, typer.Option("--skip-missing", help="Skip images where the board is not found.")]
BayerOption = Annotated[str | None, typer.Option(
    "--bayer", help="The images are raw Bayer mosaics of this layout: RGGB, BGGR, GRBG or GBRG.")]

#: Columns of a system-calibration observations file (CSV, one row per robot pose).
PIXEL_COLUMNS = ("u_left_px", "v_left_px", "u_right_px", "v_right_px")
WORLD_COLUMNS = ("x_W", "y_W", "z_W")
POSE_COLUMNS = ("x_P", "y_P", "z_P", "alpha_x", "alpha_y")


def parse_board(text: str, square_size: float):
    """``"9x6"`` and a square size (m) -> ``Chessboard``; ``UserError`` if malformed."""
    from ballbal.vision.calibration import Chessboard

    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UserError(f"--board {text!r}: expected inner corners as COLSxROWS, e.g. 9x6")
    return Chessboard((int(parts[0]), int(parts[1])), square_size)


@dataclass(frozen=True)
class MarkerObservations:
    """A system-calibration observations file, read.

    Attributes
    ----------
    targets : {"p_world": (n, 3)} marker positions in W, or {"plate_poses": (n, 5)} plate poses.
    uv_left_px, uv_right_px : (n, 2) the marker's pixels in each camera.
    lines : (n,) the file line of each observation, for the report.
    """

    targets: dict[str, np.ndarray]
    uv_left_px: np.ndarray
    uv_right_px: np.ndarray
    lines: tuple[int, ...]


def read_marker_observations(path: Path) -> MarkerObservations:
    """The observations in a CSV with the pixel columns and either the marker in W (``x_W, y_W,
    z_W``, m) or the plate pose from the robot (``x_P .. alpha_y``, m and rad). Every row must
    have one cell per header column (a stray or missing cell would shift the values)."""
    import numpy as np

    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            header = next((row for row in reader if row), [])
            rows = [(reader.line_num, row) for row in reader if row]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise UserError(f"{path}: cannot read the observations ({error.__class__.__name__})") from None
    header = [name.strip() for name in header]
    where = WORLD_COLUMNS if set(WORLD_COLUMNS) <= set(header) else POSE_COLUMNS
    missing = [c for c in PIXEL_COLUMNS + where if c not in header]
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)}; need "
                        f"{', '.join(PIXEL_COLUMNS)} and either {', '.join(WORLD_COLUMNS)} or "
                        f"{', '.join(POSE_COLUMNS)}")
    columns = [header.index(c) for c in PIXEL_COLUMNS + where]
    values = np.empty((len(rows), len(columns)))
    for i, (line, row) in enumerate(rows):
        if len(row) != len(header):
            raise UserError(f"{path}: line {line}: {len(row)} cells, expected {len(header)} "
                            f"({','.join(header)})")
        for j, column in enumerate(columns):
            try:
                values[i, j] = float(row[column])
            except ValueError:
                raise UserError(f"{path}: line {line}: {header[column]} = {row[column]!r}: "
                                "not a number") from None
            if not np.isfinite(values[i, j]):
                raise UserError(f"{path}: line {line}: {header[column]}: must be finite")
    targets = {"plate_poses" if where == POSE_COLUMNS else "p_world": values[:, 4:]}
    return MarkerObservations(targets, values[:, :2], values[:, 2:4], tuple(line for line, _ in rows))


def _glob_images(folder: Path, pattern: str) -> list[Path]:
    paths = sorted(p for p in folder.glob(pattern) if p.is_file())
    if not paths:
        raise UserError(f"{folder}: no files match {pattern!r}")
    return paths


def _skipped_line(names: list[str]) -> list[str]:
    """The report line naming images without a board (none when nothing was skipped)."""
    return [f"skipped, no board found: {', '.join(names)}"] if names else []


def _camera_lines(name: str, result) -> list[str]:
    k, d = result.camera_matrix, result.dist_coeffs
    per_view = textwrap.wrap("per view (px): " + "  ".join(
        f"{n} {e:.3f}" for n, e in zip(result.view_names, result.per_view_rms_px)),
        width=98, initial_indent="  ", subsequent_indent="    ")
    flagged = ", ".join(result.flagged) or "none"
    return [f"{name}: RMS {result.rms_px:.3f} px over {len(result.view_names) - len(result.flagged)} views;"
            f" fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px",
            f"  dist k1 {d[0]:+.4f} k2 {d[1]:+.4f} p1 {d[2]:+.5f} p2 {d[3]:+.5f} k3 {d[4]:+.4f}",
            *per_view, f"  flagged views (not in the fit): {flagged}"]


def _camera_errors(name: str, result) -> dict:
    return {f"{name}_rms_px": result.rms_px, f"{name}_per_view_rms_px": result.per_view_rms_px}


def _listed(head: str, items: list[str], width: int = 98) -> list[str]:
    """``head: item, item, ...`` as indented report lines of at most ``width`` characters, never
    breaking an item."""
    lines = ["  " + head + (":" if items else "")]
    for item in items:
        if len(lines[-1]) + len(item) + 2 > width:
            lines[-1] += ","
            lines.append("    " + item)
        else:
            lines[-1] += (" " if lines[-1].endswith(":") else ", ") + item
    return lines


def _warning_lines(warnings) -> list[str]:
    """One report line per warning of the checks (``calibration_checks``)."""
    return [line for w in warnings
            for line in textwrap.wrap(f"warning: {w}", width=98, subsequent_indent="  ")]


def _print(lines: list[str]) -> None:
    sys.stdout.write("\n".join(lines) + "\n")


def intrinsics_command(images: list[Path], board_text: str, square_size: float, camera: str,
                       out: Path, outlier_factor: float, skip_missing: bool, bayer: str | None) -> None:
    """Calibrate one camera and write a single-camera calibration file."""
    check_out_file(out)
    from ballbal.vision import calibration as cal
    from ballbal.vision.calib_file import Calibration, save_calibration

    cal.silence_opencv_logging()
    board = parse_board(board_text, square_size)
    found, size = cal.detect_boards(images, board, skip_missing, bayer)
    views = [v for v in found if v is not None]
    skipped = [p.name for p, v in zip(images, found) if v is None]
    result = cal.calibrate_intrinsics(views, board, size, outlier_factor, f"{camera} camera")
    provenance = {"command": "calibrate intrinsics", "board": board.label, "square_size_m": square_size,
                  "bayer": bayer or "none", "images": [str(p) for p in images],
                  "skipped_images": skipped, "flagged_views": list(result.flagged),
                  "warnings": list(result.warnings)}
    save_calibration(out, Calibration({camera: result.camera()}, "camera", None, provenance,
                                      _camera_errors(camera, result)))
    _print([f"board {board.label}, square {square_size:g} m, image {size[0]}x{size[1]} px"]
           + _skipped_line(skipped) + _camera_lines(camera, result) + _warning_lines(result.warnings)
           + [f"wrote {out}"])


def stereo_command(folder: Path, left_pattern: str, right_pattern: str, board_text: str,
                   square_size: float, out: Path, outlier_factor: float, skip_missing: bool,
                   bayer: str | None) -> None:
    """Calibrate both cameras and the pair from synchronised image pairs in one folder."""
    import numpy as np

    check_out_file(out)
    from ballbal.vision import calibration as cal
    from ballbal.vision.calib_file import Calibration, save_calibration

    cal.silence_opencv_logging()
    board = parse_board(board_text, square_size)
    left_paths, right_paths = _glob_images(folder, left_pattern), _glob_images(folder, right_pattern)
    if len(left_paths) != len(right_paths):
        raise UserError(f"{folder}: {len(left_paths)} left images ({left_pattern}) but "
                        f"{len(right_paths)} right images ({right_pattern}); pairs must match")
    left_views, size = cal.detect_boards(left_paths, board, skip_missing, bayer)
    right_views, right_size = cal.detect_boards(right_paths, board, skip_missing, bayer)
    if right_size != size:
        raise UserError(f"{right_paths[0]}: image size {right_size[0]}x{right_size[1]} differs from "
                        f"the left images' {size[0]}x{size[1]}")
    both = [(a, b) for a, b in zip(left_views, right_views) if a is not None and b is not None]
    skipped = [f"{a.name}|{b.name}" for a, b, va, vb in zip(left_paths, right_paths, left_views, right_views)
               if va is None or vb is None]
    result = cal.calibrate_stereo([a for a, _ in both], [b for _, b in both], board, size, outlier_factor)
    warnings = result.left.warnings + result.right.warnings + result.warnings
    left, right = result.cameras()
    errors = {**_camera_errors("left", result.left), **_camera_errors("right", result.right),
              "stereo_rms_px": result.rms_px, "stereo_per_pair_rms_px": result.per_pair_rms_px,
              "mean_vertical_disparity_px": result.mean_vertical_disparity_px,
              "spacing_error_mean": float(np.mean(result.spacing_error)),
              "spacing_error_rms": float(np.sqrt(np.mean(result.spacing_error ** 2)))}
    provenance = {"command": "calibrate stereo", "board": board.label, "square_size_m": square_size,
                  "bayer": bayer or "none", "pairs": list(result.pair_names),
                  "skipped_pairs": skipped, "flagged_pairs": list(result.flagged),
                  "reordered_pairs": list(result.reordered), "warnings": list(warnings)}
    save_calibration(out, Calibration({"left": left, "right": right}, "camera",
                                      result.right_from_left, provenance, errors))
    angle = np.degrees(np.arccos(np.clip((np.trace(result.right_from_left[:3, :3]) - 1) / 2, -1, 1)))
    t = result.right_from_left[:3, 3]
    _print([f"board {board.label}, square {square_size:g} m, image {size[0]}x{size[1]} px, "
            f"{len(both)} pairs"]
           + _skipped_line(skipped) + _camera_lines("left", result.left) + _camera_lines("right", result.right)
           + [f"stereo: RMS {result.rms_px:.3f} px; baseline {result.baseline:.4f} m "
              f"(T {t[0]:+.4f} {t[1]:+.4f} {t[2]:+.4f}), rotation {angle:.2f} deg",
              f"  after rectification: mean vertical disparity {result.mean_vertical_disparity_px:.3f} px",
              f"  triangulated square spacing: mean {100 * np.mean(result.spacing_error):+.2f} %, "
              f"RMS {100 * np.sqrt(np.mean(result.spacing_error ** 2)):.2f} %",
              f"  flagged pairs (not in the fit): {', '.join(result.flagged) or 'none'}"]
           + _reordered_line(result.reordered) + _warning_lines(warnings) + [f"wrote {out}"])


def _reordered_line(names) -> list[str]:
    """The report line naming pairs whose right corners were relisted (none if there are none)."""
    return ([f"  right corners relisted to match the left (board seen turned): {', '.join(names)}"]
            if names else [])


def system_command(calibration_path: Path, observations: Path, marker_in_plate: str, fit_marker: bool,
                   out: Path, pixel_noise_px: float | None = None) -> None:
    """Locate a calibrated stereo rig in the robot's world frame W from marker observations."""
    import numpy as np

    check_out_file(out)
    from ballbal.vision.calib_file import Calibration, load_calibration, save_calibration
    from ballbal.vision.system_calibration import OUTLIER_SIGMAS, PIXEL_NOISE_PX, calibrate_system
    from ballbal.vision.geometry import PinholeCamera

    try:
        marker = tuple(float(v) for v in marker_in_plate.split(","))
    except ValueError:
        marker = ()
    if len(marker) != 3 or not np.all(np.isfinite(marker)):
        raise UserError(f"--marker-in-plate {marker_in_plate!r}: expected three numbers x,y,z in metres")
    pixel_noise_px = PIXEL_NOISE_PX if pixel_noise_px is None else pixel_noise_px
    if not (np.isfinite(pixel_noise_px) and pixel_noise_px > 0):
        raise UserError(f"--pixel-noise {pixel_noise_px:g}: must be a positive number of pixels")
    calibration = load_calibration(calibration_path)
    left, right = calibration.stereo_pair(calibration_path)
    read = read_marker_observations(observations)
    targets = dict(read.targets)
    if fit_marker and "plate_poses" not in targets:
        raise UserError(f"{observations}: --fit-marker needs plate poses (columns "
                        f"{', '.join(POSE_COLUMNS)}), not marker positions in W")
    if "plate_poses" in targets:
        targets.update(marker_in_plate=marker, fit_marker=fit_marker)
    result = calibrate_system(left, right, read.uv_left_px, read.uv_right_px, **targets,
                              pixel_noise_px=pixel_noise_px)
    n_points = len(read.lines)
    cameras = {"left": PinholeCamera(left.camera_matrix, left.dist_coeffs, left.image_size,
                                     result.cam_left_from_world),
               "right": PinholeCamera(right.camera_matrix, right.dist_coeffs, right.image_size,
                                      result.cam_right_from_world)}
    both_kept = ~result.rejected.any(axis=1)
    point_error = result.point_error[both_kept]
    rejected = [f"line {read.lines[i]} {camera}" for i, camera in result.rejected_observations]
    errors = {**calibration.errors, "system_rms_px": result.rms_px, "system_max_px": result.max_px,
              "system_point_error_rms_m": float(np.sqrt(np.mean(point_error ** 2))),
              "system_chi2": result.chi2, "system_dof": result.dof, "system_rejected": len(rejected)}
    provenance = {**calibration.provenance, "system_command": "calibrate system",
                  "system_observations": str(observations), "system_points": n_points,
                  "marker_in_plate_m": result.marker_in_plate.tolist(),
                  "system_pixel_noise_px": pixel_noise_px, "system_rejected": rejected}
    provenance.pop("created_utc", None)
    save_calibration(out, Calibration(cameras, "robot", calibration.right_from_left, provenance, errors))
    lengths = np.linalg.norm(result.residuals_px, axis=2)
    worst = int(np.argmax(lengths.max(axis=1)))
    centres = [cam.centre_world for cam in cameras.values()]
    marker_line = ("  marker in P (fitted): " if fit_marker else "  marker in P: ") + " ".join(
        f"{v:+.4f}" for v in result.marker_in_plate) + " m"
    gate = f"> {OUTLIER_SIGMAS:.1f} sigma = {OUTLIER_SIGMAS * pixel_noise_px:.2g} px"
    rejected_lines = _listed(f"rejected {len(rejected)} of {result.rejected.size} image observations "
                             f"({gate})", [f"{name} {length:.1f} px" for name, length in
                                           zip(rejected, lengths[result.rejected])])
    _print([f"system calibration from {n_points} marker positions", marker_line,
            f"  reprojection RMS {result.rms_px:.3f} px (kept), max {result.max_px:.3f} px "
            f"(line {read.lines[worst]})", *rejected_lines,
            *textwrap.wrap(result.chi2_verdict, width=98, initial_indent="  ", subsequent_indent="    "),
            f"  triangulated marker vs known: RMS {1e3 * np.sqrt(np.mean(point_error ** 2)):.2f} mm,"
            f" max {1e3 * point_error.max():.2f} mm",
            "  left camera at  " + " ".join(f"{v:+.4f}" for v in centres[0]) + " m in W",
            "  right camera at " + " ".join(f"{v:+.4f}" for v in centres[1]) + " m in W",
            f"wrote {out}"])


def register(app: typer.Typer) -> None:
    """Add the ``calibrate`` command group to ``app``."""
    calibrate = typer.Typer(help="Calibrate cameras: intrinsics, the stereo pair, the rig in W.",
                            no_args_is_help=True)
    app.add_typer(calibrate, name="calibrate")

    @calibrate.command()
    @report_user_errors
    def intrinsics(
        images: Annotated[list[Path], typer.Argument(exists=True, dir_okay=False, help="Chessboard images.")],
        square_size: SquareOption,
        out: Annotated[Path, typer.Option(help="Calibration file to write.")],
        board: BoardOption = "9x6",
        camera: Annotated[str, typer.Option(help="Name of the camera in the file.")] = "left",
        outlier_factor: OutlierOption = 3.0,
        skip_missing: SkipOption = False,
        bayer: BayerOption = None,
    ) -> None:
        """One camera's intrinsics (K, distortion) from chessboard images."""
        intrinsics_command(images, board, square_size, camera, out, outlier_factor, skip_missing, bayer)

    @calibrate.command()
    @report_user_errors
    def stereo(
        folder: Annotated[Path, typer.Argument(exists=True, file_okay=False, help="Folder of image pairs.")],
        square_size: SquareOption,
        out: Annotated[Path, typer.Option(help="Calibration file to write.")],
        left: Annotated[str, typer.Option(help="Glob of the left images (sorted by name).")] = "left*",
        right: Annotated[str, typer.Option(help="Glob of the right images (sorted by name).")] = "right*",
        board: BoardOption = "9x6",
        outlier_factor: OutlierOption = 3.0,
        skip_missing: SkipOption = False,
        bayer: BayerOption = None,
    ) -> None:
        """Both cameras and the pair (R, T, rectification) from synchronised chessboard pairs."""
        stereo_command(folder, left, right, board, square_size, out, outlier_factor, skip_missing, bayer)

    @calibrate.command()
    @report_user_errors
    def system(
        calibration: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="Stereo calibration file.")],
        observations: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help=(
            "CSV: u_left_px, v_left_px, u_right_px, v_right_px and x_W, y_W, z_W or the plate "
            "pose x_P, y_P, z_P, alpha_x, alpha_y (m, rad)."))],
        out: Annotated[Path, typer.Option(help="Calibration file to write.")],
        marker_in_plate: Annotated[str, typer.Option(
            help="Marker position in P, x,y,z metres (the start value with --fit-marker).")] = "0,0,0",
        fit_marker: Annotated[bool, typer.Option(
            help="Also fit the marker's position on the plate (needs tilted plate poses).")] = False,
        pixel_noise: Annotated[float | None, typer.Option(
            help="Noise of the marker's pixel position, px (default 0.5): scales the outlier "
                 "rejection and the chi2 check.")] = None,
    ) -> None:
        """The stereo rig relative to the robot's world frame from a marker at known poses."""
        system_command(calibration, observations, marker_in_plate, fit_marker, out, pixel_noise)
