"""A GigE Vision camera that streams one given image: Aravis' fake camera served from Python.

Aravis' fake GigE Vision camera (``ArvGvFakeCamera``, the one ``arv-fake-gv-camera-0.8``
runs) speaks the real protocol -- discovery and registers over GVCP, the stream over GVSP, on
UDP -- but streams a test pattern. Here it runs in this process and its pixels are replaced:
the fake camera asks a fill callback for each frame, and the callback copies the image into the
frame's buffer. The callback is set through ``ctypes`` (PyGObject frees a callback passed to
``set_fill_pattern`` when the call returns) and runs on the camera's own thread.

    python fake_gige_image.py ADDRESS SERIAL IMAGE.npy     (until killed)

IMAGE.npy: (height, width) uint8, the camera's raw Bayer RG8 frame at its region (659x493).
"""

from __future__ import annotations

import ctypes
import signal
import sys

import numpy as np

#: ``ArvFakeCameraFillPattern``: (buffer, user data, exposure time (us), gain, pixel format).
FILL_PATTERN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32,
                                ctypes.c_uint32, ctypes.c_uint32)


def serve(address: str, serial: str, image: np.ndarray) -> None:
    """Serve ``image`` as the fake camera ``serial`` on ``address`` until a signal ends it."""
    from ballbal.vision.aravis_source import import_aravis

    aravis, _ = import_aravis()
    image = np.ascontiguousarray(image, dtype=np.uint8)
    library = ctypes.CDLL("libaravis-0.8.so.0")
    library.arv_buffer_get_data.restype = ctypes.c_void_p
    library.arv_buffer_get_data.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_size_t)]
    library.arv_fake_camera_set_fill_pattern.argtypes = [ctypes.c_void_p, FILL_PATTERN,
                                                         ctypes.c_void_p]

    @FILL_PATTERN
    def fill(buffer, _data, _exposure, _gain, _pixel_format):
        size = ctypes.c_size_t()
        data = library.arv_buffer_get_data(buffer, ctypes.byref(size))
        if data:  # the frame's buffer holds the camera's region: at least the image
            ctypes.memmove(data, image.ctypes.data, image.size)

    camera = aravis.GvFakeCamera.new_full(address, serial, None)
    if not camera.is_running():
        raise SystemExit(f"fake camera {serial}: cannot listen on {address}")
    # a GObject's hash is its C pointer (PyGObject)
    library.arv_fake_camera_set_fill_pattern(hash(camera.get_fake_camera()), fill, None)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        signal.pause()


if __name__ == "__main__":
    serve(sys.argv[1], sys.argv[2], np.load(sys.argv[3]))
