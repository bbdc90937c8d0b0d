"""Camera sources and stereo pairing.

A source hands out :class:`Frame` objects, each stamped with its capture time on the monotonic
clock (seconds; ``time.monotonic`` by default, injected so tests can drive time): the camera's
own time stamp where the camera gives one, mapped onto the monotonic clock
(:class:`DeviceClock`), and the time of the recording where a recording is replayed
(:class:`Playback`), never the time the frame happened to be read:

- :class:`VideoCaptureSource`: OpenCV ``VideoCapture`` (a device index, a video file, or a
  GStreamer pipeline string); a video file plays at its own frame times;
- :class:`ImageFolderSource`: the images of a folder in name order, a recording replayed at its
  capture times (:func:`recorded_times`: ``timestamps.csv``, times in the file names, or a
  fixed frame rate);
- :class:`GenICamSource`: GenICam cameras (the rig's Prosilica GC655C) through ``harvesters``, an
  optional extra (``pip install 'ballbal[genicam]'``), imported only when used;
- ``aravis://<device id>``: GigE Vision / USB3 Vision cameras through Aravis
  (:mod:`ballbal.vision.aravis_source`), an optional extra (``pip install 'ballbal[aravis]'``),
  imported only when used;
- :class:`QueueSource`: fed by a producer through :meth:`QueueSource.push` (a callback), e.g. the
  virtual rig's cameras.

:class:`StereoPairer` pairs two streams by capture time within a tolerance and counts the frames
left without a partner (a frame one camera lost is a dropout of that pair, never a shift of the
pairs after it); :func:`stereo_pairs` runs it over two sources; :func:`open_stereo_sources` opens
the two sources of ``ballbal run --rig real`` (two folders must hold as many images each).
"""

from __future__ import annotations

import math
import re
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
Sleep = Callable[[float], None]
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


#: The cameras' frame rate, Hz (the rig's GC655C run at 50 Hz, one frame per controller step).
FRAME_RATE_HZ = 50.0
#: A recording's file of capture times, beside its images.
TIMESTAMPS_FILE = "timestamps.csv"
#: A capture time in an image's name: the stem ends in ``_t`` and seconds, e.g. ``left_0042_t0.840``.
_TIME_IN_NAME = re.compile(r"_t(\d+(?:\.\d*)?)$")


class Playback:
    """A recording replayed in real time: recorded capture times (s, on the recording's own
    clock) mapped onto the monotonic clock, and a wait until each is due.

    The first capture time asked for anchors the recording's clock at the moment it is asked
    (``origin``: (monotonic s, recorded s)); every later time keeps its distance from it, so
    two cameras of one recording that share a playback stay in step whatever their reads cost.
    :meth:`pause` holds the recording (no frame becomes due) until :meth:`resume`, which moves
    the origin on by the pause. ``clock`` and ``sleep`` are injected (tests drive time).
    """

    #: s between looks at a paused recording.
    PAUSE_POLL = 0.005

    def __init__(self, clock: Clock = time.monotonic, sleep: Sleep = time.sleep) -> None:
        self._clock, self._sleep = clock, sleep
        self._lock = threading.Lock()
        self.origin: tuple[float, float] | None = None
        self._paused_at: float | None = None

    def capture_time(self, recorded: float) -> float:
        """The monotonic time, s, of the recorded capture time ``recorded`` (s)."""
        return self._due(recorded)[0]

    def _due(self, recorded: float) -> tuple[float, bool]:
        """(capture time on the monotonic clock, whether a pause holds it): a pause holds the
        frames due after it began; one due before keeps its time, however late it is read."""
        with self._lock:
            if self.origin is None:
                self.origin = (self._clock(), float(recorded))
            start, zero = self.origin
            due = start + (float(recorded) - zero)
            return due, self._paused_at is not None and due > self._paused_at

    def wait(self, recorded: float) -> float:
        """Wait until the frame captured at ``recorded`` is due (at once if it is already);
        returns its capture time on the monotonic clock."""
        while True:
            due, held = self._due(recorded)
            if held:
                self._sleep(self.PAUSE_POLL)
                continue
            delay = due - self._clock()
            if delay <= 0:
                return due
            self._sleep(delay)

    def pause(self) -> None:
        """Hold the recording: frames not yet due wait for :meth:`resume`."""
        with self._lock:
            if self._paused_at is None:
                self._paused_at = self._clock()

    def resume(self) -> None:
        """Go on where the recording was paused (the origin moves on by the pause)."""
        with self._lock:
            if self._paused_at is None:
                return
            if self.origin is not None:
                start, zero = self.origin
                self.origin = (start + self._clock() - self._paused_at, zero)
            self._paused_at = None


