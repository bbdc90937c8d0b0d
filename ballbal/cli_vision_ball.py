"""``ballbal train-ball``: learn a ball's colour from images in which the user marked the ball."""

from __future__ import annotations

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
    if r <= 0:
        raise UserError(f"{where}: mark {text!r}: the radius must be > 0")
    return x, y, r


def read_marks_file(path: Path) -> list[tuple[float, float, float]]:
    """One ``x,y,r`` per line, in the order of the images; ``#`` starts a comment."""
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise UserError(f"{path}: cannot read: {error.strerror}") from None
    marks = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if text:
            marks.append(parse_mark(text, f"{path}:{number}"))
    return marks


def load_training_images(paths: list[Path], marks, bayer: bool):
    """BGR images (list of (h, w, 3) uint8) of ``paths``, each checked against its mark."""
    import cv2
    import numpy as np

    images = []
    for path, (x, y, r) in zip(paths, marks):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"{path}: cannot read as an image")
        if image.dtype != np.uint8:
            raise UserError(f"{path}: 8-bit images only, got {image.dtype}")
        if bayer:
            if image.ndim != 2:
                raise UserError(f"{path}: --bayer needs a one-channel raw image")
            image = cv2.cvtColor(image, cv2.COLOR_BayerRGGB2BGR)
        elif image.ndim != 3 or image.shape[2] < 3:
            raise UserError(f"{path}: not a colour image (for raw Bayer frames use --bayer)")
        image = image[:, :, :3]
        h, w = image.shape[:2]
        if not (0 <= x < w and 0 <= y < h) or r > max(w, h):
            raise UserError(f"{path}: mark {x:g},{y:g},{r:g} lies outside the {w}x{h} image")
        images.append(image)
    return images


def train_ball(preset: Path, images: list[Path], marks, bayer: bool) -> Path:
    """Fit, report and save the colour model of ``preset``; returns the written path."""
    from ballbal.vision.ball_model import (
        colour_model_path,
        fit_colour_model,
        save_colour_model,
        separation_report,
    )

    if len(marks) != len(images):
        raise UserError(f"{len(images)} images but {len(marks)} marks; give one mark per image")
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
        """Learn the ball's colour from marked images; save it beside the preset with a report."""
        if mark and marks is not None:
            raise UserError("give the marks either with --mark or with --marks, not both")
        if not mark and marks is None:
            raise UserError("no marks: give --mark 'x,y,r' per image or --marks FILE")
        circles = read_marks_file(marks) if marks is not None else [
            parse_mark(m, "--mark") for m in mark]
        train_ball(preset, images, circles, bayer)
