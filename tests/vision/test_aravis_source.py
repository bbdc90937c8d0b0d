"""``aravis://`` camera sources against Aravis' fake GigE Vision camera on 127.0.0.1: frames
over the real protocol, Bayer RG8 at 659x493, the camera's own time stamps, the settings as the
camera reads them back, and the one-line errors (no such camera, no Aravis, a camera that stops).

Skipped, with the reason, where the fake camera's binary or PyGObject's Aravis is missing (CI
installs both where it can: ``.ci/run``).
"""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

import fake_gige
from ballbal.errors import UserError
from ballbal.vision import aravis_source as arv
from ballbal.vision.sources import open_source

WHY_NOT = fake_gige.missing()
needs_camera = pytest.mark.skipif(WHY_NOT is not None, reason=WHY_NOT or "")


@pytest.fixture
def camera():
    """A fake camera on 127.0.0.1 (its serial number), killed at teardown."""
    serial = "BB01"
    try:
        process = fake_gige.start(serial)
    except RuntimeError as error:
        pytest.skip(str(error))
    yield dict(serial=serial, id=fake_gige.device_id(serial), process=process)
    fake_gige.stop(process)


def _read(source, n: int) -> list:
    frames = [source.read() for _ in range(n)]
    assert all(f is not None for f in frames), "the camera stopped"
    return frames


@needs_camera
def test_frames_are_bayer_rg8_at_659x493_with_the_cameras_time_in_seconds(camera):
    with open_source(f"aravis://{camera['id']}") as source:  # the controller's 50 Hz
        frames = _read(source, 30)
    assert {(f.image.shape, f.image.dtype) for f in frames} == {((493, 659), np.dtype(np.uint8))}
    assert [f.index for f in frames] == list(range(30))
    periods = np.diff([f.timestamp for f in frames])
    assert periods.min() > 0  # increasing, and seconds: 20 ms apart, not 2e7 ns
    assert np.median(periods) == pytest.approx(0.02, rel=0.1)  # (the fake keeps host time)
    assert len({f.image.tobytes() for f in frames}) > 1  # a moving pattern, not one frame
    assert source.incomplete == 0


@needs_camera
def test_settings_reach_the_camera_and_are_read_back(camera):
    spec = f"aravis://{camera['id']}?exposure_us=3500&rate_hz=40"
    with arv.AravisSource(spec) as source:
        assert source.settings == {"pixel_format": "BayerRG8", "width_px": 659,
                                   "height_px": 493, "rate_hz": 40.0, "exposure_us": 3500.0}
        frames = _read(source, 25)
    periods = np.diff([f.timestamp for f in frames])
    assert np.median(periods) == pytest.approx(0.025, rel=0.15)  # 40 Hz, not 50
    Aravis, _ = arv.import_aravis()
    other = Aravis.Camera.new(camera["id"])  # a second connection reads the camera's registers
    assert other.get_exposure_time() == 3500.0 and other.get_frame_rate() == 40.0
    assert other.get_pixel_format_as_string() == "BayerRG8"
    assert (other.get_region().width, other.get_region().height) == (659, 493)


@needs_camera
def test_an_absent_camera_is_one_line_naming_the_cameras_there_are(camera):
    with pytest.raises(UserError) as caught:
        open_source("aravis://Aravis-Fake-NOPE")
    message = str(caught.value)
    assert message.startswith("aravis://Aravis-Fake-NOPE: no such camera; Aravis sees ")
    assert f"{camera['id']} (127.0.0.1)" in message and "\n" not in message


@needs_camera
def test_a_camera_killed_mid_stream_ends_the_source_within_its_timeout(camera):
    source = arv.AravisSource(f"aravis://{camera['id']}?timeout_s=0.5")
    _read(source, 5)
    camera["process"].kill()
    camera["process"].wait(timeout=10)
    reads: list = []

    def drain():
        while (frame := source.read()) is not None:
            reads.append(frame)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    reader.join(timeout=10)  # a bound for the test, not a measurement
    assert not reader.is_alive(), "read() hung after the camera stopped"
    assert len(reads) <= arv.N_BUFFERS  # the frames already on their way, then the end
    assert source.stopped == (f"aravis://{camera['id']}: no frame for 0.5 s: the camera stopped "
                              "(unplugged, powered off or its network link lost)")
    assert source.read() is None  # and it stays ended
    source.close()  # a camera already gone: no error


def test_the_source_string_and_its_settings():
    assert arv.parse_spec("aravis://Allied%20Vision-GC655C-1?exposure_us=4000&rate_hz=50") == \
        arv.AravisSpec("Allied Vision-GC655C-1", exposure_us=4000.0, rate_hz=50.0)
    assert arv.parse_spec("aravis://192.168.1.20") == arv.AravisSpec("192.168.1.20")
    for spec, message in (("aravis://", "no device id"),
                          ("aravis://cam?gain=2", "unknown setting 'gain'; allowed: exposure_us"),
                          ("aravis://cam?rate_hz=fast", "rate_hz='fast': must be a positive"),
                          ("aravis://cam?timeout_s=0", "timeout_s='0': must be a positive")):
        with pytest.raises(UserError, match=message):
            arv.parse_spec(spec)


def test_without_pygobject_the_error_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "gi", None)  # import gi -> ImportError
    with pytest.raises(UserError) as caught:
        open_source("aravis://cam")
    message = str(caught.value)
    assert "apt-get install gir1.2-aravis-0.8" in message
    assert "pip install 'ballbal[aravis]'" in message and "\n" not in message
