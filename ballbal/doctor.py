"""``ballbal doctor``: what a lab gets wrong before a run, found before the run.

Each check is a function of what it looked at, returning one :class:`Check` (a name, a verdict
``ok`` / ``warn`` / ``FAIL``, what was found, the fix); the probes that look at the host (limits,
``/sys``, sockets, cameras, files) are apart, so a test hands a check what a probe would have
found. :func:`diagnose` runs them all for one :class:`DoctorRequest`; :func:`format_table`
prints them one line each.

What is checked, in order:

* the host: the Python version and ballbal's dependencies against the installed distribution's
  minimums; real-time scheduling (``SCHED_FIFO`` for the priorities of
  :mod:`ballbal.rig.runtime.priority`) and memory locking; the CPU frequency governor; the
  compiled-code cache (a cold one costs the first ``simulate`` about half a minute of compiling on 2 cores);
* the FRI link: the client's UDP port free, the route to the KRC (which address of this host
  the KRC must send to), one measurement packet from the KRC within ``krc_timeout`` s, decoded
  with :mod:`ballbal.robot.fri_protocol`: its source, version fields, cycle, state, quality
  and the robot's drives and strategy (the client's refusal reasons,
  :func:`~ballbal.robot.fri_records.command_refusal`);
* the cameras: each opens (:func:`~ballbal.vision.sources.open_stereo_sources`), its image size
  and frame rate (over ``camera_time`` s of frames, or a recording's capture times);
* the calibration: the virtual rig's named as such, its world frame, age, fit (RMS) and image
  size against the cameras'.

Only what ``ballbal run`` would refuse, or what keeps the robot from being commanded, is a
``FAIL``; what costs latency or accuracy is a ``warn``.
"""

from __future__ import annotations

import errno
import hashlib
import importlib.metadata
import math
import os
import re
import select
import socket
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

OK, WARN, FAIL = "ok", "warn", "FAIL"
VERDICTS = (OK, WARN, FAIL)
#: Days after which a calibration is old enough to be doubted (cameras bumped, refocused).
CALIBRATION_MAX_AGE_DAYS = 90
#: Relative deviation of a camera's frame rate from the controller's that is still fine.
FRAME_RATE_TOLERANCE = 0.1
#: What the lab's limits.conf needs for real-time threads and locked memory.
LIMITS_FIX = ("add '@realtime - rtprio 99' and '@realtime - memlock unlimited' to "
              "/etc/security/limits.conf, put yourself in group realtime, log in again "
              "(or run as root)")
_CAP_IPC_LOCK, _CAP_SYS_NICE = 14, 23
_OPENCV_DISTRIBUTIONS = ("opencv-python-headless", "opencv-python", "opencv-contrib-python",
                         "opencv-contrib-python-headless")


@dataclass(frozen=True)
class Check:
    """One line of the doctor's report.

    Attributes
    ----------
    name : what was checked (``"fri packet"``).
    verdict : ``"ok"``, ``"warn"`` or ``"FAIL"``.
    found : what was found, with its numbers.
    fix : what to do about it (empty when nothing is to be done).
    """

    name: str
    verdict: str
    found: str
    fix: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")


def failed(checks: Iterable[Check]) -> bool:
    """True if any check failed."""
    return any(check.verdict == FAIL for check in checks)


def format_table(checks: Iterable[Check]) -> str:
    """One line per check, names and verdicts in aligned columns, the fix after ``->``."""
    checks = list(checks)
    width = max((len(check.name) for check in checks), default=0)
    return "\n".join(f"{c.name:<{width}}  {c.verdict:<4}  {c.found}"
                     + (f"  -> {c.fix}" if c.fix else "") for c in checks)


# --- the host: Python and the dependencies -------------------------------------------------------

def _release(version: str) -> tuple[int, ...]:
    """The numeric release of a version string: ``"1.26.4rc1"`` -> (1, 26, 4)."""
    match = re.match(r"\d+(?:\.\d+)*", version.strip())
    return tuple(int(part) for part in match.group().split(".")) if match else ()


