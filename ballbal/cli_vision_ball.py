"""``ballbal train-ball``: learn a ball's colour from images in which the user marked the ball.

The marks are circles ``x,y,r`` in pixels, given with ``--mark`` or in a ``--marks`` file; with
neither, and a display, each image opens in a window where the user clicks the ball's outline
(:mod:`ballbal.report.mark_ball`) and the circle through the clicks is the mark.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from ballbal.cli_common import report_user_errors
from ballbal.errors import UserError


def parse_mark(text: str, where: str) -> tuple[float, float, float]:
    """``"x,y,r"`` (pixels) -> (x, y, r); a malformed mark is a one-line :class:`UserError`."""
    parts = text.replace(" ", "").split(",")
    try:
        x, y, r = (float(p) for p in parts)
    except ValueError:
        raise UserError(f"{where}: mark {text!r} must be 'x,y,r' in pixels") from None
    if not all(map(math.isfinite, (x, y, r))):
        raise UserError(f"{where}: mark {text!r} must be three finite numbers 'x,y,r' in pixels")
    if r <= 0:
        raise UserError(f"{where}: mark {text!r}: the radius must be > 0")
    return x, y, r


def read_marks_file(path: Path) -> list[tuple[float, float, float]]:
    """One ``x,y,r`` per line, in the order of the images; ``#`` starts a comment."""
    from ballbal.yaml_files import read_text

    lines = read_text(path).splitlines()
    marks = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if text:
            marks.append(parse_mark(text, f"{path}: line {number}"))
    if not marks:
        raise UserError(f"{path}: no marks in the file; one 'x,y,r' per line, in image order")
    return marks


def circle_through(points) -> tuple[float, float, float]:
    """Least-squares circle (x, y, r) through points (k, 2), k >= 3, in pixels.

    The algebraic fit: x^2 + y^2 + D x + E y + F = 0 is linear in D, E, F; the centre is
    (-D / 2, -E / 2) and r^2 = (D^2 + E^2) / 4 - F.

    Raises
    ------
    ValueError : fewer than 3 points, or all on one line.
    """
    import numpy as np

    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 3:
        raise ValueError(f"a circle needs 3 or more points, got {len(points)}")
    a = np.column_stack([points, np.ones(len(points))])
    b = -(points**2).sum(axis=1)
    (d, e, f), _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    r2 = (d * d + e * e) / 4.0 - f
    if rank < 3 or r2 <= 0:
        raise ValueError("the points lie on a line, not on a circle")
    return float(-d / 2.0), float(-e / 2.0), float(np.sqrt(r2))


def read_training_image(path: Path, bayer: bool):
    """BGR image (h, w, 3) uint8 of ``path``; a raw RGGB frame with ``bayer``."""
    import cv2
    import numpy as np

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise UserError(f"{path}: cannot read as an image")
    if image.dtype != np.uint8:
        raise UserError(f"{path}: 8-bit images only, got {image.dtype}")
    if bayer:
        if image.ndim != 2:
            raise UserError(f"{path}: --bayer needs a one-channel raw image")
        return cv2.cvtColor(image, cv2.COLOR_BayerRGGB2BGR)
    if image.ndim != 3 or image.shape[2] < 3:
        raise UserError(f"{path}: not a colour image (for raw Bayer frames use --bayer)")
    return image[:, :, :3]


def check_mark(path: Path, image, mark: tuple[float, float, float]) -> None:
    """A mark whose centre is outside ``image`` (h, w, 3) or that is larger than it is refused."""
    x, y, r = mark
    h, w = image.shape[:2]
    if not (0 <= x < w and 0 <= y < h) or r > max(w, h):
        raise UserError(f"{path}: mark {x:g},{y:g},{r:g} lies outside the {w}x{h} image")


def load_training_images(paths: list[Path], marks, bayer: bool):
    """BGR images (list of (h, w, 3) uint8) of ``paths``, each checked against its mark."""
    images = [read_training_image(path, bayer) for path in paths]
    for path, image, mark in zip(paths, images, marks):
        check_mark(path, image, mark)
    return images


def mark_by_mouse(paths: list[Path], images) -> list[tuple[float, float, float]]:
    """Circles (x, y, r) the user clicks in a window per image; one-line errors without one."""
    from ballbal.report import mark_ball

    hint = "give --mark 'x,y,r' per image or --marks FILE"
    reason = mark_ball.no_display_reason()
    if reason is not None:
        raise UserError(f"no marks and {reason} for marking with the mouse: {hint}")
    outlines = mark_ball.click_outlines(images, [str(p) for p in paths])
    if outlines is None:
        raise UserError("no marks, and matplotlib has no interactive backend for marking with "
                        f"the mouse (install tkinter or PyQt): {hint}")
    marks = []
    for path, image, points in zip(paths, images, outlines):
        try:
            marks.append(circle_through(points))
        except ValueError as error:
            raise UserError(f"{path}: marking the ball's outline: {error}") from None
        check_mark(path, image, marks[-1])
    print("marks (for --marks FILE next time):")
    for path, (x, y, r) in zip(paths, marks):
        print(f"{x:.1f},{y:.1f},{r:.1f}  # {path}")
    return marks


def train_ball(preset: Path, images: list[Path], marks, bayer: bool) -> Path:
    """Fit, report and save the colour model of ``preset``; returns the written path.

    ``marks`` are circles (x, y, r) in pixels, one per image; None marks them by mouse.
    """
    from ballbal.vision.ball_model import (
        colour_model_path,
        fit_colour_model,
        save_colour_model,
        separation_report,
    )

    if marks is not None and len(marks) != len(images):
        raise UserError(f"{len(images)} images but {len(marks)} marks; give one mark per image")
    if marks is None:
        pixels = [read_training_image(path, bayer) for path in images]
        marks = mark_by_mouse(images, pixels)
    else:
        pixels = load_training_images(images, marks, bayer)
    try:
        model = fit_colour_model(pixels, marks)
    except ValueError as error:
        raise UserError(f"cannot learn the ball colour: {error}") from None
    report = separation_report(model, pixels, marks)
    for line in report.lines():
        print(line)
    out = colour_model_path(preset)
    save_colour_model(out, model, preset.stem, report)
    print(f"wrote {out}")
    return out


def register(app: typer.Typer) -> None:
    """Add ``train-ball`` to ``app``."""

    @app.command("train-ball")
    @report_user_errors
    def train_ball_command(
        preset: Annotated[Path, typer.Argument(exists=True, dir_okay=False,
                                               help="Ball preset YAML, e.g. balls/basketball.yaml.")],
        images: Annotated[list[Path], typer.Argument(help="Images showing the ball.")],
        mark: Annotated[list[str], typer.Option(help="Ball circle 'x,y,r' in pixels, once per image, in order.")] = [],  # noqa: B006
        marks: Annotated[Path | None, typer.Option(exists=True, dir_okay=False,
                                                   help="File with one 'x,y,r' per line, in image order.")] = None,
        bayer: Annotated[bool, typer.Option(help="Images are raw RGGB Bayer frames.")] = False,
    ) -> None:
        """Learn the ball's colour from marked images; save it beside the preset with a report.

        Without --mark or --marks, each image opens in a window to click the ball's outline
        (where a display exists).
        """
        if mark and marks is not None:
            raise UserError("give the marks either with --mark or with --marks, not both")
        circles = (read_marks_file(marks) if marks is not None
                   else [parse_mark(m, "--mark") for m in mark] if mark else None)
        train_ball(preset, images, circles, bayer)
