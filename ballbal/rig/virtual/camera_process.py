"""The virtual rig's camera process, seen from both sides of the process boundary.

:class:`CameraProcess` (in the rig's process) starts ``python -c`` :func:`camera_process_main`
with a JSON config, waits for its ready line and sends it commands; the process runs a
:class:`~ballbal.rig.virtual.cameras.CameraRig` on the shared snapshot block and the camera
link and answers JSON commands over UDP 127.0.0.1 (:func:`_serve`) until ``stop``, SIGTERM
or the death of its parent; it removes the camera link on each of these ways out. Ctrl-C is
its parent's (the rig's), which stops it in order.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from typing import Any

from ballbal.errors import UserError
from ballbal.rig.runtime import priority
from ballbal.rig.virtual.camera_link import CameraLinkWriter
from ballbal.rig.virtual.cameras import LOOPBACK, CameraRig, CameraSettings, SnapshotBlock
from ballbal.robot.realtime import request_priority

__all__ = ["CameraProcess", "camera_process_main"]


def camera_process_main() -> None:
    """Entry of the camera process: ``python -c ... '<JSON config>'`` (see CameraProcess)."""
    from ballbal.model.ball import ball_world_position
    from ballbal.model.params import BallParams, ModelParams, PlateParams
    from ballbal.vision.calib_file import load_stereo_rig

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    config = json.loads(sys.argv[1])
    settings = CameraSettings.from_mapping(config["settings"])
    sys.setswitchinterval(1e-3)
    params = ModelParams(ball=BallParams(**config["ball"]), plate=PlateParams(**config["plate"]))
    snapshots = SnapshotBlock(config["snapshot"],
                              lambda xy, pose: ball_world_position(xy, pose, params))
    control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    control.bind((LOOPBACK, 0))
    try:
        link = CameraLinkWriter(config["link"])
    except FileExistsError:
        print(f"error: camera link {config['link']!r} exists already (another rig runs, or a "
              f"killed one left /dev/shm/{config['link']}: remove it)", flush=True)
        sys.exit(1)
    try:
        rig = CameraRig(settings, load_stereo_rig(config["calibration"]), config["radius"],
                        config["pivot_depth"], link, snapshots.read)
        signal.signal(signal.SIGTERM, lambda *_: rig.stop_event.set())
        print(f"cameras ready control_port={control.getsockname()[1]}", flush=True)
        # this (control) thread shares the lock with the publisher and the renderer
        request_priority(None, realtime=priority.CAMERA_SERVICE)
        _serve(rig, control, int(config["parent_pid"]))
    finally:
        link.close()
        snapshots.close()
        control.close()


def _serve(rig: CameraRig, control: socket.socket, parent_pid: int) -> None:
    """Answer commands until ``stop`` or the parent's death."""
    control.settimeout(0.1)
    threads: list[threading.Thread] = []
    while not rig.stop_event.is_set():
        if os.getppid() != parent_pid:
            break
        try:
            data, address = control.recvfrom(65536)
        except (TimeoutError, socket.timeout):
            continue
        message = json.loads(data)
        if "start" in message:
            threads = rig.start(float(message["start"]))
            answer = {"ok": True}
        elif message.get("stop"):
            rig.stop_event.set()
            answer = {"ok": True}
        else:
            answer = rig.command(message)
        control.sendto(json.dumps(answer).encode(), address)
    rig.stop_event.set()
    for thread in threads:
        thread.join(timeout=2.0)


class CameraProcess:
    """The camera process, seen from the rig's process: start, command, stop.

    Parameters
    ----------
    config : what :func:`camera_process_main` needs: ``settings`` (mapping), ``snapshot``
        (block name), ``link`` (camera link name), ``calibration`` (path), ``radius``,
        ``pivot_depth``, and the ball's and the plate's parameters ``ball``, ``plate``
        (mappings of :class:`~ballbal.model.params.BallParams` and ``PlateParams``).
    timeout : s to wait for the process to be ready.
    """

    def __init__(self, config: dict[str, Any], timeout: float = 60.0) -> None:
        config = {**config, "parent_pid": os.getpid()}
        self.process = subprocess.Popen(
            [sys.executable, "-c", "from ballbal.rig.virtual.camera_process import "
                                   "camera_process_main; camera_process_main()",
             json.dumps(config)],
            stdout=subprocess.PIPE, text=True)
        self._lock = threading.Lock()
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(self.process.stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(timeout)
        text = line[0].strip() if line else ""
        if not text.startswith("cameras ready"):
            self.process.kill()
            self.process.wait()
            raise UserError(text.removeprefix("error: ") or "the camera process did not start")
        self.port = int(text.split("control_port=")[1])
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((LOOPBACK, 0))

    def command(self, message: dict[str, Any], timeout: float = 1.0) -> dict[str, Any]:
        """Send one command and return the answer."""
        with self._lock:
            self._socket.settimeout(timeout)
            self._socket.sendto(json.dumps(message).encode(), (LOOPBACK, self.port))
            try:
                return json.loads(self._socket.recv(65536))
            except (TimeoutError, socket.timeout):
                return {"ok": False, "error": "the camera process did not answer"}

    def stop(self, timeout: float = 3.0) -> None:
        """Stop the process (command, then kill)."""
        if self.process.poll() is None:
            self.command({"stop": True})
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._socket.close()
