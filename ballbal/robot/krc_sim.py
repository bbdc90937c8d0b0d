"""A simulated KRC (the robot controller side of FRI 1.x) for loopback runs and the virtual rig.

:class:`KrcSimulator` is the controller with a step API and no sockets: ``tick(now)`` advances
one FRI cycle of ``cycle_time`` and returns the measurement packet to send (None while OFF);
``receive(data, now)`` takes a datagram from the PC. ``plate`` gives the plate's pose, rate and
acceleration after each tick, so the virtual rig can embed the class and move a ball with them.
:func:`~ballbal.robot.krc_runner.run_krc` paces a simulator in real
time on a transport (``ballbal virtual-krc``).

What it does, per cycle (our design; KUKA's internals are not public):

* link statistics over the last ``window`` (100) packets: a packet is answered when a valid
  command packet reflecting its counter arrives within one cycle of the packet's sending (on a
  real KRC, before the next packet; here a packet this process sent late keeps its full cycle,
  so the simulator's own delays never count against the client); latency = arrival - send
  (arrival: when the answer reached the socket, see :func:`~ballbal.robot.krc_runner.run_krc`);
  jitter = mean |latency - mean|. Quality: PERFECT if answer rate >= 0.99 and mean latency
  < cycle/2 over a full window; OK >= 0.95; BAD >= 0.8; else UNACCEPTABLE;
* states OFF -> MON (``friOpen`` after ``open_delay``) -> CMD -> MON, driven by the KRL handshake
  of ``fri_client`` (request/status/fault slots), polled every ``krl_poll_time``; ``friStart``
  waits for PERFECT (reporting START_REFUSED meanwhile); after a fault a new START needs a
  different request first;
* in CMD: the first command must equal the KRL pose (else INTERPOLATION error), each command
  may move at most ``max_linear_velocity`` / ``max_angular_velocity`` times the time since the
  last command it accepted (one cycle, or more after missing answers) from that one (else
  INTERPOLATION error: a jump), and may deviate at most ``max_deviation``
  from the measured pose (else LIMIT). A single missing answer holds the last command;
  ``max_consecutive_misses`` in a row or UNACCEPTABLE quality is a QUALITY fault. A fault
  brakes (rate and acceleration zeroed, the KRL pose set to where the plate is) and goes to MON;
* the robot's state in ``robot.*`` (drives on, Cartesian impedance, no drive error unless
  :meth:`KrcSimulator.set_robot` says otherwise); a drive error switches the drives off, and
  with the drives off no command is applied (the plate holds);
* the plate follows the commanded pose through the thesis' inner loop
  (``model/robot.py``: ``inner_loop_matrices``), discretised exactly (zero-order hold);
  ``msrCartPos`` is the plate frame plus Gaussian noise (``noise_std``, < 0.1 mm) from a
  seeded generator. In CMD ``cmdCartPosFriOffset`` = FRI command - KRL pose, elementwise.

Embedding (the virtual rig)::

    sim = KrcSimulator(KrcConfig(home_pose=home), np.random.default_rng(seed))
    transport = UdpTransport(("127.0.0.1", 49939), peer=("127.0.0.1", 49938),
                             reply_to_sender=False)
    run_krc(sim, transport, duration, on_tick=lambda s: ball.advance(s.plate, s.config.cycle_time))

or, without real time, call ``sim.tick(t)`` / ``sim.receive(answer, t)`` in lockstep
(:func:`~ballbal.robot.krc_runner.run_krc_lockstep`).
"""

from __future__ import annotations

import collections
import math
import struct
from dataclasses import dataclass

import numpy as np

from ballbal.model.plant import discretize
from ballbal.model.robot import gains, inner_loop_matrices
from ballbal.model.state import ACCEL, N_AXES, N_ROBOT, POSE, RATE
from ballbal.robot import fri_protocol as fp
from ballbal.robot import limits as lim
from ballbal.robot.krl_handshake import (KRL_FAULT_INDEX, KRL_REQUEST_INDEX, KRL_STATUS_INDEX,
                                         KrcFault, KrlRequest, KrlStatus)

__all__ = ["KrcConfig", "KrcSimulator", "PlateState"]


