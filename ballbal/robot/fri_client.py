"""The FRI 1.x client session (PC side).

:class:`FriSession` is the protocol state machine: bytes and a time in, the answer's bytes out,
no sockets, no threads of its own (h11's shape). :class:`~ballbal.robot.fri_thread.FriClient`
owns a transport and runs the session in its own thread, paced by the KRC: block on receive,
answer at once, repeat.

Per measurement packet the session

* validates it (a bad datagram is counted by field and not answered: there is no counter to
  reflect);
* answers with ``reflSeqCount`` = the packet's ``sendSeqCount``, from one preallocated buffer,
  with the command flags of the strategy the packet reports (:func:`answer_flags`);
* reads the robot's state (``robot.error``, ``robot.power``, ``robot.control``): with a drive
  error, the drives off, or a strategy other than Cartesian impedance it never commands, and
  a command-mode request is refused (counted by reason, the KRL request switched to STOP; the
  reason is :attr:`~ballbal.robot.fri_records.Feedback.refusal`);
* outside command mode, or refusing it, mirrors ``msr.cmdCartPos`` into ``cartPos`` and
  ``msr.cmdJntPos + msr.cmdJntPosFriOffset`` into ``jntPos`` (no jump when the KRC switches
  to CMD);
* on entering command mode starts from that commanded pose, fixes the start frame (the centre
  of the workspace box) at the first entry, and ramps the velocity bound from 0 to 1 over
  ``ramp_time``;
* in command mode moves the command one step towards the target through
  :func:`~ballbal.robot.limits.limit_step` (workspace, tilt, velocity, acceleration; shaped
  bounds are counted). Pose mode (default) takes the target pose as is; twist mode integrates
  the commanded twist over the FRI sample time on *every* cycle (not only when a new twist
  arrives), and drops a twist older than ``controller_timeout`` (the pose is held).

KRL handshake: :mod:`ballbal.robot.krl_handshake` (requests START/STOP through the ``krl``
int slots; KRL's status and last fault come back the same way). The session's settings and
read-outs (``ClientConfig``, ``Feedback``, ``Statistics``) are :mod:`ballbal.robot.fri_records`.

Threads: a controller (e.g. 50 Hz) calls ``set_target_pose``/``set_target_frame``/``set_twist``
and ``feedback``/``statistics`` from its own thread; they take one lock, as does the FRI thread
once per cycle.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable

import numpy as np

from ballbal.robot import fri_protocol as fp
from ballbal.robot import limits as lim
from ballbal.robot.fri_records import (REFUSALS, ClientConfig, Feedback, Statistics,
                                       command_refusal, p50_p99_max)
from ballbal.robot.krl_handshake import KRL_FAULT_INDEX, KRL_REQUEST_INDEX, KrlRequest


_U16 = struct.Struct("<H")
_STATE_QUALITY = struct.Struct("<2H")
_ROBOT = struct.Struct("<3H")  # robot.power, robot.control, robot.error
_QUALITY_NAMES = tuple(q.name for q in fp.FriQuality)
_F32 = struct.Struct("<f")
_O = fp.OFFSET
_MIRROR = slice(_O["data.cmd_cart_pos"], _O["data.cmd_cart_pos"] + 48)
_CART = slice(fp.CMD_OFFSET["cmd.cart_pos"], fp.CMD_OFFSET["cmd.cart_pos"] + 48)
_REQUEST = fp.CMD_OFFSET["krl.int_data"] + 4 * KRL_REQUEST_INDEX
_FLAGS = fp.CMD_OFFSET["cmd.cmd_flags"]
_JNT_CMD, _JNT_OFFSET = _O["data.cmd_jnt_pos"], _O["data.cmd_jnt_pos_fri_offset"]
_VIOLATION_NAMES = [v for v in lim.Violation if v]
_VIOLATION_BITS = [(int(v), v.name) for v in _VIOLATION_NAMES]


def answer_flags(control: int) -> fp.CmdFlag:
    """``cmd.cmdFlags`` for the strategy ``robot.control`` reports (fri-protocol.md 7.4): the
    full set from monitor mode on, constant into command mode.

    Cartesian impedance, the strategy ballbal commands: CARTPOS | TCPFT | CARTSTIFF |
    CARTDAMP (``addTcpFT`` zero, the stiffness and damping of :class:`ClientConfig`). The
    others are only mirrored, never commanded: POSITION -> JNTPOS; JNT_IMP -> JNTPOS | JNTTRQ
    (the mirrored posture, zero torque; its stiffness and damping are left to KRL's
    ``$stiffness``, as ballbal has no joint stiffness of its own to set); OTHER or an unknown
    value -> none."""
    if control == fp.FriControl.CART_IMP:
        return fp.CmdFlag.CARTPOS | fp.CmdFlag.TCPFT | fp.CmdFlag.CARTSTIFF | fp.CmdFlag.CARTDAMP
    if control == fp.FriControl.POSITION:
        return fp.CmdFlag.JNTPOS
    if control == fp.FriControl.JNT_IMP:
        return fp.CmdFlag.JNTPOS | fp.CmdFlag.JNTTRQ
    return fp.CmdFlag(0)


_FLAGS_BY_CONTROL = {int(c): int(answer_flags(c)) for c in fp.FriControl}


class FriSession:
    """The client protocol state machine. Feed it datagrams with :meth:`receive`.

    Parameters
    ----------
    config : session parameters.
    clock : host clock for the controller-side calls, s (injected for tests).
    """

    def __init__(self, config: ClientConfig = ClientConfig(),
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.config = config
        self._clock = clock
        self._lock = threading.Lock()
        self._out = fp.PacketBuffer(fp.CMD_DTYPE)
        self._out.view("cmd.cmd_flags")[0] = answer_flags(fp.FriControl.CART_IMP)
        self._out.view("cmd.cart_stiffness")[:] = config.cart_stiffness
        self._out.view("cmd.cart_damping")[:] = config.cart_damping
        self._cart = self._out.view("cmd.cart_pos")
        self._jnt = self._out.view("cmd.jnt_pos")
        self.sample_time = 0.0  # desiredCmdSampleTime of the latest valid packet, s
        self._send_seq = 0
        self._last_seq: int | None = None
        self._request = KrlRequest.STOP
        # command-mode state (FRI thread only)
        self.start_frame: np.ndarray | None = None
        self.command_period = 0.0
        self._commanding = False
        self._refused = False
        self._c = np.zeros(6)
        self._u = np.zeros(6)
        self._cycles = 0
        self._in_twist = False
        # controller inputs (under the lock)
        self._target_frame: np.ndarray | None = None
        self._target_version = 0
        self._target_time = -math.inf
        self._twist: np.ndarray | None = None
        self._seen_version = -1
        self._target_c = np.zeros(6)
        # outputs (under the lock)
        self._latest: bytes | None = None
        self._latest_time = 0.0
        self._sent = np.zeros(48, dtype=np.uint8)
        self._turnaround = np.full(config.turnaround_window, np.nan)
        self._n_turnaround = 0
        self._wakeup = np.full(config.turnaround_window, np.nan)
        self._n_wakeup = 0
        self._counts = dict.fromkeys(
            ("received", "answered", "rejected", "missed_sequence", "stale", "late",
             "rejected_targets", "entries", "refused", "lost", "held_up", "held_up_stale",
             "late_answers", "lost_while_busy"), 0)
        self._rejected_by_field: dict[str, int] = {}
        self._shaped = dict.fromkeys((v.name for v in _VIOLATION_NAMES), 0)
        self._quality = dict.fromkeys((q.name for q in fp.FriQuality), 0)
        self._refusals = dict.fromkeys(REFUSALS, 0)

    # ---- controller side (any thread) -------------------------------------------------------
    def set_target_pose(self, pose: np.ndarray) -> bool:
        """Target plate pose (5,) ``[x, y, z, alpha_x, alpha_y]`` in the robot base frame
        (pose mode). Returns False (counted, last good target kept) if not finite."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (5,):
            raise ValueError(f"a plate pose has shape (5,), got {pose.shape}")
        return self._set_target(lim.frame_from_pose(pose) if np.all(np.isfinite(pose)) else None)

    def set_target_frame(self, frame: np.ndarray) -> bool:
        """Target TCP frame, (3, 4) or (4, 4), in the robot base frame (pose mode).
        Returns False (counted, last good target kept) if not finite or not rigid."""
        frame = np.asarray(frame, dtype=float)[:3]
        if frame.shape != (3, 4):
            raise ValueError(f"a frame has shape (3, 4) or (4, 4), got {frame.shape}")
        good = np.all(np.isfinite(frame)) and lim.is_rigid_frame(frame)
        return self._set_target(frame.copy() if good else None)

    def set_twist(self, linear: np.ndarray, angular: np.ndarray) -> bool:
        """Twist mode: linear (3,) m/s and angular (3,) rad/s velocity in the base frame,
        integrated every FRI cycle. Returns False (counted, ignored) if not finite."""
        twist = np.concatenate([np.asarray(linear, float), np.asarray(angular, float)])
        if twist.shape != (6,):
            raise ValueError("a twist is a linear (3,) and an angular (3,) velocity")
        with self._lock:
            if not np.all(np.isfinite(twist)):
                self._counts["rejected_targets"] += 1
                return False
            self._twist, self._target_time = twist, self._clock()
        return True

    def _set_target(self, frame: np.ndarray | None) -> bool:
        with self._lock:
            if frame is None:
                self._counts["rejected_targets"] += 1
                return False
            self._target_frame, self._twist = frame, None
            self._target_version += 1
            self._target_time = self._clock()
        return True

    def request_command_mode(self) -> None:
        """Ask KRL to switch to command mode (written on every answer from now on)."""
        self._request = KrlRequest.START

    def request_monitor_mode(self) -> None:
        """Ask KRL to go back to monitor mode."""
        self._request = KrlRequest.STOP

    def record_turnaround(self, seconds: float) -> None:
        """Record one receive -> send time (called by the thread that owns the socket)."""
        self._turnaround[self._n_turnaround % self._turnaround.size] = seconds
        self._n_turnaround += 1

    def record_wakeup(self, seconds: float, stale: int, held_before: bool = False) -> None:
        """Record one arrival -> receive time and the valid packets skipped for a newer one
        at that wake-up; ``held_before``: the host held the thread up in the middle of the
        previous answer (called by the thread that owns the socket)."""
        self._wakeup[self._n_wakeup % self._wakeup.size] = seconds
        self._n_wakeup += 1
        if seconds > self.config.held_up_after or held_before:
            self._counts["held_up"] += 1
            self._counts["held_up_stale"] += stale

    def count_stale(self, n: int) -> None:
        """Count valid measurement packets skipped because a newer one was queued."""
        self._counts["stale"] += n

    def record_lateness(self, late: bool, lost_while_busy: int) -> None:
        """Count an answer sent more than a cycle after its packet arrived (``late``) and the
        packets lost (late or skipped) while the FRI thread was busy on the CPU for more than
        a cycle (called by the thread that owns the socket)."""
        self._counts["late_answers"] += int(late)
        self._counts["lost_while_busy"] += lost_while_busy

    # ---- FRI side (one thread) ---------------------------------------------------------------
    def screen(self, data: bytes) -> bool:
        """Count a datagram as received; True if it is a valid measurement packet, else count
        the rejection by field. Never raises for bad input."""
        self._counts["received"] += 1
        try:
            fp.validate_measurement(data)
            period = _F32.unpack_from(data, _O["intf.desired_cmd_sample_time"])[0]
            if not 0.0 < period <= self.config.max_sample_time:
                raise fp.RemoteProtocolError("intf.desired_cmd_sample_time",
                                             f"{period} s outside (0, max_sample_time]")
        except fp.RemoteProtocolError as error:
            self._counts["rejected"] += 1
            self._rejected_by_field[error.field] = self._rejected_by_field.get(error.field, 0) + 1
            return False
        return True

    def receive(self, data: bytes, now: float, screened: bool = False) -> bytearray | None:
        """Process one datagram; return the answer to send, or None if it was rejected.

        ``screened``: :meth:`screen` has already accepted (and counted) it. The answer is the
        session's own preallocated buffer: send it before the next call. Never raises for bad
        input: rejections are counted by field in :meth:`statistics`.
        """
        if not screened and not self.screen(data):
            return None
        counts = self._counts
        state, quality = _STATE_QUALITY.unpack_from(data, _O["intf.state"])
        period = _F32.unpack_from(data, _O["intf.desired_cmd_sample_time"])[0]
        seq = _U16.unpack_from(data, 0)[0]
        if self._last_seq is not None:
            counts["missed_sequence"] += (seq - self._last_seq - 1) % fp.SEQ_MODULUS
        self._last_seq = seq
        self._quality[_QUALITY_NAMES[quality]] += 1
        self.sample_time = period
        power, control, error = _ROBOT.unpack_from(data, _O["robot.power"])
        flags = _FLAGS_BY_CONTROL.get(control, 0)
        struct.pack_into("<I", self._out.data, _FLAGS, flags)
        refusal = command_refusal(power, control, error)[0]
        if state == fp.FriState.CMD and refusal is None:
            if not self._commanding:
                self._enter(data, period, now)
            elif not self._refused:
                self._command_step(now)
        else:
            if self._request == KrlRequest.START and refusal is not None:
                self._refusals[refusal] += 1
                self._request = KrlRequest.STOP
            elif self._commanding and state != fp.FriState.CMD:
                if self._request == KrlRequest.START:
                    counts["lost"] += 1
                    self._request = KrlRequest.STOP
            self._commanding = False
            self._out.data[_CART] = data[_MIRROR]
            if flags & fp.CmdFlag.JNTPOS:
                np.add(np.frombuffer(data, "<f4", fp.N_JOINTS, _JNT_CMD),
                       np.frombuffer(data, "<f4", fp.N_JOINTS, _JNT_OFFSET), out=self._jnt)
        struct.pack_into("<i", self._out.data, _REQUEST, self._request)
        self._send_seq += 1
        self._out.write_header(self._send_seq, seq)
        counts["answered"] += 1
        with self._lock:
            self._latest, self._latest_time = data, now
            self._sent[:] = np.frombuffer(self._out.data, np.uint8, 48, _CART.start)
        return self._out.data

    def _enter(self, data: bytes, period: float, now: float) -> None:
        """First commanding cycle: answer with the measured commanded pose itself."""
        self._commanding, self._cycles, self.command_period = True, 0, period
        self._out.data[_CART] = data[_MIRROR]
        entry = np.frombuffer(data, "<f4", 12, _MIRROR.start).reshape(3, 4).astype(float)
        self._counts["entries"] += 1
        if self.start_frame is None and lim.is_rigid_frame(entry):
            self.start_frame = entry
        self._refused = True
        if self.start_frame is not None and lim.is_rigid_frame(entry):
            c = lim.relative_coordinates(entry, self.start_frame)
            self._refused = bool(np.any(np.abs(c) > self.config.limits.half_extent + 1e-6))
        if self._refused:  # hold the entry pose and ask to leave
            self._counts["refused"] += 1
            self._request = KrlRequest.STOP
            return
        self._c, self._u, self._in_twist = c, np.zeros(6), False
        with self._lock:  # hold the entry pose until the controller speaks again
            self._target_frame, self._twist = entry, None
            self._target_version += 1
            self._target_time = now

    def _command_step(self, now: float) -> None:
        dt = self.command_period
        with self._lock:
            twist, version, stamp = self._twist, self._target_version, self._target_time
            frame = self._target_frame
        late = now - stamp > self.config.controller_timeout
        if late:
            self._counts["late"] += 1
        if version != self._seen_version:
            self._target_c = lim.relative_coordinates(frame, self.start_frame)
            self._seen_version = version
        if twist is not None and not self._in_twist:  # twist mode starts at the command
            self._target_c = self._c.copy()
        self._in_twist = twist is not None
        if twist is not None and not late:
            self._integrate_twist(twist, dt)
        self._cycles += 1
        scale = min(1.0, self._cycles * dt / self.config.ramp_time)
        self._c, self._u, shaped = lim.limit_step(self._c, self._u, self._target_c, dt,
                                                  self.config.limits, scale)
        if shaped:
            bits = int(shaped)
            for bit, name in _VIOLATION_BITS:
                if bits & bit:
                    self._shaped[name] += 1
        self._cart[...] = lim.frame_from_relative(self._c, self.start_frame)

    def _integrate_twist(self, twist: np.ndarray, dt: float) -> None:
        """target <- (p + v dt, Rot(w dt) R), re-orthonormalised, clipped to the box."""
        frame = lim.frame_from_relative(self._target_c, self.start_frame)
        frame[:, 3] += twist[:3] * dt
        frame[:, :3] = lim.orthonormalize(_rotvec(twist[3:] * dt) @ frame[:, :3])
        h = self.config.limits.half_extent
        self._target_c = np.clip(lim.relative_coordinates(frame, self.start_frame), -h, h)

    # ---- read-outs (any thread) --------------------------------------------------------------
    def feedback(self) -> Feedback | None:
        """The latest valid measurement and what was answered, or None before the first one.

        Reads only the fields it reports (cheap enough for a 50 Hz controller)."""
        with self._lock:
            data, stamp, sent = self._latest, self._latest_time, self._sent.copy()
            commanding = self._commanding and not self._refused
        if data is None:
            return None
        state, quality = struct.unpack_from("<2H", data, _O["intf.state"])
        power, control, error = _ROBOT.unpack_from(data, _O["robot.power"])
        fault, status = struct.unpack_from("<2i", data, _O["krl.int_data"] + 4 * KRL_FAULT_INDEX)
        msr = np.frombuffer(data, "<f4", 12, _O["data.msr_cart_pos"]).reshape(3, 4).astype(float)
        return Feedback(time=stamp, state=fp.FriState(state), quality=fp.FriQuality(quality),
                        power=power, control=control, drive_error=error,
                        msr_frame=msr, msr_pose=lim.pose_from_frame(msr),
                        sent_frame=sent.view("<f4").reshape(3, 4).astype(float),
                        commanding=commanding, krl_status=status, fault=fault)

    def latest_measurement(self) -> fp.MeasurementPacket | None:
        """The whole latest valid measurement packet, decoded."""
        with self._lock:
            data = self._latest
        return None if data is None else fp.decode_measurement(data)

    def statistics(self) -> Statistics:
        """A snapshot of the counters."""
        with self._lock:
            c = dict(self._counts)
            n = min(self._n_turnaround, self._turnaround.size)
            turn = self._turnaround[:n].copy()
            woken = self._wakeup[:min(self._n_wakeup, self._wakeup.size)].copy()
            data = self._latest
        rate, misses = math.nan, 0
        if data is not None:
            rate = _F32.unpack_from(data, _O["intf.answer_rate"])[0]
            misses = struct.unpack_from("<I", data, _O["intf.miss_counter"])[0]
        p50, p99, worst = p50_p99_max(turn)
        wake50, wake99, wake_max = p50_p99_max(woken)
        return Statistics(
            received=c["received"], answered=c["answered"], rejected=c["rejected"],
            rejected_by_field=dict(self._rejected_by_field),
            missed_sequence=c["missed_sequence"], stale=c["stale"],
            late_controller_cycles=c["late"], rejected_targets=c["rejected_targets"],
            shaped=dict(self._shaped), command_entries=c["entries"],
            entries_refused=c["refused"], command_mode_lost=c["lost"],
            quality_seen=dict(self._quality), turnaround_p50=p50, turnaround_p99=p99,
            turnaround_max=worst, krc_answer_rate=rate, krc_miss_counter=misses,
            wakeup_p50=wake50, wakeup_p99=wake99, wakeup_max=wake_max, held_up=c["held_up"],
            held_up_stale=c["held_up_stale"], late_answers=c["late_answers"],
            lost_while_busy=c["lost_while_busy"], command_refusals=dict(self._refusals))


def _rotvec(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the rotation vector w (3,) (Rodrigues)."""
    angle = math.sqrt(float(w @ w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * (kx @ kx)
