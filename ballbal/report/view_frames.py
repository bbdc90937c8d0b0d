"""What a run looks like in a viewer: a run's rows mapped to entities, with no viewer in sight.

``ballbal view`` (and ``simulate``/``run`` with ``--view``/``--record``) show a run in Rerun;
this module decides *what* is shown, as plain arrays, so that the mapping is tested without the
viewer and the viewer's module (:mod:`ballbal.report.rerun_view`) only sends. Two sources map
to the same :class:`ViewFrames`:

- a simulated run's ``trajectory.csv`` columns (:mod:`ballbal.sim.output`):
  :func:`from_trajectory`. The true states are shown at every output sample; measurements,
  estimates and commands, held between control instants in the file, once per control instant
  (the first sample of each ``frame``);
- a rig run's journal columns (:func:`ballbal.rig.runtime.loop.journal_columns`):
  :func:`from_journal`. One row per control step; the plate as the robot measured it, the ball
  as the cameras triangulated it.

Coordinates are the model's: plate poses relative to the robot's home (the rig's journal holds
robot-base poses; the home is subtracted), so both sources put the plate's home at the origin of
``world``. The ball's centre in ``world`` comes from the model's own plate geometry
(:func:`ballbal.model.ball.centre_and_normal`: flat or rounded plate, pivot depth). Time is run
time in s, from the run's first row.

Entities (paths as Rerun shows them):

=============================  ===========================================================
``world/plate``                plate pose (pivot frame): translation (n, 3), rotation (n, 3, 3)
``world/ball``                 ball centre in ``world`` (k, 3), where known
``world/ball/path``            the ball's recent path (``path_seconds``), one strip per row
``plots/ball/<x_B|y_B>/<kind>`` measured, estimated, reference (and true: simulation, rig truth)
``plots/plate/<pose>/<kind>``  measured (rig) or true (simulation), estimated, reference
``plots/command/<pose>``       the controller's command (simulation) / the pose sent (rig)
``supervisor/state``           the supervisor's state at each change (rig)
``cameras/<left|right>/ball``  the found ball's centre in pixels (rig)
``cameras/<c>/ball/circle``    the found ball's outline: a circle of its apparent radius (rig)
``cameras/<left|right>/image`` the camera image, downsampled (live rig view only, not mapped
                               here: a journal holds no images)
=============================  ===========================================================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from ballbal.model.ball import centre_and_normal, rotation
from ballbal.model.params import ModelParams
from ballbal.model.state import POSE_NAMES

#: Plate thickness drawn (m): the model has none, the viewer needs some.
PLATE_THICKNESS = 0.01
#: How much of the ball's past its path shows, s.
PATH_SECONDS = 1.0
BALL_AXES = ("x_B", "y_B")
CAMERAS = ("left", "right")


@dataclasses.dataclass(frozen=True)
class Series:
    """Samples of one entity: times (k,) in s and values (k,) or (k, d)."""

    time: np.ndarray
    values: np.ndarray

    @staticmethod
    def where_finite(time: np.ndarray, values: np.ndarray) -> Series:
        """The samples whose values are all finite (a dropped measurement is no sample)."""
        values = np.asarray(values, dtype=float)
        keep = np.isfinite(values) if values.ndim == 1 else np.isfinite(values).all(axis=1)
        return Series(np.asarray(time, dtype=float)[keep], values[keep])


#: Points of a found ball's outline (a closed strip: the first point again at the end).
CIRCLE_POINTS = 33


def circle_outline(u: float, v: float, radius: float) -> np.ndarray:
    """(CIRCLE_POINTS, 2) a closed circle of ``radius`` about (u, v), px."""
    angle = np.linspace(0.0, 2.0 * np.pi, CIRCLE_POINTS)
    return np.stack([u + radius * np.cos(angle), v + radius * np.sin(angle)], axis=1)


@dataclasses.dataclass(frozen=True)
class ViewFrames:
    """A run as entities (see the module docstring).

    Attributes
    ----------
    plate : ``world/plate``: values (n, 12): translation (3) then the row-major rotation (9).
    ball : ``world/ball``: values (k, 3), the ball's centre in ``world``.
    path : ``world/ball/path``: one strip per ``ball`` sample, each (m_i, 3).
    scalars : entity path -> Series of values (k,).
    texts : entity path -> (times (k,), texts (k,)).
    pixels : entity path -> Series of values (k, 2), px.
    circles : entity path -> Series of values (k, 3): centre (2) and radius, px.
    """

    plate: Series
    ball: Series
    path: list[np.ndarray]
    scalars: dict[str, Series]
    texts: dict[str, tuple[np.ndarray, list[str]]]
    pixels: dict[str, Series]
    circles: dict[str, Series] = dataclasses.field(default_factory=dict)


def plate_series(time: np.ndarray, poses: np.ndarray) -> Series:
    """``world/plate`` of plate poses (n, 5) at times (n,): values (n, 12)."""
    poses = np.asarray(poses, dtype=float)
    keep = np.isfinite(poses).all(axis=1)
    rotations = rotation(poses[keep, 3], poses[keep, 4]).reshape(-1, 9)
    return Series(np.asarray(time, dtype=float)[keep],
                  np.concatenate([poses[keep, :3], rotations], axis=1))


def ball_in_world(ball_plate: np.ndarray, poses: np.ndarray, params: ModelParams) -> np.ndarray:
    """(n, 3) ball centres in ``world`` of ball positions in P (n, 2) on plate poses (n, 5)."""
    centre, _ = centre_and_normal(ball_plate[:, 0], ball_plate[:, 1], params)
    return poses[:, :3] + np.einsum("nij,nj->ni", rotation(poses[:, 3], poses[:, 4]), centre)


def recent_paths(time: np.ndarray, points: np.ndarray, seconds: float = PATH_SECONDS,
                 tail: tuple[np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
    """For each point (k, 3) at time (k,): the strip of the points of the last ``seconds`` up
    to it; ``tail`` (times, points) are earlier points (a live view's previous batches)."""
    if tail is not None and len(tail[0]):
        all_t = np.concatenate([tail[0], time])
        all_p = np.concatenate([tail[1], points])
    else:
        all_t, all_p = np.asarray(time), np.asarray(points)
    offset = len(all_t) - len(time)
    first = np.searchsorted(all_t, all_t[offset:] - seconds, side="left")
    return [all_p[f:offset + i + 1] for i, f in enumerate(first)]


def from_trajectory(columns: Mapping[str, np.ndarray], params: ModelParams,
                    path_seconds: float = PATH_SECONDS) -> ViewFrames:
    """The entities of a simulated run's trajectory columns (``sim.output`` names)."""
    t = np.asarray(columns["t"], dtype=float)
    t = t - t[0]
    frame = np.asarray(columns["frame"])
    instants = np.flatnonzero(np.concatenate([[True], frame[1:] != frame[:-1]]))
    t_frames = t[instants]

    def col(name: str, rows: np.ndarray | None = None) -> np.ndarray:
        values = np.asarray(columns[name], dtype=float)
        return values if rows is None else values[rows]

    poses = np.stack([col(n) for n in POSE_NAMES], axis=1)
    ball_plate = np.stack([col(n) for n in BALL_AXES], axis=1)
    ball = Series(t, ball_in_world(ball_plate, poses, params))
    scalars: dict[str, Series] = {}
    for name in BALL_AXES + POSE_NAMES:
        group = "ball" if name in BALL_AXES else "plate"
        scalars[f"plots/{group}/{name}/true"] = Series(t, col(name))
        scalars[f"plots/{group}/{name}/measured"] = Series.where_finite(
            t_frames, col(f"meas_{name}", instants))
        scalars[f"plots/{group}/{name}/estimated"] = Series.where_finite(
            t_frames, col(f"est_{name}", instants))
        scalars[f"plots/{group}/{name}/reference"] = Series.where_finite(t, col(f"ref_{name}"))
    for name in POSE_NAMES:
        scalars[f"plots/command/{name}"] = Series.where_finite(t_frames, col(f"r_{name}", instants))
    return ViewFrames(plate_series(t, poses), ball,
                      recent_paths(ball.time, ball.values, path_seconds), scalars, {}, {})


def from_journal(columns: Mapping[str, np.ndarray], params: ModelParams, home: np.ndarray,
                 t0: float | None = None, path_seconds: float = PATH_SECONDS,
                 tail: tuple[np.ndarray, np.ndarray] | None = None,
                 last_state: str | None = None, pixel_scale: float = 1.0) -> ViewFrames:
    """The entities of rig journal columns (``loop.journal_columns`` names); rows in time order.

    ``home`` (5,): the robot's home pose (subtracted from robot-base poses); ``t0``: the run's
    first ``t`` (default: the first row's). A live view maps batch after batch: ``tail`` is
    the earlier ``world/ball`` samples (times, points) for the path, ``last_state`` the last
    supervisor state logged (a state is shown at its changes only). ``pixel_scale``: the
    found ball's pixels are scaled by it (to lie on images shown downsampled)."""
    raw_t = np.asarray(columns["t"], dtype=float)
    t = raw_t - (raw_t[0] if t0 is None else t0)
    home = np.asarray(home, dtype=float)

    def col(name: str) -> np.ndarray:
        return np.asarray(columns[name], dtype=float)

    def stack(names) -> np.ndarray:
        return np.stack([col(n) for n in names], axis=1).reshape(len(t), -1)

    poses = stack(f"msr_{n}" for n in POSE_NAMES) - home
    p_world = stack(("p_world_x", "p_world_y", "p_world_z")) - home[:3]
    ball = Series.where_finite(t, p_world)
    scalars: dict[str, Series] = {}
    for name in BALL_AXES:
        scalars[f"plots/ball/{name}/measured"] = Series.where_finite(t, col(f"meas_{name}"))
        scalars[f"plots/ball/{name}/estimated"] = Series.where_finite(t, col(f"hat_{name}"))
        scalars[f"plots/ball/{name}/reference"] = Series.where_finite(t, col(f"ref_{name}"))
        scalars[f"plots/ball/{name}/true"] = Series.where_finite(t, col(f"true_{name}"))
    for i, name in enumerate(POSE_NAMES):
        scalars[f"plots/plate/{name}/measured"] = Series.where_finite(t, poses[:, i])
        scalars[f"plots/plate/{name}/estimated"] = Series.where_finite(t, col(f"hat_{name}"))
        scalars[f"plots/plate/{name}/reference"] = Series.where_finite(t, col(f"ref_{name}"))
        scalars[f"plots/command/{name}"] = Series.where_finite(t, col(f"cmd_{name}") - home[i])
    states = [str(s) for s in columns["state"]]
    changes = [i for i, s in enumerate(states) if s != (states[i - 1] if i else last_state)]
    texts = {"supervisor/state": (t[changes], [states[i] for i in changes])} if changes else {}
    pixels = {f"cameras/{c}/ball": Series.where_finite(
        t, pixel_scale * stack((f"u_{c}_px", f"v_{c}_px"))) for c in CAMERAS}
    circles = {f"cameras/{c}/ball/circle": Series.where_finite(
        t, pixel_scale * stack((f"u_{c}_px", f"v_{c}_px", f"r_{c}_px")))
        for c in CAMERAS if f"r_{c}_px" in columns}  # (journals before the radius: none)
    return ViewFrames(plate_series(t, poses), ball,
                      recent_paths(ball.time, ball.values, path_seconds, tail), scalars, texts,
                      pixels, circles)
