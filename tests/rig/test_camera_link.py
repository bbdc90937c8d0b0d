"""The camera link: round trip of known images and header, torn reads, timeouts, ring overrun."""

from __future__ import annotations

import os
import struct
import threading
import time

import numpy as np
import pytest

from ballbal.rig.virtual.camera_link import (CameraLinkReader, CameraLinkWriter, FrameFlag,
                                             StereoFrame)
from ballbal.vision.sources import StereoPair

H, W = 493, 659


def _name(tag: str) -> str:
    return f"ballbal-test-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**9}"


def _images(k: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    return (rng.integers(0, 256, (H, W), dtype=np.uint8),
            rng.integers(0, 256, (H, W), dtype=np.uint8))


@pytest.fixture
def link():
    writer = CameraLinkWriter(_name("rt"), n_slots=4)
    reader = CameraLinkReader(writer.name)
    yield writer, reader
    reader.close()
    writer.close()


def test_round_trip_images_header_and_truth(link):
    writer, reader = link
    left, right = _images(1)
    ball, pose = np.array([0.61, -0.02, 0.62]), np.array([0.6, 0.0, 0.5, 0.01, -0.02])
    t_capture = time.monotonic()
    published = writer.publish(7, t_capture, left, right, FrameFlag.OUTLIER, ball, pose)
    frame = reader.read(1.0)
    assert isinstance(frame, StereoFrame)
    assert frame.index == 7 and frame.capture_time == t_capture and frame.publish_time == published
    assert t_capture <= published <= time.monotonic()
    np.testing.assert_array_equal(frame.left.image, left)
    np.testing.assert_array_equal(frame.right.image, right)
    assert frame.left.timestamp == t_capture and frame.left.index == 7
    assert frame.flags == FrameFlag.OUTLIER
    np.testing.assert_array_equal(frame.ball_world, ball)
    np.testing.assert_array_equal(frame.plate_pose, pose)
    pair = frame.pair()
    assert isinstance(pair, StereoPair) and pair.timestamp == t_capture
    # a dropped camera and no ball
    writer.publish(8, t_capture + 0.02, left, None, FrameFlag.NO_BALL, None, pose)
    frame = reader.read(1.0)
    assert frame.right is None and frame.pair() is None and frame.ball_world is None
    assert frame.flags == FrameFlag.DROPPED_RIGHT | FrameFlag.NO_BALL
    np.testing.assert_array_equal(frame.left.image, left)
    # images are copies: overwriting the slots later does not change a frame read earlier
    for k in range(6):
        writer.publish(9 + k, 0.0, right, right)
    np.testing.assert_array_equal(frame.left.image, left)


def test_reader_times_out_and_wakes_on_notification(link):
    writer, reader = link
    t0 = time.monotonic()
    assert reader.read(0.05) is None
    assert 0.045 <= time.monotonic() - t0 < 0.2
    left, right = _images(2)
    timer = threading.Timer(0.05, lambda: writer.publish(0, time.monotonic(), left, right))
    t0 = time.monotonic()
    timer.start()
    frame = reader.read(2.0)
    woke = time.monotonic() - t0
    assert frame is not None and frame.index == 0
    assert 0.04 < woke < 0.1, f"woke after {woke * 1e3:.1f} ms"
    assert time.monotonic() - frame.publish_time < 0.05


def test_frames_in_order_and_overrun_counted(link):
    writer, reader = link
    left, right = _images(3)
    for k in range(3):
        writer.publish(k, float(k), left, right)
    assert [reader.read(0.1).index for _ in range(3)] == [0, 1, 2]
    for k in range(3, 13):  # 10 frames into a ring of 4: the reader keeps the newest 3
        writer.publish(k, float(k), left, right)
    got = [f.index for f in iter(lambda: reader.read(0.0), None)]
    assert got == [10, 11, 12] and reader.skipped == 7
    writer.publish(13, 13.0, left, right)
    writer.publish(14, 14.0, left, right)
    assert reader.latest().index == 14 and reader.skipped == 8


def test_slot_being_written_is_not_read(link):
    writer, reader = link
    left, right = _images(4)
    writer.publish(0, 0.0, left, right)
    # the writer starts frame 4 in slot 0 (seq odd) before frame 0 was read: frame 0 is gone
    struct.pack_into("<Q", writer._buf, 64, 2 * 4 + 1)
    assert reader.read(0.01) is None
    assert reader.read_count == 0


def test_torn_reads_are_rejected_under_a_racing_writer():
    """A writer racing through a 2-slot ring; every accepted frame is self-consistent."""
    writer = CameraLinkWriter(_name("race"), n_slots=2)
    reader = CameraLinkReader(writer.name)
    stop = threading.Event()
    planes = [np.full((H, W), k % 251, np.uint8) for k in range(251)]

    def write() -> None:
        k = 0
        while not stop.is_set():
            writer.publish(k, float(k), planes[k % 251], planes[k % 251])
            k += 1

    thread = threading.Thread(target=write, daemon=True)
    thread.start()
    accepted = 0
    try:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            frame = reader.latest()
            if frame is None:
                continue
            accepted += 1
            value = frame.index % 251
            assert frame.capture_time == float(frame.index)
            assert (frame.left.image == value).all() and (frame.right.image == value).all()
    finally:
        stop.set()
        thread.join()
        reader.close()
        writer.close()
    assert accepted > 10
    assert reader.torn + reader.skipped > 0, "the race never overlapped: test did not test"


def test_missing_link_and_duplicate_name():
    with pytest.raises(FileNotFoundError):
        CameraLinkReader(_name("missing"))
    with CameraLinkWriter(_name("dup")) as writer:
        with pytest.raises(FileExistsError):
            CameraLinkWriter(writer.name)
        with pytest.raises(ValueError, match="uint8"):
            writer.publish(0, 0.0, np.zeros((H, W), np.uint16), None)


def test_a_reader_acknowledges_what_it_is_done_with_and_reads_a_missing_slot_as_none():
    writer = CameraLinkWriter(_name("ack"), n_slots=4)
    assert writer.acknowledged == -1  # no reader yet
    reader = CameraLinkReader(writer.name)
    try:
        assert writer.acknowledged == 0 and writer.wait_acknowledged(0, 0.0)
        writer.publish(0, 1.0, *_images(0))
        writer.publish(1, 1.02, None, None, FrameFlag.MISSING)
        assert not writer.wait_acknowledged(1, 0.05)  # handed out is not done with
        assert reader.read(1.0).index == 0
        assert not writer.wait_acknowledged(1, 0.05)  # the step on it goes on
        assert reader.read(1.0) is None  # the missing slot, taken (not a time-out):
        assert reader.missing == 1 and writer.acknowledged == 1
        done = threading.Thread(target=reader.read, args=(0.2,))
        done.start()
        assert writer.wait_acknowledged(2, 1.0)  # the next read says the last step is over
        done.join()
        stop = threading.Event()
        stop.set()
        assert not writer.wait_acknowledged(3, 5.0, stop)  # a stop ends the wait
    finally:
        reader.close()
        writer.close()


def test_a_stalled_link_ends_a_read_with_one_line():
    from ballbal.errors import UserError

    with CameraLinkWriter(_name("stall"), n_slots=4) as writer:
        with CameraLinkReader(writer.name, clock=lambda: 0.0, stall_timeout=0.1) as reader:
            with pytest.raises(UserError, match="no frame for 0.1 s"):
                reader.read(1.0)  # a clock that stands (a stopped lockstep rig's) never times out
