"""Performance metrics of a run from its sampled time series (pure numpy).

The ball's tracking error is ``e(t) = p_B(t) - r_B(t)`` in P (m), its size ``|e|`` the Euclidean
norm over x_B, y_B. Step metrics refer to the step of the reference at ``step_time``: from the
reference just before it (``initial``) to its last sample (``final``), of size
``|final - initial|``; when the reference does not step (regulation, e.g. a displaced ball),
from the ball's position at ``step_time`` to the reference.

- settling time (s, after ``step_time``): when ``|e|`` enters the band for good, linearly
  interpolated between samples; infinite if the last sample is outside. The band (m) is
  ``max(band_m, band_fraction * step size)`` -- "2 % of the step", or an absolute band, or both.
- overshoot (%): the largest progress along the step direction past ``final``, per step size;
  undefined (None) for a zero step.
- steady-state error (m): the size of the time-averaged error vector over the last ``window`` s.
- RMS tracking error (m): ``sqrt(mean |e|^2)``, time-weighted (trapezoid) from ``rms_from`` on.
- maximum tilt (rad): the angle between the plate normal and z_W, ``arccos(cos alpha_x cos
  alpha_y)`` for ``R = R_y(alpha_y) R_x(alpha_x)``; maximum plate acceleration: the largest norm
  of ``[ddx_P, ddy_P, ddz_P]`` (m/s^2) and of ``[ddalpha_x, ddalpha_y]`` (rad/s^2).
- ball on the plate: ``|x_B|, |y_B| <= plate half-size`` at every sample (a non-finite sample
  counts as off the plate).

:meth:`Metrics.to_dict` gives JSON-ready values, units in the key names, None where undefined.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


def _require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{name}: {message}")


@dataclass(frozen=True)
class MetricsSpec:
    """How to measure: settling band, step time, windows, plate size (SI)."""

    band_fraction: float = 0.02
    band_m: float = 0.0
    step_time: float | None = None
    window: float = 2.0
    rms_from: float | None = None
    plate_half_size: float = 0.25
    event_band_m: float = 0.005

    def __post_init__(self) -> None:
        _require(np.isfinite(self.band_fraction) and 0 <= self.band_fraction < 1, "band_fraction",
                 f"must be in [0, 1), got {self.band_fraction!r}")
        _require(np.isfinite(self.band_m) and self.band_m >= 0, "band_m",
                 f"must be a finite number >= 0, got {self.band_m!r}")
        _require(self.band_m > 0 or self.band_fraction > 0, "band_m",
                 "band_m and band_fraction are both 0: no settling band")
        for name in ("step_time", "rms_from"):
            value = getattr(self, name)
            _require(value is None or np.isfinite(value), name, f"must be finite, got {value!r}")
        _require(np.isfinite(self.window) and self.window > 0, "window",
                 f"must be a finite number > 0, got {self.window!r}")
        _require(np.isfinite(self.event_band_m) and self.event_band_m > 0, "event_band_m",
                 f"must be a finite number > 0, got {self.event_band_m!r}")
        _require(np.isfinite(self.plate_half_size) and self.plate_half_size > 0, "plate_half_size",
                 f"must be a finite number > 0, got {self.plate_half_size!r}")


@dataclass(frozen=True)
class StepResponse:
    """Step metrics of one signal: settling time (s, inf if never), band (m), step size (m),
    overshoot (%, None for a zero step)."""

    settling_time: float
    band: float
    step_size: float
    overshoot_percent: float | None


@dataclass(frozen=True)
class Metrics:
    """The metrics of one run (SI; see the module docstring for the definitions)."""

    duration: float
    step_time: float
    ball: StepResponse
    band_fraction: float
    steady_state_error: float
    window: float
    rms_error: float
    rms_from: float
    max_tilt: float
    max_abs_alpha_x: float
    max_abs_alpha_y: float
    max_plate_acceleration: float
    max_plate_angular_acceleration: float
    ball_on_plate: bool
    left_plate_at: float | None
    plate_half_size: float
    plate: StepResponse | None = None
    rejected: tuple[tuple[str, int], ...] = ()

    def to_dict(self) -> dict[str, float | int | bool | None]:
        """JSON-ready values, units in the keys; non-finite and undefined values become None."""
        out: dict[str, float | int | bool | None] = {
            "duration_s": self.duration,
            "step_time_s": self.step_time,
            "step_size_m": self.ball.step_size,
            "settling_time_s": self.ball.settling_time,
            "settled": bool(np.isfinite(self.ball.settling_time)),
            "band_m": self.ball.band,
            "band_fraction": self.band_fraction,
            "overshoot_percent": self.ball.overshoot_percent,
            "steady_state_error_m": self.steady_state_error,
            "steady_state_window_s": self.window,
            "rms_error_m": self.rms_error,
            "rms_from_s": self.rms_from,
            "max_tilt_rad": self.max_tilt,
            "max_abs_alpha_x_rad": self.max_abs_alpha_x,
            "max_abs_alpha_y_rad": self.max_abs_alpha_y,
            "max_plate_acceleration_m_s2": self.max_plate_acceleration,
            "max_plate_angular_acceleration_rad_s2": self.max_plate_angular_acceleration,
            "ball_on_plate": self.ball_on_plate,
            "left_plate_at_s": self.left_plate_at,
            "plate_half_size_m": self.plate_half_size,
        }
        if self.plate is not None:
            out.update({
                "plate_step_size_m": self.plate.step_size,
                "plate_settling_time_s": self.plate.settling_time,
                "plate_band_m": self.plate.band,
                "plate_overshoot_percent": self.plate.overshoot_percent,
            })
        for name, count in self.rejected:
            out[f"rejected_{name}_count"] = int(count)
        out["rejected_total_count"] = int(sum(count for _, count in self.rejected))
        return {k: _json_value(v) for k, v in out.items()}


def _json_value(value: float | int | bool | None) -> float | int | bool | None:
    if value is None or isinstance(value, (bool, int)):
        return value
    value = float(value)
    return value if np.isfinite(value) else None


# --- the single metrics -------------------------------------------------------------------------

def settling_time(t: np.ndarray, error: np.ndarray, band: float | np.ndarray,
                  start: float) -> float | np.ndarray:
    """Time after ``start`` from which ``error`` stays within ``band``.

    Parameters
    ----------
    t : (n,) increasing sample times, s.
    error : (n,) error size (>= 0), or (n, R) for R runs; a non-finite sample counts as outside
        the band.
    band : band half-width, same unit as ``error`` (scalar, or (R,) per run).
    start : the step time, s.

    Returns
    -------
    Settling time in s after ``start`` (0 if always inside, inf if the last sample is outside),
    the band entry linearly interpolated between the last sample outside and the next; a float,
    or (R,) for R runs.
    """
    after = t >= start
    t, error = t[after], np.asarray(error)[after]
    band = np.asarray(band, dtype=float)
    outside = ~(error <= band)
    last = len(t) - 1
    i = last - np.argmax(outside[::-1], axis=0)  # the last sample outside
    following = np.minimum(i + 1, last)
    e0 = np.take_along_axis(error, i[None], axis=0)[0]
    e1 = np.take_along_axis(error, following[None], axis=0)[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.where(np.isfinite(e0), (e0 - band) / (e0 - e1), 1.0)
        entry = t[i] + fraction * (t[following] - t[i]) - start
    result = np.where(outside.any(axis=0), np.where(i == last, np.inf, entry), 0.0)
    return float(result) if result.ndim == 0 else result


def overshoot_percent(t: np.ndarray, y: np.ndarray, initial: np.ndarray, final: np.ndarray,
                      start: float) -> float | None | np.ndarray:
    """Overshoot of a step response, percent of the step; None for a zero step.

    Parameters
    ----------
    t : (n,) sample times, s.
    y : (n, k) the response, or (n, R, k) for R runs.
    initial, final : (k,) the reference before and after the step (or (R, k)).
    start : the step time, s; only samples at or after it count.

    Returns a float (None for a zero step), or (R,) for R runs (NaN for a zero step).
    """
    delta = np.asarray(final, dtype=float) - np.asarray(initial, dtype=float)
    size = np.linalg.norm(delta, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        progress = np.sum((y[t >= start] - initial) * (delta / size[..., None]), axis=-1)
        furthest = np.max(np.where(np.isnan(progress), -np.inf, progress), axis=0)
        result = np.maximum(0.0, furthest - size) / size * 100.0
    result = np.where(size == 0, np.nan, result)
    if np.ndim(result) == 0:
        return None if size == 0 else float(result)
    return result


def time_mean(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Trapezoid time average of ``values`` (n, ...) over ``t`` (n,); one sample is its own mean."""
    if len(t) < 2:
        return values[0]
    dt = np.diff(t).reshape((-1,) + (1,) * (values.ndim - 1))
    return np.sum(0.5 * (values[1:] + values[:-1]) * dt, axis=0) / (t[-1] - t[0])


