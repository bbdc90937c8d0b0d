"""Is a calibration fit for use? Checks of a camera's or a stereo pair's fit, each with its reason
and its numbers, and a verdict: *refuse* (the result is wrong or undetermined; no file is
written) or *warn* (usable, but weaker than it should be; the report says why).

Thresholds (warn / refuse):

- views in the fit: warn below ``RECOMMENDED_VIEWS``; refused below ``calibration.MIN_VIEWS``;
- image coverage (share of 8 x 6 cells holding a corner): warn below ``MIN_COVERAGE``;
- RMS reprojection error: warn above ``RMS_WARN_PX``, refuse above ``RMS_REFUSE_PX``;
- formal std of fx, fy, cx, cy: warn above ``DETERMINED_WARN`` x f, refuse above
  ``DETERMINED_REFUSE`` x f (the views do not determine K: boards all at one tilt);
- radial distortion: refuse if its scale leaves ``RADIAL_SCALE_RANGE`` or the image folds
  where corners were seen; warn if that happens only beyond them, in the image;
- tangential distortion: refuse if abs(p1) or abs(p2) > ``MAX_TANGENTIAL``;
- each stereo pair's own baseline: warn if off the fitted one by more than ``BASELINE_TOLERANCE``.

Corner detection is good to ~0.1-0.3 px, so an RMS of 0.5 px is already poor and 2 px means
corners matched to the wrong board points or a lens the model cannot describe. A real lens moves
a point's radius by tens of per cent at most: the scale ``1 + k1 r^2 + k2 r^4 + k3 r^6``
(``r`` the normalised pinhole radius, up to the farthest image corner) stays in [0.5, 1.5] and
the distorted radius grows with ``r`` (no fold); decentring (p1, p2) is ~1e-3. A polynomial
that leaves these bounds was fitted to views that do not constrain it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

RECOMMENDED_VIEWS = 10
COVERAGE_GRID = (8, 6)
MIN_COVERAGE = 0.5
RMS_WARN_PX = 0.5
RMS_REFUSE_PX = 2.0
DETERMINED_WARN = 0.01
DETERMINED_REFUSE = 0.05
RADIAL_SCALE_RANGE = (0.5, 1.5)
MAX_TANGENTIAL = 0.05
BASELINE_TOLERANCE = 0.05


@dataclass(frozen=True)
class Finding:
    """One check's outcome: ``refuse`` True if the calibration must not be used; ``message`` the
    reason with its numbers, prefixed by what was checked (``"left camera: ..."``)."""

    refuse: bool
    message: str


def warnings_of(findings: Sequence[Finding]) -> tuple[str, ...]:
    """The messages of the findings that only warn."""
    return tuple(f.message for f in findings if not f.refuse)


def refusal(findings: Sequence[Finding]) -> str | None:
    """One line joining the refusing findings' messages; None if nothing refuses."""
    refusing = [f.message for f in findings if f.refuse]
    return "; ".join(refusing) if refusing else None


def coverage_fraction(corners_px: np.ndarray, image_size: tuple[int, int],
                      grid: tuple[int, int] = COVERAGE_GRID) -> float:
    """Share of the image's ``grid`` (columns, rows) cells holding at least one of the corners
    (n, 2) pixels."""
    cells = np.floor(np.asarray(corners_px, dtype=float) / np.asarray(image_size) * grid).astype(int)
    inside = cells[(cells >= 0).all(axis=1) & (cells < grid).all(axis=1)]
    return len({tuple(c) for c in inside}) / (grid[0] * grid[1])