def python_check(version: tuple[int, ...], requires_python: str | None) -> Check:
    """The interpreter's ``version`` (``sys.version_info[:3]``) against the distribution's
    ``Requires-Python`` (``">=3.11"``; None: not known)."""
    found = ".".join(map(str, version))
    minimum = re.fullmatch(r"\s*>=\s*([\d.]+)\s*", requires_python or "")
    if minimum is None:
        return Check("python", OK, f"{found} (ballbal's minimum not known)")
    if version < _release(minimum.group(1)):
        return Check("python", FAIL, f"{found}; ballbal needs {requires_python}",
                     f"make a virtual environment with Python {requires_python.strip()[2:]} or "
                     "newer and install ballbal into it")
    return Check("python", OK, f"{found} ({requires_python})")


def dependencies_check(requirements: list[str] | None,
                       version_of: Callable[[str], str | None]) -> Check:
    """The installed versions of ballbal's dependencies against their minimums.

    Parameters
    ----------
    requirements : the distribution's ``Requires-Dist`` lines (``"numpy>=1.26"``; extras' lines
        are passed over), or None when ballbal is not installed as a distribution.
    version_of : the installed version of a distribution, or None if it is not installed.
    """
    if requirements is None:
        return Check("dependencies", WARN, "ballbal is not installed (run from its sources): "
                     "the minimum versions are not known", "pip install -e . in its folder")
    problems, versions = [], []
    for line in requirements:
        if "extra" in line.partition(";")[2]:
            continue
        match = re.match(r"\s*([A-Za-z0-9_.\-]+)\s*(?:\[[^\]]*\])?\s*(?:>=\s*([^,;\s]+))?", line)
        name, minimum = match.group(1), match.group(2)
        installed = version_of(name)
        if installed is None and name in _OPENCV_DISTRIBUTIONS:
            installed = next(filter(None, map(version_of, _OPENCV_DISTRIBUTIONS)), None)
        if installed is None:
            problems.append(f"{name} missing")
        elif minimum is not None and _release(installed) < _release(minimum):
            problems.append(f"{name} {installed} < {minimum}")
        else:
            versions.append(f"{name} {installed}")
    if problems:
        return Check("dependencies", FAIL, "; ".join(problems),
                     "pip install -e . (or pip install -U the packages named)")
    return Check("dependencies", OK, f"{len(versions)} at or above their minimums: "
                 + ", ".join(versions))


def installed_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def installed_requirements(distribution: str = "ballbal") -> tuple[list[str] | None, str | None]:
    """(``Requires-Dist`` lines, ``Requires-Python``) of the installed ``distribution``, or
    (None, None) when it is not installed."""
    try:
        return (importlib.metadata.requires(distribution) or [],
                importlib.metadata.metadata(distribution)["Requires-Python"])
    except importlib.metadata.PackageNotFoundError:
        return None, None


# --- the host: scheduling, memory, CPU frequency -------------------------------------------------

@dataclass(frozen=True)
class Privileges:
    """What the process may do for real time (see :func:`probe_privileges`).

    Attributes
    ----------
    fifo_permitted : a thread may go on SCHED_FIFO.
    rtprio_limit : the soft ``RLIMIT_RTPRIO`` (None: unlimited).
    capabilities : the effective capability bits (root: all).
    memlock_limit : the soft ``RLIMIT_MEMLOCK``, bytes (None: unlimited).
    """

    fifo_permitted: bool
    rtprio_limit: int | None
    capabilities: int
    memlock_limit: int | None

    def has(self, capability: int) -> bool:
        """True if the effective capability bit ``capability`` is set."""
        return bool(self.capabilities >> capability & 1)


def probe_privileges(status: Path = Path("/proc/self/status")) -> Privileges:
    """This process's :class:`Privileges` (the SCHED_FIFO grant tried in a throwaway thread)."""
    import resource

    from ballbal.robot.realtime import realtime_permitted

    def soft(limit: int) -> int | None:
        value = resource.getrlimit(limit)[0]
        return None if value == resource.RLIM_INFINITY else value

    try:
        match = re.search(r"^CapEff:\s*([0-9a-fA-F]+)", status.read_text(), re.MULTILINE)
        capabilities = int(match.group(1), 16) if match else 0
    except OSError:
        capabilities = 0
    return Privileges(realtime_permitted(), soft(resource.RLIMIT_RTPRIO), capabilities,
                      soft(resource.RLIMIT_MEMLOCK))


