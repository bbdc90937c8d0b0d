"""Vision delay compensation (thesis sect. 2.6.1): FIFO replay, augmented state, or none.

Measurements arrive late: a ball position measured at frame t reaches the filter at frame
``t + ball_delay`` (3 frames = 60 ms on the rig), a robot pose at ``t + robot_delay`` (1 frame).
The measurement vector (m,) is split into *channels*, each a set of output rows with one delay.

Three strategies, one interface (``step(u, arrivals, advance) -> (x, P)`` at the present frame;
``arrivals`` holds per channel the values (k,) that arrived this frame, or None):

``FifoReplay`` (``'replay'``, the thesis' method)
    Keeps an *anchor*: the estimate at the newest frame for which every channel has arrived, and a
    FIFO of the frames since (their input and whatever measurements have arrived for them). Each
    step files the new measurements under the frame they belong to, moves the anchor over frames
    that became complete, and replays predict/update from the anchor to the present with the
    buffered inputs and robot poses. The result equals a filter that had every measurement on time
    except those not yet arrived. The thesis delays the robot pose to the ball's time; replaying
    the robot poses that have arrived also uses them for the present estimate. Cost per frame
    with delays (1, 3): 4 predicts and 3 updates.
    With all delays 0 this is the ordinary filter; ``'none'`` uses exactly that while fed the
    delayed data, i.e. it fuses late measurements as if current (to show the error it makes).
``Augmented`` (``'augmented'``)
    Augments the state with delayed copies of the delayed output rows (for the rig: the ball
    position 1..3 frames ago, the plate pose 1 frame ago) and applies each measurement to its
    copy. One predict and one update per frame on the larger state; exact for a linear model
    (equal to the replay), first order for a nonlinear one.

``advance(model, x, P, frame) -> (x, P)`` is supplied by the caller: predict with ``frame.u``
through ``model`` and fuse ``frame.z`` (NaN rows absent). Channels flagged in ``frame.unjudged``
have just arrived: the caller gates them once and writes NaN over rejected ones, so a replayed
frame never meets the gate twice. A caller that changes the prediction of a frame when it gates
it (the maneuver detection's covariance inflation) sets ``frame.maneuver`` and repeats the change
whenever the frame is replayed. Measurements of frames before the start (frame <= 0) are
discarded.

``FifoReplay(..., history=h)`` also keeps the last h frames folded into the anchor, with their
inputs, their measurements as they arrived and their posteriors; from inside ``advance`` the
caller may then :meth:`FifoReplay.rewind` to one of them: the step discards the frame being
advanced and replays every frame after the chosen one again, its measurements as they arrived
and unjudged again (the maneuver detection's re-fusion of its window).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ballbal.estimation.ekf import Measurement, Transition


@dataclass(frozen=True)
class FilterModel:
    """What the EKF runs on: transition, measurement and noise.

    Attributes
    ----------
    transition : ``transition(x, u) -> (x_next (n,), F (n, n))`` over one frame.
    h : ``h(x) -> (m,)``, or None for the linear ``H @ x``.
    H : (m, n) measurement Jacobian, or a callable of x giving one.
    Q : (n, n) process noise covariance over one frame.
    R : (m, m) measurement noise covariance.
    predict_update : optional ``(x, P, u, z) -> (x, P)`` doing ``ekf.predict`` then ``ekf.update``
        (z (m,), NaN rows absent) in one compiled call; it must give the same result.
    """

    transition: Transition
    h: Measurement | None
    H: np.ndarray | Callable[[np.ndarray], np.ndarray]
    Q: np.ndarray
    R: np.ndarray
    predict_update: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                             tuple[np.ndarray, np.ndarray]] | None = None

    @property
    def n_states(self) -> int:
        """State dimension n."""
        return self.Q.shape[0]

    @property
    def n_outputs(self) -> int:
        """Measurement dimension m."""
        return self.R.shape[0]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Measurement Jacobian (m, n) at x."""
        return self.H(x) if callable(self.H) else self.H

    def output(self, x: np.ndarray) -> np.ndarray:
        """Predicted measurement (m,) at x."""
        return self.H @ x if self.h is None else np.asarray(self.h(x), dtype=float)


