"""FRI 1.x (KUKA LWR 4, KRC2) wire codec: frozen dataclasses <-> bytes, no networking.

The two packets, little endian, 4-byte packed, no implicit padding (``../shared/fri-protocol.md``
sections 4-6; the layout is declared here independently of any vendor header):

* measurement packet, KRC -> PC, :data:`MSR_SIZE` = 916 bytes: ``head`` (8) ``krl`` (132)
  ``intf`` (40) ``robot`` (36) ``data`` (700);
* command packet, PC -> KRC, :data:`CMD_SIZE` = 376 bytes: ``head`` (8) ``krl`` (132) ``cmd`` (236).

The layout is written once, as ``dataclasses`` fields carrying their wire type in ``metadata``;
the numpy structured dtypes :data:`MSR_DTYPE` / :data:`CMD_DTYPE` and the ``struct`` formats are
derived from it. Frames are (3, 4) arrays, row major (``[R | p]``, metres), the Jacobian (6, 7),
the mass matrix (7, 7).

Received datagrams are validated (size, datagram id, packet size field, state and quality ranges,
finite floats); a bad one raises :class:`RemoteProtocolError` naming the field. Trying to encode a
value that does not fit its wire type raises :class:`LocalProtocolError` (h11's split: whose fault).

:class:`PacketBuffer` is a preallocated packet with writable numpy views of every field, for
encoding on a hot path without allocation.
"""

from __future__ import annotations

import dataclasses
import functools
import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import Any

import numpy as np

N_JOINTS = 7
USER_SIZE = 16
HEADER_SIZE = 8
MSR_SIZE = 916
CMD_SIZE = 376
MSR_DATAGRAM_ID = 0x2006
CMD_DATAGRAM_ID = 0x1005
DEFAULT_PORT = 49938
SEQ_MODULUS = 1 << 16


class FriState(IntEnum):
    """``intf.state``: the interface state the KRC reports."""

    OFF = 0
    MON = 1
    CMD = 2


class FriQuality(IntEnum):
    """``intf.quality``: the KRC's grade of the link (commanding needs at least BAD; KRL waits for
    PERFECT before ``friStart``)."""

    UNACCEPTABLE = 0
    BAD = 1
    OK = 2
    PERFECT = 3


class FriControl(IntEnum):
    """``robot.control``: the active control strategy (KRL ``$stiffness.strategy`` / 10)."""

    OTHER = 0
    POSITION = 1
    CART_IMP = 2
    JNT_IMP = 3


class CmdFlag(IntFlag):
    """``cmd.cmd_flags``: which command fields are valid."""

    JNTPOS = 0x0001
    JNTTRQ = 0x0004
    JNTSTIFF = 0x0010
    JNTDAMP = 0x0020
    CARTPOS = 0x0100
    TCPFT = 0x0400
    CARTSTIFF = 0x1000
    CARTDAMP = 0x2000


class ProtocolError(Exception):
    """A packet that breaks the FRI layout.

    Parameters
    ----------
    field : dotted field name, e.g. ``"head.datagram_id"`` or ``"data.msr_cart_pos"``.
    message : what is wrong with it.
    """

    side = "protocol"

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{self.side}: {field}: {message}")


class RemoteProtocolError(ProtocolError):
    """The peer sent a datagram that is not a valid packet (the remote side's fault)."""

    side = "remote sent a bad packet"


class LocalProtocolError(ProtocolError):
    """We tried to encode a value that does not fit the wire format (our own fault)."""

    side = "cannot encode"


_RANGES = {"u2": (0, 0xFFFF), "u4": (0, 0xFFFFFFFF), "i4": (-(1 << 31), (1 << 31) - 1)}


def _wire(code: str, shape: tuple[int, ...] = ()) -> Any:
    """A dataclass field with its wire type (numpy code without byte order) and shape."""
    if shape:
        return field(default_factory=lambda: np.zeros(shape, dtype="<" + code),
                     metadata={"code": code, "shape": shape})
    return field(default=0.0 if code == "f4" else 0, metadata={"code": code, "shape": ()})