def realtime_check(privileges: Privileges) -> Check:
    """SCHED_FIFO for the rig's threads: the real rig's highest priority is the FRI thread's,
    the virtual rig's the simulated KRC's (:mod:`ballbal.rig.runtime.priority`)."""
    from ballbal.rig.runtime import priority

    if not privileges.fifo_permitted:
        return Check("real-time", WARN, "SCHED_FIFO not permitted: the FRI thread runs at normal "
                     "priority and answers late on a busy host (FRI quality below PERFECT)",
                     LIMITS_FIX)
    if privileges.has(_CAP_SYS_NICE) or privileges.rtprio_limit is None:
        return Check("real-time", OK, "SCHED_FIFO permitted at any priority ("
                     + ("CAP_SYS_NICE" if privileges.has(_CAP_SYS_NICE) else "rtprio unlimited")
                     + ")")
    limit = privileges.rtprio_limit
    if limit < priority.FRI:
        return Check("real-time", WARN, f"SCHED_FIFO up to priority {limit} only: the FRI "
                     f"thread's {priority.FRI} is refused", LIMITS_FIX)
    if limit < priority.KRC:
        return Check("real-time", WARN, f"SCHED_FIFO up to priority {limit}: enough for the "
                     f"real rig, not for the virtual rig's KRC ({priority.KRC})", LIMITS_FIX)
    return Check("real-time", OK, f"SCHED_FIFO permitted up to priority {limit} (rtprio limit)")


def memory_lock_check(privileges: Privileges) -> Check:
    """Whether the process may lock its memory in RAM (``RLIMIT_MEMLOCK``)."""
    limit = privileges.memlock_limit
    if limit is None or privileges.has(_CAP_IPC_LOCK):
        why = "unlimited" if limit is None else "CAP_IPC_LOCK"
        return Check("memory lock", OK, f"memory may be locked in RAM ({why})")
    return Check("memory lock", WARN, f"RLIMIT_MEMLOCK {limit / 2**20:g} MiB: the process's "
                 "memory cannot be locked in RAM, a page swapped out stalls the thread that "
                 "touches it next", LIMITS_FIX)


def read_governors(cpu_root: Path = Path("/sys/devices/system/cpu")) -> dict[str, str]:
    """CPU name -> its cpufreq scaling governor (empty where the kernel exposes none)."""
    governors = {}
    for path in sorted(cpu_root.glob("cpu*/cpufreq/scaling_governor")):
        try:
            governors[path.parent.parent.name] = path.read_text().strip()
        except OSError:
            continue
    return governors


def governor_check(governors: dict[str, str]) -> Check:
    """``performance`` on every CPU, else a warning (a CPU clocking up late stretches a cycle)."""
    if not governors:
        return Check("cpu governor", OK, "no cpufreq scaling governor exposed (a virtual machine "
                     "or a fixed clock): nothing to set")
    slow = {cpu: name for cpu, name in governors.items() if name != "performance"}
    if not slow:
        return Check("cpu governor", OK, f"performance on all {len(governors)} CPUs")
    names = sorted(set(slow.values()))
    return Check("cpu governor", WARN, f"{', '.join(names)} on {len(slow)} of {len(governors)} "
                 "CPUs: a CPU clocking up when the loop wakes stretches its cycle",
                 "sudo cpupower frequency-set -g performance (for the session)")


# --- the host: the compiled-code cache -----------------------------------------------------------

def compiled_cache_check(cache_dir: Path, package: Path, python_tag: str,
                         keyed_by_version: bool) -> Check:
    """The kernels cached for this install of ballbal in ``cache_dir`` (``NUMBA_CACHE_DIR``).

    The compiler keeps one folder per source folder, named ``<folder>_<sha1 of its path>``, and
    an index file per kernel, ``<module>.<function>-<line>.<python_tag>.nbi``; an index older
    than its module's source is stale (recompiled on first use).

    Parameters
    ----------
    cache_dir : the cache directory. package : ballbal's package folder.
    python_tag : ``"py311"`` for Python 3.11. keyed_by_version : ballbal named the directory
        after its compiled sources (False: the user's own ``NUMBA_CACHE_DIR``).
    """
    fresh = stale = 0
    folders = [package, *(p for p in package.rglob("*") if p.is_dir() and p.name != "__pycache__")]
    for folder in folders:
        path = os.path.abspath(folder)
        cached = cache_dir / f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}"
        for index in cached.glob(f"*.{python_tag}.nbi"):
            source = folder / f"{index.name.split('.')[0]}.py"
            if source.is_file() and index.stat().st_mtime >= source.stat().st_mtime:
                fresh += 1
            else:
                stale += 1
    where = str(cache_dir) + ("" if keyed_by_version else " (your NUMBA_CACHE_DIR, not keyed "
                              "by ballbal's version)")
    if not fresh:
        none = f"{stale} stale kernels only" if stale else "no kernels"
        return Check("compiled cache", WARN, f"cold: {none} for this version in {where}",
                     "the first simulate compiles for about half a minute, a run longer: run `ballbal "
                     "simulate` once before the session")
    if stale:
        return Check("compiled cache", WARN, f"{fresh} kernels cached, {stale} stale, in {where}",
                     "the stale ones are compiled again on first use (seconds each): run "
                     "`ballbal simulate` once before the session")
    return Check("compiled cache", OK, f"{fresh} kernels cached for this version in {where}")