@dataclass(frozen=True)
class Channel:
    """Consecutive output rows that arrive together with one delay.

    Attributes
    ----------
    rows : ``slice(start, stop)`` of the measurement vector.
    delay : frames between measuring and arriving (>= 0).
    """

    rows: slice
    delay: int

    def __post_init__(self) -> None:
        if self.delay < 0 or int(self.delay) != self.delay:
            raise ValueError(f"a delay is a whole number of frames >= 0, got {self.delay}")
        if self.rows.step not in (None, 1) or not self.rows.stop > self.rows.start >= 0:
            raise ValueError(f"a channel's rows are a non-empty slice, got {self.rows}")

    @property
    def size(self) -> int:
        """Number of rows k."""
        return self.rows.stop - self.rows.start


class Frame:
    """One frame in the buffer: the input held up to it, the measurements taken at it.

    Attributes
    ----------
    time : frame number (the filter starts at 0).
    u : (n_u,) input held from ``time - 1`` to ``time``.
    z : (m,) measurements of this frame; NaN where absent or not yet arrived.
    unjudged : per channel, whether its rows arrived in the current step and still need the gate.
    maneuver : None, or what a maneuver adds to this frame's predicted covariance at every
        replay (set and used by the caller's ``advance``).
    arrived : per channel the values (k,) as they arrived, or None (kept with ``history``).
    posterior : ``(x, P)`` after the frame, once folded into the anchor (with ``history``).
    judgement : what the caller's gate recorded when it last judged the frame (set and used by
        the caller, to judge it again after a rewind).
    """

    __slots__ = ("time", "u", "z", "unjudged", "maneuver", "arrived", "posterior", "judgement")

    def __init__(self, time: int, u: np.ndarray, m: int, n_channels: int) -> None:
        self.time = time
        self.u = u
        self.z = np.full(m, np.nan)
        self.unjudged = [False] * n_channels
        self.maneuver = None
        self.arrived: list[np.ndarray | None] = [None] * n_channels
        self.posterior: tuple[np.ndarray, np.ndarray] | None = None
        self.judgement = None


Advance = Callable[[FilterModel, np.ndarray, np.ndarray, Frame], tuple[np.ndarray, np.ndarray]]


