"""Camera sources and stereo pairing.

A source hands out :class:`Frame` objects, each stamped by an injected monotonic clock (seconds;
``time.monotonic`` by default) at the moment the frame was taken from the device, so tests can
drive time and the loop can compare frame ages with its own clock:

- :class:`VideoCaptureSource`: OpenCV ``VideoCapture`` (a device index, a video file, or a
  GStreamer pipeline string);
- :class:`ImageFolderSource`: the images of a folder in name order (replay of a recording);
- :class:`GenICamSource`: GenICam cameras (the rig's Prosilica GC655C) through ``harvesters``, an
  optional extra (``pip install 'ballbal[genicam]'``), imported only when used;
- :class:`QueueSource`: fed by a producer through :meth:`QueueSource.push` (a callback), e.g. the
  virtual rig's cameras.

:class:`StereoPairer` pairs two streams by timestamp within a tolerance and counts the frames left
without a partner; :func:`stereo_pairs` runs it over two sources.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ballbal.errors import UserError

Clock = Callable[[], float]
IMAGE_SUFFIXES = (".png", ".bmp", ".tif", ".tiff", ".jpg", ".jpeg", ".pgm", ".ppm")


@dataclass(frozen=True)
class Frame:
    """One image: ``image`` (height, width) raw/grey or (height, width, 3) BGR; ``timestamp`` s on
    the source's monotonic clock; ``index`` counts the frames of the source from 0."""

    image: np.ndarray
    timestamp: float
    index: int


class FrameSource:
    """Base of all sources: ``read()`` gives the next frame or None (none now / no more);
    iterating yields frames until ``read()`` gives None. Usable as a context manager."""

    def __init__(self, clock: Clock = time.monotonic) -> None:
        self._clock = clock
        self._count = 0

    def _frame(self, image: np.ndarray, timestamp: float | None = None) -> Frame:
        frame = Frame(image, self._clock() if timestamp is None else float(timestamp), self._count)
        self._count += 1
        return frame

    def read(self) -> Frame | None:
        raise NotImplementedError

    def close(self) -> None:
        """Release the device (nothing to do by default)."""

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class VideoCaptureSource(FrameSource):
    """OpenCV ``VideoCapture``: ``spec`` is a device index (an int, or a string of digits), a video
    file, or a pipeline string (``"... ! appsink"``, opened with GStreamer)."""

    def __init__(self, spec: int | str, clock: Clock = time.monotonic,
                 capture_factory: Callable[..., cv2.VideoCapture] = cv2.VideoCapture) -> None:
        super().__init__(clock)
        self.spec = int(spec) if isinstance(spec, str) and spec.isdigit() else spec
        if isinstance(self.spec, str) and "!" in self.spec:
            self._capture = capture_factory(self.spec, cv2.CAP_GSTREAMER)
        else:
            self._capture = capture_factory(self.spec)
        if not self._capture.isOpened():
            kind = "camera" if isinstance(self.spec, int) else "video or pipeline"
            raise UserError(f"{kind} {self.spec!r}: cannot be opened (is it connected / does the "
                            "file exist / does this OpenCV build support it?)")

    def read(self) -> Frame | None:
        ok, image = self._capture.read()
        return self._frame(image) if ok else None

    def close(self) -> None:
        self._capture.release()


class ImageFolderSource(FrameSource):
    """The images of ``folder`` matching ``pattern`` (default: every image), in name order,
    read unchanged (raw Bayer stays raw)."""

    def __init__(self, folder: str | Path, pattern: str = "*", clock: Clock = time.monotonic) -> None:
        super().__init__(clock)
        folder = Path(folder)
        if not folder.is_dir():
            raise UserError(f"{folder}: not a folder of images")
        self.paths = sorted(p for p in folder.glob(pattern) if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise UserError(f"{folder}: no images matching {pattern!r} "
                            f"(allowed: {', '.join(IMAGE_SUFFIXES)})")
        self._next = 0

    def read(self) -> Frame | None:
        if self._next >= len(self.paths):
            return None
        path = self.paths[self._next]
        self._next += 1
        image = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"{path}: not a readable image")
        return self._frame(image)


class GenICamSource(FrameSource):
    """A GenICam camera through ``harvesters``: the GenTL producer ``cti_file`` and the camera's
    ``serial`` number (the first camera if None). Frames are the raw sensor data (Bayer for the
    GC655C), (height, width) or (height, width, channels)."""

    def __init__(self, cti_file: str | Path, serial: str | None = None,
                 clock: Clock = time.monotonic, timeout_s: float = 1.0) -> None:
        super().__init__(clock)
        try:
            from harvesters.core import Harvester
        except ImportError:
            raise UserError("GenICam cameras need the optional package 'harvesters': "
                            "pip install 'ballbal[genicam]'") from None
        if not Path(cti_file).is_file():
            raise UserError(f"{cti_file}: no such GenTL producer (.cti) file")
        self.timeout_s = timeout_s
        self._harvester = Harvester()
        self._harvester.add_file(str(cti_file))
        self._harvester.update()
        if not self._harvester.device_info_list:
            self._harvester.reset()
            raise UserError(f"{cti_file}: no GenICam camera found")
        key = {"serial_number": serial} if serial is not None else 0
        try:
            self._acquirer = self._harvester.create(key)
        except (ValueError, IndexError, LookupError):
            self._harvester.reset()
            raise UserError(f"GenICam camera with serial number {serial!r} not found") from None
        self._acquirer.start()

    def read(self) -> Frame | None:
        try:
            with self._acquirer.fetch(timeout=self.timeout_s) as buffer:
                stamp = self._clock()
                part = buffer.payload.components[0]
                channels = max(1, int(part.num_components_per_pixel))
                shape = (part.height, part.width) if channels == 1 else (part.height, part.width, channels)
                image = np.array(part.data, copy=True).reshape(shape)
        except Exception as error:  # harvesters raises GenTL's own TimeoutException
            if "timeout" in type(error).__name__.lower():
                return None
            raise
        return self._frame(image, stamp)

    def close(self) -> None:
        self._acquirer.stop()
        self._acquirer.destroy()
        self._harvester.reset()


