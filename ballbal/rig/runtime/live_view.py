"""``run --view/--record``: the run shown in Rerun while it runs, off the real-time path.

The loop's thread does no viewer work. What it pays is one ``queue.put_nowait`` per step (about
3 microseconds): the journal's rows reach the view through :meth:`LiveView.tee`, a journal that
appends each row to the run's journal, then offers it (and, every ``image_every``-th step, a
reference to the step's stereo frame, whose images the camera reader already copied out of its
ring: they are never written again) to a bounded queue. A full queue drops the row, counted,
rather than delaying the loop. :meth:`LiveView.tap` wraps the camera reader ``drive`` reads
from, to know the step's frame; nothing in the loop changes.

Rerun works in a process of its own (``spawn``, niced), fed through a pipe by a feeder thread
of the run's process (niced too) that sends what came every ``batch_seconds``. A first version
did the work in a thread of the run's process: mapping and sending a tenth of a second of rows
took 12-18 ms of Python holding the interpreter lock, and the loop, waiting for it up to the
switch interval (5 ms), lost 2.4 ms at p99 of its frame -> FRI command latency (8.2 against
5.8 ms in one pair of runs). The feeder only pickles (C, microseconds per row; the images' bytes
a memory copy) and writes to the pipe, which releases the lock; a slow view fills the pipe,
stalls the feeder, fills the queue and drops rows, never the loop.

The view's process maps batches with the replay's mapping
(:func:`ballbal.report.view_frames.from_journal`, carrying the ball's recent path and the last
supervisor state from batch to batch) and sends them
(:func:`ballbal.report.rerun_view.send_frames`): the same entities as ``ballbal view`` of the run
directory afterwards, plus ``cameras/<left|right>/image``, the raw Bayer images demosaiced and
downsampled by ``image_scale``, with the found ball's pixels scaled to match. A view that fails
(or dies) stops the view, not the run: the error is noted in the run's events.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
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
#: How long the run waits for the view's process to open its recording, and to finish it, s.
START_TIMEOUT = 60.0
END_TIMEOUT = 30.0
#: The view's niceness (its process and the feeder thread): the loop comes first.
NICE = 10
#: JPEG quality of the camera images in a recording (they are for a person to look at).
IMAGE_JPEG_QUALITY = 85


class LiveView:
    """Rerun logging of a rig run's journal rows in a process of its own (module docstring).

    Parameters
    ----------
    record : a ``.rrd`` file to write, or None.
    spawn : also show a viewer (spawned).
    image_every : offer the camera images of every n-th step (0: no images).
    image_scale : images shown downsampled by this integer factor.
    batch_seconds : how often the feeder sends what came, s (wall time).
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
        #: rows offered, rows dropped (queue full); from the view: rows and images sent
        self.counts: dict[str, Any] = {"offered": 0, "dropped": 0, "logged": 0, "images": 0}
        self.error: str | None = None
        self._stop = threading.Event()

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

    # -- the feeder -----------------------------------------------------------------------

    @contextlib.contextmanager
    def running(self, experiment: Any, home: np.ndarray, name: str,
                note: Callable[..., None] | None = None) -> Iterator[LiveView]:
        """Start the view's process (it opens the recording and logs the scene; a failure
        there is a UserError) and the feeder; on exit send what is queued, let the process
        close the recording and ``note(**counts, error=...)``."""
        from ballbal.errors import UserError

        context = multiprocessing.get_context("spawn")
        ours, theirs = context.Pipe()
        settings = {"columns": self.columns, "home": np.asarray(home, dtype=float),
                    "image_scale": self.image_scale if self.image_every else 1}
        process = context.Process(target=_process_main, name="ballbal-view", daemon=True, args=(
            theirs, name, self.record, self.spawn, experiment, settings))
        process.start()
        theirs.close()
        if not ours.poll(START_TIMEOUT):
            process.kill()
            raise UserError(f"the view did not start within {START_TIMEOUT:g} s")
        started = ours.recv()
        if started is not None:
            process.join()
            raise UserError(f"the view: {started}")
        self._process = process
        feeder = threading.Thread(target=self._feed, args=(ours,), name="ballbal-view-feed",
                                  daemon=True)
        feeder.start()
        try:
            yield self
        finally:
            self._stop.set()
            feeder.join()
            process.join(END_TIMEOUT)
            if process.is_alive():
                process.kill()
                self.error = self.error or "the view's process did not end"
            if note is not None:
                note(**self.counts, error=self.error)

    def _feed(self, pipe: Any) -> None:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
        try:
            while True:
                stopping = self._stop.is_set()
                batch = []
                with contextlib.suppress(queue.Empty):
                    while True:
                        row, frame = self._queue.get_nowait()
                        batch.append((row, None if frame is None else tuple(
                            getattr(getattr(frame, c, None), "image", None) for c in CAMERAS)))
                if batch:
                    pipe.send(batch)
                if stopping:
                    pipe.send(None)
                    done = pipe.recv() if pipe.poll(END_TIMEOUT) else {"error": "no answer"}
                    self.error = done.pop("error")
                    self.counts.update(done)
                    return
                self._stop.wait(self.batch_seconds)
        except (OSError, EOFError) as error:  # the view died: the run goes on, rows drop
            self.error = f"the view's process ended: {error!r}"
        finally:
            pipe.close()