class DeviceClock:
    """A camera's own time stamps (s, the camera's clock) onto the monotonic clock.

    The offset between the two clocks is the smallest ``read time - camera time`` seen so far:
    the quickest frame's transfer is taken as the camera's latency floor, and a frame read late
    (the host busy, a slow read) keeps the time the camera gave it. (A drift between the clocks
    is not followed; over a run of minutes it stays below a millisecond for a crystal clock.)
    """

    def __init__(self) -> None:
        self._offset = math.inf

    def capture_time(self, camera_s: float, read_at: float) -> float:
        """The monotonic capture time, s, of a frame stamped ``camera_s`` read at ``read_at``."""
        self._offset = min(self._offset, read_at - camera_s)
        return camera_s + self._offset


class VideoCaptureSource(FrameSource):
    """OpenCV ``VideoCapture``: ``spec`` is a device index (an int, or a string of digits), a video
    file, or a pipeline string (``"... ! appsink"``, opened with GStreamer).

    A video file is a recording: it plays at its frames' times (``CAP_PROP_POS_MSEC``) on
    ``playback`` (a new one when None). A device's frames carry the driver's time stamp where
    the backend gives one (``CAP_PROP_POS_MSEC`` > 0, e.g. V4L2), else the time of the read.
    """

    def __init__(self, spec: int | str, clock: Clock = time.monotonic,
                 capture_factory: Callable[..., cv2.VideoCapture] = cv2.VideoCapture,
                 playback: Playback | None = None, sleep: Sleep = time.sleep) -> None:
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
        is_file = isinstance(self.spec, str) and Path(self.spec).is_file()
        self.playback = (playback or Playback(clock, sleep)) if is_file else None
        self._device_clock = DeviceClock()

    def read(self) -> Frame | None:
        ok, image = self._capture.read()
        if not ok:
            return None
        read_at = self._clock()
        stamp_s = self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        if self.playback is not None:
            return self._frame(image, self.playback.wait(stamp_s))
        if stamp_s > 0:
            return self._frame(image, self._device_clock.capture_time(stamp_s, read_at))
        return self._frame(image, read_at)

    def close(self) -> None:
        self._capture.release()


def recorded_times(paths: list[Path], rate_hz: float = FRAME_RATE_HZ) -> np.ndarray:
    """(n,) capture times, s, of a recording's images ``paths`` (in name order), increasing.

    Accepted, first found wins:

    1. a file ``timestamps.csv`` beside the images: one line per image, either ``TIME`` (in the
       images' name order) or ``NAME,TIME`` (an image's file name and its time); an optional
       first line whose last field is not a number (a header), blank lines and lines starting
       with ``#`` are skipped;
    2. times in the file names: every stem ends in ``_t<seconds>``, e.g. ``left_0042_t0.840.png``;
    3. neither: frame k at k / ``rate_hz``.

    Times are seconds on any clock shared by the cameras of one recording (only differences
    count). A malformed file or a time that does not increase is a one-line :class:`UserError`.
    """
    if not paths:
        return np.zeros(0)
    table = paths[0].parent / TIMESTAMPS_FILE
    if table.is_file():
        times = _times_from_table(table, paths)
    elif all(_TIME_IN_NAME.search(p.stem) for p in paths):
        times = np.array([float(_TIME_IN_NAME.search(p.stem).group(1)) for p in paths])
    else:
        return np.arange(len(paths)) / float(rate_hz)
    steps = np.diff(times)
    if len(steps) and not steps.min() > 0:
        k = int(np.argmin(steps)) + 1
        where = table if table.is_file() else paths[k]
        raise UserError(f"{where}: capture time of {paths[k].name} ({times[k]:g} s) does not "
                        f"come after {paths[k - 1].name}'s ({times[k - 1]:g} s); times must "
                        f"increase in the images' name order")
    return times


