"""Outlier rejection for ball measurements: the thesis' jump test and an innovation gate.

Two tests, applied in this order to each ball measurement when it is about to be fused:

1. **Jump test** (thesis sect. 5.3.1): reject ``z_k`` if a coordinate differs from the last
   accepted measurement by more than ``d_max`` (4 cm, i.e. 2 m/s at 50 Hz; the thesis quotes
   7 m/s). The thesis compares consecutive frames (per coordinate); after dropped or
   rejected frames ballbal allows ``d_max`` per elapsed frame, so that a rejected or missing frame
   cannot lock the test onto an old position.
2. **Innovation gate**: reject if the squared Mahalanobis distance of the innovation (NIS) exceeds
   the chi-square quantile of the given probability for the measurement's dimension. It uses the
   filter's own uncertainty, so it stays tight at rest and widens when the estimate is uncertain.
   After ``max_consecutive`` rejections in a row the next measurement is accepted regardless, so a
   filter that has drifted away re-acquires the ball instead of rejecting it for ever.

Rejections are counted by reason (:class:`Reason`).

**Maneuver detection** (optional, ``maneuver_window`` > 0): the gate also keeps the NIS of the
last ``maneuver_window`` measurements that reached it (accepted or rejected). A consistent filter
makes their sum chi-square with ``k * window`` degrees of freedom; when the window is full and
the sum exceeds that quantile of ``maneuver_probability``, :meth:`BallGate.maneuver` declares a
maneuver (the model has missed a disturbance, e.g. a push of the ball), clears the window and
counts it. The caller inflates the covariance and evaluates the NIS again before :meth:`check`,
or re-fuses the window: it puts the gate back as it was (:meth:`BallGate.state`,
:meth:`BallGate.restore`) and judges the window's measurements again; :func:`maneuver_onset`
estimates where in the window the velocity step happened (``filter.BallPlateEstimator``; the
compiled twins are ``replay_kernel.maneuver_detected`` and ``replay_kernel.maneuver_onset``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.special import gammaincinv

from ballbal.estimation.replay_kernel import maneuver_onset as onset_in_ring
from ballbal.estimation.settings import JUMP_REFERENCES


class Reason(str, enum.Enum):
    """Why a measurement was not fused."""

    NON_FINITE = "non_finite"
    JUMP = "jump"
    INNOVATION = "innovation"


@lru_cache(maxsize=64)
def chi2_threshold(probability: float, dof: int) -> float:
    """Chi-square quantile: NIS bound that a consistent filter stays below with ``probability``."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"gate probability must lie in (0, 1), got {probability}")
    if dof < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {dof}")
    # chi-square quantile through the regularised incomplete gamma function: scipy.special
    # imports in a fraction of the time scipy.stats takes
    return float(2.0 * gammaincinv(dof / 2.0, probability))


def jump_exceeds(z: np.ndarray, z_last: np.ndarray, frames_elapsed: int, d_max: float) -> bool:
    """Thesis jump test: does any coordinate move more than ``d_max`` per elapsed frame?

    Parameters
    ----------
    z, z_last : (k,) the new and the last accepted measurement (m).
    frames_elapsed : frames between them (>= 1).
    d_max : allowed jump per frame (m).
    """
    limit = d_max * max(frames_elapsed, 1)
    return any(abs(a - b) > limit for a, b in zip(np.asarray(z).tolist(), z_last.tolist()))


def jump_from_prediction_exceeds(z: np.ndarray, predicted: np.ndarray, d_max: float) -> bool:
    """Jump test against the filter: is any coordinate more than ``d_max`` from the predicted
    position at the measurement's time? Unlike the thesis' test it does not compare two noisy
    measurements, follows a moving ball, and one accepted outlier does not make the next good
    measurements look like jumps."""
    return any(abs(a - b) > d_max for a, b in zip(np.asarray(z).tolist(),
                                                    np.asarray(predicted).tolist()))


def innovation_exceeds(nis: float, dof: int, probability: float) -> bool:
    """Innovation gate: is the NIS beyond the chi-square ``probability`` quantile?"""
    return bool(nis > chi2_threshold(probability, dof))