def _process_main(*args: Any) -> None:
    """The view's process: :func:`serve`, niced."""
    with contextlib.suppress(OSError):
        os.nice(NICE)
    serve(*args)


def serve(pipe: Any, name: str, record: Path | None, spawn: bool, experiment: Any,
          settings: dict[str, Any]) -> None:
    """The view's side of ``pipe``: open the recording, answer None (or the error), then map
    and send each batch until None (after a failure: take them, send nothing); answer the
    counts and the failure."""
    try:
        recording = rerun_view.open_recording(name, record, spawn)
        rerun_view.log_scene(recording, experiment)
        sender = BatchSender(recording, experiment.model_params, **settings)
    except Exception as error:
        pipe.send(f"{error}")
        return
    pipe.send(None)
    error = None
    try:
        while (batch := pipe.recv()) is not None:
            if error is None:
                try:
                    sender.send(batch)
                except Exception as failure:  # stop viewing, keep taking rows: the run goes on
                    error = repr(failure)
    finally:
        with contextlib.suppress(Exception):
            rerun_view.close(recording)
        with contextlib.suppress(OSError):
            pipe.send({"logged": sender.logged, "images": sender.images, "error": error})


class BatchSender:
    """Journal rows, batch after batch, to a recording: the mapping's state between batches
    (first time, the path's last second, the last supervisor state) and the images.

    Parameters
    ----------
    recording : an open Rerun recording stream (its scene logged).
    params : the model's parameters (the plate's geometry).
    columns : the journal's column names, the order of a row's values.
    home : (5,) the robot's home pose.
    image_scale : images downsampled by this factor, the ball's pixels scaled to match.
    """

    def __init__(self, recording: Any, params: Any, columns: Sequence[str], home: np.ndarray,
                 image_scale: int = 1) -> None:
        self.recording, self.params, self.columns = recording, params, tuple(columns)
        self.home, self.image_scale = np.asarray(home, dtype=float), image_scale
        self._t0: float | None = None
        self._tail = (np.empty(0), np.empty((0, 3)))
        self._last_state: str | None = None
        self.logged = self.images = 0

    def send(self, batch: list[tuple[Sequence[Any], Any]]) -> None:
        """Send rows, each with its images (left, right; None: a camera's or all) or None."""
        rows = [row for row, _ in batch]
        columns = {name: np.asarray(values) for name, values in zip(self.columns, zip(*rows))}
        if self._t0 is None:
            self._t0 = float(columns["t"][0])
        frames = from_journal(columns, self.params, self.home, self._t0, tail=self._tail,
                              last_state=self._last_state, pixel_scale=1.0 / self.image_scale)
        rerun_view.send_frames(self.recording, frames)
        ball = frames.ball
        if len(ball.time):  # the path's points of the last second, for the next batch
            t_all = np.concatenate([self._tail[0], ball.time])
            p_all = np.concatenate([self._tail[1], ball.values])
            keep = t_all >= t_all[-1] - PATH_SECONDS
            self._tail = (t_all[keep], p_all[keep])
        self._last_state = str(columns["state"][-1])
        self.logged += len(rows)
        for (_, images), t in zip(batch, columns["t"]):
            if images is not None:
                self._send_images(images, float(t) - self._t0)

    def _send_images(self, images: Sequence[np.ndarray | None], t: float) -> None:
        import cv2
        import rerun as rr

        self.recording.set_time(rerun_view.TIMELINE, duration=t)
        for camera, image in zip(CAMERAS, images):
            if image is None:
                continue
            if image.ndim == 2:  # raw RGGB Bayer (vision.detect's layout)
                image = cv2.cvtColor(image, cv2.COLOR_BayerRGGB2RGB)
            scale = 1.0 / self.image_scale
            small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            # JPEG: 20 s of run record in 4.9 MB instead of 19.4 MB (400 images)
            self.recording.log(f"cameras/{camera}/image",
                               rr.Image(small).compress(jpeg_quality=IMAGE_JPEG_QUALITY))
            self.images += 1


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
