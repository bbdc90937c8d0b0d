"""Settings of the rig loop (the experiment's ``rig:`` section): supervisor, limits, FRI, cameras.

Everything ``ballbal run`` needs beyond the experiment's model, controller and estimator, as one
frozen :class:`RigSettings`, built from a mapping with :func:`rig_settings_from_mapping` (strict:
unknown keys and bad values are one-line ``ConfigError``\\ s naming the key path). Example::

    rig:
      supervisor: {catch_radius: 0.03, max_lost_frames: 5}
      limits: {workspace_half_extent: [0.3, 0.3, 0.1], max_tilt: 0.26}
      fri: {client_port: 49938, krc_port: 49939}
      cameras: {left: "0", right: "1"}          # the real rig only
      frame_timeout: 0.03
      journal_format: both                      # csv | parquet | both

The Cartesian workspace default is +-0.3 m in x and y about the start pose (the set-point step
y_P 0 -> 0.2 m needs more than the FRI client's default of 0.15 m); the other limits are the FRI
client's defaults.

``journal_format`` defaults to ``both``: ``journal.parquet`` (typed columns, a third of the CSV's
bytes) for the data tools, and ``journal.csv`` beside it, which every reader of a run directory
already takes (``identify``, scripts, a text editor) and which loses less of a killed run
(0.25 s against 0.8 s). The Parquet journal costs the loop's thread 2-9 us a row beside the
CSV's 50-80 us (its writer thread ~0.2 ms of CPU a row, off the loop's path;
``benchmarks/bench_journal.py``).
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from ballbal.config_schema import build
from ballbal.errors import UserError
from ballbal.rig.runtime.journal import JOURNAL_FORMATS
from ballbal.rig.runtime.supervisor import SupervisorSettings
from ballbal.robot.limits import CartesianLimits


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a positive number, got {value!r}")


def _port(name: str, value: int, lowest: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lowest <= value <= 65535:
        raise ValueError(f"{name}: {value!r} is not a UDP port; allowed: a whole number "
                         f"{lowest}..65535")


def ipv4_address_problem(value: object) -> str | None:
    """What is wrong with ``value`` as the IPv4 address of an FRI end, or None if nothing:
    ``"<value> is not an IPv4 address; allowed: ..."``."""
    try:
        if isinstance(ipaddress.ip_address(value), ipaddress.IPv4Address):
            return None
    except ValueError:
        pass
    return (f"{value!r} is not an IPv4 address; allowed: four numbers 0..255 separated by "
            "dots, e.g. 192.168.0.20")


def _ipv4(name: str, value: object) -> None:
    problem = ipv4_address_problem(value)
    if problem:
        raise ValueError(f"{name}: {problem}")


@dataclass(frozen=True)
class FriSettings:
    """``rig.fri``: addresses and ports of the FRI link (the PC binds ``client_*``).

    Attributes
    ----------
    client_host, client_port : the PC's IPv4 address and UDP port (the KRC sends to it; port
        0: any free one).
    krc_host : the KRC's IPv4 address (datagrams from any other host are dropped).
    krc_port : the KRC's UDP port, or None: the port of the first valid packet from
        ``krc_host`` (pinned: other ports are dropped from then on).
    ramp_time : s over which the velocity bound ramps up after entering command mode.
    command_timeout : s to wait for the KRC to enter command mode.
    """

    client_host: str = "127.0.0.1"
    client_port: int = 49938
    krc_host: str = "127.0.0.1"
    krc_port: int | None = None
    ramp_time: float = 0.5
    command_timeout: float = 5.0

    def __post_init__(self) -> None:
        _ipv4("client_host", self.client_host)
        _port("client_port", self.client_port)
        _ipv4("krc_host", self.krc_host)
        if self.krc_port is not None:
            _port("krc_port", self.krc_port, lowest=1)  # the port the KRC sends from
        _positive("ramp_time", self.ramp_time)
        _positive("command_timeout", self.command_timeout)


@dataclass(frozen=True)
class CameraSettings:
    """``rig.cameras``: the real rig's camera sources (an OpenCV index or URL, a GenICam serial,
    or a folder of images), None for the virtual rig, whose cameras arrive over the camera link.

    Attributes
    ----------
    left, right : source specifications.
    pair_tolerance : s within which a left and a right frame count as one stereo pair.
    """

    left: str | None = None
    right: str | None = None
    pair_tolerance: float = 0.005

    def __post_init__(self) -> None:
        _positive("pair_tolerance", self.pair_tolerance)
        if (self.left is None) != (self.right is None):
            raise ValueError("left: give both camera sources or neither")


@dataclass(frozen=True)
class RigLimits(CartesianLimits):
    """The FRI client's Cartesian limits with the rig's larger workspace box (m, half sides about
    the start pose), so that a ``limits:`` block that leaves it out keeps the rig's box."""

    workspace_half_extent: tuple[float, float, float] = (0.3, 0.3, 0.1)