def cache_location() -> tuple[Path, bool]:
    """(the compiled-code cache directory ballbal uses, whether ballbal named it after its
    sources; see ``ballbal/_numba.py``, which sets ``NUMBA_CACHE_DIR`` when first imported:
    imported here if no kernel module was yet)."""
    if "NUMBA_CACHE_DIR" not in os.environ:
        import ballbal._numba  # noqa: F401  (names the directory)
    cache_dir = Path(os.environ["NUMBA_CACHE_DIR"])
    named = re.fullmatch(r"[a-z]+-[0-9a-f]{16}-o\w+", cache_dir.name) is not None
    return cache_dir, named and cache_dir.parent.name == "ballbal"


# --- the FRI link --------------------------------------------------------------------------------

def open_fri_port(host: str, port: int) -> tuple[Check, socket.socket | None]:
    """Bind the FRI client's UDP ``host:port`` as the client would; (the check, the bound socket
    or None). The caller closes the socket."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as error:
        sock.close()
        if error.errno == errno.EADDRINUSE:
            return Check("fri port", FAIL, f"UDP {host}:{port} is in use", "another ballbal run, "
                         "virtual rig, virtual-krc or FRI client holds it: stop it (`ss -ulpn "
                         f"'sport = :{port}'` names it), or move rig.fri.client_port and the "
                         "KRC's FRISOCK together"), None
        if error.errno == errno.EADDRNOTAVAIL:
            return Check("fri port", FAIL, f"{host} is not an address of this host",
                         "set rig.fri.client_host to this PC's address on the KRC's network "
                         "(`ip -4 addr`)"), None
        return Check("fri port", FAIL, f"cannot bind UDP {host}:{port}: {error.strerror}",
                     "choose another rig.fri.client_port"), None
    bound = sock.getsockname()
    return Check("fri port", OK, f"UDP {bound[0]}:{bound[1]} free"), sock


def local_address_towards(host: str) -> str | None:
    """The address of this host its packets to ``host`` leave from (the routing table's
    answer; nothing is sent), or None without a route."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.connect((host, 9))
            return sock.getsockname()[0]
        except OSError:
            return None


def fri_route_check(krc_host: str, client_host: str, client_port: int,
                    local: str | None) -> Check:
    """Whether the KRC's packets can reach the client: ``local`` is the address of this host
    towards ``krc_host`` (:func:`local_address_towards`), the client binds ``client_host``."""
    if local is None:
        return Check("fri route", FAIL, f"no route from this host to {krc_host}",
                     f"check --krc-address, and that the interface to the KRC is up (`ip route "
                     f"get {krc_host}`)")
    if client_host not in ("0.0.0.0", local):
        return Check("fri route", FAIL, f"this host reaches {krc_host} from {local}, but the "
                     f"client binds {client_host}: the KRC's packets never reach it",
                     f"set rig.fri.client_host: {local} (or 0.0.0.0)")
    return Check("fri route", OK, f"this host reaches {krc_host} from {local}: the KRC must send "
                 f"to {local}:{client_port} (dlrrc.ini FRIHOST={local}, "
                 f"FRISOCK={client_port},0)")


@dataclass(frozen=True)
class Heard:
    """What came to the FRI port while the doctor listened.

    Attributes
    ----------
    data, source : the first datagram from the KRC's host and its (host, port); None if none.
    foreign : the source of the first datagram from any other host, or None.
    """

    data: bytes | None = None
    source: tuple[str, int] | None = None
    foreign: tuple[str, int] | None = None