def _normalised_radius(points_px: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """(n,) pinhole radius of pixels (n, 2) in normalised image coordinates."""
    k = camera_matrix
    return np.linalg.norm((points_px - k[:2, 2]) / np.diag(k)[:2], axis=1)


def distortion_findings(camera_matrix: np.ndarray, dist_coeffs: np.ndarray,
                        image_size: tuple[int, int], corners_px: np.ndarray, what: str) -> list[Finding]:
    """Radial and tangential distortion against the physical bounds (module docstring);
    ``corners_px`` (n, 2) are all corners the fit saw."""
    k1, k2, p1, p2, k3 = np.asarray(dist_coeffs, dtype=float).reshape(-1)[:5]
    w, h = image_size
    r_image = _normalised_radius(np.array([[0, 0], [w, 0], [0, h], [w, h]], float), camera_matrix).max()
    r_seen = _normalised_radius(np.asarray(corners_px, dtype=float), camera_matrix).max()
    r = np.linspace(0.0, r_image, 400)
    scale = 1 + k1 * r ** 2 + k2 * r ** 4 + k3 * r ** 6
    slope = 1 + 3 * k1 * r ** 2 + 5 * k2 * r ** 4 + 7 * k3 * r ** 6  # d(r scale)/dr
    lo, hi = RADIAL_SCALE_RANGE
    wrong = (scale < lo) | (scale > hi) | (slope <= 0)
    out = []
    if wrong.any():
        at = r[np.argmax(wrong)]
        where = (f"from radius {at:.2f}, where corners were seen (up to {r_seen:.2f})" if at <= r_seen
                 else f"from radius {at:.2f}, beyond the corners seen (up to {r_seen:.2f} of the "
                      f"image's {r_image:.2f}); add views near the image corners")
        out.append(Finding(bool(at <= r_seen), f"{what}: radial distortion (k1 {k1:+.3g} k2 {k2:+.3g} "
                           f"k3 {k3:+.3g}) scales the radius by {scale.min():.3g}..{scale.max():.3g} "
                           f"in the image, outside the physical {lo:g}..{hi:g} or folding, {where}"))
    if max(abs(p1), abs(p2)) > MAX_TANGENTIAL:
        out.append(Finding(True, f"{what}: tangential distortion p1 {p1:+.3g} p2 {p2:+.3g} exceeds "
                                 f"{MAX_TANGENTIAL:g}; no real lens is decentred so far"))
    return out


def determination_findings(camera_matrix: np.ndarray, std_fx_fy_cx_cy: Sequence[float],
                           what: str) -> list[Finding]:
    """The formal standard deviations (px) of fx, fy, cx, cy against the focal length."""
    f = float(np.mean(np.diag(camera_matrix)[:2]))
    worst = float(np.max(std_fx_fy_cx_cy)) / f
    if worst <= DETERMINED_WARN:
        return []
    refuse = worst > DETERMINED_REFUSE
    std = " ".join(f"{n} {s:.3g}" for n, s in zip(("fx", "fy", "cx", "cy"), std_fx_fy_cx_cy))
    return [Finding(refuse, f"{what}: K is {'not ' if refuse else 'poorly '}determined by the views "
                            f"(std {std} px, up to {100 * worst:.2g} % of f = {f:.1f} px; "
                            f"{'refused above' if refuse else 'warned above'} "
                            f"{100 * (DETERMINED_REFUSE if refuse else DETERMINED_WARN):g} %); "
                            "tilt the board in different directions")]


def rms_findings(rms_px: float, what: str) -> list[Finding]:
    """The RMS reprojection error (px) against ``RMS_WARN_PX`` and ``RMS_REFUSE_PX``."""
    if rms_px > RMS_REFUSE_PX:
        return [Finding(True, f"{what}: RMS reprojection error {rms_px:.3g} px exceeds "
                              f"{RMS_REFUSE_PX:g} px; corners do not match the board model")]
    if rms_px > RMS_WARN_PX:
        return [Finding(False, f"{what}: RMS reprojection error {rms_px:.3g} px exceeds "
                               f"{RMS_WARN_PX:g} px (sharp, evenly lit views give 0.1-0.3 px)")]
    return []


def view_findings(n_views: int, corners_px: np.ndarray, image_size: tuple[int, int],
                  what: str) -> list[Finding]:
    """Warnings on few views and on views that leave much of the image empty."""
    out = []
    if n_views < RECOMMENDED_VIEWS:
        out.append(Finding(False, f"{what}: {n_views} views in the fit; {RECOMMENDED_VIEWS} or more "
                                  "at different tilts determine the lens better"))
    covered = coverage_fraction(corners_px, image_size)
    if covered < MIN_COVERAGE:
        n_cells = COVERAGE_GRID[0] * COVERAGE_GRID[1]
        out.append(Finding(False, f"{what}: the corners cover {round(covered * n_cells)} of {n_cells} "
                                  f"image cells ({100 * covered:.0f} % < {100 * MIN_COVERAGE:.0f} %); "
                                  "distortion near the edges is extrapolated"))
    return out


def baseline_findings(pair_baselines: np.ndarray, names: Sequence[str], baseline: float) -> list[Finding]:
    """Pairs whose own baseline (from each camera's board pose, (n_pairs,) metres) is off the
    fitted ``baseline`` by more than ``BASELINE_TOLERANCE`` of it."""
    deviation = np.asarray(pair_baselines) / baseline - 1.0
    off = [f"{n} {b:.4g} m ({100 * d:+.1f} %)" for n, b, d in zip(names, pair_baselines, deviation)
           if abs(d) > BASELINE_TOLERANCE]
    if not off:
        return []
    return [Finding(False, f"stereo: baseline of pair(s) off the fitted {baseline:.4g} m by more than "
                           f"{100 * BASELINE_TOLERANCE:g} %: {', '.join(off)}; were both frames taken "
                           "at one instant?")]
