"""The FRI codec against bytes built by hand at the offsets of ``fri-protocol.md`` (4-5)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from ballbal.robot import fri_protocol as fp


def golden_measurement() -> bytearray:
    """A measurement packet written field by field at the documented byte offsets."""
    b = bytearray(916)
    struct.pack_into("<4H", b, 0, 513, 512, 916, 0x2006)
    struct.pack_into("<16f", b, 8, *[0.5 * i for i in range(16)])
    struct.pack_into("<16i", b, 72, *[-7 + i for i in range(16)])
    struct.pack_into("<2H", b, 136, 0b101, 0)
    struct.pack_into("<f2H3f", b, 140, 123.25, 2, 3, 0.002, 0.002, 1.0)
    struct.pack_into("<4fI", b, 160, 0.99, 0.0003, 0.0001, 0.01, 42)
    struct.pack_into("<4H7f", b, 180, 0x7F, 2, 0, 4, *[30.0 + i for i in range(7)])
    struct.pack_into("<7f", b, 216, *[0.1 * i for i in range(7)])                 # msrJntPos
    frame = [1.0, 0.0, 0.0, 0.5625, 0.0, 1.0, 0.0, -0.125, 0.0, 0.0, 1.0, 0.75]
    struct.pack_into("<12f", b, 244, *frame)                                      # msrCartPos
    struct.pack_into("<7f", b, 292, *[0.2 * i for i in range(7)])                 # cmdJntPos
    struct.pack_into("<7f", b, 320, *[0.001 * i for i in range(7)])               # offset
    struct.pack_into("<12f", b, 348, *[v + 0.25 for v in frame])                  # cmdCartPos
    struct.pack_into("<12f", b, 396, *[0.0] * 12)
    struct.pack_into("<7f", b, 444, *[1.5] * 7)                                   # msrJntTrq
    struct.pack_into("<7f", b, 472, *[-0.5] * 7)
    struct.pack_into("<6f", b, 500, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)             # Fx Fy Fz Tz Ty Tx
    struct.pack_into("<42f", b, 524, *[float(i) for i in range(42)])              # jacobian
    struct.pack_into("<49f", b, 692, *[float(100 + i) for i in range(49)])        # mass matrix
    struct.pack_into("<7f", b, 888, *[9.0 - i for i in range(7)])                 # gravity
    return b


def test_sizes_and_constants() -> None:
    assert fp.MSR_SIZE == 916 == fp.MSR_DTYPE.itemsize == struct.calcsize(fp.MSR_FORMAT)
    assert fp.CMD_SIZE == 376 == fp.CMD_DTYPE.itemsize == struct.calcsize(fp.CMD_FORMAT)
    assert (fp.MSR_DATAGRAM_ID, fp.CMD_DATAGRAM_ID, fp.DEFAULT_PORT) == (0x2006, 0x1005, 49938)
    assert len(struct.unpack(fp.MSR_FORMAT, bytes(916))) == 235
    assert len(struct.unpack(fp.CMD_FORMAT, bytes(376))) == 97
    # the header's own endianness self-test: 0x40490FDB is pi as little-endian float32
    assert struct.pack("<I", 0x40490FDB) == bytes([0xDB, 0x0F, 0x49, 0x40])
    assert math.isclose(np.frombuffer(struct.pack("<I", 0x40490FDB), "<f4")[0], math.pi,
                        rel_tol=1e-7)


def test_golden_measurement_decodes_to_its_fields() -> None:
    packet = fp.decode_measurement(bytes(golden_measurement()))
    assert (packet.head.send_seq_count, packet.head.refl_seq_count) == (513, 512)
    assert packet.krl.real_data[3] == 1.5 and packet.krl.int_data[0] == -7
    assert packet.krl.bool_data == 0b101
    assert packet.intf.timestamp == 123.25
    assert packet.intf.state == fp.FriState.CMD and packet.intf.quality == fp.FriQuality.PERFECT
    assert packet.intf.desired_cmd_sample_time == pytest.approx(0.002)
    assert packet.intf.answer_rate == pytest.approx(0.99) and packet.intf.miss_counter == 42
    assert packet.robot.power == 0x7F and packet.robot.control == fp.FriControl.CART_IMP
    assert packet.robot.warning == 4 and packet.robot.temperature[6] == 36.0
    frame = packet.data.msr_cart_pos
    assert frame.shape == (3, 4)
    np.testing.assert_array_equal(frame[:, 3], [0.5625, -0.125, 0.75])  # translation at 3, 7, 11
    np.testing.assert_array_equal(frame[:, :3], np.eye(3))
    assert packet.data.cmd_cart_pos[1, 3] == -0.125 + 0.25
    assert packet.data.cmd_jnt_pos_fri_offset[6] == pytest.approx(0.006)
    np.testing.assert_array_equal(packet.data.est_ext_tcp_ft, [1, 2, 3, 4, 5, 6])
    assert packet.data.jacobian.shape == (6, 7) and packet.data.jacobian[2, 3] == 2 * 7 + 3
    assert packet.data.mass_matrix.shape == (7, 7)
    assert packet.data.mass_matrix[3, 5] == 100 + 7 * 3 + 5
    assert packet.data.gravity[0] == 9.0


def test_measurement_round_trips_byte_exact() -> None:
    raw = bytes(golden_measurement())
    assert fp.encode_measurement(fp.decode_measurement(raw)) == raw


def test_golden_command_bytes() -> None:
    frame = np.array([[0.0, -1.0, 0.0, 0.4], [1.0, 0.0, 0.0, 0.1], [0.0, 0.0, 1.0, 0.3]])
    packet = fp.CommandPacket(
        head=fp.Header(7, 65535, 376, 0x1005),
        krl=fp.KrlData(int_data=np.arange(16) * 10, bool_data=1),
        cmd=fp.CommandData(cmd_flags=fp.CmdFlag.CARTPOS | fp.CmdFlag.TCPFT, cart_pos=frame,
                           cart_stiffness=[1000, 1000, 1000, 100, 100, 100],
                           cart_damping=[0.7] * 6, jnt_damping=[0.5] * 7),
    )
    raw = fp.encode_command(packet)
    assert len(raw) == 376
    assert struct.unpack_from("<4H", raw, 0) == (7, 65535, 376, 0x1005)
    assert struct.unpack_from("<16i", raw, 72)[15] == 150
    assert struct.unpack_from("<H", raw, 136) == (1,)
    assert struct.unpack_from("<I", raw, 140) == (0x0500,)
    np.testing.assert_allclose(struct.unpack_from("<12f", raw, 172), frame.reshape(-1))
    assert struct.unpack_from("<7f", raw, 300) == pytest.approx((0.5,) * 7)
    assert struct.unpack_from("<6f", raw, 328) == (1000.0,) * 3 + (100.0,) * 3
    assert struct.unpack_from("<6f", raw, 352) == pytest.approx((0.7,) * 6)
    assert fp.encode_command(fp.decode_command(raw)) == raw
    assert fp.decode_command(raw).cmd.cart_pos.shape == (3, 4)


def test_packet_buffer_views_write_the_documented_offsets() -> None:
    buffer = fp.PacketBuffer(fp.CMD_DTYPE)
    buffer.write_header(65536 + 3, 9)
    buffer.view("cmd.cart_pos")[1, 3] = 0.25
    buffer.view("krl.int_data")[15] = 10
    buffer.view("cmd.cmd_flags")[0] = fp.CmdFlag.CARTPOS
    raw = bytes(buffer.data)
    assert struct.unpack_from("<4H", raw, 0) == (3, 9, 376, 0x1005)
    assert struct.unpack_from("<f", raw, 172 + 7 * 4) == (0.25,)
    assert struct.unpack_from("<i", raw, 72 + 15 * 4) == (10,)
    assert struct.unpack_from("<I", raw, 140) == (0x100,)


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda b: b[:915], "size"),
    (lambda b: b + b"\0", "size"),
    (lambda b: b[:0], "size"),
    (lambda b: struct.pack_into("<H", b, 6, 0x1005) or b, "head.datagram_id"),
    (lambda b: struct.pack_into("<H", b, 4, 376) or b, "head.packet_size"),
    (lambda b: struct.pack_into("<H", b, 144, 0) or b, "intf.state"),
    (lambda b: struct.pack_into("<H", b, 144, 3) or b, "intf.state"),
    (lambda b: struct.pack_into("<H", b, 146, 4) or b, "intf.quality"),
    (lambda b: struct.pack_into("<f", b, 244 + 4 * 7, math.nan) or b, "data.msr_cart_pos[7]"),
    (lambda b: struct.pack_into("<f", b, 888 + 24, math.inf) or b, "data.gravity[6]"),
    (lambda b: struct.pack_into("<f", b, 140, -math.inf) or b, "intf.timestamp"),
])
def test_bad_measurements_name_the_field(mutate, field: str) -> None:
    bad = bytes(mutate(golden_measurement()))
    with pytest.raises(fp.RemoteProtocolError, match="remote sent a bad packet") as info:
        fp.decode_measurement(bad)
    assert info.value.field == field


def test_bad_command_is_a_remote_error_and_bad_values_a_local_one() -> None:
    raw = bytearray(fp.encode_command(fp.CommandPacket(head=fp.Header(1, 1, 376, 0x1005))))
    struct.pack_into("<f", raw, 172, math.nan)
    with pytest.raises(fp.RemoteProtocolError) as info:
        fp.decode_command(bytes(raw))
    assert info.value.field == "cmd.cart_pos[0]"
    with pytest.raises(fp.LocalProtocolError, match="send_seq_count"):
        fp.Header(send_seq_count=70000)
    with pytest.raises(fp.LocalProtocolError, match="cart_pos"):
        fp.CommandData(cart_pos=np.eye(4))


def test_decoded_arrays_are_read_only() -> None:
    packet = fp.decode_measurement(bytes(golden_measurement()))
    with pytest.raises(ValueError):
        packet.data.msr_cart_pos[0, 0] = 2.0