@functools.cache
def _wire_fields(block: type) -> tuple[tuple[str, str, tuple[int, ...]], ...]:
    """(name, code, shape) of a block's fields, in wire order."""
    return tuple((f.name, f.metadata["code"], f.metadata["shape"])
                 for f in dataclasses.fields(block))


class _Block:
    """Validates and freezes wire fields: arrays become read-only, scalars plain Python numbers.

    A read-only array of the right dtype and shape (a view of a received packet) is kept as is.
    """

    def __post_init__(self) -> None:
        for name, code, shape in _wire_fields(type(self)):
            value = getattr(self, name)
            if shape:
                if (isinstance(value, np.ndarray) and not value.flags.writeable
                        and value.shape == shape and value.dtype == np.dtype("<" + code)):
                    continue
                array = np.array(value, dtype="<" + code)
                if array.shape != shape:
                    raise LocalProtocolError(name, f"shape {array.shape}, expected {shape}")
                array.setflags(write=False)
                object.__setattr__(self, name, array)
            elif code == "f4":
                object.__setattr__(self, name, float(value))
            else:
                low, high = _RANGES[code]
                if not low <= int(value) <= high:
                    raise LocalProtocolError(name, f"{value} outside [{low}, {high}]")
                object.__setattr__(self, name, int(value))


@dataclass(frozen=True, eq=False)
class Header(_Block):
    """``head``, 8 bytes, same in both directions."""

    send_seq_count: int = _wire("u2")
    refl_seq_count: int = _wire("u2")
    packet_size: int = _wire("u2")
    datagram_id: int = _wire("u2")


@dataclass(frozen=True, eq=False)
class KrlData(_Block):
    """``krl``, 132 bytes: ``$FRI_TO_*`` (measurement) or ``$FRI_FRM_*`` (command), 0-based.

    ``real_data`` (16,) float32, ``int_data`` (16,) int32, ``bool_data`` bit i = KRL index i+1.
    """

    real_data: np.ndarray = _wire("f4", (USER_SIZE,))
    int_data: np.ndarray = _wire("i4", (USER_SIZE,))
    bool_data: int = _wire("u2")
    fill: int = _wire("u2")


@dataclass(frozen=True, eq=False)
class InterfaceState(_Block):
    """``intf``, 40 bytes: state, quality, sample times (s) and the KRC's link statistics."""

    timestamp: float = _wire("f4")
    state: int = _wire("u2")
    quality: int = _wire("u2")
    desired_msr_sample_time: float = _wire("f4")
    desired_cmd_sample_time: float = _wire("f4")
    safety_limits: float = _wire("f4")
    answer_rate: float = _wire("f4")
    latency: float = _wire("f4")
    jitter: float = _wire("f4")
    miss_rate: float = _wire("f4")
    miss_counter: int = _wire("u4")


@dataclass(frozen=True, eq=False)
class RobotState(_Block):
    """``robot``, 36 bytes: drive power/error/warning bitfields, strategy, temperatures (7,)."""

    power: int = _wire("u2")
    control: int = _wire("u2")
    error: int = _wire("u2")
    warning: int = _wire("u2")
    temperature: np.ndarray = _wire("f4", (N_JOINTS,))