@dataclass
class BallGate:
    """The state of both tests for one measurement stream, and the rejection counts.

    Parameters
    ----------
    d_max : jump threshold per frame (m); None disables the jump test.
    probability : innovation gate probability in (0, 1); None disables the gate.
    max_consecutive : rejections in a row after which the next measurement is accepted.
    jump_reference : ``'measurement'`` (the thesis: against the last accepted measurement,
        ``d_max`` per elapsed frame) or ``'prediction'`` (against the predicted position).
    maneuver_window : NIS values in the maneuver detector's window; 0 (default) turns it off.
    maneuver_probability : probability of the chi-square quantile the window's sum is tested
        against, in (0, 1).
    """

    d_max: float | None = 0.04
    probability: float | None = 0.999
    max_consecutive: int = 25
    jump_reference: str = "measurement"
    maneuver_window: int = 0
    maneuver_probability: float = 0.999
    counts: dict[Reason, int] = field(default_factory=lambda: {r: 0 for r in Reason})
    last_accepted: np.ndarray | None = None
    last_frame: int = 0
    consecutive: int = 0
    #: maneuvers declared so far
    maneuvers: int = 0
    _nis_window: list[float] = field(default_factory=list, repr=False)
    _nis_filled: int = field(default=0, repr=False)
    _nis_next: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        if self.d_max is not None and not self.d_max > 0:
            raise ValueError(f"d_max must be > 0 m, got {self.d_max}")
        if self.probability is not None:
            chi2_threshold(self.probability, 1)
        if self.max_consecutive < 1:
            raise ValueError(f"max_consecutive must be >= 1, got {self.max_consecutive}")
        if self.jump_reference not in JUMP_REFERENCES:
            raise ValueError(f"jump_reference must be one of {', '.join(JUMP_REFERENCES)}, got "
                             f"{self.jump_reference!r}")
        if not (isinstance(self.maneuver_window, int) and self.maneuver_window >= 0):
            raise ValueError(f"maneuver_window must be >= 0, got {self.maneuver_window!r}")
        if self.maneuver_window > 0:
            chi2_threshold(self.maneuver_probability, self.maneuver_window)
        self._nis_window = [0.0] * max(self.maneuver_window, 1)

    def maneuver(self, nis: float, dof: int = 2) -> bool:
        """Enter the NIS of a measurement (``dof`` values) that reached the gate into the
        maneuver window; True (window cleared, counted) when the window is full and its sum
        exceeds the chi-square quantile of ``dof * maneuver_window`` degrees of freedom.
        Always False with the detection off."""
        size = self.maneuver_window
        if size == 0:
            return False
        window = self._nis_window
        window[self._nis_next] = float(nis)
        self._nis_next = (self._nis_next + 1) % size
        self._nis_filled = min(self._nis_filled + 1, size)
        if self._nis_filled < size:
            return False
        total = 0.0
        for value in window:  # in slot order, as ``replay_kernel.maneuver_detected``
            total += value
        if not total > chi2_threshold(self.maneuver_probability, dof * size):
            return False
        self._nis_filled = self._nis_next = 0
        self.maneuvers += 1
        return True

    def check(self, z: np.ndarray, frame: int, nis: float | None = None,
              predicted: np.ndarray | None = None) -> Reason | None:
        """Decide on measurement ``z`` (k,) of time ``frame``; count and return a rejection.

        ``nis`` is the squared Mahalanobis distance of its innovation (None skips the innovation
        gate); ``predicted`` (k,) the filter's prediction of z (the jump test's reference with
        ``jump_reference='prediction'``; None skips it). Returns None when accepted; the
        accepted value becomes the thesis' jump test's reference.
        """
        z = np.asarray(z, dtype=float)
        reason = self._reason(z, frame, nis, predicted)
        if reason is Reason.NON_FINITE or (reason is not None
                                           and self.consecutive < self.max_consecutive):
            self.counts[reason] += 1
            self.consecutive += 1
            return reason
        self.last_accepted = z.copy()
        self.last_frame = frame
        self.consecutive = 0
        return None

    def _reason(self, z: np.ndarray, frame: int, nis: float | None,
                predicted: np.ndarray | None) -> Reason | None:
        if not math.isfinite(z.sum()):
            return Reason.NON_FINITE
        if self.d_max is not None and self.jump_reference == "measurement":
            if self.last_accepted is not None and jump_exceeds(
                    z, self.last_accepted, frame - self.last_frame, self.d_max):
                return Reason.JUMP
        elif self.d_max is not None and predicted is not None and jump_from_prediction_exceeds(
                z, predicted, self.d_max):
            return Reason.JUMP
        if self.probability is not None and nis is not None and innovation_exceeds(
                nis, z.shape[0], self.probability):
            return Reason.INNOVATION
        return None

    def state(self) -> tuple[np.ndarray | None, int, int]:
        """What :meth:`check` decides from: (last accepted measurement or None, its frame,
        rejections in a row); :meth:`restore` puts it back. Counts and the maneuver window are
        not part of it."""
        last = None if self.last_accepted is None else self.last_accepted.copy()
        return last, self.last_frame, self.consecutive

    def restore(self, state: tuple[np.ndarray | None, int, int]) -> None:
        """Put back a :meth:`state`, to judge measurements again as from then."""
        last, self.last_frame, self.consecutive = state
        self.last_accepted = None if last is None else last.copy()

    @property
    def rejected(self) -> int:
        """Total number of rejected measurements."""
        return sum(self.counts.values())


def maneuver_onset(innovations: Mapping[int, np.ndarray], first: int, last: int) -> int:
    """The frame after which a velocity step most likely happened, from the ball innovations
    (frame -> (2,), the frames that have one) of frames ``first`` .. ``last``: the fit of
    ``replay_kernel.maneuver_onset`` (an offset plus a ramp per candidate frame, least squares;
    one implementation), over a mapping instead of the kernel's ring."""
    size = last - first + 1
    ring = np.full((max(size, 1), 2), np.nan)
    for frame in range(first, last + 1):
        e = innovations.get(frame)
        if e is not None:
            ring[frame % size] = e
    return int(onset_in_ring(ring, first, last, max(size, 1)))