@dataclass(frozen=True)
class KrcConfig:
    """Simulated controller parameters (SI).

    Attributes
    ----------
    cycle_time : FRI period T, s (``friOpen(T_ms)``).
    home_pose : (5,) plate pose held in MON at start, [m, m, m, rad, rad].
    poles : closed-loop poles of the inner loop, rad/s: (3,) for all five axes alike, or
        (5, 3) per axis (real, or complex-conjugate pairs), stored as (5, 3).
    noise_std : (2,) std of the measured position (m) and angles (rad).
    window : packets in the statistics window.
    krl_poll_time : s between KRL handshake polls. open_delay : s from start to ``friOpen``.
    entry_tolerance : (2,) m, rad: first command vs KRL pose.
    max_linear_velocity, max_angular_velocity : per-cycle jump limits, m/s, rad/s.
    max_deviation : (2,) m, rad: command vs measured pose.
    max_consecutive_misses : missing answers in a row that end CMD.
    """

    cycle_time: float = 0.002
    home_pose: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    poles: tuple = (-30.0, -40.0, -50.0)
    noise_std: tuple[float, float] = (3e-5, 3e-5)
    window: int = 100
    krl_poll_time: float = 0.012
    open_delay: float = 0.05
    entry_tolerance: tuple[float, float] = (1e-3, 1e-3)
    max_linear_velocity: float = 1.0
    max_angular_velocity: float = 4.0
    max_deviation: tuple[float, float] = (0.1, 0.5)
    max_consecutive_misses: int = 10

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_time) and 0.001 <= self.cycle_time <= 0.1):
            raise ValueError(f"cycle_time must be 1..100 ms, got {self.cycle_time!r} s")
        if len(self.home_pose) != N_AXES or not all(map(math.isfinite, self.home_pose)):
            raise ValueError(f"home_pose must be 5 finite numbers, got {self.home_pose!r}")
        poles = np.asarray(self.poles)
        if poles.shape not in ((3,), (N_AXES, 3)) or not np.all(np.real(poles) < 0):
            raise ValueError(f"poles must be (3,) or (5, 3) with negative real parts, got "
                             f"{self.poles!r}")
        object.__setattr__(self, "poles", tuple(map(tuple, np.broadcast_to(poles, (N_AXES, 3)))))
        if max(self.noise_std) >= 1e-4 or min(self.noise_std) < 0:
            raise ValueError("noise_std must be in [0, 1e-4) (the LWR measures below 0.1 mm)")
        if self.window < 10 or self.max_consecutive_misses < 1:
            raise ValueError("window must be >= 10 and max_consecutive_misses >= 1")


@dataclass(frozen=True)
class PlateState:
    """The plate after a tick: pose (5,), rate (5,), acceleration (5,), SI."""

    pose: np.ndarray
    rate: np.ndarray
    accel: np.ndarray


_O = fp.CMD_OFFSET
_CART = _O["cmd.cart_pos"]
_REQUEST = _O["krl.int_data"] + 4 * KRL_REQUEST_INDEX