def plate_tilt(pose: np.ndarray) -> np.ndarray:
    """Angle (n, ...) between the plate normal and z_W for poses (n, ..., 5), rad."""
    return np.arccos(np.clip(np.cos(pose[..., 3]) * np.cos(pose[..., 4]), -1.0, 1.0))


def first_time_off_plate(t: np.ndarray, ball_position: np.ndarray,
                         half_size: float) -> float | None:
    """First sample time at which the ball (n, 2) in P is off a square plate, or None."""
    on = np.all(np.abs(ball_position) <= half_size, axis=1)
    off = np.flatnonzero(~on)
    return float(t[off[0]]) if off.size else None


def step_response(t: np.ndarray, y: np.ndarray, reference: np.ndarray,
                  spec: MetricsSpec, start: float) -> StepResponse:
    """Settling, band and overshoot of a response ``y`` (n, k) to its ``reference`` (n, k).

    The step runs from the reference just before ``start`` to its last sample; if the reference
    does not step (a regulation run), from the response at ``start`` to the reference.
    For R runs at once, ``y`` is (n, R, k) and ``reference`` (n, 1, k) (shared) or (n, R, k);
    the fields are then (R,) arrays (overshoot NaN for a zero step).
    """
    before = np.flatnonzero(t < start)
    final = reference[-1]
    initial = reference[before[-1]] if before.size else reference[0]
    if np.array_equal(initial, final):
        initial = y[np.flatnonzero(t >= start)[0]]
    size = np.linalg.norm(final - initial, axis=-1)
    band = np.maximum(spec.band_m, spec.band_fraction * size)
    error = np.linalg.norm(y - reference, axis=-1)
    if size.ndim == 0:
        size, band = float(size), float(band)
    return StepResponse(settling_time(t, error, band, start), band, size,
                        overshoot_percent(t, y, initial, final, start))