def listen_for_krc(sock: socket.socket, krc_host: str, timeout: float,
                   clock: Callable[[], float] = time.monotonic) -> Heard:
    """Wait up to ``timeout`` s on ``sock`` for a datagram from ``krc_host``."""
    deadline = clock() + timeout
    foreign = None
    while (remaining := deadline - clock()) > 0:
        if not select.select([sock], [], [], remaining)[0]:
            break
        data, source = sock.recvfrom(65536)
        if source[0] == krc_host:
            return Heard(data, source, foreign)
        foreign = foreign or source
    return Heard(foreign=foreign)


def krc_checks(heard: Heard, krc_host: str, krc_port: int | None, client: str,
               timeout: float) -> list[Check]:
    """What the KRC's first datagram says (``client``: the ``host:port`` listened on)."""
    from ballbal.robot import fri_protocol as fp

    if heard.data is None:
        if heard.foreign is not None:
            other = f"{heard.foreign[0]}:{heard.foreign[1]}"
            return [Check("fri packet", FAIL, f"nothing from {krc_host} within {timeout:g} s; a "
                          f"datagram came from {other} instead", f"if {heard.foreign[0]} is the "
                          f"KRC, give --krc-address {heard.foreign[0]} (rig.fri.krc_host); else "
                          "stop what sends from it")]
        return [Check("fri packet", FAIL, f"no datagram on {client} within {timeout:g} s",
                      f"check the address (--krc-address {krc_host}: `ping {krc_host}`), the "
                      f"firewall (UDP {client.rpartition(':')[2]} in), and that the KRC sends to "
                      "this host and port (dlrrc.ini FRIHOST and FRISOCK, friOpen run by the KRL "
                      "program)")]
    source = f"{heard.source[0]}:{heard.source[1]}"
    try:
        packet = fp.decode_measurement(heard.data)
    except fp.RemoteProtocolError as error:
        fix = ("ballbal speaks FRI 1.x (KRC2, LWR 4): an FRI 2.x controller (Sunrise) or another "
               "program sends here" if error.field == "size" else
               "the KRC's FRI version or configuration differs from FRI 1.x's layout")
        return [Check("fri packet", FAIL, f"a {len(heard.data)}-byte datagram from {source} is "
                      f"not an FRI 1.x measurement packet ({error.field}: {error.message})", fix)]
    return [_packet_check(packet, heard, source, krc_port), _state_check(packet),
            _robot_check(packet)]


def _packet_check(packet, heard: Heard, source: str, krc_port: int | None) -> Check:
    head, intf = packet.head, packet.intf
    found = (f"from {source}: FRI 1.0 measurement packet (datagram id 0x{head.datagram_id:04x}, "
             f"{head.packet_size} bytes), cycle {1e3 * intf.desired_msr_sample_time:g} ms")
    if krc_port is not None and heard.source[1] != krc_port:
        return Check("fri packet", FAIL, f"{found}; not from rig.fri.krc_port {krc_port}: the "
                     "client drops it", f"set rig.fri.krc_port: {heard.source[1]} (or leave it "
                     "out: the first packet's port is taken)")
    from ballbal.robot.fri_records import ClientConfig

    longest = ClientConfig().max_sample_time
    if not 0 < intf.desired_cmd_sample_time <= longest:
        return Check("fri packet", FAIL, f"{found}; command cycle "
                     f"{1e3 * intf.desired_cmd_sample_time:g} ms, the client accepts up to "
                     f"{1e3 * longest:g} ms", "friOpen(2) in the KRL program")
    if heard.foreign is not None:
        return Check("fri packet", WARN, f"{found}; also a datagram from "
                     f"{heard.foreign[0]}:{heard.foreign[1]} (dropped by the client)",
                     "find what else sends to this port and stop it")
    return Check("fri packet", OK, found)


def _state_check(packet) -> Check:
    from ballbal.robot import fri_protocol as fp

    state, quality = fp.FriState(packet.intf.state), fp.FriQuality(packet.intf.quality)
    found = (f"{state.name}, quality {quality.name} (graded on the answers to the last 100 "
             f"packets; answer rate {packet.intf.answer_rate:.2f}, misses "
             f"{packet.intf.miss_counter})")
    if state == fp.FriState.CMD:
        return Check("fri state", WARN, found + ": already in command mode, another client "
                     "answers it", "stop the other FRI client, friStop on the KRC")
    return Check("fri state", OK, found + "; nothing answers during this check, `ballbal run` "
                 "waits for PERFECT before command mode")