@dataclass(frozen=True, eq=False)
class RobotData(_Block):
    """``data``, 700 bytes. Frames (3, 4) row major in m; joints (7,) rad; torques (7,) Nm;
    ``est_ext_tcp_ft`` (6,) Fx Fy Fz Tz Ty Tx; ``jacobian`` (6, 7) rows X Y Z RZ RY RX;
    ``mass_matrix`` (7, 7); ``gravity`` (7,) joint torques."""

    msr_jnt_pos: np.ndarray = _wire("f4", (N_JOINTS,))
    msr_cart_pos: np.ndarray = _wire("f4", (3, 4))
    cmd_jnt_pos: np.ndarray = _wire("f4", (N_JOINTS,))
    cmd_jnt_pos_fri_offset: np.ndarray = _wire("f4", (N_JOINTS,))
    cmd_cart_pos: np.ndarray = _wire("f4", (3, 4))
    cmd_cart_pos_fri_offset: np.ndarray = _wire("f4", (3, 4))
    msr_jnt_trq: np.ndarray = _wire("f4", (N_JOINTS,))
    est_ext_jnt_trq: np.ndarray = _wire("f4", (N_JOINTS,))
    est_ext_tcp_ft: np.ndarray = _wire("f4", (6,))
    jacobian: np.ndarray = _wire("f4", (6, N_JOINTS))
    mass_matrix: np.ndarray = _wire("f4", (N_JOINTS, N_JOINTS))
    gravity: np.ndarray = _wire("f4", (N_JOINTS,))


@dataclass(frozen=True, eq=False)
class CommandData(_Block):
    """``cmd``, 236 bytes: ``cmd_flags`` (:class:`CmdFlag`) and the commanded quantities.

    ``cart_pos`` (3, 4) frame in m; ``add_tcp_ft``, ``cart_stiffness``, ``cart_damping`` (6,) in
    the order X Y Z then Z Y X rotations; joint fields (7,).
    """

    cmd_flags: int = _wire("u4")
    jnt_pos: np.ndarray = _wire("f4", (N_JOINTS,))
    cart_pos: np.ndarray = _wire("f4", (3, 4))
    add_jnt_trq: np.ndarray = _wire("f4", (N_JOINTS,))
    add_tcp_ft: np.ndarray = _wire("f4", (6,))
    jnt_stiffness: np.ndarray = _wire("f4", (N_JOINTS,))
    jnt_damping: np.ndarray = _wire("f4", (N_JOINTS,))
    cart_stiffness: np.ndarray = _wire("f4", (6,))
    cart_damping: np.ndarray = _wire("f4", (6,))


@dataclass(frozen=True, eq=False)
class MeasurementPacket:
    """A whole measurement packet (KRC -> PC)."""

    head: Header = field(default_factory=Header)
    krl: KrlData = field(default_factory=KrlData)
    intf: InterfaceState = field(default_factory=InterfaceState)
    robot: RobotState = field(default_factory=RobotState)
    data: RobotData = field(default_factory=RobotData)


@dataclass(frozen=True, eq=False)
class CommandPacket:
    """A whole command packet (PC -> KRC)."""

    head: Header = field(default_factory=Header)
    krl: KrlData = field(default_factory=KrlData)
    cmd: CommandData = field(default_factory=CommandData)


def _layout(packet_type: type) -> list[tuple[str, type, str, str, tuple[int, ...]]]:
    """(group, block type, field, code, shape) in wire order."""
    rows = []
    for group in dataclasses.fields(packet_type):
        block = group.default_factory  # type: ignore[misc]
        for f in dataclasses.fields(block):
            rows.append((group.name, block, f.name, f.metadata["code"], f.metadata["shape"]))
    return rows


def _dtype(layout: list) -> np.dtype:
    return np.dtype([(f"{g}.{n}", "<" + c, s) for g, _, n, c, s in layout])


def _struct_format(layout: list) -> str:
    chars = {"u2": "H", "u4": "I", "i4": "i", "f4": "f"}
    return "<" + "".join(f"{int(np.prod(s)) if s else ''}{chars[c]}" for _, _, _, c, s in layout)


