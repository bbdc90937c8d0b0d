"""The virtual rig as a process: serve it (``ballbal virtual-rig``) or start and control it.

:func:`serve_virtual_rig` builds the rig's sockets, camera link and :class:`VirtualRig`, prints
one ready line and runs until stopped::

    virtual rig ready fri_port=49939 client_port=49938 camera_link=ballbal-rig-812 control_port=40211 t0=5123.456789 pid=812

In lockstep (:mod:`ballbal.rig.virtual.lockstep`) the cameras render in the rig's process, the rig
runs on the :class:`~ballbal.rig.virtual.lockstep.LockstepClock` named by ``clock`` (or its own,
then named in the ready line, ``clock=...``), and ``t0`` is 0.

:func:`start_virtual_rig` runs ``python -m ballbal virtual-rig`` as a child process, waits for
that line and returns a :class:`VirtualRigHandle` (ports, link name, ``control(...)``,
``stop()``; a context manager). The child watches its parent and stops when the parent dies,
or when its ``duration`` elapses, so it never outlives the run that started it. A rig whose
parent died ends quietly (exit status 0): its output went to the parent, and nothing reads it
any more. A rig started for a parent (``parent_pid``) leaves Ctrl-C to that parent, which
stops it in order; SIGTERM stops it at once.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ballbal.config import Experiment
from ballbal.errors import UserError
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.rig.virtual.rig import VirtualRig, VirtualRigSettings
from ballbal.vision.calib_file import load_stereo_rig

READY = "virtual rig ready"
LOOPBACK = "127.0.0.1"


def serve_virtual_rig(experiment: Experiment, settings: VirtualRigSettings, *, fri_port: int = 49939,
                      client_port: int = 49938, camera_link: str | None = None,
                      control_port: int = 0, duration: float = 3600.0,
                      parent_pid: int | None = None,
                      calibration: Path = VIRTUAL_RIG_CALIBRATION, lockstep: bool = False,
                      clock: str | None = None) -> dict[str, Any]:
    """Run the virtual rig in this process until stopped; returns the final status.
    ``lockstep``: on a virtual clock (the module docstring), the one named ``clock`` if given.

    Raises :class:`UserError` for a busy port, an existing camera link or a bad calibration,
    :class:`ConfigError` for camera timing out of range (:meth:`VirtualRigSettings.following`).
    """
    from ballbal.rig.virtual.camera_process import CameraProcess
    from ballbal.robot.transport import UdpTransport

    if not duration > 0:
        raise UserError(f"--duration: {duration} s; must be > 0")
    if clock is not None and not lockstep:
        raise UserError("--clock: only with --lockstep")
    settings = settings.following(experiment)  # the cameras' rate and true latency
    name = camera_link or f"ballbal-rig-{os.getpid()}"
    try:
        transport = UdpTransport((LOOPBACK, fri_port), peer=(LOOPBACK, client_port),
                                 reply_to_sender=False)
    except OSError as error:
        raise UserError(f"--fri-port: {error}") from None
    control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        control.bind((LOOPBACK, control_port))
    except OSError as error:
        transport.close()
        control.close()
        raise UserError(f"--control-port: {error}") from None
    parent = os.getppid() if parent_pid is None else parent_pid
    params = experiment.plant_params  # the true ball (disturbances.mismatch)
    cameras = {"settings": dataclasses.asdict(settings), "link": name,
               "calibration": str(calibration), "radius": params.ball.radius,
               "pivot_depth": params.plate.pivot_depth, "ball": dataclasses.asdict(params.ball),
               "plate": dataclasses.asdict(params.plate)}
    virtual_clock = None
    try:
        stereo = load_stereo_rig(calibration)  # a bad file is a one-line error here
        if lockstep:
            virtual_clock = _lockstep_clock(clock)
            stop = threading.Event()
            rig = VirtualRig(experiment, settings, transport,
                             _lockstep_cameras(settings, stereo, params, name, virtual_clock,
                                               stop),
                             lockstep=virtual_clock, stop_event=stop)
        else:
            rig = VirtualRig(experiment, settings, transport,
                             lambda block: CameraProcess({**cameras, "snapshot": block}))

        def ready(r: VirtualRig) -> None:
            named = f" clock={virtual_clock.name}" if virtual_clock is not None else ""
            print(f"{READY} fri_port={transport.local_address[1]} client_port={client_port} "
                  f"camera_link={name} control_port={control.getsockname()[1]} "
                  f"t0={r.t0:.6f} pid={os.getpid()}{named}", flush=True)

        stop = lambda *_: rig.stop_event.set()  # noqa: E731
        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop if parent_pid is None else signal.SIG_IGN)
        result = rig.run(duration, control, parent, on_ready=ready)
        if result["reason"] == "parent died":
            _silence_output()
        return result
    finally:
        transport.close()
        control.close()
        if virtual_clock is not None:
            virtual_clock.close()


def _lockstep_clock(name: str | None) -> Any:
    """The lockstep clock named ``name`` (attached), or a new one (UserError if not there)."""
    from ballbal.rig.virtual.lockstep import LockstepClock

    try:
        return LockstepClock(name)
    except FileNotFoundError:
        raise UserError(f"--clock: no lockstep clock {name!r}") from None


def _lockstep_cameras(settings: VirtualRigSettings, stereo: Any, params: Any, link: str,
                      clock: Any, stop: threading.Event) -> Any:
    """The factory of a lockstep rig's cameras: a CameraRig in this process on the link
    ``link`` and the virtual ``clock``, ticked by the KRC thread."""
    from ballbal.rig.virtual.camera_link import CameraLinkWriter
    from ballbal.rig.virtual.cameras import CameraRig, CameraSettings, LockstepCameras
    from ballbal.rig.virtual.lockstep import STEP_TIMEOUT

    def cameras(_block: str) -> LockstepCameras:
        try:
            writer = CameraLinkWriter(link, clock=clock.now)
        except FileExistsError:
            raise UserError(f"camera link {link!r} exists already (another rig runs, or a "
                            f"killed one left /dev/shm/{link}: remove it)") from None
        try:
            rig = CameraRig(CameraSettings.from_mapping(dataclasses.asdict(settings)), stereo,
                            params.ball.radius, params.plate.pivot_depth, writer, lambda: None,
                            clock=clock.now)
        except BaseException:
            writer.close()
            raise
        return LockstepCameras(rig, stop, STEP_TIMEOUT)

    return cameras


def _silence_output() -> None:
    """Point stdout and stderr at the null device: the parent that read them is gone, and a
    write into its closed pipe would fail (a traceback nobody reads, and exit status 1)."""
    null = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # the pipe is broken, or the stream closed
            pass
        os.dup2(null, stream.fileno())
    os.close(null)


def _experiment_file(experiment: str | Path | Experiment | None, folder: Path) -> Path | None:
    """A file the child can load: the path given, or the parts of an Experiment it needs."""
    if experiment is None or isinstance(experiment, (str, Path)):
        return None if experiment is None else Path(experiment)
    doc = {"name": experiment.name,
           "ball": {k: getattr(experiment.ball, k) for k in ("radius", "mass", "inertia")},
           "plate": dataclasses.asdict(experiment.plate),
           "robot": {"poles": list(experiment.robot.poles),
                     "axis_poles": {k: list(v) for k, v in experiment.robot.axis_poles.items()}},
           **{key: experiment.to_dict()[key] for key in ("delay", "disturbances")}}
    path = folder / "experiment.yaml"
    path.write_text(json.dumps(doc))  # JSON is YAML
    return path


class VirtualRigHandle:
    """A running virtual-rig process (from :func:`start_virtual_rig`).

    Attributes
    ----------
    fri_port : UDP port of the simulated KRC on 127.0.0.1.
    client_port : the FRI client's port the KRC sends to.
    camera_link_name : name for :class:`~ballbal.rig.virtual.camera_link.CameraLinkReader`.
    control_port : UDP port of the control socket.
    t0 : the rig's time zero (``time.monotonic()``; 0 in lockstep); scheduled faults count
        from it.
    pid : the process id.
    clock : the name of the lockstep clock, or None (real time).
    """

    def __init__(self, process: subprocess.Popen, info: dict[str, str], output, tmp,
                 pump: threading.Thread | None = None) -> None:
        self.process, self._output, self._tmp, self._pump = process, output, tmp, pump
        self.fri_port = int(info["fri_port"])
        self.client_port = int(info["client_port"])
        self.camera_link_name = info["camera_link"]
        self.control_port = int(info["control_port"])
        self.t0 = float(info["t0"])
        self.pid = int(info["pid"])
        self.clock = info.get("clock")

    @property
    def output(self) -> list[str]:
        """Lines the rig printed (stdout and stderr) so far; all of them once it has exited
        (its last lines are still on their way through the pipe when its exit is seen)."""
        if self._pump is not None and self.process.poll() is not None:
            self._pump.join(timeout=5.0)
        return list(self._output)

    def control(self, message: dict[str, Any], timeout: float = 2.0) -> dict[str, Any]:
        """Send one command (see :mod:`ballbal.rig.virtual.rig`) and return the rig's answer."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(timeout)
            sock.sendto((json.dumps(message) + "\n").encode(), (LOOPBACK, self.control_port))
            try:
                data = sock.recv(1 << 20)
            except (TimeoutError, socket.timeout):
                raise TimeoutError(f"the virtual rig (pid {self.pid}) did not answer "
                                   f"{message!r} within {timeout} s") from None
        return json.loads(data.decode().splitlines()[0])

    def status(self) -> dict[str, Any]:
        """Time, ball, KRC state, counters and KRC cycle jitter."""
        return self.control({"status": True})

    def stop(self, timeout: float = 5.0) -> int:
        """Stop the rig (command, then SIGTERM, then SIGKILL); returns its exit code."""
        if self.process.poll() is None:
            try:
                self.control({"stop": True}, timeout=1.0)
            except (OSError, TimeoutError):
                self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return self.process.returncode

    def __enter__(self) -> VirtualRigHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _pump(stream, lines: collections.deque, ready: list, event: threading.Event) -> None:
    for line in stream:
        line = line.rstrip("\n")
        lines.append(line)
        if line.startswith(READY) and not ready:
            ready.append(line)
            event.set()
    event.set()


