"""The calibration file: one versioned, validated YAML format for one camera or a stereo rig.

Every ``ballbal calibrate`` command writes it and ``run`` loads it. A mistake in it (a missing or
unknown key, a wrong shape, a non-finite number, a non-rigid transform) is a ``ConfigError``:
one line naming the file, the key path and what is allowed.

Layout (version 1; lengths in metres, intrinsics in pixels)::

    version: 1
    world_frame: robot          # "robot": W of DESIGN.md; "camera": W is the first camera's frame
    image_size: [659, 493]      # width, height (pixels)
    cameras:
      left:
        camera_matrix: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        dist_coeffs: [k1, k2, p1, p2, k3]
        cam_from_world: 4 x 4 rigid transform
      right: {...}
    stereo:                     # optional; required when there are two cameras
      right_from_left_rotation: 3 x 3
      right_from_left_translation: [tx, ty, tz]
    provenance: {created_utc: ..., command: ..., ...}     # strings, numbers, lists of them
    errors: {left_rms_px: 0.18, ...}                       # numbers or lists of numbers

The stereo block must agree with the cameras' poses (right = stereo @ left), so a hand-edited
file cannot hold two different rigs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ballbal import __version__
from ballbal.errors import ConfigError
from ballbal.vision.geometry import PinholeCamera, invert_rigid
from ballbal.yaml_files import read_yaml

FORMAT_VERSION = 1
WORLD_FRAMES = ("robot", "camera")
_TOP_KEYS = {"version", "world_frame", "image_size", "cameras", "stereo", "provenance", "errors"}
_REQUIRED_TOP = ("version", "world_frame", "image_size", "cameras")
_CAMERA_KEYS = ("camera_matrix", "dist_coeffs", "cam_from_world")
_STEREO_KEYS = ("right_from_left_rotation", "right_from_left_translation")
#: The largest image side a calibration may name (pixels).
MAX_IMAGE_SIDE = 100_000
_RIGID_TOL = 1e-6
_CONSISTENCY_TOL = 1e-6


@dataclass(frozen=True)
class Calibration:
    """A loaded calibration.

    Attributes
    ----------
    cameras : name -> camera, in file order (``"left"``, ``"right"`` for a rig).
    world_frame : ``"robot"`` (W of the robot) or ``"camera"`` (W = first camera's frame).
    right_from_left : (4, 4) the stereo transform, or None for a single camera.
    provenance : how the file was made (command, images, square size, date).
    errors : fit quality (RMS and the like), numbers or lists of numbers.
    """

    cameras: dict[str, PinholeCamera]
    world_frame: str = "camera"
    right_from_left: np.ndarray | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ValueError("a calibration needs at least one camera")
        if self.world_frame not in WORLD_FRAMES:
            raise ValueError(f"world_frame must be one of {WORLD_FRAMES}, got {self.world_frame!r}")
        sizes = {cam.image_size for cam in self.cameras.values()}
        if len(sizes) != 1:
            raise ValueError(f"all cameras must share one image size, got {sorted(sizes)}")

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) pixels, shared by all cameras."""
        return next(iter(self.cameras.values())).image_size

    def stereo_pair(self, file: str | Path = "<calibration>") -> tuple[PinholeCamera, PinholeCamera]:
        """(left, right) cameras; ``ConfigError`` if this is not a two-camera rig."""
        if set(self.cameras) != {"left", "right"}:
            raise ConfigError(file, "cameras", f"a stereo rig needs cameras 'left' and 'right', "
                                               f"found {sorted(self.cameras)}")
        return self.cameras["left"], self.cameras["right"]


# --- writing ------------------------------------------------------------------------------------

def _plain(value: Any) -> Any:
    """Numpy arrays and scalars as lists and floats, for YAML."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def calibration_to_dict(calibration: Calibration) -> dict[str, Any]:
    """The YAML document of a calibration (plain lists and numbers)."""
    doc: dict[str, Any] = {
        "version": FORMAT_VERSION,
        "world_frame": calibration.world_frame,
        "image_size": list(calibration.image_size),
        "cameras": {name: {"camera_matrix": cam.camera_matrix, "dist_coeffs": cam.dist_coeffs,
                           "cam_from_world": cam.cam_from_world}
                    for name, cam in calibration.cameras.items()},
    }
    if calibration.right_from_left is not None:
        doc["stereo"] = {"right_from_left_rotation": calibration.right_from_left[:3, :3],
                         "right_from_left_translation": calibration.right_from_left[:3, 3]}
    doc["provenance"] = {"created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                         "ballbal_version": __version__, **calibration.provenance}
    doc["errors"] = dict(calibration.errors)
    return _plain(doc)


def save_calibration(path: str | Path, calibration: Calibration) -> Path:
    """Write ``calibration`` to ``path`` (folders created); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(calibration_to_dict(calibration), sort_keys=False,
                          default_flow_style=None, width=100)
    path.write_text(f"# ballbal calibration, format version {FORMAT_VERSION}\n" + text)
    return path


def write_virtual_rig_calibration(path: str | Path, left: PinholeCamera,
                                  right: PinholeCamera) -> Path:
    """The calibration file of the virtual rig: its two cameras, exactly, in the robot's W."""
    calibration = Calibration(
        cameras={"left": left, "right": right}, world_frame="robot",
        right_from_left=right.cam_from_world @ left.world_from_cam,
        provenance={"command": "virtual rig: exact camera models from "
                               "ballbal.vision.render.default_virtual_stereo_rig()"},
        errors={})
    return save_calibration(path, calibration)


# --- reading ------------------------------------------------------------------------------------

class _Reader:
    """Validation with the file name and key path in every error."""

    def __init__(self, file: str | Path) -> None:
        self.file = str(file)

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(self.file, key, message)

    def mapping(self, value: Any, key: str, allowed: set[str] | None = None,
                required: tuple[str, ...] = ()) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a mapping, got {type(value).__name__}")
        prefix = f"{key}." if key else ""
        for name in required:
            if name not in value:
                raise self.fail(prefix + name, "missing")
        if allowed is not None:
            unknown = sorted(set(map(str, value)) - allowed)
            if unknown:
                raise self.fail(prefix + unknown[0], f"unknown key; allowed: {', '.join(sorted(allowed))}")
        return value

    def array(self, value: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
        if _holds_text_or_bool(value):
            raise self.fail(key, f"must be numbers of shape {shape}, not text or true/false")
        try:
            out = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(key, f"must be numbers of shape {shape}") from None
        if out.shape != shape:
            raise self.fail(key, f"must have shape {shape}, got {out.shape}")
        if not np.all(np.isfinite(out)):
            raise self.fail(key, "must hold finite numbers only (no nan, inf)")
        return out

    def rotation(self, value: Any, key: str) -> np.ndarray:
        rot = self.array(value, key, (3, 3))
        if (np.abs(rot.T @ rot - np.eye(3)).max() > _RIGID_TOL or np.linalg.det(rot) < 0):
            raise self.fail(key, "must be a rotation (orthonormal, determinant +1)")
        return rot

    def rigid(self, value: Any, key: str) -> np.ndarray:
        out = self.array(value, key, (4, 4))
        if np.abs(out[3] - [0.0, 0.0, 0.0, 1.0]).max() > _RIGID_TOL:
            raise self.fail(key, "last row must be [0, 0, 0, 1]")
        self.rotation(out[:3, :3], key)
        return out

    def metadata(self, value: Any, key: str, numbers_only: bool) -> dict[str, Any]:
        """A mapping of scalars or (nested) lists of them: numbers only for ``errors``."""
        items = self.mapping(value, key)
        scalar = (int, float) if numbers_only else (int, float, str, bool)

        def ok(item: Any) -> bool:
            return all(map(ok, item)) if isinstance(item, list) else isinstance(item, scalar)

        for name, item in items.items():
            if not ok(item):
                kind = "numbers" if numbers_only else "strings or numbers"
                raise self.fail(f"{key}.{name}", f"must be {kind}, or (nested) lists of them")
        return dict(items)


def _holds_text_or_bool(value: Any) -> bool:
    if isinstance(value, (list, tuple)):
        return any(map(_holds_text_or_bool, value))
    return isinstance(value, (str, bool))


def calibration_from_dict(doc: Any, file: str | Path = "<calibration>") -> Calibration:
    """Validate a parsed YAML document and build the ``Calibration``."""
    read = _Reader(file)
    doc = read.mapping(doc, "", _TOP_KEYS, _REQUIRED_TOP)
    if isinstance(doc["version"], bool) or doc["version"] != FORMAT_VERSION:
        raise read.fail("version", f"{doc['version']!r} is not supported; this ballbal reads "
                                   f"version {FORMAT_VERSION}")
    if doc["world_frame"] not in WORLD_FRAMES:
        raise read.fail("world_frame", f"{doc['world_frame']!r}: must be one of {', '.join(WORLD_FRAMES)}")
    size = read.array(doc["image_size"], "image_size", (2,))
    if np.any(size < 1) or np.any(size > MAX_IMAGE_SIDE) or np.any(size != np.round(size)):
        raise read.fail("image_size", f"{size.tolist()}: must be two whole numbers [width, "
                                      f"height] in [1, {MAX_IMAGE_SIDE}] pixels")
    image_size = (int(size[0]), int(size[1]))
    cams_doc = read.mapping(doc["cameras"], "cameras")
    if not cams_doc:
        raise read.fail("cameras", "must name at least one camera")
    cameras = {}
    for name, cam_doc in cams_doc.items():
        key = f"cameras.{name}"
        cam_doc = read.mapping(cam_doc, key, set(_CAMERA_KEYS), _CAMERA_KEYS)
        k = read.array(cam_doc["camera_matrix"], f"{key}.camera_matrix", (3, 3))
        if k[0, 0] <= 0 or k[1, 1] <= 0 or np.abs(k[1, 0]) + np.abs(k[2, :2]).sum() > 0 or k[2, 2] != 1:
            raise read.fail(f"{key}.camera_matrix", "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                                    "with fx, fy > 0")
        if not (0 <= k[0, 2] <= image_size[0] and 0 <= k[1, 2] <= image_size[1]):
            raise read.fail(f"{key}.camera_matrix", f"the principal point ({k[0, 2]:g}, "
                            f"{k[1, 2]:g}) px lies outside the {image_size[0]}x{image_size[1]} "
                            "image")
        dist = read.array(cam_doc["dist_coeffs"], f"{key}.dist_coeffs", (5,))
        pose = read.rigid(cam_doc["cam_from_world"], f"{key}.cam_from_world")
        cameras[str(name)] = PinholeCamera(k, dist, image_size, pose)
    right_from_left = None
    if "stereo" in doc:
        stereo = read.mapping(doc["stereo"], "stereo", set(_STEREO_KEYS), _STEREO_KEYS)
        right_from_left = np.eye(4)
        right_from_left[:3, :3] = read.rotation(stereo["right_from_left_rotation"],
                                                "stereo.right_from_left_rotation")
        right_from_left[:3, 3] = read.array(stereo["right_from_left_translation"],
                                            "stereo.right_from_left_translation", (3,))
        if set(cameras) != {"left", "right"}:
            raise read.fail("cameras", f"a stereo block needs cameras 'left' and 'right', "
                                       f"found {', '.join(cameras)}")
        implied = cameras["right"].cam_from_world @ invert_rigid(cameras["left"].cam_from_world)
        if np.abs(implied - right_from_left).max() > _CONSISTENCY_TOL:
            raise read.fail("stereo", "disagrees with cameras.left/right.cam_from_world "
                                      "(right must equal stereo @ left)")
    elif len(cameras) > 1:
        raise read.fail("stereo", "missing (required when the file holds two cameras)")
    return Calibration(cameras=cameras, world_frame=doc["world_frame"],
                       right_from_left=right_from_left,
                       provenance=read.metadata(doc.get("provenance", {}), "provenance", False),
                       errors=read.metadata(doc.get("errors", {}), "errors", True))


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file; ``ConfigError`` (one line) on any mistake."""
    path = Path(path)
    return calibration_from_dict(read_yaml(path), path)


def load_stereo_rig(path: str | Path, in_robot_frame: bool = True) -> tuple[PinholeCamera, PinholeCamera]:
    """(left, right) cameras of a stereo calibration file, for the rig loop. With
    ``in_robot_frame`` the file must be located in the robot's W (``ballbal calibrate system``)."""
    calibration = load_calibration(path)
    if in_robot_frame and calibration.world_frame != "robot":
        raise ConfigError(path, "world_frame", f"is {calibration.world_frame!r}: the cameras are not "
                                               "located in the robot's frame yet; run "
                                               "`ballbal calibrate system` first")
    return calibration.stereo_pair(path)
