"""Where the real 9 x 6 chessboard pairs are for the vision tests: the copy committed in
``tests/data`` (so a clean clone has them), else the shared data folder next to the repository."""

from __future__ import annotations

from pathlib import Path

import pytest

_TESTS = Path(__file__).resolve().parents[1]
_CANDIDATES = (
    _TESTS / "data" / "opencv-chessboard-9x6",
    _TESTS.parent / ".." / "shared" / "data" / "stereo" / "opencv-chessboard-9x6",
)
N_PAIRS = 14


def chessboard_dir() -> Path:
    """The folder holding left01..14.jpg and right01..14.jpg; skips the test if none has them."""
    for folder in _CANDIDATES:
        if len(list(folder.glob("left*.jpg"))) == N_PAIRS and len(list(folder.glob("right*.jpg"))) == N_PAIRS:
            return folder
    pytest.skip("OpenCV's 9x6 stereo chessboard pairs not found in tests/data/opencv-chessboard-9x6 "
                "or ../shared/data/stereo/opencv-chessboard-9x6")


def image_paths(side: str) -> list[Path]:
    """The 14 sorted image paths of one camera (``"left"`` or ``"right"``)."""
    return sorted(chessboard_dir().glob(f"{side}*.jpg"))