_MSR_LAYOUT = _layout(MeasurementPacket)
_CMD_LAYOUT = _layout(CommandPacket)
MSR_DTYPE = _dtype(_MSR_LAYOUT)
CMD_DTYPE = _dtype(_CMD_LAYOUT)
MSR_FORMAT = _struct_format(_MSR_LAYOUT)
CMD_FORMAT = _struct_format(_CMD_LAYOUT)
assert MSR_DTYPE.itemsize == MSR_SIZE == struct.calcsize(MSR_FORMAT)
assert CMD_DTYPE.itemsize == CMD_SIZE == struct.calcsize(CMD_FORMAT)

#: Byte offsets of the fields the hot paths read with ``struct`` directly.
OFFSET = {name: MSR_DTYPE.fields[name][1] for name in MSR_DTYPE.names}
CMD_OFFSET = {name: CMD_DTYPE.fields[name][1] for name in CMD_DTYPE.names}


class _WireSpec:
    """What a received packet of one kind must satisfy, and where its floats are."""

    def __init__(self, kind: str, dtype: np.dtype, size: int, datagram_id: int) -> None:
        self.kind, self.dtype, self.size, self.datagram_id = kind, dtype, size, datagram_id
        # a float32 is NaN or infinite when its exponent bits are all set; ``_exponent`` masks
        # them at the float words, and ``_all_set`` is what they read then (elsewhere a value
        # the zero mask can never produce)
        self._exponent = np.zeros(size // 4, dtype="<u4")
        self._all_set = np.full(size // 4, 0xFFFFFFFF, dtype="<u4")
        self._names: dict[int, str] = {}
        for name in dtype.names:
            sub, offset = dtype.fields[name][:2]
            if sub.base.kind == "f":
                count = sub.itemsize // 4
                first = offset // 4
                self._exponent[first:first + count] = 0x7F800000
                self._all_set[first:first + count] = 0x7F800000
                for i in range(count):
                    self._names[first + i] = f"{name}[{i}]" if count > 1 else name

    def validate(self, data: bytes | bytearray | memoryview) -> None:
        """Raise :class:`RemoteProtocolError` unless ``data`` is a well-formed packet."""
        if len(data) != self.size:
            raise RemoteProtocolError("size", f"{len(data)} bytes, a {self.kind} packet has "
                                      f"{self.size}")
        _, _, packet_size, datagram_id = _HEAD.unpack_from(data, 0)
        if datagram_id != self.datagram_id:
            raise RemoteProtocolError("head.datagram_id", f"0x{datagram_id:04x}, a {self.kind} "
                                      f"packet has 0x{self.datagram_id:04x}")
        if packet_size != self.size:
            raise RemoteProtocolError("head.packet_size", f"{packet_size}, expected {self.size}")
        bad = (np.frombuffer(data, dtype="<u4") & self._exponent) == self._all_set
        if bad.any():
            raise RemoteProtocolError(self._names[int(np.argmax(bad))], "not a finite number")


_HEAD = struct.Struct("<4H")
_STATE_QUALITY = struct.Struct("<2H")
_MSR_SPEC = _WireSpec("measurement", MSR_DTYPE, MSR_SIZE, MSR_DATAGRAM_ID)
_CMD_SPEC = _WireSpec("command", CMD_DTYPE, CMD_SIZE, CMD_DATAGRAM_ID)


def validate_measurement(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """Check a received datagram is a valid measurement packet; return its (state, quality).

    Raises
    ------
    RemoteProtocolError
        On a wrong size, datagram id or packet size field, a state outside MON/CMD, a quality
        outside 0..3, or a float that is NaN or infinite; ``field`` names the culprit.
    """
    _MSR_SPEC.validate(data)
    state, quality = _STATE_QUALITY.unpack_from(data, OFFSET["intf.state"])
    if state not in (FriState.MON, FriState.CMD):
        raise RemoteProtocolError("intf.state", f"{state}, expected 1 (MON) or 2 (CMD)")
    if quality > FriQuality.PERFECT:
        raise RemoteProtocolError("intf.quality", f"{quality}, expected 0..3")
    return state, quality


def validate_command(data: bytes | bytearray | memoryview) -> None:
    """Check a received datagram is a valid command packet (the KRC side's check).

    Raises
    ------
    RemoteProtocolError
        On a wrong size, datagram id, packet size field or a non-finite float.
    """
    _CMD_SPEC.validate(data)


def _decode(data: bytes | bytearray | memoryview, packet_type: type, layout: list,
            dtype: np.dtype) -> Any:
    record = np.frombuffer(bytes(data), dtype=dtype)[0]  # read-only: the arrays are its views
    groups: dict[str, dict[str, Any]] = {}
    for (group, _, name, _, shape), value in zip(layout, record.item()):
        groups.setdefault(group, {})[name] = record[f"{group}.{name}"] if shape else value
    blocks = {g.name: g.default_factory(**groups[g.name])  # type: ignore[misc]
              for g in dataclasses.fields(packet_type)}
    return packet_type(**blocks)


def _encode(packet: Any, layout: list, dtype: np.dtype) -> bytes:
    buffer = PacketBuffer(dtype)
    for group, _, name, _, _ in layout:
        buffer.view(f"{group}.{name}")[...] = getattr(getattr(packet, group), name)
    return bytes(buffer.data)


def decode_measurement(data: bytes | bytearray | memoryview) -> MeasurementPacket:
    """Validate and decode a measurement packet (see :func:`validate_measurement`)."""
    validate_measurement(data)
    return _decode(data, MeasurementPacket, _MSR_LAYOUT, MSR_DTYPE)


def decode_command(data: bytes | bytearray | memoryview) -> CommandPacket:
    """Validate and decode a command packet (see :func:`validate_command`)."""
    validate_command(data)
    return _decode(data, CommandPacket, _CMD_LAYOUT, CMD_DTYPE)


def encode_measurement(packet: MeasurementPacket) -> bytes:
    """The 916 bytes of a measurement packet, exactly as its fields say (no fields filled in)."""
    return _encode(packet, _MSR_LAYOUT, MSR_DTYPE)


def encode_command(packet: CommandPacket) -> bytes:
    """The 376 bytes of a command packet, exactly as its fields say (no fields filled in)."""
    return _encode(packet, _CMD_LAYOUT, CMD_DTYPE)


class PacketBuffer:
    """A preallocated packet: a ``bytearray`` with writable numpy views of every field.

    Parameters
    ----------
    dtype : :data:`MSR_DTYPE` or :data:`CMD_DTYPE`.

    Attributes
    ----------
    data : the packet's bytes (pass it to ``socket.sendto`` as is).

    ``view(name)`` returns the field's view: shape ``(1,)`` for scalars (write ``view[0] = v``),
    the field's own shape for arrays, e.g. ``(3, 4)`` for ``"cmd.cart_pos"``.
    """

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.data = bytearray(dtype.itemsize)
        record = np.frombuffer(self.data, dtype=dtype)
        self._views = {name: (record[name] if record[name].ndim == 1 else record[name][0])
                       for name in dtype.names}

    def view(self, name: str) -> np.ndarray:
        """Writable numpy view of field ``name`` (``"group.field"``)."""
        return self._views[name]

    def write_header(self, send_seq_count: int, refl_seq_count: int) -> None:
        """Fill ``head``: the two counters (wrapped to u16), the size and the datagram id."""
        datagram_id = MSR_DATAGRAM_ID if self.dtype is MSR_DTYPE else CMD_DATAGRAM_ID
        _HEAD.pack_into(self.data, 0, send_seq_count % SEQ_MODULUS,
                        refl_seq_count % SEQ_MODULUS, len(self.data), datagram_id)


def read_header(data: bytes | bytearray | memoryview) -> tuple[int, int, int, int]:
    """(send_seq_count, refl_seq_count, packet_size, datagram_id) of a datagram (>= 8 bytes)."""
    return _HEAD.unpack_from(data, 0)
