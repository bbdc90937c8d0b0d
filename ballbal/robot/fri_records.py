"""What an FRI client session takes and gives: its settings, the controller's feedback and the
link's statistics (frozen records, SI units). The session itself is
:class:`~ballbal.robot.fri_client.FriSession`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ballbal.robot import fri_protocol as fp
from ballbal.robot import limits as lim

__all__ = ["ClientConfig", "Feedback", "REFUSALS", "Statistics", "command_refusal",
           "p50_p99_max"]

#: Why the client refuses command mode (the keys of ``Statistics.command_refusals``).
REFUSALS = ("drive_error", "power_off", "strategy")


@dataclass(frozen=True)
class ClientConfig:
    """Session parameters (SI).

    Attributes
    ----------
    limits : bounds every command passes.
    ramp_time : s over which the velocity bound ramps up after entering command mode.
    controller_timeout : s after which a twist counts as stale (held) and a pose target as late.
    cart_stiffness : (6,) N/m, Nm/rad, order X Y Z, Rz Ry Rx.
    cart_damping : (6,) normalised damping.
    max_sample_time : s, the largest ``desiredCmdSampleTime`` accepted.
    turnaround_window : number of turnaround (and wake-up) samples kept for the percentiles.
    held_up_after : s from a packet's arrival at the socket to the FRI thread receiving it
        beyond which the host held the waiting thread up (counted, see ``Statistics``).
    """

    limits: lim.CartesianLimits = lim.CartesianLimits()
    ramp_time: float = 0.5
    controller_timeout: float = 0.1
    cart_stiffness: tuple[float, ...] = (1000.0, 1000.0, 1000.0, 100.0, 100.0, 100.0)
    cart_damping: tuple[float, ...] = (0.7,) * 6
    max_sample_time: float = 0.1
    turnaround_window: int = 1 << 16
    held_up_after: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("ramp_time", "controller_timeout", "max_sample_time", "held_up_after"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        for name in ("cart_stiffness", "cart_damping"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 6 or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"{name} must be 6 finite values >= 0, got {values!r}")
            object.__setattr__(self, name, values)
        if self.turnaround_window < 100:
            raise ValueError("turnaround_window must be at least 100 samples")


@dataclass(frozen=True)
class Feedback:
    """The latest valid measurement, for the controller.

    Attributes
    ----------
    time : host clock at receipt, s. state, quality, power : as on the wire.
    control : ``robot.control``, the KRC's control strategy (:class:`~fri_protocol.FriControl`
        values; another number is passed on as is). drive_error : ``robot.error`` bits.
    msr_frame : (3, 4) measured TCP frame, m. msr_pose : (5,) its plate pose.
    sent_frame : (3, 4) the ``cartPos`` last sent. commanding : the last answer commanded.
    krl_status, fault : the KRL handshake slots.
    """

    time: float
    state: fp.FriState
    quality: fp.FriQuality
    power: int
    control: int
    drive_error: int
    msr_frame: np.ndarray
    msr_pose: np.ndarray
    sent_frame: np.ndarray
    commanding: bool
    krl_status: int
    fault: int

    @property
    def refusal(self) -> str | None:
        """Why the client will not command the robot as it reports itself, or None (see
        :func:`command_refusal`)."""
        return command_refusal(self.power, self.control, self.drive_error)[1]


def command_refusal(power: int, control: int, drive_error: int) -> tuple[str | None, str | None]:
    """(reason, message) why command mode is refused for a robot reporting ``power``,
    ``control`` and ``drive_error`` (``robot.*`` of a measurement packet), or (None, None).

    ballbal commands Cartesian poses only, so it refuses a drive error (the drives brake), the
    drives off, or any strategy but Cartesian impedance (``robot.control`` 2, KRL
    ``$stiffness.strategy = 20``). The reasons are :data:`REFUSALS`."""
    if drive_error:
        return "drive_error", (f"the KRC reports drive error 0x{drive_error:04x} (robot.error): "
                               "clear it on the KRC and switch the drives on")
    if not power:
        return "power_off", "the drives are off (robot.power = 0): switch them on at the KRC"
    if control != fp.FriControl.CART_IMP:
        name = (fp.FriControl(control).name if control in fp.FriControl._value2member_map_
                else "unknown")
        return "strategy", (f"the KRC runs the {name} control strategy (robot.control = "
                            f"{control}); ballbal commands Cartesian impedance only "
                            "(robot.control = 2, $stiffness.strategy = 20)")
    return None, None


@dataclass(frozen=True)
class Statistics:
    """Counters since the session began; turnaround percentiles over the last window (s).

    ``wakeup_*``: from a packet's arrival at the socket (the kernel's receive stamp) to the FRI
    thread receiving it, over the same window (NaN where the transport has no stamp). The
    thread was waiting for the packet, so this is the host's scheduling delay. ``held_up``
    counts the times the thread was held up for longer than ``ClientConfig.held_up_after``:
    woken that late, or off the CPU that long in the middle of an answer (its wall time less
    its CPU time: preempted by the host, or waiting for the interpreter lock);
    ``held_up_stale`` the packets that queued up meanwhile and were skipped for the newest
    (each one an answer the KRC misses because the thread was not running, not because an
    answer took long to compute). ``realtime``: the FRI thread runs at the SCHED_FIFO
    priority it asked for (set by :class:`~ballbal.robot.fri_thread.FriClient`; False for a
    bare session).

    ``dropped_foreign``: datagrams from any address but the KRC's, dropped unanswered (the
    KRC's address and port are pinned at its first valid packet unless configured).
    ``late_answers``: answers sent more than a cycle (``desiredCmdSampleTime``) after their
    packet reached the socket (the KRC counts them missed); ``lost_while_busy``: of those and
    of the stale packets, the ones for which the FRI thread was on the CPU for more than a
    cycle since its previous answer -- sifting datagrams (a flood of foreign ones) and
    answering, not held up by the host; the others are the host's stalls.
    ``command_refusals``: the times command mode was asked for and refused, by reason
    (:data:`REFUSALS`: a drive error, the drives off, a strategy other than Cartesian
    impedance); the KRL request is switched to STOP then."""

    received: int
    answered: int
    rejected: int
    rejected_by_field: dict[str, int]
    missed_sequence: int
    stale: int
    late_controller_cycles: int
    rejected_targets: int
    shaped: dict[str, int]
    command_entries: int
    entries_refused: int
    command_mode_lost: int
    quality_seen: dict[str, int]
    turnaround_p50: float
    turnaround_p99: float
    turnaround_max: float
    krc_answer_rate: float
    krc_miss_counter: int
    wakeup_p50: float = math.nan
    wakeup_p99: float = math.nan
    wakeup_max: float = math.nan
    held_up: int = 0
    held_up_stale: int = 0
    dropped_foreign: int = 0
    send_errors: int = 0
    realtime: bool = False
    late_answers: int = 0
    lost_while_busy: int = 0
    command_refusals: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REFUSALS, 0))


def p50_p99_max(values: np.ndarray) -> tuple[float, float, float]:
    """p50, p99 and max of ``values`` (NaN for none)."""
    if not values.size:
        return math.nan, math.nan, math.nan
    p50, p99 = np.percentile(values, [50, 99])
    return float(p50), float(p99), float(values.max())