def _robot_check(packet) -> Check:
    from ballbal.robot import fri_protocol as fp
    from ballbal.robot.fri_records import command_refusal

    robot = packet.robot
    control = (fp.FriControl(robot.control).name if robot.control in fp.FriControl._value2member_map_
               else str(robot.control))
    found = (f"drives {'on' if robot.power else 'off'} (power 0x{robot.power:02x}), strategy "
             f"{control}, drive error 0x{robot.error:04x}")
    reason, message = command_refusal(robot.power, robot.control, robot.error)
    if reason is not None:
        return Check("robot", FAIL, f"{found}: ballbal will not command it", message)
    return Check("robot", OK, found)


# --- the cameras ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraReading:
    """What one camera gave.

    Attributes
    ----------
    name : ``"left"`` or ``"right"``. spec : its source specification.
    size : (width, height) pixels of its first frame, or None: no frame.
    rate_hz : frames per second over the frames' capture times, or None (fewer than two, or
        a recording without capture times).
    frames : frames the rate was measured over (a recording: its images).
    timing : ``"measured"`` (frames read), ``"recorded"`` (a recording's capture times) or
        ``"untimed"`` (a recording without them, replayed at the controller's rate).
    """

    name: str
    spec: str
    size: tuple[int, int] | None
    rate_hz: float | None
    frames: int
    timing: str


def _rate(times: list[float]) -> float | None:
    span = times[-1] - times[0] if len(times) > 1 else 0.0
    return (len(times) - 1) / span if span > 0 else None


def read_camera(name: str, spec: str, source, duration: float,
                clock: Callable[[], float] = time.monotonic) -> CameraReading:
    """Read ``source`` (a :class:`~ballbal.vision.sources.FrameSource`) for ``duration`` s on
    ``clock``; a folder of images is measured on its recorded capture times instead."""
    from ballbal.vision.sources import ImageFolderSource, recorded_times

    first = source.read()
    size = None if first is None else (first.image.shape[1], first.image.shape[0])
    if isinstance(source, ImageFolderSource):
        times = [float(t) for t in recorded_times(source.paths, rate_hz=math.nan)]
        if any(map(math.isnan, times)):  # no times in the recording: the rate filled them in
            return CameraReading(name, spec, size, None, len(times), "untimed")
        return CameraReading(name, spec, size, _rate(times), len(times), "recorded")
    times = [] if first is None else [first.timestamp]
    end = clock() + duration
    while first is not None and clock() < end and (frame := source.read()) is not None:
        times.append(frame.timestamp)
    return CameraReading(name, spec, size, _rate(times), len(times), "measured")


def camera_check(reading: CameraReading, expected_rate_hz: float) -> Check:
    """A camera's image size and frame rate against the controller's rate."""
    name = f"camera {reading.name}"
    if reading.size is None:
        return Check(name, FAIL, f"{reading.spec}: opened, but gave no frame",
                     "is it streaming (trigger mode, another program holding it)?")
    found = f"{reading.spec}: {reading.size[0]}x{reading.size[1]}"
    if reading.timing == "untimed":
        return Check(name, OK, f"{found}, {reading.frames} images without capture times "
                     f"(replayed at the controller's {expected_rate_hz:g} Hz)")
    what = "recorded" if reading.timing == "recorded" else f"measured over {reading.frames} frames"
    if reading.rate_hz is None:
        return Check(name, WARN, f"{found}, frame rate unknown (one frame)",
                     "give a recording of more than one image, or check the camera streams")
    found += f", {reading.rate_hz:.1f} Hz ({what})"
    if abs(reading.rate_hz - expected_rate_hz) > FRAME_RATE_TOLERANCE * expected_rate_hz:
        return Check(name, WARN, f"{found}; the controller runs at {expected_rate_hz:g} Hz, one "
                     "frame per step", f"set the camera to {expected_rate_hz:g} Hz (or "
                     "controller.rate_hz to the camera's rate)")
    return Check(name, OK, found)