class FifoReplay:
    """Anchor estimate plus a FIFO of frames, replayed to the present every step.

    Parameters
    ----------
    model : the filter model.
    x0 : (n,) initial estimate at frame 0. P0 : (n, n) its covariance.
    channels : the measurement channels and their delays (all 0 for ``'none'``).
    history : frames folded into the anchor kept for :meth:`rewind` (0: none, the default).
    """

    def __init__(self, model: FilterModel, x0: np.ndarray, P0: np.ndarray,
                 channels: Sequence[Channel], history: int = 0) -> None:
        self.model = model
        self.channels = tuple(channels)
        self._max_delay = max(c.delay for c in self.channels)
        self.anchor_x = self.x = np.asarray(x0, dtype=float)
        self.anchor_P = self.P = np.asarray(P0, dtype=float)
        #: the frame of the anchor estimate
        self.anchor_time = 0
        self.now = 0
        self.frames: deque[Frame] = deque()
        self.too_old = 0
        if not (isinstance(history, int) and history >= 0):
            raise ValueError(f"history is a whole number of frames >= 0, got {history!r}")
        self.history = history
        # the folded frames kept, oldest first, after frame 0's stand-in (the initial estimate)
        self._kept: deque[Frame] = deque(maxlen=history + 1)
        if history:
            start = Frame(0, np.zeros(0), model.n_outputs, len(self.channels))
            start.posterior = (self.anchor_x, self.anchor_P)
            self._kept.append(start)
        self._rewind_to: int | None = None

    def step(self, u: np.ndarray, arrivals: Sequence[np.ndarray | None],
             advance: Advance) -> tuple[np.ndarray, np.ndarray]:
        """Take frame ``now + 1``: input u (n_u,) and per channel the arriving values (k,) or None.

        Returns the present estimate ``(x (n,), P (n, n))``.
        """
        self.now += 1
        self.frames.append(Frame(self.now, u, self.model.n_outputs, len(self.channels)))
        oldest = self.now - len(self.frames) + 1
        for c, (channel, values) in enumerate(zip(self.channels, arrivals)):
            if values is None:
                continue
            index = self.now - channel.delay - oldest
            if index < 0:
                self.too_old += 1
                continue
            frame = self.frames[index]
            frame.z[channel.rows] = values
            frame.unjudged[c] = True
            if self.history:
                frame.arrived[c] = np.array(values, dtype=float)
        complete = self.now - self._max_delay
        x, P = self.anchor_x, self.anchor_P
        frames = self.frames
        i = 0
        while i < len(frames):
            frame = frames[i]
            x, P = advance(self.model, x, P, frame)
            if self._rewind_to is not None:
                x, P = self._go_back()
                i = 0
            elif frame.time <= complete:  # complete frames are the first ones
                self.anchor_x, self.anchor_P = x, P
                self.anchor_time = frame.time
                frames.popleft()
                if self.history:
                    frame.posterior = (x, P)
                    self._kept.append(frame)
            else:
                i += 1
        self.x, self.P = x, P
        return x, P

    def rewind(self, time: int) -> None:
        """From inside ``advance``: once it returns, discard its result and go back to the
        posterior of frame ``time`` (the anchor's if ``time`` is later; it must be a kept frame
        otherwise), then replay every frame after it with its measurements as they arrived,
        each arrived channel unjudged again."""
        if not self.history:
            raise ValueError("rewind needs FifoReplay(history > 0)")
        if time < self.anchor_time and not (self._kept and self._kept[0].time <= time):
            raise ValueError(f"frame {time} is no longer kept (anchor {self.anchor_time}, "
                             f"history {self.history})")
        self._rewind_to = time

    def frame(self, time: int) -> Frame:
        """The buffered or kept frame ``time`` (KeyError if there is none)."""
        for frame in (*self._kept, *self.frames):
            if frame.time == time:
                return frame
        raise KeyError(f"frame {time} is neither buffered nor kept")

    def _go_back(self) -> tuple[np.ndarray, np.ndarray]:
        """Carry out the requested rewind: the frames after it back in the buffer, their
        measurements as they arrived; returns the estimate to replay from."""
        time, self._rewind_to = self._rewind_to, None
        kept = self._kept
        while kept and kept[-1].time > time:
            self.frames.appendleft(kept.pop())
        if time < self.anchor_time:
            frame = kept[-1]
            self.anchor_x, self.anchor_P = frame.posterior
            self.anchor_time = frame.time
        for frame in self.frames:
            for c, (channel, values) in enumerate(zip(self.channels, frame.arrived)):
                if values is not None:
                    frame.z[channel.rows] = values
                    frame.unjudged[c] = True
        return self.anchor_x, self.anchor_P

    def present_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest present estimate ``(x (n,), P (n, n))``."""
        return self.x, self.P


class Augmented:
    """Filter on the state augmented with delayed copies of the delayed output rows.

    Augmented state ``[x (n), copies]``: for each channel with delay d > 0, its k rows at
    1, ..., d frames ago (k * d values, lag 1 first). The transition shifts the copies and fills
    lag 1 with ``h(x)`` rows; a channel's measurement is compared with its lag-d copy.

    Parameters
    ----------
    model : the filter model of the plant state.
    x0 : (n,) initial estimate at frame 0. P0 : (n, n) its covariance; the copies start as
        ``h(x0)`` rows, fully correlated with x0 (the plant at rest before the start).
    channels : the measurement channels and their delays.
    """

    def __init__(self, model: FilterModel, x0: np.ndarray, P0: np.ndarray,
                 channels: Sequence[Channel]) -> None:
        self.base = model
        self.channels = tuple(channels)
        n, m = model.n_states, model.n_outputs
        self._n = n
        blocks = []  # (rows, delay, first index of lag 1 in the augmented state)
        start = n
        for c in self.channels:
            blocks.append((c.rows, c.delay, start))
            start += c.size * c.delay
        self._blocks = blocks
        n_aug = start
        Q = np.zeros((n_aug, n_aug))
        Q[:n, :n] = model.Q
        # A linear output makes the copies' part of the transition and the output constant.
        self._linear = model.h is None and not callable(model.H)
        if self._linear:
            self._template = self._jacobian_template(np.asarray(model.H, dtype=float), n_aug)
            H_aug = self._output_jacobian(np.zeros(n_aug))
            self.model = FilterModel(self._transition, None, H_aug, Q, model.R)
        else:
            self.model = FilterModel(self._transition, self._output, self._output_jacobian, Q,
                                     model.R)
        x0 = np.asarray(x0, dtype=float)
        J = self._copy_map(model.jacobian(x0))
        self.x = self._fill_copies(np.concatenate([x0, np.zeros(n_aug - n)]),
                                   model.output(x0), lags_all=True)
        self.P = J @ np.asarray(P0, dtype=float) @ J.T
        self._m = m
        self.now = 0
        self.too_old = 0

    def step(self, u: np.ndarray, arrivals: Sequence[np.ndarray | None],
             advance: Advance) -> tuple[np.ndarray, np.ndarray]:
        """Take frame ``now + 1``: input u (n_u,) and per channel the arriving values (k,) or None.

        Returns the augmented estimate; :meth:`present_state` extracts the plant state.
        """
        self.now += 1
        frame = Frame(self.now, u, self._m, len(self.channels))
        for c, (channel, values) in enumerate(zip(self.channels, arrivals)):
            if values is None:
                continue
            if self.now - channel.delay <= 0:
                self.too_old += 1
                continue
            frame.z[channel.rows] = values
            frame.unjudged[c] = True
        self.x, self.P = advance(self.model, self.x, self.P, frame)
        return self.x, self.P

    def present_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant state part ``(x (n,), P (n, n))`` of the latest augmented estimate."""
        n = self._n
        return self.x[:n], self.P[:n, :n]

    # The augmented model ------------------------------------------------------------------

    def _copy_map(self, H: np.ndarray) -> np.ndarray:
        """(n_aug, n) map from the plant state to [x, copies] with every copy equal to now."""
        n = self._n
        rows = [np.eye(n)]
        for out_rows, delay, _ in self._blocks:
            rows.extend([H[out_rows]] * delay)
        return np.vstack(rows)

    def _fill_copies(self, x_aug: np.ndarray, y: np.ndarray, lags_all: bool) -> np.ndarray:
        for rows, delay, start in self._blocks:
            k = rows.stop - rows.start
            if delay == 0:
                continue
            if lags_all:
                x_aug[start:start + k * delay] = np.tile(y[rows], delay)
            else:
                x_aug[start + k:start + k * delay] = x_aug[start:start + k * (delay - 1)]
                x_aug[start:start + k] = y[rows]
        return x_aug

    def _jacobian_template(self, H: np.ndarray, n_aug: int) -> np.ndarray:
        """(n_aug, n_aug) transition Jacobian without its plant block: copies and shifts."""
        n = self._n
        F_aug = np.zeros((n_aug, n_aug))
        for rows, delay, start in self._blocks:
            k = rows.stop - rows.start
            if delay == 0:
                continue
            F_aug[start:start + k, :n] = H[rows]
            idx = np.arange(start + k, start + k * delay)
            F_aug[idx, idx - k] = 1.0
        return F_aug

    def _transition(self, x_aug: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self._n
        x = x_aug[:n]
        x_next, F = self.base.transition(x, u)
        nxt = np.empty_like(x_aug)
        nxt[:n] = x_next
        if self._linear:
            F_aug = self._template.copy()
            nxt[n:] = F_aug[n:] @ x_aug
        else:
            F_aug = self._jacobian_template(self.base.jacobian(x), x_aug.shape[0])
            nxt[n:] = x_aug[n:]
            nxt = self._fill_copies(nxt, self.base.output(x), lags_all=False)
        F_aug[:n, :n] = F
        return nxt, F_aug

    def _output(self, x_aug: np.ndarray) -> np.ndarray:
        y = self.base.output(x_aug[:self._n]).copy()
        for rows, delay, start in self._blocks:
            if delay > 0:
                k = rows.stop - rows.start
                y[rows] = x_aug[start + k * (delay - 1):start + k * delay]
        return y

    def _output_jacobian(self, x_aug: np.ndarray) -> np.ndarray:
        n = self._n
        H = np.zeros((self.base.n_outputs, x_aug.shape[0]))
        H[:, :n] = self.base.jacobian(x_aug[:n])
        for rows, delay, start in self._blocks:
            if delay > 0:
                k = rows.stop - rows.start
                H[rows, :n] = 0.0
                H[rows, start + k * (delay - 1):start + k * delay] = np.eye(k)
        return H