class QueueSource(FrameSource):
    """Frames pushed by a producer (another thread, the virtual rig): ``push(image)`` stamps the
    image with the clock, or takes the producer's ``timestamp`` (same clock); ``read()`` waits up to
    ``timeout_s`` and gives None if nothing came, or at once when ``finish()`` was called and
    every frame has been read. At most ``maxsize`` frames wait; a push beyond drops the oldest."""

    def __init__(self, clock: Clock = time.monotonic, timeout_s: float = 0.1, maxsize: int = 8) -> None:
        super().__init__(clock)
        self.timeout_s = timeout_s
        self._waiting: deque[tuple[np.ndarray, float]] = deque(maxlen=maxsize)
        self._ready = threading.Condition()
        self._finished = False
        self.dropped = 0  # frames pushed out by newer ones before they were read

    def push(self, image: np.ndarray, timestamp: float | None = None) -> None:
        stamp = self._clock() if timestamp is None else float(timestamp)
        with self._ready:
            if len(self._waiting) == self._waiting.maxlen:
                self.dropped += 1
            self._waiting.append((image, stamp))
            self._ready.notify()

    def finish(self) -> None:
        """No more frames will come."""
        with self._ready:
            self._finished = True
            self._ready.notify_all()

    def read(self) -> Frame | None:
        with self._ready:
            self._ready.wait_for(lambda: self._waiting or self._finished, timeout=self.timeout_s)
            if not self._waiting:
                return None
            image, stamp = self._waiting.popleft()
        return self._frame(image, stamp)


@dataclass(frozen=True)
class StereoPair:
    """Two frames taken within the pairing tolerance."""

    left: Frame
    right: Frame

    @property
    def timestamp(self) -> float:
        """Mean of the two timestamps, s."""
        return 0.5 * (self.left.timestamp + self.right.timestamp)


class StereoPairer:
    """Pair frames of two streams whose timestamps differ by at most ``tolerance_s``.

    Each stream's timestamps must increase. A frame older than the other stream's oldest waiting
    frame by more than the tolerance can never be paired: it is dropped and counted in
    ``unpaired_left`` / ``unpaired_right``. Keep the tolerance below half the frame period.
    """

    def __init__(self, tolerance_s: float) -> None:
        if not (np.isfinite(tolerance_s) and tolerance_s > 0):
            raise UserError(f"stereo pairing tolerance {tolerance_s} s: must be positive")
        self.tolerance_s = float(tolerance_s)
        self.left: deque[Frame] = deque()
        self.right: deque[Frame] = deque()
        self.paired = 0
        self.unpaired_left = 0
        self.unpaired_right = 0

    def add_left(self, frame: Frame) -> list[StereoPair]:
        """Queue a left frame; return the pairs now complete."""
        self.left.append(frame)
        return self._match()

    def add_right(self, frame: Frame) -> list[StereoPair]:
        """Queue a right frame; return the pairs now complete."""
        self.right.append(frame)
        return self._match()

    def flush(self) -> None:
        """Count every frame still waiting as unpaired (end of the streams)."""
        self.unpaired_left += len(self.left)
        self.unpaired_right += len(self.right)
        self.left.clear()
        self.right.clear()

    def _match(self) -> list[StereoPair]:
        pairs = []
        while self.left and self.right:
            gap = self.left[0].timestamp - self.right[0].timestamp
            if abs(gap) <= self.tolerance_s:
                pairs.append(StereoPair(self.left.popleft(), self.right.popleft()))
                self.paired += 1
            elif gap < 0:
                self.left.popleft()
                self.unpaired_left += 1
            else:
                self.right.popleft()
                self.unpaired_right += 1
        return pairs


def stereo_pairs(left: FrameSource, right: FrameSource, pairer: StereoPairer) -> Iterator[StereoPair]:
    """Pairs from two sources read in step: the stream with no frame waiting is read next; ends
    (and flushes the pairer) when either source gives None."""
    while True:
        if not pairer.left:
            frame, add = left.read(), pairer.add_left
        else:
            frame, add = right.read(), pairer.add_right
        if frame is None:
            pairer.flush()
            return
        yield from add(frame)
