"""``run --view/--record``: the run shown in Rerun while it runs, off the real-time path.

The loop's thread does no viewer work. What it pays is one ``queue.put_nowait`` per step (about
a microsecond): the journal's rows reach the view through :meth:`LiveView.tee`, a journal that
appends each row to the run's journal, then offers it (and, every ``image_every``-th step, a
reference to the step's stereo frame, whose images the camera reader already copied out of its
ring: they are never written again) to a bounded queue. A full queue drops the row, counted,
rather than delaying the loop. :meth:`LiveView.tap` wraps the camera reader ``drive`` reads
from, to know the step's frame; nothing in the loop changes.

A daemon thread takes the rows in batches (every ``batch_seconds``), maps them to entities with
the replay's mapping (:func:`ballbal.report.view_frames.from_journal`, carrying the ball's
recent path and the last supervisor state from batch to batch) and sends them
(:func:`ballbal.report.rerun_view.send_frames`): the same entities as ``ballbal view`` of the
run directory afterwards, plus ``cameras/<left|right>/image``, the raw Bayer images
demosaiced and downsampled by ``image_scale`` (OpenCV, which releases the interpreter lock),
with the found ball's pixels scaled to match. The thread is a Python thread: it holds the
interpreter lock while it maps a batch, so the loop can wait for it (at most the interpreter's
switch interval, 5 ms, per hold); the batches are small (a tenth of a second of rows) so that the
holds are short -- the README gives the loop's latency measured with and without.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ballbal.report import rerun_view
from ballbal.report.view_frames import CAMERAS, PATH_SECONDS, from_journal

#: Rows the queue holds (10 s at 50 Hz): more than any batch, so a drop means a stuck viewer.
QUEUE_ROWS = 500


class LiveView:
    """Rerun logging of a rig run's journal rows in a thread of its own (module docstring).

    Parameters
    ----------
    record : a ``.rrd`` file to write, or None.
    spawn : also show a viewer (spawned).
    image_every : offer the camera images of every n-th step (0: no images).
    image_scale : images shown downsampled by this integer factor.
    batch_seconds : how often the thread sends what came, s (wall time).
    queue_rows : the queue's bound, rows.
    """

    def __init__(self, record: Path | None = None, spawn: bool = False, *,
                 image_every: int = 5, image_scale: int = 4, batch_seconds: float = 0.1,
                 queue_rows: int = QUEUE_ROWS) -> None:
        rerun_view.check_view(record, spawn)
        self.record, self.spawn = record, spawn
        self.image_every, self.image_scale = image_every, image_scale
        self.batch_seconds = batch_seconds
        self._queue: queue.Queue = queue.Queue(maxsize=queue_rows)
        self._frame: Any = None
        self._steps = 0
        #: rows offered, rows dropped (queue full), rows and images sent
        self.counts = {"offered": 0, "dropped": 0, "logged": 0, "images": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    # -- the loop's side: as little as possible -------------------------------------------

    def offer(self, row: Sequence[Any]) -> None:
        """Queue a journal row (with the step's frame every ``image_every``-th step); never
        blocks: a full queue drops it, counted."""
        frame, self._frame = self._frame, None
        self._steps += 1
        if not self.image_every or self._steps % self.image_every:
            frame = None
        self.counts["offered"] += 1
        try:
            self._queue.put_nowait((row, frame))
        except queue.Full:
            self.counts["dropped"] += 1

    def tee(self, journal: Any) -> _TeeJournal:
        """``journal`` whose appended rows are also offered to the view."""
        self.columns = tuple(journal.columns)
        return _TeeJournal(journal, self)

    def tap(self, reader: Any) -> _FrameTap:
        """``reader`` (a stereo frame source) noting the frame it last gave out."""
        return _FrameTap(reader, self)

    # -- the view's side ------------------------------------------------------------------

    @contextlib.contextmanager
    def running(self, experiment: Any, home: np.ndarray, name: str,
                note: Callable[..., None] | None = None) -> Iterator[LiveView]:
        """Open the recording, log the scene and run the view's thread; on exit send what is
        queued, close the recording and ``note(**counts)``."""
        self._recording = rerun_view.open_recording(name, self.record, self.spawn)
        rerun_view.log_scene(self._recording, experiment)
        self._params, self._home = experiment.model_params, np.asarray(home, dtype=float)
        self._t0: float | None = None
        self._tail = (np.empty(0), np.empty((0, 3)))
        self._last_state: str | None = None
        self._thread = threading.Thread(target=self._run, name="ballbal-view", daemon=True)
        self._thread.start()
        try:
            yield self
        finally:
            self._stop.set()
            self._thread.join()
            rerun_view.close(self._recording)
            if note is not None:
                note(**self.counts, error=None if self._error is None else repr(self._error))

    def _run(self) -> None:
        try:
            while True:
                stopping = self._stop.is_set()
                batch = []
                with contextlib.suppress(queue.Empty):
                    while True:
                        batch.append(self._queue.get_nowait())
                if batch:
                    self._send(batch)
                if stopping:
                    return
                self._stop.wait(self.batch_seconds)
        except Exception as error:  # the view must never end the run: it stops logging
            self._error = error

    def _send(self, batch: list[tuple[Sequence[Any], Any]]) -> None:
        rows = [row for row, _ in batch]
        columns = {name: np.asarray(values) for name, values in zip(self.columns, zip(*rows))}
        if self._t0 is None:
            self._t0 = float(columns["t"][0])
        images = self.image_every > 0
        frames = from_journal(columns, self._params, self._home, self._t0, tail=self._tail,
                              last_state=self._last_state,
                              pixel_scale=1.0 / self.image_scale if images else 1.0)
        rerun_view.send_frames(self._recording, frames)
        ball = frames.ball
        if len(ball.time):  # the path's points of the last second, for the next batch
            t_all = np.concatenate([self._tail[0], ball.time])
            p_all = np.concatenate([self._tail[1], ball.values])
            keep = t_all >= t_all[-1] - PATH_SECONDS
            self._tail = (t_all[keep], p_all[keep])
        self._last_state = str(columns["state"][-1])
        self.counts["logged"] += len(rows)
        for (row, frame), t in zip(batch, columns["t"]):
            if frame is not None:
                self._send_images(frame, float(t) - self._t0)

    def _send_images(self, frame: Any, t: float) -> None:
        import cv2
        import rerun as rr

        self._recording.set_time(rerun_view.TIMELINE, duration=t)
        for camera in CAMERAS:
            image = getattr(getattr(frame, camera, None), "image", None)
            if image is None:
                continue
            if image.ndim == 2:  # raw RGGB Bayer (vision.detect's layout)
                image = cv2.cvtColor(image, cv2.COLOR_BayerRGGB2RGB)
            small = cv2.resize(image, None, fx=1.0 / self.image_scale, fy=1.0 / self.image_scale,
                               interpolation=cv2.INTER_AREA)
            self._recording.log(f"cameras/{camera}/image", rr.Image(small))
            self.counts["images"] += 1


class _TeeJournal:
    """A journal that also offers each row to a :class:`LiveView`."""

    def __init__(self, journal: Any, view: LiveView) -> None:
        self._journal, self._view = journal, view
        self.columns = journal.columns

    def append(self, row: Sequence[Any]) -> None:
        self._journal.append(row)
        self._view.offer(row)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._journal, name)


class _FrameTap:
    """A frame reader that tells a :class:`LiveView` which frame it gave out last."""

    def __init__(self, reader: Any, view: LiveView) -> None:
        self._reader, self._view = reader, view

    def read(self, timeout: float | None) -> Any:
        frame = self._reader.read(timeout)
        if frame is not None:
            self._view._frame = frame
        return frame

    def latest(self) -> Any:
        frame = self._reader.latest()
        if frame is not None:
            self._view._frame = frame
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._reader, name)
