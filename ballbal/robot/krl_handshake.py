"""The KRL handshake: how the PC asks the KRC's KRL program for command mode (one convention).

FRI 1.x leaves switching between monitor and command mode to the KRL program on the KRC
(``friStart`` / ``friStop``); the PC can only talk to it through the ``krl`` int slots of the
packets. ballbal's convention, kept by :mod:`ballbal.robot.fri_client` (PC side) and
:mod:`ballbal.robot.krc_sim` (the KRL side):

* ``cmd.krl.int_data[15]`` (``$FRI_FRM_INT[16]``): the PC's request, :class:`KrlRequest`
  START = 10 (go to CMD), STOP = 20 (go to MON), written on every answer;
* ``msr.krl.int_data[15]`` (``$FRI_TO_INT[16]``): KRL status, :class:`KrlStatus`;
* ``msr.krl.int_data[14]`` (``$FRI_TO_INT[15]``): the last fault, :class:`KrcFault`.

KRL calls ``friStart`` only at PERFECT quality. After a fault (interpolation error, limit,
quality lost) KRL ignores START until it has seen another request; the client, when it loses
command mode, switches its request to STOP and counts it, so command mode is re-entered only
when the user asks again.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["KRL_FAULT_INDEX", "KRL_REQUEST_INDEX", "KRL_STATUS_INDEX", "KrcFault", "KrlRequest",
           "KrlStatus"]

#: ``cmd.krl.int_data`` slot of the PC's request (``$FRI_FRM_INT[16]``).
KRL_REQUEST_INDEX = 15
#: ``msr.krl.int_data`` slot of KRL's status (``$FRI_TO_INT[16]``).
KRL_STATUS_INDEX = 15
#: ``msr.krl.int_data`` slot of the last fault (``$FRI_TO_INT[15]``).
KRL_FAULT_INDEX = 14  # right before the status: the client reads both at once


class KrlRequest(IntEnum):
    """What the PC asks KRL for (``$FRI_FRM_INT[16]``)."""

    NONE = 0
    START = 10
    STOP = 20


class KrlStatus(IntEnum):
    """What KRL reports (``$FRI_TO_INT[16]``)."""

    NONE = 0
    MONITOR = 10
    COMMAND = 20
    CLOSING = 30


class KrcFault(IntEnum):
    """Why the KRC last left command mode or refused it (``$FRI_TO_INT[15]``)."""

    NONE = 0
    INTERPOLATION = 1
    LIMIT = 2
    QUALITY = 3
    START_REFUSED = 4
