"""Camera sources with an injected clock: capture times from the source (replayed recordings,
cameras' own time stamps), never the time of the read; stereo pairing by capture time."""

from __future__ import annotations

import sys
import threading
import types
from contextlib import contextmanager

import cv2
import numpy as np
import pytest

from ballbal.errors import UserError
from ballbal.vision import sources as src
from chessboard_data import chessboard_dir


class FakeClock:
    """A monotonic clock that advances by ``step`` s each time it is read."""

    def __init__(self, start: float = 100.0, step: float = 0.02) -> None:
        self.now, self.step = start, step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


class FakeTime:
    """A clock that stands still until ``sleep`` (or ``advance``) moves it; reads cost nothing."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start
        self.slept: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def _frame(t: float, index: int = 0) -> src.Frame:
    return src.Frame(np.zeros((2, 2), np.uint8), t, index)


def _folder(path, n: int, names: str = "img_{k:04d}.png", times_csv: str | None = None):
    """A folder of ``n`` small PNG images (pixel value k) and optionally a timestamps.csv."""
    path.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        cv2.imwrite(str(path / names.format(k=k, t=0.02 * k)), np.full((4, 6), k, np.uint8))
    if times_csv is not None:
        (path / "timestamps.csv").write_text(times_csv)
    return path


def test_image_folder_replays_at_the_frame_rate_however_fast_it_is_read():
    folder = chessboard_dir()
    fake = FakeTime()
    with src.ImageFolderSource(folder, "left*.jpg", clock=fake.clock, sleep=fake.sleep) as source:
        frames = list(source)
    assert [f.index for f in frames] == list(range(14))
    assert np.allclose(np.diff([f.timestamp for f in frames]), 0.02)  # 50 Hz, not read speed
    assert frames[0].timestamp == 100.0 and fake.now == pytest.approx(100.0 + 13 * 0.02)
    assert sum(fake.slept) == pytest.approx(13 * 0.02)  # it waited for each frame
    assert frames[0].image.shape == (480, 640)
    assert [p.name for p in source.paths][:2] == ["left01.jpg", "left02.jpg"]


def test_a_late_read_keeps_the_recorded_capture_time(tmp_path):
    fake = FakeTime()
    source = src.ImageFolderSource(_folder(tmp_path, 5), clock=fake.clock, sleep=fake.sleep,
                                   rate_hz=25.0)
    first = source.read()
    fake.now += 0.130  # the reader was held up for three frames and a quarter
    late = [source.read() for _ in range(4)]
    assert first.timestamp == 100.0
    assert [f.timestamp for f in late] == pytest.approx([100.04, 100.08, 100.12, 100.16])
    assert [f.index for f in late] == [1, 2, 3, 4] and int(late[2].image[0, 0]) == 3
    assert fake.slept == pytest.approx([0.03])  # only frame 4 was due after the hold-up
    assert source.read() is None


@pytest.mark.parametrize("table", [
    "0.5\n0.52\n0.545\n",
    "name,time_s\nimg_0002.png,0.545\nimg_0000.png,0.5\n# a comment\n\nimg_0001.png,0.52\n",
])
def test_capture_times_from_timestamps_csv(tmp_path, table):
    fake = FakeTime()
    source = src.ImageFolderSource(_folder(tmp_path, 3, times_csv=table), clock=fake.clock,
                                   sleep=fake.sleep)
    assert source.times == pytest.approx([0.5, 0.52, 0.545])
    assert [f.timestamp for f in source] == pytest.approx([100.0, 100.02, 100.045])


def test_capture_times_from_file_names(tmp_path):
    folder = _folder(tmp_path, 3, names="left_{k:04d}_t{t:.3f}.png")
    assert src.recorded_times(sorted(folder.glob("*.png"))) == pytest.approx([0, 0.02, 0.04])


@pytest.mark.parametrize("table, message", [
    ("0.0\n0.02\n", "2 capture times for 3 images"),
    ("0.0\nsoon\n0.04\n", r"line 2: 'soon' is not TIME or NAME,TIME"),
    ("0.0\n0.04\n0.02\n", r"img_0002.png \(0.02 s\) does not come after img_0001.png"),
    ("img_0000.png,0\nimg_0001.png,0.02\nother.png,0.04\n", "no time for img_0002.png"),
])
def test_bad_capture_times_are_one_line(tmp_path, table, message):
    with pytest.raises(UserError, match=message) as caught:
        src.ImageFolderSource(_folder(tmp_path, 3, times_csv=table))
    assert "\n" not in str(caught.value)


def test_two_folders_of_different_lengths_are_refused(tmp_path):
    left, right = _folder(tmp_path / "left", 4), _folder(tmp_path / "right", 3)
    with pytest.raises(UserError, match=r"left.* has 4 images, .*right.* has 3") as caught:
        src.open_stereo_sources(str(left), str(right))
    assert "\n" not in str(caught.value)


def test_a_stereo_recording_plays_on_one_time_line(tmp_path):
    """However late the right camera is first read, its frame k is captured with the left's k."""
    fake = FakeTime()
    left, right = src.open_stereo_sources(str(_folder(tmp_path / "l", 3)),
                                          str(_folder(tmp_path / "r", 3)),
                                          clock=fake.clock, sleep=fake.sleep)
    lefts = [left.read() for _ in range(3)]
    fake.now += 0.5
    rights = [right.read() for _ in range(3)]
    assert [f.timestamp for f in rights] == [f.timestamp for f in lefts]