class KrcSimulator:
    """The KRC side of FRI, one ``tick`` per cycle (see the module docstring).

    Parameters
    ----------
    config : controller parameters.
    rng : seeded generator for the measurement noise.
    """

    def __init__(self, config: KrcConfig = KrcConfig(),
                 rng: np.random.Generator | None = None) -> None:
        self.config = config
        self._rng = rng if rng is not None else np.random.default_rng(0)
        a, b = inner_loop_matrices(gains(np.array(config.poles)))
        self._ad, self._bd = discretize(a, b, config.cycle_time)
        self._x = np.zeros(N_ROBOT)
        self._x[POSE] = config.home_pose
        self.krl_pose = np.array(config.home_pose, dtype=float)
        self.state = fp.FriState.OFF
        self.quality = fp.FriQuality.UNACCEPTABLE
        self.fault = KrcFault.NONE
        self.status = KrlStatus.NONE
        self.time = 0.0
        self.closing = False
        self._out = fp.PacketBuffer(fp.MSR_DTYPE)
        self._static_fields()
        self._seq = 0
        self._refl = 0
        # packets sent, not yet booked: [seq, sent_at, latency, answer's seq]; the newest last
        self._pending: collections.deque[list] = collections.deque()
        self._answer: bytes | None = None  # the newest in-time answer not yet applied
        self._request = KrlRequest.NONE
        self._armed = True
        self._next_poll = config.open_delay
        self._command_frame: np.ndarray | None = None
        self._cycles_held = 0
        self._misses_in_row = 0
        w = config.window
        self._answered = np.zeros(w, dtype=bool)
        self._latency = np.zeros(w)
        self._n_window = 0
        self._window_answered = 0  # answered packets in the window, and their latency sum
        self._window_latency = 0.0
        self._noise_scale = np.repeat(config.noise_std, (3, 2))
        self._deadline = config.cycle_time - 1e-9  # float slack: lockstep ticks land on it
        self.counts = dict.fromkeys(("sent", "answered", "missed", "rejected", "late",
                                     "faults"), 0)
        self.faults: list[tuple[float, KrcFault]] = []

    def _static_fields(self) -> None:
        v, t = self._out.view, self.config.cycle_time
        v("intf.desired_msr_sample_time")[0] = t
        v("intf.desired_cmd_sample_time")[0] = t
        v("intf.safety_limits")[0] = 1.0
        v("robot.power")[0] = 0x7F
        v("robot.control")[0] = fp.FriControl.CART_IMP
        v("robot.temperature")[:] = 35.0
        v("data.mass_matrix")[:] = np.eye(fp.N_JOINTS)

    def set_robot(self, power: int | None = None, control: int | None = None,
                  drive_error: int | None = None) -> None:
        """Set what the KRC reports in ``robot.*`` from the next packet on (None: unchanged):
        ``power`` drive power bits (0: off), ``control`` the strategy
        (:class:`~ballbal.robot.fri_protocol.FriControl` or any u16), ``drive_error`` bits
        (non-zero also switches the drives off)."""
        v = self._out.view
        if power is not None:
            v("robot.power")[0] = power
        if control is not None:
            v("robot.control")[0] = control
        if drive_error is not None:
            v("robot.error")[0] = drive_error
            if drive_error:
                v("robot.power")[0] = 0

    @property
    def drives_on(self) -> bool:
        """``robot.power`` is non-zero."""
        return bool(self._out.view("robot.power")[0])

    @property
    def plate(self) -> PlateState:
        """The plate's true pose, rate and acceleration (each (5,)) after the last tick."""
        return PlateState(self._x[POSE].copy(), self._x[RATE].copy(), self._x[ACCEL].copy())

    @property
    def plate_vector(self) -> np.ndarray:
        """(15,) a copy of the plate's [pose, rate, acceleration] after the last tick."""
        return self._x.copy()

    @property
    def awaiting_answer(self) -> bool:
        """The newest packet sent has no answer yet (what lockstep pacing waits for)."""
        return bool(self._pending) and self._pending[-1][2] is None

    # ---- the PC's answers --------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        """Take one datagram from the PC; bad or late ones are counted and ignored."""
        try:
            fp.validate_command(data)
        except fp.RemoteProtocolError:
            self.counts["rejected"] += 1
            return
        answer_seq, refl = fp.read_header(data)[:2]
        for k, packet in enumerate(self._pending):
            if packet[0] == refl and packet[2] is None and now - packet[1] <= self._deadline:
                # >= 0: an answer stamped at its arrival may beat the send time, which is
                # taken just after the send call
                packet[2], packet[3] = max(0.0, now - packet[1]), answer_seq
                if all(later[2] is None for later in list(self._pending)[k + 1:]):
                    self._answer = data  # no newer packet answered yet: the newest command
                return
        self.counts["late"] += 1

    # ---- one cycle ---------------------------------------------------------------------------
    def tick(self, now: float) -> bytes | None:
        """Advance one cycle; return the measurement packet to send, or None while OFF."""
        cfg = self.config
        if self.state != fp.FriState.OFF:
            self._book(now)
        if self._answer is not None:
            self._take_request()
        self._apply_command()
        self._x = self._ad @ self._x + self._bd @ self._target()
        self.time += cfg.cycle_time
        if self.time + 1e-12 >= self._next_poll:
            self._krl_poll()
            self._next_poll += cfg.krl_poll_time
        if self.state == fp.FriState.OFF:
            return None
        self._seq = (self._seq + 1) % fp.SEQ_MODULUS
        self._pending.append([self._seq, now, None, 0])
        self.counts["sent"] += 1
        return self._pack()

    def sent(self, now: float) -> None:
        """The packet ``tick`` returned left at ``now`` (later than the tick's time by the time
        it took to build): its answer is due one cycle from here. Without this call, from the
        tick's time."""
        if self._pending:
            self._pending[-1][1] = now

    def _book(self, now: float) -> None:
        """Book the packets sent so far, in order, as answered or missed, and grade the link.

        A packet is missed when no answer reflecting its counter came within one cycle of its
        sending (the deadline); one still inside its deadline (sent late by this simulator) waits
        for the next tick, so the simulator's own lateness never counts against the client."""
        booked = False
        while self._pending and (self._pending[0][2] is not None
                                 or now - self._pending[0][1] >= self._deadline):
            _, _, latency, answer_seq = self._pending.popleft()
            self._book_one(latency, answer_seq)
            booked = True
        if booked:
            self._grade()

    def _book_one(self, latency: float | None, answer_seq: int) -> None:
        i = self._n_window % self.config.window
        if self._n_window >= self.config.window and self._answered[i]:  # leaves the window
            self._window_answered -= 1
            self._window_latency -= float(self._latency[i])
        self._answered[i] = latency is not None
        self._latency[i] = latency if latency is not None else 0.0
        self._n_window += 1
        if latency is not None:
            self._window_answered += 1
            self._window_latency += latency
        if i == 0:  # once per window, the sum afresh (no drift from adding and taking away)
            self._window_latency = float(self._latency[self._answered].sum())
        if latency is not None:
            self.counts["answered"] += 1
            self._refl = answer_seq
            self._misses_in_row = 0
        else:
            self.counts["missed"] += 1
            self._misses_in_row += 1

    def _grade(self) -> None:
        cfg = self.config
        n = min(self._n_window, cfg.window)
        answered = self._window_answered
        rate = answered / n
        mean_latency = self._window_latency / answered if answered else math.inf
        if rate >= 0.99 and mean_latency < cfg.cycle_time / 2 and n == cfg.window:
            self.quality = fp.FriQuality.PERFECT
        elif rate >= 0.95:
            self.quality = fp.FriQuality.OK
        elif rate >= 0.8:
            self.quality = fp.FriQuality.BAD
        else:
            self.quality = fp.FriQuality.UNACCEPTABLE
        v = self._out.view
        v("intf.answer_rate")[0] = rate
        v("intf.miss_rate")[0] = 1.0 - rate
        v("intf.latency")[0] = mean_latency if answered else 0.0
        v("intf.jitter")[0] = (float(np.abs(self._latency[:n] - mean_latency)[
            self._answered[:n]].mean()) if answered else 0.0)
        v("intf.miss_counter")[0] = self.counts["missed"]

    def _take_request(self) -> None:
        """The KRL request in the newest answer (a new request re-arms START after a fault)."""
        self._request = struct.unpack_from("<i", self._answer, _REQUEST)[0]
        if self._request != KrlRequest.START:
            self._armed = True

    def _apply_command(self) -> None:
        """In CMD: check the new command (entry, jump, deviation, link) or hold the last one."""
        if self.state != fp.FriState.CMD:
            self._answer = None
            return
        cfg = self.config
        if self._misses_in_row >= cfg.max_consecutive_misses or (
                self.quality == fp.FriQuality.UNACCEPTABLE):
            self._brake(KrcFault.QUALITY)
            return
        self._cycles_held += 1
        answer, self._answer = self._answer, None
        if answer is None or not self.drives_on:
            return  # hold the last command across a missing answer, or with the drives off
        flags = struct.unpack_from("<I", answer, _O["cmd.cmd_flags"])[0]
        if flags & fp.CmdFlag.CARTPOS:
            frame = np.frombuffer(answer, "<f4", 12, _CART).reshape(3, 4).astype(float)
        else:
            frame = lim.frame_from_pose(self.krl_pose)
        if not lim.is_rigid_frame(frame):
            self._brake(KrcFault.LIMIT)
            return
        entering = self._command_frame is None
        previous = lim.frame_from_pose(self.krl_pose) if entering else self._command_frame
        step, angle = _frame_distance(frame, previous)
        if entering:
            bad = step > cfg.entry_tolerance[0] or angle > cfg.entry_tolerance[1]
        else:
            span = self._cycles_held * cfg.cycle_time  # a held command may be caught up with
            bad = (step > cfg.max_linear_velocity * span
                   or angle > cfg.max_angular_velocity * span)
        if bad:
            self._brake(KrcFault.INTERPOLATION)
            return
        deviation, tilt = _frame_distance(frame, lim.frame_from_pose(self._x[POSE]))
        if deviation > cfg.max_deviation[0] or tilt > cfg.max_deviation[1]:
            self._brake(KrcFault.LIMIT)
            return
        self._command_frame, self._cycles_held = frame, 0

    def _target(self) -> np.ndarray:
        """(5,) the pose the inner loop follows this cycle."""
        if self.state == fp.FriState.CMD and self._command_frame is not None:
            return lim.pose_from_frame(self._command_frame)
        return self.krl_pose

    def _brake(self, fault: KrcFault) -> None:
        self._x[RATE] = 0.0
        self._x[ACCEL] = 0.0
        self.krl_pose = self._x[POSE].copy()
        self._leave_command(fault)

    def _leave_command(self, fault: KrcFault) -> None:
        self.state, self.status, self._command_frame = fp.FriState.MON, KrlStatus.MONITOR, None
        if fault != KrcFault.NONE:
            self.fault, self._armed = fault, False
            self.counts["faults"] += 1
            self.faults.append((self.time, fault))

    def _krl_poll(self) -> None:
        """The KRL program: friOpen, friStart on START at PERFECT, friStop on STOP, friClose."""
        if self.state == fp.FriState.OFF:
            if not self.closing:
                self.state, self.status = fp.FriState.MON, KrlStatus.MONITOR
            return
        if self.closing:
            if self.state == fp.FriState.CMD:
                if self._command_frame is not None:
                    self.krl_pose = lim.pose_from_frame(self._command_frame)
                self._leave_command(KrcFault.NONE)
            self.state, self.status = fp.FriState.OFF, KrlStatus.CLOSING
        elif self.state == fp.FriState.MON and self._request == KrlRequest.START and self._armed:
            if self.quality == fp.FriQuality.PERFECT:
                self.state, self.status, self.fault = (fp.FriState.CMD, KrlStatus.COMMAND,
                                                       KrcFault.NONE)
            else:
                self.fault = KrcFault.START_REFUSED
        elif self.state == fp.FriState.CMD and self._request != KrlRequest.START:
            if self._command_frame is not None:
                self.krl_pose = lim.pose_from_frame(self._command_frame)
            self._leave_command(KrcFault.NONE)

    def close(self) -> None:
        """``friClose`` at the next KRL poll: leave CMD, then stop sending (OFF)."""
        self.closing = True

    def _pack(self) -> bytes:
        v = self._out.view
        self._out.write_header(self._seq, self._refl)
        v("intf.timestamp")[0] = self.time
        v("intf.state")[0] = self.state
        v("intf.quality")[0] = self.quality
        v("krl.int_data")[KRL_STATUS_INDEX] = self.status
        v("krl.int_data")[KRL_FAULT_INDEX] = self.fault
        noise = self._noise_scale * self._rng.standard_normal(N_AXES)
        v("data.msr_cart_pos")[...] = lim.frame_from_pose(self._x[POSE] + noise)
        krl_frame = lim.frame_from_pose(self.krl_pose)
        v("data.cmd_cart_pos")[...] = krl_frame
        offset = 0.0 if self._command_frame is None else self._command_frame - krl_frame
        v("data.cmd_cart_pos_fri_offset")[...] = offset
        return bytes(self._out.data)


def _frame_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation distance (m) and rotation angle (rad) between two (3, 4) frames.

    The angle from trace(R_a R_b^T) = sum of the elementwise products; plain floats (twelve
    numbers: faster than numpy in the KRC's cycle)."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    cos = (sum(x * y for x, y in zip(a0[:3] + a1[:3] + a2[:3], b0[:3] + b1[:3] + b2[:3]))
           - 1.0) / 2.0
    return (math.dist((a0[3], a1[3], a2[3]), (b0[3], b1[3], b2[3])),
            math.acos(min(1.0, max(-1.0, cos))))