def _summary(t: np.ndarray, ball: np.ndarray, ref: np.ndarray, pose: np.ndarray,
             acc: np.ndarray, spec: MetricsSpec, start: float, rms_from: float
             ) -> dict[str, np.ndarray | float]:
    """The run-size metrics of one run (arrays (n, k)) or of R runs (arrays (n, R, k), the
    reference (n, 1, k)): each a float, or an (R,) array."""
    error = ball - ref
    last = t >= t[-1] - spec.window
    rms_part = t >= rms_from
    return dict(
        steady_state_error=np.linalg.norm(time_mean(t[last], error[last]), axis=-1),
        rms_error=np.sqrt(time_mean(t[rms_part], np.sum(error[rms_part] ** 2, axis=-1))),
        max_tilt=np.max(plate_tilt(pose), axis=0),
        max_abs_alpha_x=np.max(np.abs(pose[..., 3]), axis=0),
        max_abs_alpha_y=np.max(np.abs(pose[..., 4]), axis=0),
        max_plate_acceleration=np.max(np.linalg.norm(acc[..., :3], axis=-1), axis=0),
        max_plate_angular_acceleration=np.max(np.linalg.norm(acc[..., 3:], axis=-1), axis=0))


# --- all of them --------------------------------------------------------------------------------

def _array(name: str, value: np.ndarray, n: int, width: int) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    _require(value.shape == (n, width), name, f"must have shape ({n}, {width}), got {value.shape}")
    return value


