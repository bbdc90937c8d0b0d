"""GigE Vision (and USB3 Vision) cameras through Aravis: the ``aravis://`` camera sources.

The rig's cameras (Prosilica GC655C) are GigE Vision cameras. Aravis is the free library that
speaks their protocol (GVCP for control, GVSP for the stream) without a vendor's GenTL
producer; ballbal reads it through PyGObject (``gi.repository.Aravis``). Both are optional:
the Debian packages ``gir1.2-aravis-0.8`` (the library's introspection data) and
``pip install 'ballbal[aravis]'`` (PyGObject, built against ``libgirepository1.0-dev``,
``libcairo2-dev`` and ``pkg-config``), imported only when an ``aravis://`` source is opened.

A source string names the camera by the device id Aravis gives it (``arv-tool-0.8`` lists
them: ``Vendor-Model-Serial``, the serial number or the camera's IP address) and may carry
settings as a query, e.g. ``aravis://Allied%20Vision-GC655C-02-1234?exposure_us=4000&rate_hz=50``
(a percent-escaped id; see :data:`OPTIONS`). Opening sets the camera to what the loop expects:
Bayer RG8, 659x493 from the sensor's top left (the GC655C's full sensor), the frame rate
(``rate_hz``, else the controller's rate) and the exposure (``exposure_us``, else the camera's
own); a camera that will not take them is a one-line :class:`~ballbal.errors.UserError` saying
what it gives instead, as is an id Aravis does not see (the ids it sees are listed).

Frames carry the camera's own time stamp (the buffer's, ns) mapped onto the monotonic clock
(:class:`~ballbal.vision.sources.DeviceClock`): the capture time the delay compensation needs,
never the time of the read. A frame whose transfer broke (missing packets) is dropped and
counted (``incomplete``); when no whole frame comes for ``timeout_s`` the camera has stopped
(unplugged, powered off, its link lost): :meth:`AravisSource.read` gives None, as every source
does at its end, so the loop steps without frames and the supervisor's lost-vision path runs;
``stopped`` then says why in one line.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from urllib.parse import parse_qsl, unquote

import numpy as np

from ballbal.errors import UserError
from ballbal.vision.sources import FRAME_RATE_HZ, Clock, DeviceClock, Frame, FrameSource

SCHEME = "aravis://"
#: The rig's image: the GC655C's full sensor, raw Bayer (RGGB), one byte a pixel.
PIXEL_FORMAT = "BayerRG8"
WIDTH_PX, HEIGHT_PX = 659, 493
#: The settings a source string may carry: name -> what it is.
OPTIONS = {"exposure_us": "exposure time, microseconds",
           "rate_hz": "frame rate, Hz (default: the controller's)",
           "timeout_s": "s without a whole frame after which the camera counts as stopped"}
INSTALL = ("aravis:// cameras need Aravis and PyGObject: apt-get install gir1.2-aravis-0.8 "
           "libgirepository1.0-dev libcairo2-dev pkg-config (Debian/Ubuntu), then "
           "pip install 'ballbal[aravis]'")
#: Buffers queued for the stream: a third of a second at 50 Hz for the reader to fall behind.
N_BUFFERS = 16


@dataclass(frozen=True)
class AravisSpec:
    """An ``aravis://`` source string, parsed: the device id and the settings (None: the
    camera's own, or for ``rate_hz`` the controller's)."""

    device_id: str
    exposure_us: float | None = None
    rate_hz: float | None = None
    timeout_s: float = 1.0


def is_aravis_spec(spec: str) -> bool:
    return spec.startswith(SCHEME)


def parse_spec(spec: str) -> AravisSpec:
    """``aravis://<device id>[?name=value&...]`` -> :class:`AravisSpec` (one-line UserError
    for an empty id, an unknown setting or a value that is not a positive number)."""
    if not is_aravis_spec(spec):
        raise UserError(f"{spec!r}: not an {SCHEME}<device id> source")
    device, _, query = spec[len(SCHEME):].partition("?")
    device_id = unquote(device)
    if not device_id:
        raise UserError(f"{spec!r}: no device id after {SCHEME} (arv-tool-0.8 lists them)")
    values: dict[str, float] = {}
    for name, text in parse_qsl(query, keep_blank_values=True):
        if name not in OPTIONS:
            raise UserError(f"{spec!r}: unknown setting {name!r}; allowed: "
                            + ", ".join(f"{k} ({v})" for k, v in OPTIONS.items()))
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{spec!r}: {name}={text!r}: must be a positive number")
        values[name] = value
    return AravisSpec(device_id, **values)


def import_aravis():
    """The ``Aravis`` and ``GLib`` modules of PyGObject, or a UserError saying how to
    install them."""
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis, GLib
    except (ImportError, ValueError):  # no PyGObject; no Aravis typelib (ValueError)
        raise UserError(INSTALL) from None
    return Aravis, GLib


def device_ids() -> list[str]:
    """The ids of the cameras Aravis finds now, each with its address, e.g.
    ``'Aravis-Fake-GV01 (127.0.0.1)'``."""
    Aravis, _ = import_aravis()
    Aravis.update_device_list()
    return [f"{Aravis.get_device_id(k)} ({Aravis.get_device_address(k)})"
            for k in range(Aravis.get_n_devices())]


class AravisSource(FrameSource):
    """A GigE Vision / USB3 Vision camera through Aravis (see the module docstring).

    Parameters
    ----------
    spec : an ``aravis://`` source string, or an :class:`AravisSpec`.
    rate_hz : the frame rate, Hz, where ``spec`` gives none (the controller's rate).
    clock : the monotonic clock the capture times are mapped onto.

    ``settings`` holds what the camera reports after opening: ``pixel_format``, ``width_px``,
    ``height_px``, ``rate_hz``, ``exposure_us`` (None where it has no such feature).
    """

    def __init__(self, spec: str | AravisSpec, rate_hz: float = FRAME_RATE_HZ,
                 clock: Clock = time.monotonic) -> None:
        super().__init__(clock)
        self.spec = parse_spec(spec) if isinstance(spec, str) else spec
        self.name = f"{SCHEME}{self.spec.device_id}"
        Aravis, GLib = import_aravis()
        self._GLib = GLib
        try:
            self._camera = Aravis.Camera.new(self.spec.device_id)
        except GLib.Error:
            seen = device_ids()
            raise UserError(f"{self.name}: no such camera; Aravis sees "
                            + (", ".join(seen) if seen else "none (is it powered, on this "
                               "subnet, the firewall open for UDP?)")) from None
        self._stream = None
        try:
            self.settings = self._configure(rate_hz)
            self._stream = self._camera.create_stream(None, None)
            payload = self._camera.get_payload()
            for _ in range(N_BUFFERS):
                self._stream.push_buffer(Aravis.Buffer.new_allocate(payload))
            self._camera.set_acquisition_mode(Aravis.AcquisitionMode.CONTINUOUS)
            self._camera.start_acquisition()
        except GLib.Error as error:
            self._camera = self._stream = None
            raise UserError(f"{self.name}: {error.message}") from None
        self._success = Aravis.BufferStatus.SUCCESS
        self._device_clock = DeviceClock()
        self.incomplete = 0  # frames whose transfer broke, dropped
        self.stopped: str | None = None  # why the camera counts as stopped, once it does

    def _configure(self, default_rate_hz: float) -> dict[str, object]:
        """Bayer RG8 at 659x493, the frame rate and the exposure; what the camera reports."""
        camera, spec = self._camera, self.spec
        formats = list(camera.dup_available_pixel_formats_as_strings() or [])
        if PIXEL_FORMAT not in formats:
            raise UserError(f"{self.name}: no {PIXEL_FORMAT} pixel format; the camera gives "
                            f"{', '.join(formats) or 'none'}")
        camera.set_pixel_format_from_string(PIXEL_FORMAT)
        width, height = camera.get_width_bounds(), camera.get_height_bounds()
        if not (width.min <= WIDTH_PX <= width.max and height.min <= HEIGHT_PX <= height.max):
            raise UserError(f"{self.name}: cannot give {WIDTH_PX}x{HEIGHT_PX} px; it gives "
                            f"widths {width.min}-{width.max}, heights {height.min}-{height.max}")
        camera.set_region(0, 0, WIDTH_PX, HEIGHT_PX)
        region = camera.get_region()
        if (region.width, region.height) != (WIDTH_PX, HEIGHT_PX):
            raise UserError(f"{self.name}: asked for {WIDTH_PX}x{HEIGHT_PX} px, the camera gives "
                            f"{region.width}x{region.height}")
        rate_hz = spec.rate_hz or default_rate_hz
        if camera.is_frame_rate_available():
            camera.set_frame_rate(rate_hz)
        elif spec.rate_hz is not None:
            raise UserError(f"{self.name}: rate_hz: the camera has no frame-rate setting")
        if spec.exposure_us is not None:
            if not camera.is_exposure_time_available():
                raise UserError(f"{self.name}: exposure_us: the camera has no exposure setting")
            camera.set_exposure_time(spec.exposure_us)
        return {"pixel_format": camera.get_pixel_format_as_string(),
                "width_px": region.width, "height_px": region.height,
                "rate_hz": camera.get_frame_rate() if camera.is_frame_rate_available() else None,
                "exposure_us": (camera.get_exposure_time()
                                if camera.is_exposure_time_available() else None)}

    def read(self) -> Frame | None:
        """The next whole frame, (493, 659) uint8 Bayer RG8, stamped with the camera's time; None
        once no whole frame came for ``timeout_s`` (the camera stopped: see ``stopped``)."""
        if self._stream is None or self.stopped is not None:
            return None
        deadline = self._clock() + self.spec.timeout_s
        while (left := deadline - self._clock()) > 0:
            buffer = self._stream.timeout_pop_buffer(max(1, int(left * 1e6)))
            if buffer is None:
                break
            try:
                if buffer.get_status() != self._success:
                    self.incomplete += 1
                    continue
                read_at = self._clock()
                camera_ns = buffer.get_timestamp()
                width, height = buffer.get_image_width(), buffer.get_image_height()
                image = np.frombuffer(buffer.get_data(), np.uint8,
                                      count=width * height).reshape(height, width).copy()
            finally:
                self._stream.push_buffer(buffer)
            stamp = (self._device_clock.capture_time(camera_ns * 1e-9, read_at) if camera_ns
                     else read_at)
            return self._frame(image, stamp)
        self.stopped = (f"{self.name}: no frame for {self.spec.timeout_s:g} s: the camera "
                        f"stopped (unplugged, powered off or its network link lost)")
        return None

    def close(self) -> None:
        """Stop the acquisition and release the camera. A camera that stopped is released in a
        thread of its own: its connection's farewell waits out the protocol's retries (7.5 s
        for the fake camera), and nothing needs to wait for that."""
        camera, stream = self._camera, self._stream
        self._camera = self._stream = None
        if camera is None:
            return
        if self.stopped is not None:
            held = [camera, stream]  # the thread's to drop, not this frame's
            del camera, stream
            threading.Thread(target=held.clear, daemon=True, name=f"release {self.name}").start()
            return
        try:
            camera.stop_acquisition()
        except self._GLib.Error:
            pass
