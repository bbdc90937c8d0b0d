"""Measurement packets for session tests, written with ``struct`` at the documented offsets."""

from __future__ import annotations

import struct

import numpy as np

HOME = np.array([[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.4]])


def measurement(seq: int, state: int = 1, quality: int = 3, cmd_frame: np.ndarray = HOME,
                msr_frame: np.ndarray | None = None, power: int = 0x7F,
                period: float = 0.002, krl_status: int = 10, fault: int = 0) -> bytes:
    """A valid 916-byte measurement packet."""
    b = bytearray(916)
    struct.pack_into("<4H", b, 0, seq % 65536, 0, 916, 0x2006)
    struct.pack_into("<i", b, 72 + 4 * 14, fault)
    struct.pack_into("<i", b, 72 + 4 * 15, krl_status)
    struct.pack_into("<f2H3f", b, 140, 1.0, state, quality, period, period, 1.0)
    struct.pack_into("<4fI", b, 160, 1.0, 1e-4, 1e-5, 0.0, 0)
    struct.pack_into("<4H", b, 180, power, 2, 0, 0)
    struct.pack_into("<12f", b, 244, *np.asarray(msr_frame if msr_frame is not None
                                                 else cmd_frame).reshape(-1))
    struct.pack_into("<12f", b, 348, *np.asarray(cmd_frame).reshape(-1))
    return bytes(b)


def sent_frame(answer: bytes | bytearray) -> np.ndarray:
    """The (3, 4) ``cartPos`` of a command packet."""
    return np.array(struct.unpack_from("<12f", answer, 172), dtype=float).reshape(3, 4)


_FLOAT_SPANS = ((8, 16), (140, 1), (148, 7), (188, 7), (216, 175))


def is_valid_measurement(data: bytes) -> bool:
    """An oracle independent of the codec: what the client must accept."""
    if len(data) != 916 or struct.unpack_from("<2H", data, 4) != (916, 0x2006):
        return False
    state, quality = struct.unpack_from("<2H", data, 144)
    floats = np.concatenate([np.frombuffer(data, "<f4", n, off) for off, n in _FLOAT_SPANS])
    period = struct.unpack_from("<f", data, 152)[0]
    return (state in (1, 2) and quality <= 3 and bool(np.all(np.isfinite(floats)))
            and 0 < period <= 0.1)
