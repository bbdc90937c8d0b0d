"""How the loop answers each disturbance event (a push, a ball put down): pure numpy.

For an event at ``t_e`` its window runs to the next event (or the end of the run). Within it,
with the tracking error ``e(t) = p_B(t) - r_B(t)`` in P (m):

- peak excursion (m): ``max |e|`` over the window;
- recovery time (s): from ``t_e`` until ``|e|`` enters the band (``metrics.event_band_m``,
  default 5 mm) for good within the window, linearly interpolated between samples; infinite
  (``None`` in JSON) if it is outside at the window's end;
- lost: the ball left the plate (|x_B| or |y_B| beyond the half-size, or a non-finite
  sample) within the window.

The same function measures a simulated run (the true ball) and a rig run (the virtual rig's
truth, or the cameras' measurement on a real rig), so both can be compared event for event.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EventResponse:
    """The loop's answer to one event (SI; see the module docstring)."""

    time: float
    kind: str
    peak_excursion: float
    recovery_time: float
    lost: bool
    window: float

    @property
    def recovered(self) -> bool:
        """Back inside the band for good before the next event."""
        return math.isfinite(self.recovery_time)

    def to_dict(self) -> dict[str, float | str | bool | None]:
        """JSON-ready, units in the keys, None for 'never'."""
        return {"time_s": self.time, "kind": self.kind,
                "peak_excursion_m": self.peak_excursion if math.isfinite(self.peak_excursion)
                else None,
                "recovery_time_s": self.recovery_time if self.recovered else None,
                "recovered": self.recovered, "ball_lost": self.lost, "window_s": self.window}


def event_responses(t: np.ndarray, ball: np.ndarray, reference: np.ndarray,
                    events: Sequence[tuple[float, str]], band: float, half_size: float
                    ) -> tuple[EventResponse, ...]:
    """Each event's response.

    Parameters
    ----------
    t : (S,) sample times, s, increasing. ball, reference : (S, 2) ball position and its
        reference in P, m (NaN: not known at that sample; never inside the band).
    events : (time s, kind) in time order. band : m. half_size : the plate's half side, m.
    """
    t = np.asarray(t, dtype=float)
    error = np.linalg.norm(np.asarray(ball, float) - np.asarray(reference, float), axis=1)
    error = np.where(np.isfinite(error), error, np.inf)
    off = ~(np.all(np.abs(ball) <= half_size, axis=1))
    out = []
    for i, (start, kind) in enumerate(events):
        end = events[i + 1][0] if i + 1 < len(events) else t[-1]
        inside = (t >= start) & (t <= end) if i + 1 == len(events) else (t >= start) & (t < end)
        index = np.flatnonzero(inside)
        if index.size == 0:
            continue
        e = error[index]
        lost = bool(off[index].any())
        out.append(EventResponse(float(start), kind, float(np.max(e)) if not lost else math.inf,
                                 _recovery(t[index], e, band, start), lost, float(end - start)))
    return tuple(out)


def _recovery(t: np.ndarray, e: np.ndarray, band: float, start: float) -> float:
    """s from ``start`` until e (S,) enters the band for good (inf if it ends outside)."""
    outside = np.flatnonzero(e > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(e) - 1:
        return math.inf
    e0, e1 = e[last], e[last + 1]
    if math.isfinite(e0):  # interpolate the crossing between the two samples
        t_cross = t[last] + (e0 - band) / (e0 - e1) * (t[last + 1] - t[last])
    else:
        t_cross = t[last + 1]
    return float(t_cross - start)


def summarise(responses: Sequence[EventResponse]) -> dict[str, float | int | bool | None]:
    """The worst of a run's events: JSON-ready (None where there are none, or never)."""
    if not responses:
        return {"events": 0}
    recovery = [r.recovery_time for r in responses]
    return {"events": len(responses),
            "max_peak_excursion_m": _finite(max(r.peak_excursion for r in responses)),
            "max_recovery_time_s": _finite(max(recovery)),
            "all_recovered": all(r.recovered for r in responses),
            "ball_lost": any(r.lost for r in responses)}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