def test_device_clock_keeps_the_cameras_time_of_a_late_frame():
    clock = src.DeviceClock()
    reads = [(5.000, 1.003), (5.020, 1.022), (5.040, 1.075), (5.060, 1.081)]  # third one late
    stamps = [clock.capture_time(camera, read) for camera, read in reads]
    assert stamps == pytest.approx([1.003, 1.022, 1.042, 1.062])


def test_image_folder_errors(tmp_path):
    with pytest.raises(UserError, match="not a folder of images"):
        src.ImageFolderSource(tmp_path / "nope")
    with pytest.raises(UserError, match="no images matching"):
        src.ImageFolderSource(tmp_path)
    (tmp_path / "a.png").write_text("text, not pixels")
    with pytest.raises(UserError, match="a.png: not a readable image"):
        src.ImageFolderSource(tmp_path).read()


def test_video_capture_reads_a_file_and_stamps_frames(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    fake = FakeTime()
    with src.VideoCaptureSource(str(path), clock=fake.clock, sleep=fake.sleep) as source:
        frames = list(source)
    assert len(frames) == 5
    assert frames[0].image.shape == (48, 64, 3)
    assert [f.timestamp for f in frames] == pytest.approx([100.0, 100.02, 100.04, 100.06, 100.08])
    assert abs(float(frames[3].image.mean()) - 120.0) < 5.0


def test_video_capture_that_does_not_open(tmp_path):
    with pytest.raises(UserError, match="cannot be opened"):
        src.VideoCaptureSource(str(tmp_path / "missing.avi"))

    class Closed:
        def __init__(self, *args):
            self.args = args

        def isOpened(self):
            return False

    with pytest.raises(UserError, match="camera 3: cannot be opened"):
        src.VideoCaptureSource("3", capture_factory=Closed)
    opened = []

    class Spy(Closed):
        def __init__(self, *args):
            opened.append(args)

    with pytest.raises(UserError):
        src.VideoCaptureSource("videotestsrc ! appsink", capture_factory=Spy)
    assert opened == [("videotestsrc ! appsink", cv2.CAP_GSTREAMER)]


def test_genicam_without_harvesters_is_one_clear_line(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "harvesters", None)
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(UserError, match=r"optional package 'harvesters'.*ballbal\[genicam\]"):
        src.GenICamSource(tmp_path / "producer.cti")


def test_genicam_reads_buffers_through_harvesters(monkeypatch, tmp_path):
    """A stand-in for harvesters' Harvester: the source's calls and the frame it builds."""
    calls = []

    class Acquirer:
        fetched = 0

        def start(self):
            calls.append("start")

        @contextmanager
        def fetch(self, timeout):
            Acquirer.fetched += 1
            if Acquirer.fetched > 1:
                raise type("TimeoutException", (Exception,), {})()
            part = types.SimpleNamespace(width=4, height=3, num_components_per_pixel=1,
                                         data=np.arange(12, dtype=np.uint8))
            yield types.SimpleNamespace(payload=types.SimpleNamespace(components=[part]),
                                        **stamps.pop(0))

        def stop(self):
            calls.append("stop")

        def destroy(self):
            calls.append("destroy")

    class Harvester:
        device_info_list = ["camera"]

        def add_file(self, path):
            calls.append(("add_file", path))

        def update(self):
            calls.append("update")

        def create(self, key):
            calls.append(("create", key))
            return Acquirer()

        def reset(self):
            calls.append("reset")

    module = types.ModuleType("harvesters.core")
    module.Harvester = Harvester
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", module)
    cti = tmp_path / "producer.cti"
    cti.write_bytes(b"")
    stamps = [{}]  # this producer gives no time stamp: the time of the read
    with src.GenICamSource(cti, serial="02-2131A", clock=FakeClock()) as camera:
        frame = camera.read()
        assert camera.read() is None  # a fetch timeout is "no frame now"
    assert frame.image.shape == (3, 4) and frame.image[2, 3] == 11
    assert frame.timestamp == pytest.approx(100.02)
    Acquirer.fetched = -2
    stamps[:] = [{"timestamp_ns": 7_000_000_000}, {"timestamp": 7_020_000, "timestamp_frequency": 1e6},
                 {"timestamp_ns": 7_040_000_000}]
    clock = FakeClock(step=0.05)  # each read later than the last by more than a frame
    with src.GenICamSource(cti, clock=clock) as camera:
        frames = [camera.read() for _ in range(3)]
    assert [f.timestamp for f in frames] == pytest.approx([100.05, 100.07, 100.09])  # camera's
    assert ("create", {"serial_number": "02-2131A"}) in calls
    assert calls[-3:] == ["stop", "destroy", "reset"]


def test_queue_source_fed_from_another_thread():
    clock = FakeClock()
    source = src.QueueSource(clock=clock, timeout_s=1.0)
    images = [np.full((2, 2), i, np.uint8) for i in range(3)]

    def produce():
        for i, image in enumerate(images):
            source.push(image, timestamp=10.0 + 0.02 * i)
        source.finish()

    threading.Thread(target=produce).start()
    frames = list(source)
    assert [f.timestamp for f in frames] == pytest.approx([10.0, 10.02, 10.04])
    assert [int(f.image[0, 0]) for f in frames] == [0, 1, 2]
    assert source.read() is None


def test_queue_source_drops_the_oldest_when_full():
    source = src.QueueSource(clock=FakeClock(), maxsize=2, timeout_s=0.0)
    for i in range(4):
        source.push(np.full((1, 1), i, np.uint8))
    assert source.dropped == 2
    assert [int(source.read().image[0, 0]) for _ in range(2)] == [2, 3]
    assert source.read() is None


def test_pairing_by_timestamp_counts_unpaired_frames():
    pairer = src.StereoPairer(tolerance_s=0.005)
    left = [0.000, 0.020, 0.040, 0.060, 0.080]
    right = [0.002, 0.041, 0.059, 0.071, 0.081]  # 0.020 has no partner; 0.071 is stray
    pairs = []
    for t_left, t_right in zip(left, right):
        pairs += pairer.add_left(_frame(t_left))
        pairs += pairer.add_right(_frame(t_right))
    pairer.flush()
    assert [(p.left.timestamp, p.right.timestamp) for p in pairs] == [
        (0.0, 0.002), (0.04, 0.041), (0.06, 0.059), (0.08, 0.081)]
    assert (pairer.paired, pairer.unpaired_left, pairer.unpaired_right) == (4, 1, 1)
    assert pairs[0].timestamp == pytest.approx(0.001)


def test_stereo_pairs_over_two_sources_with_a_lost_frame():
    left, right = src.QueueSource(timeout_s=0.0), src.QueueSource(timeout_s=0.0, maxsize=20)
    for i in range(6):
        left.push(np.zeros((1, 1)), timestamp=0.02 * i)
    for i in (0, 1, 3, 4, 5):  # frame 2 of the right camera is lost
        right.push(np.zeros((1, 1)), timestamp=0.02 * i + 0.001)
    for s in (left, right):
        s.finish()
    pairer = src.StereoPairer(0.004)
    pairs = list(src.stereo_pairs(left, right, pairer))
    assert [round(p.left.timestamp, 3) for p in pairs] == [0.0, 0.02, 0.06, 0.08, 0.1]
    assert (pairer.paired, pairer.unpaired_left, pairer.unpaired_right) == (5, 1, 0)


def test_pairing_tolerance_must_be_positive():
    with pytest.raises(UserError, match="must be positive"):
        src.StereoPairer(0.0)


def test_pairing_by_capture_time_survives_late_reads_and_a_lost_frame():
    """The left camera's frames arrive in bursts, up to 28 frames late, and its frame 7 is lost:
    every pair is still (k, k), and frame 7 is one dropout, not a shift of the pairs after it."""
    rng = np.random.default_rng(3)
    period = 0.02
    left = [_frame(100 + period * k + 0.0004, k) for k in range(60) if k != 7]
    right = [_frame(100 + period * k, k) for k in range(60)]
    arrivals = []  # (arrival time, side, frame); each camera delivers its frames in order
    arrived = 0.0
    for frame in left:
        late = 0.56 if frame.index == 20 else rng.uniform(0.0, 0.03)
        arrived = max(arrived, frame.timestamp + late)
        arrivals.append((arrived, "left", frame))
    arrivals += [(f.timestamp + 0.001, "right", f) for f in right]
    arrivals.sort(key=lambda a: a[0])
    assert max(t - f.timestamp for t, side, f in arrivals if side == "left") >= 0.56
    pairer = src.StereoPairer(0.005)
    pairs = []
    for _, side, frame in arrivals:
        pairs += (pairer.add_left if side == "left" else pairer.add_right)(frame)
    pairer.flush()
    assert [(p.left.index, p.right.index) for p in pairs] == [(k, k) for k in range(60) if k != 7]
    assert (pairer.paired, pairer.unpaired_left, pairer.unpaired_right) == (59, 0, 1)


def test_a_silent_camera_leaves_at_most_max_waiting_frames():
    pairer = src.StereoPairer(0.005, max_waiting=4)
    for k in range(10):
        assert pairer.add_left(_frame(0.02 * k, k)) == []
    assert len(pairer.left) == 4 and pairer.unpaired_left == 6


def test_a_paused_recording_holds_only_the_frames_not_yet_due(tmp_path):
    fake = FakeTime()
    source = src.ImageFolderSource(_folder(tmp_path, 4), clock=fake.clock, sleep=fake.sleep)
    playback = source.playback
    assert source.read().timestamp == 100.0
    fake.now += 0.03  # frame 1 (due at 100.02) is waiting when the pause begins
    playback.pause()

    resumed = []

    def sleep(seconds):  # the recording is resumed after a second of pause
        fake.sleep(seconds)
        if fake.now >= 101.03 and not resumed:
            resumed.append(fake.now)
            playback.resume()

    playback._sleep = sleep
    assert source.read().timestamp == pytest.approx(100.02)  # captured before the pause
    assert resumed == []
    frame = source.read()
    paused = resumed[0] - 100.03
    assert paused >= 1.0 and frame.timestamp == pytest.approx(100.04 + paused)  # held
    assert fake.now == pytest.approx(frame.timestamp)
    assert source.read().timestamp == pytest.approx(100.06 + paused)
