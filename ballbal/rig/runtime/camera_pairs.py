"""The real rig's two camera sources as the loop's frame reader.

:class:`StereoCameraReader` reads each source in a thread of its own (a slow read of one camera
never holds up the other), pairs their frames by capture time
(:class:`~ballbal.vision.sources.StereoPairer`) and hands the loop
:class:`~ballbal.rig.virtual.camera_link.StereoFrame` objects, as the virtual rig's camera link
does: ``read(timeout)`` the oldest pair not read yet, ``latest()`` the newest (skipping older ones).

A pair's ``capture_time`` is the mean of its two frames' capture times (the sources' own: the
camera's time stamp, or the recording's time on replay), its ``publish_time`` when it was paired,
and its ``index`` the frame count since the first pair, ``round((capture - first) / period)``,
so a pair lost to a dropout is a gap in the index, as the loop expects of the camera link.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ballbal.rig.runtime import priority
from ballbal.rig.virtual.camera_link import FrameFlag, StereoFrame
from ballbal.robot.realtime import request_priority
from ballbal.vision.sources import StereoPair, StereoPairer

__all__ = ["StereoCameraReader"]


class StereoCameraReader:
    """Two camera sources as a frame reader (see the module docstring).

    Parameters
    ----------
    left, right : :class:`~ballbal.vision.sources.FrameSource` objects; the reader closes them.
    tolerance : s within which a left and a right frame are one pair.
    period : s between the cameras' frames (1 / frame rate).
    clock : monotonic clock for the publish time.
    keep : pairs kept for ``read``; older ones are dropped (counted in ``skipped``).

    Reading starts at the first :meth:`read` or :meth:`latest` (a recording starts playing when
    the loop first asks for a frame). A source's error (an unreadable image of a recording) ends
    its reading and is raised by the next :meth:`read`.
    """

    def __init__(self, left: Any, right: Any, tolerance: float, period: float,
                 clock: Callable[[], float] = time.monotonic, keep: int = 8) -> None:
        self._sources, self._clock, self.period = (left, right), clock, float(period)
        self.pairer = StereoPairer(tolerance)
        self._pairs: deque[StereoFrame] = deque()
        self._keep = keep
        self._ready = threading.Condition()
        self._first: float | None = None
        self._running = 0
        self._started = False
        self._stop = threading.Event()
        self._error: Exception | None = None
        self.skipped = 0
        self._threads = [threading.Thread(target=self._run, args=(side,), daemon=True,
                                          name=f"camera-{side}") for side in ("left", "right")]

    def start(self) -> None:
        """Start the two reading threads (once)."""
        with self._ready:
            if self._started:
                return
            self._started, self._running = True, 2
        for thread in self._threads:
            thread.start()

    @property
    def ended(self) -> bool:
        """Both sources gave their last frame (a recording played to its end) and every pair
        was read."""
        with self._ready:
            return self._started and self._running == 0 and not self._pairs

    def _run(self, side: str) -> None:
        request_priority(None, realtime=priority.READER)  # beside the loop thread
        source = self._sources[side == "right"]
        add = self.pairer.add_left if side == "left" else self.pairer.add_right
        try:
            while not self._stop.is_set():
                frame = source.read()
                if frame is None:
                    break
                with self._ready:
                    for pair in add(frame):
                        self._publish(pair)
        except Exception as error:  # handed to the loop by read()
            self._error = error
        finally:
            with self._ready:
                self._running -= 1
                if self._running == 0:
                    self.pairer.flush()
                self._ready.notify_all()

    def _publish(self, pair: StereoPair) -> None:
        """Queue a pair for the loop (with ``_ready`` held)."""
        capture = pair.timestamp
        if self._first is None:
            self._first = capture
        index = int(round((capture - self._first) / self.period))
        self._pairs.append(StereoFrame(index, capture, self._clock(), pair.left, pair.right,
                                       FrameFlag.NONE, None, np.full(5, np.nan)))
        if len(self._pairs) > self._keep:
            self._pairs.popleft()
            self.skipped += 1
        self._ready.notify_all()

    def read(self, timeout: float | None) -> StereoFrame | None:
        """The oldest pair not read yet, waiting up to ``timeout`` s for one; None on timeout
        (also once the sources have ended: the loop steps at the frame timeout, as without
        cameras). ``timeout=None`` waits until a pair comes or the sources end."""
        self.start()
        if self._error is not None:
            raise self._error
        with self._ready:
            if timeout is None:
                self._ready.wait_for(lambda: self._pairs or self._running == 0)
            else:
                self._ready.wait_for(lambda: bool(self._pairs), timeout)
            return self._pairs.popleft() if self._pairs else None

    def latest(self) -> StereoFrame | None:
        """The newest pair not read yet (older unread ones are skipped), or None."""
        self.start()
        with self._ready:
            if not self._pairs:
                return None
            self.skipped += len(self._pairs) - 1
            newest = self._pairs.pop()
            self._pairs.clear()
            return newest

    def pause(self) -> None:
        """Hold the recordings among the sources (live cameras go on: their frames wait)."""
        for playback in self._playbacks():
            playback.pause()

    def resume(self) -> None:
        """Go on with the recordings where :meth:`pause` held them."""
        for playback in self._playbacks():
            playback.resume()

    def _playbacks(self) -> list[Any]:
        found = [getattr(source, "playback", None) for source in self._sources]
        return list({id(p): p for p in found if p is not None}.values())

    @property
    def counts(self) -> dict[str, int]:
        """Pairs made, frames of each camera left without a partner, pairs skipped unread."""
        pairer = self.pairer
        return {"paired": pairer.paired, "unpaired_left": pairer.unpaired_left,
                "unpaired_right": pairer.unpaired_right, "skipped": self.skipped}

    def close(self) -> None:
        """Stop reading and close both sources."""
        self._stop.set()
        self.resume()  # a paused recording would hold its reading thread
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=1.0)
        for source in self._sources:
            source.close()