def _times_from_table(table: Path, paths: list[Path]) -> np.ndarray:
    """The capture times of ``paths`` from a ``timestamps.csv`` (see :func:`recorded_times`)."""
    rows: list[tuple[str | None, float]] = []
    first = True
    for number, line in enumerate(table.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = [field.strip() for field in text.split(",")]
        header, first = first, False
        try:
            if len(fields) > 2 or not math.isfinite(time_s := float(fields[-1])):
                raise ValueError
            rows.append((fields[0] if len(fields) == 2 else None, time_s))
        except ValueError:
            if header and len(fields) <= 2:
                continue
            raise UserError(f"{table}: line {number}: {text!r} is not TIME or NAME,TIME "
                            f"(seconds)") from None
    if len(rows) != len(paths):
        raise UserError(f"{table}: {len(rows)} capture times for {len(paths)} images; one line "
                        f"per image")
    named = {name: t for name, t in rows if name is not None}
    if not named:
        return np.array([t for _, t in rows])
    missing = [p.name for p in paths if p.name not in named]
    if missing or len(named) != len(rows):
        what = f"no time for {missing[0]}" if missing else "some lines name no image"
        raise UserError(f"{table}: {what}; give NAME,TIME for every image or TIME lines only")
    return np.array([named[p.name] for p in paths])


class ImageFolderSource(FrameSource):
    """The images of ``folder`` matching ``pattern`` (default: every image), in name order, read
    unchanged (raw Bayer stays raw): a recording replayed at its capture times
    (:func:`recorded_times`; ``rate_hz`` where the recording gives none) on ``playback`` (a new
    one on ``clock`` and ``sleep`` when None; give the two cameras of a stereo recording one
    playback). Each read waits until its frame is due, so a frame read late is late, never
    re-timed; ``Frame.index`` is the image's place in the recording."""

    def __init__(self, folder: str | Path, pattern: str = "*", clock: Clock = time.monotonic,
                 rate_hz: float = FRAME_RATE_HZ, playback: Playback | None = None,
                 sleep: Sleep = time.sleep) -> None:
        super().__init__(clock)
        folder = Path(folder)
        if not folder.is_dir():
            raise UserError(f"{folder}: not a folder of images")
        self.folder = folder
        self.paths = sorted(p for p in folder.glob(pattern) if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise UserError(f"{folder}: no images matching {pattern!r} "
                            f"(allowed: {', '.join(IMAGE_SUFFIXES)})")
        self.times = recorded_times(self.paths, rate_hz)
        self.playback = playback or Playback(clock, sleep)
        self._next = 0

    def read(self) -> Frame | None:
        k = self._next
        if k >= len(self.paths):
            return None
        self._next += 1
        capture = self.playback.wait(self.times[k])
        image = cv2.imdecode(np.fromfile(self.paths[k], dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise UserError(f"{self.paths[k]}: not a readable image")
        return Frame(image, capture, k)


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
        self._device_clock = DeviceClock()

    def read(self) -> Frame | None:
        try:
            with self._acquirer.fetch(timeout=self.timeout_s) as buffer:
                stamp = self._clock()
                camera_s = _buffer_time(buffer)
                if camera_s is not None:
                    stamp = self._device_clock.capture_time(camera_s, stamp)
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


def _buffer_time(buffer) -> float | None:
    """The camera's own time stamp of a harvesters buffer, s, or None if it gives none
    (``timestamp_ns``, or ``timestamp`` ticks at ``timestamp_frequency`` Hz)."""
    try:  # a producer that keeps no time stamp raises GenTL's own exceptions here
        nanoseconds = getattr(buffer, "timestamp_ns", None)
        if nanoseconds:
            return nanoseconds * 1e-9
        ticks = getattr(buffer, "timestamp", None)
        frequency = getattr(buffer, "timestamp_frequency", None)
    except Exception:
        return None
    return ticks / frequency if ticks and frequency else None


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
    """Pair frames of two streams whose capture times differ by at most ``tolerance_s``.

    Each stream's timestamps must increase. A frame older than the other stream's oldest waiting
    frame by more than the tolerance can never be paired: it is dropped and counted in
    ``unpaired_left`` / ``unpaired_right`` (a frame the other camera lost: a dropout, and the
    pairs after it keep their partners). When the other stream stays silent, at most
    ``max_waiting`` frames of a stream wait; older ones are dropped the same way. Keep the
    tolerance below half the frame period.
    """

    def __init__(self, tolerance_s: float, max_waiting: int = 50) -> None:
        if not (np.isfinite(tolerance_s) and tolerance_s > 0):
            raise UserError(f"stereo pairing tolerance {tolerance_s} s: must be positive")
        self.tolerance_s = float(tolerance_s)
        self.max_waiting = int(max_waiting)
        self.left: deque[Frame] = deque()
        self.right: deque[Frame] = deque()
        self.paired = 0
        self.unpaired_left = 0
        self.unpaired_right = 0

    def add_left(self, frame: Frame) -> list[StereoPair]:
        """Queue a left frame; return the pairs now complete."""
        self.left.append(frame)
        if len(self.left) > self.max_waiting:
            self.left.popleft()
            self.unpaired_left += 1
        return self._match()

    def add_right(self, frame: Frame) -> list[StereoPair]:
        """Queue a right frame; return the pairs now complete."""
        self.right.append(frame)
        if len(self.right) > self.max_waiting:
            self.right.popleft()
            self.unpaired_right += 1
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


def open_source(spec: str, rate_hz: float = FRAME_RATE_HZ, playback: Playback | None = None,
                clock: Clock = time.monotonic, sleep: Sleep = time.sleep) -> FrameSource:
    """The source ``spec`` names: ``aravis://<device id>`` a GigE Vision camera
    (:class:`~ballbal.vision.aravis_source.AravisSource`, at ``rate_hz`` unless the string sets
    one), a folder of images (:class:`ImageFolderSource`), else an OpenCV device index, video
    file or pipeline (:class:`VideoCaptureSource`). Recordings play on ``playback`` (a new one
    when None)."""
    if spec.startswith("aravis://"):
        from ballbal.vision.aravis_source import AravisSource

        return AravisSource(spec, rate_hz=rate_hz, clock=clock)
    playback = playback or Playback(clock, sleep)
    if Path(spec).is_dir():
        return ImageFolderSource(spec, rate_hz=rate_hz, playback=playback, clock=clock)
    return VideoCaptureSource(spec, clock=clock, playback=playback)


def open_stereo_sources(left: str, right: str, rate_hz: float = FRAME_RATE_HZ,
                        clock: Clock = time.monotonic, sleep: Sleep = time.sleep
                        ) -> tuple[FrameSource, FrameSource]:
    """The left and the right source of a stereo rig (see :func:`open_source`), on one playback
    (a recording's two cameras replay in step). Two folders must hold as many images each
    (a one-line :class:`UserError` names both counts)."""
    playback = Playback(clock, sleep)
    sources = (open_source(left, rate_hz, playback, clock),
               open_source(right, rate_hz, playback, clock))
    counts = [len(s.paths) if isinstance(s, ImageFolderSource) else None for s in sources]
    if None not in counts and counts[0] != counts[1]:
        for source in sources:
            source.close()
        raise UserError(f"stereo recording: the left camera's {left} has {counts[0]} images, "
                        f"the right camera's {right} has {counts[1]}; a recording holds one image "
                        f"per camera and frame")
    return sources