def camera_checks(left: str, right: str, expected_rate_hz: float, duration: float = 1.0,
                  clock: Callable[[], float] = time.monotonic
                  ) -> tuple[list[Check], tuple[int, int] | None]:
    """Open the two cameras as ``ballbal run --rig real`` does and read each; (the checks, the
    image size both give, or None)."""
    from ballbal.errors import UserError
    from ballbal.vision.sources import open_stereo_sources

    try:
        sources = open_stereo_sources(left, right, expected_rate_hz)
    except UserError as error:
        return [Check("cameras", FAIL, str(error), "give --camera-left and --camera-right that "
                      "open (a device index, a video file, a folder of images, "
                      "aravis://<device id> for a GigE Vision camera)")], None
    readings = []
    for name, spec, source in zip(("left", "right"), (left, right), sources):
        try:
            readings.append(read_camera(name, spec, source, duration, clock))
        except UserError as error:
            readings.append(CameraReading(name, f"{spec} ({error})", None, None, 0, "measured"))
        finally:
            source.close()
    checks = [camera_check(reading, expected_rate_hz) for reading in readings]
    sizes = {reading.size for reading in readings}
    if None in sizes:
        return checks, None
    if len(sizes) > 1:
        (lw, lh), (rw, rh) = readings[0].size, readings[1].size
        checks.append(Check("cameras", FAIL, f"left {lw}x{lh}, right {rw}x{rh}: one calibration "
                            "holds one image size", "set both cameras to one resolution"))
        return checks, None
    return checks, readings[0].size


# --- the calibration -----------------------------------------------------------------------------

def is_virtual_rig_calibration(path: Path, provenance: dict) -> bool:
    """The shipped virtual rig's calibration, or one written for a virtual rig."""
    from ballbal.packaged import VIRTUAL_RIG_CALIBRATION

    return (Path(path).resolve() == VIRTUAL_RIG_CALIBRATION.resolve()
            or "virtual rig" in str(provenance.get("command", "")))


def calibration_checks(path: Path, now: datetime, camera_size: tuple[int, int] | None,
                       real_rig: bool) -> list[Check]:
    """The stereo calibration at ``path``: loads, in the robot's frame, for a real or the
    virtual rig, its age at ``now`` (UTC), its RMS and its image size against ``camera_size``
    (the cameras', or None if none were read)."""
    from ballbal.errors import UserError
    from ballbal.vision.calib_file import load_calibration
    from ballbal.vision.calibration_checks import RMS_REFUSE_PX, RMS_WARN_PX

    try:
        calibration = load_calibration(path)
        calibration.stereo_pair(path)
    except UserError as error:
        return [Check("calibration", FAIL, str(error), "calibrate the cameras (`ballbal "
                      "calibrate intrinsics|stereo|system`) or name the file with --calibration")]
    width, height = calibration.image_size
    checks = []
    if is_virtual_rig_calibration(path, calibration.provenance):
        found = f"{path}: the virtual rig's calibration (its rendered cameras' exact models)"
        checks.append(Check("calibration", FAIL, found + ": not of the real cameras",
                            "give --calibration from `ballbal calibrate system`") if real_rig
                      else Check("calibration", OK, found))
    elif calibration.world_frame != "robot":
        checks.append(Check("calibration", FAIL, f"{path}: world frame "
                            f"{calibration.world_frame!r}, not the robot's",
                            "locate the cameras in the robot's frame: `ballbal calibrate system`"))
    else:
        checks.append(Check("calibration", OK, f"{path}: stereo, {width}x{height}, world frame "
                            "robot"))
        checks.append(_age_check(calibration.provenance, now))
        checks.append(_fit_check(calibration.errors, RMS_WARN_PX, RMS_REFUSE_PX))
    if camera_size is not None:
        if camera_size == (width, height):
            checks.append(Check("calibration size", OK, f"{width}x{height}, as the cameras give"))
        else:
            checks.append(Check("calibration size", FAIL, f"calibrated at {width}x{height}, the "
                                f"cameras give {camera_size[0]}x{camera_size[1]}",
                                "calibrate at the cameras' resolution (or set them to the "
                                "calibration's)"))
    return checks


def _age_check(provenance: dict, now: datetime) -> Check:
    try:
        created = datetime.fromisoformat(str(provenance["created_utc"]))
    except (KeyError, ValueError):
        return Check("calibration age", WARN, "no creation date (provenance.created_utc)",
                     "recalibrate if the cameras were moved or refocused since")
    if created.tzinfo is None:
        created = created.replace(tzinfo=timezone.utc)
    days = (now - created).total_seconds() / 86400.0
    found = f"made {created:%Y-%m-%d}, {days:.0f} days ago"
    if days > CALIBRATION_MAX_AGE_DAYS:
        return Check("calibration age", WARN, found + f" (over {CALIBRATION_MAX_AGE_DAYS})",
                     "recalibrate if the cameras were moved, bumped or refocused since")
    return Check("calibration age", OK, found)