@dataclass(frozen=True)
class RigSettings:
    """The experiment's ``rig:`` section.

    Attributes
    ----------
    supervisor : safety thresholds and levelling rates.
    limits : bounds every FRI command passes (relative to the start pose).
    fri : the FRI link.
    cameras : the real rig's camera sources.
    virtual : settings passed to the virtual rig (its own section; see ``rig/virtual/rig.py``).
    home_pose : (5,) level home pose of the plate in the robot base frame, [m, m, m, rad, rad];
        None: the measured pose at start with its tilts set to zero.
    frame_timeout : s without a camera frame after which the loop steps on a missing frame
        (about 1.5 frames: a lost frame must count as one for the supervisor).
    status_rate_hz : refresh rate of the live status line.
    fri_quality_persistence : s for which the FRI quality must stay below OK before the
        supervisor hears of it. The KRC grades the last 100 packets (0.2 s at 2 ms): one burst
        of lost answers (a PC held up for 10 ms, or 1 % packet loss putting 5 misses in one
        window) grades BAD for up to that window and then passes. Longer than the window, the
        supervisor faults only when answers keep getting lost; the KRC itself still leaves
        command mode after 10 answers missed in a row.
    journal_format : which step journals the run writes: ``csv`` (``journal.csv``), ``parquet``
        (``journal.parquet``) or ``both`` (see the module docstring).
    """

    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    limits: RigLimits = field(default_factory=RigLimits)
    fri: FriSettings = field(default_factory=FriSettings)
    cameras: CameraSettings = field(default_factory=CameraSettings)
    virtual: dict[str, Any] = field(default_factory=dict)
    home_pose: tuple[float, float, float, float, float] | None = None
    frame_timeout: float = 0.03
    status_rate_hz: float = 5.0
    fri_quality_persistence: float = 0.25
    journal_format: Literal["csv", "parquet", "both"] = "both"

    def __post_init__(self) -> None:
        if self.journal_format not in JOURNAL_FORMATS:
            raise ValueError(f"journal_format: {self.journal_format!r} is not one of "
                             f"{', '.join(JOURNAL_FORMATS)}")
        _positive("frame_timeout", self.frame_timeout)
        _positive("status_rate_hz", self.status_rate_hz)
        if not (math.isfinite(self.fri_quality_persistence)
                and 0 <= self.fri_quality_persistence <= 1):
            raise ValueError("fri_quality_persistence: must be 0..1 s, got "
                             f"{self.fri_quality_persistence!r}")
        if self.home_pose is not None and not all(map(math.isfinite, self.home_pose)):
            raise ValueError(f"home_pose: must be 5 finite numbers, got {self.home_pose!r}")
        if self.home_pose is not None and (self.home_pose[3] or self.home_pose[4]):
            raise ValueError("home_pose: the home pose is level (alpha_x = alpha_y = 0)")


def check_krc_address(value: str) -> str:
    """``--krc-address`` (it overrides ``rig.fri.krc_host``): ``value`` if it is an IPv4
    address, else a one-line UserError naming the option and what is allowed."""
    problem = ipv4_address_problem(value)
    if problem:
        raise UserError(f"--krc-address: {problem}")
    return value


def rig_settings_from_mapping(data: Any, file: str = "<defaults>", path: str = "rig"
                              ) -> RigSettings:
    """Validate a parsed ``rig:`` mapping (None: all defaults); ConfigError names the key path."""
    return build(RigSettings, data, file, path)
