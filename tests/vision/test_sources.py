"""Camera sources with an injected clock, and stereo pairing by timestamp."""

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


def _frame(t: float, index: int = 0) -> src.Frame:
    return src.Frame(np.zeros((2, 2), np.uint8), t, index)


def test_image_folder_replays_in_name_order_with_the_clock():
    folder = chessboard_dir()
    with src.ImageFolderSource(folder, "left*.jpg", clock=FakeClock(step=0.02)) as source:
        frames = list(source)
    assert [f.index for f in frames] == list(range(14))
    assert np.allclose(np.diff([f.timestamp for f in frames]), 0.02)
    assert frames[0].image.shape == (480, 640)
    assert [p.name for p in source.paths][:2] == ["left01.jpg", "left02.jpg"]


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
    with src.VideoCaptureSource(str(path), clock=FakeClock(step=0.5)) as source:
        frames = list(source)
    assert len(frames) == 5
    assert frames[0].image.shape == (48, 64, 3)
    assert [f.timestamp for f in frames] == pytest.approx([100.5, 101.0, 101.5, 102.0, 102.5])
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
            yield types.SimpleNamespace(payload=types.SimpleNamespace(components=[part]))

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
    with src.GenICamSource(cti, serial="02-2131A", clock=FakeClock()) as camera:
        frame = camera.read()
        assert camera.read() is None  # a fetch timeout is "no frame now"
    assert frame.image.shape == (3, 4) and frame.image[2, 3] == 11
    assert frame.timestamp == pytest.approx(100.02)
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