def _fit_check(errors: dict, warn_px: float, refuse_px: float) -> Check:
    rms = {key: float(value) for key, value in errors.items()
           if key.endswith("_rms_px") and isinstance(value, (int, float))}
    if not rms:
        return Check("calibration fit", WARN, "no RMS recorded (errors.*_rms_px)",
                     "recalibrate with `ballbal calibrate`, which records the fit")
    found = ", ".join(f"{key.removesuffix('_rms_px')} {value:.2f} px" for key, value in rms.items())
    worst = max(rms.values())
    if worst > refuse_px:
        return Check("calibration fit", FAIL, f"RMS {found}: over {refuse_px:g} px",
                     "recalibrate: corners matched wrongly or a lens the model cannot describe")
    if worst > warn_px:
        return Check("calibration fit", WARN, f"RMS {found}: over {warn_px:g} px",
                     "recalibrate with more, sharper views covering the image")
    return Check("calibration fit", OK, f"RMS {found}")


# --- all of it -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class DoctorRequest:
    """What to check (the command's options over the experiment's ``rig:`` section).

    Attributes
    ----------
    client_host, client_port : the FRI client's UDP address (``rig.fri``).
    krc_host : the KRC's IPv4 address, or None: no KRC is listened for.
    krc_port : the KRC's UDP port, or None: any.
    camera_left, camera_right : camera sources, or None (the virtual rig's cameras).
    calibration : the stereo calibration file.
    frame_rate_hz : the controller's rate, which the cameras must keep.
    krc_timeout : s to wait for the KRC's packet. camera_time : s of frames per camera.
    """

    client_host: str
    client_port: int
    krc_host: str | None
    krc_port: int | None
    camera_left: str | None
    camera_right: str | None
    calibration: Path
    frame_rate_hz: float
    krc_timeout: float = 2.0
    camera_time: float = 1.0

    @property
    def real_rig(self) -> bool:
        """Cameras or a KRC off this host were named: the checks are for the real rig (a KRC on
        127.0.0.0/8 is ``ballbal virtual-krc``)."""
        import ipaddress

        return self.camera_left is not None or (
            self.krc_host is not None and not ipaddress.ip_address(self.krc_host).is_loopback)


def host_checks() -> list[Check]:
    """Python, dependencies, real-time, memory locking, CPU governor, compiled-code cache."""
    import ballbal

    requirements, requires_python = installed_requirements()
    privileges = probe_privileges()
    cache_dir, keyed = cache_location()
    return [python_check(tuple(sys.version_info[:3]), requires_python),
            dependencies_check(requirements, installed_version),
            realtime_check(privileges), memory_lock_check(privileges),
            governor_check(read_governors()),
            compiled_cache_check(cache_dir, Path(ballbal.__file__).parent,
                                 f"py{sys.version_info[0]}{sys.version_info[1]}", keyed)]


def fri_checks(request: DoctorRequest) -> list[Check]:
    """The client's port, and with a KRC address the route and the KRC's first packet."""
    port_check, sock = open_fri_port(request.client_host, request.client_port)
    checks = [port_check]
    if request.krc_host is None:
        if sock is not None:
            sock.close()
        return checks
    checks.append(fri_route_check(request.krc_host, request.client_host, request.client_port,
                                  local_address_towards(request.krc_host)))
    if sock is None:
        return checks
    with sock:
        host, port = sock.getsockname()
        heard = listen_for_krc(sock, request.krc_host, request.krc_timeout)
    return checks + krc_checks(heard, request.krc_host, request.krc_port, f"{host}:{port}",
                               request.krc_timeout)


def diagnose(request: DoctorRequest, now: datetime | None = None) -> list[Check]:
    """Every check for ``request``, in the order of the module docstring; ``now`` (UTC) dates
    the calibration (default: the wall clock)."""
    checks = host_checks() + fri_checks(request)
    camera_size = None
    if request.camera_left is not None and request.camera_right is not None:
        camera_rows, camera_size = camera_checks(request.camera_left, request.camera_right,
                                                 request.frame_rate_hz, request.camera_time)
        checks += camera_rows
    else:
        checks.append(Check("cameras", OK, "none given (the virtual rig renders its own); "
                            "--camera-left/--camera-right check the real rig's"))
    checks += calibration_checks(request.calibration, now or datetime.now(timezone.utc),
                                 camera_size, request.real_rig)
    return checks