def start_virtual_rig(experiment: str | Path | Experiment | None = None,
                      settings: VirtualRigSettings = VirtualRigSettings(), *,
                      fri_port: int = 0, client_port: int = 49938,
                      camera_link: str | None = None, duration: float = 3600.0,
                      timeout: float = 60.0, python: str = sys.executable,
                      lockstep: bool = False, clock: str | None = None) -> VirtualRigHandle:
    """Start the virtual rig as a child process and wait until it is ready.

    Parameters
    ----------
    experiment : an experiment file, an :class:`Experiment` (its ball, plate and robot), or
        None for the default basketball experiment.
    settings : rates, latency and the fault schedule (a rate or latency left None follows
        the experiment: :meth:`VirtualRigSettings.following`).
    fri_port : the KRC's UDP port (0: any free one, see ``handle.fri_port``).
    client_port : the UDP port the FRI client listens on (the KRC sends there).
    camera_link : the link's name; None picks a unique one.
    duration : s after which the rig stops by itself (virtual s in lockstep).
    timeout : s to wait for the ready line.
    lockstep, clock : run in lockstep (:mod:`ballbal.rig.virtual.lockstep`) on the clock named
        ``clock`` (None: the rig's own, see ``handle.clock``).
    """
    tmp = tempfile.TemporaryDirectory(prefix="ballbal-rig-")
    path = _experiment_file(experiment, Path(tmp.name))
    name = camera_link or f"ballbal-rig-{os.getpid()}-{time.monotonic_ns() % 10**9}"
    command = [python, "-m", "ballbal", "virtual-rig", *([str(path)] if path else []),
               "--fri-port", str(fri_port), "--client-port", str(client_port),
               "--camera-link", name, "--control-port", "0", "--duration", str(duration),
               "--parent-pid", str(os.getpid()),
               "--settings-json", json.dumps(dataclasses.asdict(settings)),
               *(["--lockstep"] if lockstep else []), *(["--clock", clock] if clock else [])]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, bufsize=1)
    lines: collections.deque = collections.deque(maxlen=200)
    ready: list[str] = []
    event = threading.Event()
    pump = threading.Thread(target=_pump, args=(process.stdout, lines, ready, event),
                            daemon=True, name="virtual-rig-output")
    pump.start()
    if not event.wait(timeout) or not ready:
        process.kill()
        process.wait()
        tmp.cleanup()
        raise RuntimeError("the virtual rig did not get ready: " + " | ".join(list(lines)[-5:]))
    info = dict(item.split("=", 1) for item in ready[0][len(READY):].split())
    return VirtualRigHandle(process, info, lines, tmp, pump)