def compute_metrics(t: np.ndarray, ball_position: np.ndarray, ball_reference: np.ndarray,
                    plate_pose: np.ndarray, plate_acceleration: np.ndarray,
                    spec: MetricsSpec = MetricsSpec(), plate_reference: np.ndarray | None = None,
                    rejected: Mapping[str, int] | None = None) -> Metrics:
    """The metrics of one run.

    Parameters
    ----------
    t : (n,) strictly increasing sample times, s.
    ball_position : (n, 2) true ball position [x_B, y_B] in P, m.
    ball_reference : (n, 2) its reference, m.
    plate_pose : (n, 5) true plate pose [x_P, y_P, z_P, alpha_x, alpha_y] in W, m and rad.
    plate_acceleration : (n, 5) its second time derivative, m/s^2 and rad/s^2.
    spec : band, step time (default ``t[0]``), windows and plate size.
    plate_reference : (n, 5) the plate pose reference; when given, the step metrics of the plate's
        position [x_P, y_P, z_P] are reported too.
    rejected : counts of rejected measurements by reason, e.g. ``{"jump": 3, "innovation": 1}``.
    """
    t = np.asarray(t, dtype=float)
    _require(t.ndim == 1 and len(t) > 0, "t", f"must have shape (n,) with n >= 1, got {t.shape}")
    _require(bool(np.all(np.diff(t) > 0)), "t", "sample times must strictly increase")
    n = len(t)
    ball = _array("ball_position", ball_position, n, 2)
    ref = _array("ball_reference", ball_reference, n, 2)
    pose = _array("plate_pose", plate_pose, n, 5)
    acc = _array("plate_acceleration", plate_acceleration, n, 5)
    counts = tuple((str(k), int(v)) for k, v in (rejected or {}).items())
    for name, count in counts:
        _require(count >= 0, f"rejected.{name}", f"must be a count >= 0, got {count}")

    start = t[0] if spec.step_time is None else spec.step_time
    rms_from = t[0] if spec.rms_from is None else spec.rms_from
    plate_step = None
    if plate_reference is not None:
        plate_ref = _array("plate_reference", plate_reference, n, 5)
        plate_step = step_response(t, pose[:, :3], plate_ref[:, :3], spec, start)
    left = first_time_off_plate(t, ball, spec.plate_half_size)
    summary = {k: float(v) for k, v in _summary(t, ball, ref, pose, acc, spec, start,
                                                rms_from).items()}
    return Metrics(
        duration=float(t[-1] - t[0]),
        step_time=float(start),
        ball=step_response(t, ball, ref, spec, start),
        band_fraction=spec.band_fraction,
        window=spec.window,
        rms_from=float(rms_from),
        ball_on_plate=left is None,
        left_plate_at=left,
        plate_half_size=spec.plate_half_size,
        plate=plate_step,
        rejected=counts,
        **summary,
    )


def batch_metrics(t: np.ndarray, ball_position: np.ndarray, ball_reference: np.ndarray,
                  plate_pose: np.ndarray, plate_acceleration: np.ndarray,
                  spec: MetricsSpec = MetricsSpec()) -> dict[str, np.ndarray]:
    """The metrics of R complete runs sampled at the same times, as ``compute_metrics``.

    Parameters
    ----------
    t : (n,) sample times, s. ball_position : (n, R, 2). ball_reference : (n, 2), shared.
    plate_pose, plate_acceleration : (n, R, 5).

    Returns
    -------
    name -> (R,) array: ``settling_time`` (s, inf if never), ``band`` (m), ``step_size`` (m),
    ``overshoot_percent`` (NaN for a zero step) and the fields of ``Metrics`` from
    ``steady_state_error`` to ``max_plate_angular_acceleration``.
    """
    start = t[0] if spec.step_time is None else spec.step_time
    rms_from = t[0] if spec.rms_from is None else spec.rms_from
    ref = np.asarray(ball_reference, dtype=float)[:, None, :]
    step = step_response(t, ball_position, ref, spec, start)
    return dict(settling_time=step.settling_time, band=step.band, step_size=step.step_size,
                overshoot_percent=step.overshoot_percent,
                **_summary(t, ball_position, ref, plate_pose, plate_acceleration, spec, start,
                           rms_from))
