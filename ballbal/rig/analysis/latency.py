"""A run's latencies and the host's stalls, from its journals (``journal.csv``, ``fri.csv``)
and its end event; ``run`` below is a :class:`ballbal.rig.analysis.analyze.RunData`.

Latencies (s, one clock):

- frame -> FRI command: from the frame's publication on the camera link (its arrival at the PC)
  to the first FRI answer sent after the loop handed the session the frame's command;
- FRI answer: from receiving a KRC packet to sending its answer, every packet (``fri.csv``);
- FRI wake-up: from the packet's arrival at the socket (the kernel's stamp) to the FRI thread
  receiving it: the host's scheduling delay of a real-time thread that was waiting for it. A
  few ms of it mean the host itself stalled (a busy or virtual machine), not ballbal's code.

Host stalls (:func:`host_stalls`): the times a real-time thread that waited for its moment was
held up for more than :data:`HOST_STALL`, the FRI thread's wake-ups and (virtual rig) the
simulated KRC's late ticks. The frame -> FRI command latency is also given over the frames with
no host stall in the :data:`STALL_REACH` s before their command went out: what the loop itself
takes where the host kept real time.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def percentiles(values: np.ndarray) -> dict[str, float | int | None]:
    """n, p50, p99 and max (ms) of the finite ``values`` (s); None for none."""
    values = values[np.isfinite(values)]
    if not values.size:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    p50, p99 = np.percentile(values, [50, 99])
    return {"n": int(values.size), "p50_ms": 1e3 * float(p50), "p99_ms": 1e3 * float(p99),
            "max_ms": 1e3 * float(values.max())}


#: A real-time thread held up this long (s) while it waited marks a stall of the host.
HOST_STALL = 1e-3
#: s before a frame's command within which a host stall counts against its latency.
STALL_REACH = 0.05


#: s a frame's copy out of the camera link may take, beside the loop's wake-up.
FRAME_COPY = 1e-3


def host_stalls(run: Any, threshold: float = HOST_STALL) -> np.ndarray:
    """Sorted times (s, the loop's clock) when the host held up a real-time thread waiting for
    its moment by more than ``threshold``: the FRI thread's wake-ups (``fri.csv``, arrival ->
    receive), the virtual rig's KRC ticks (its first late ticks, in the run's end event), and
    the loop's wake-ups for a frame it was waiting for (its step began more than ``threshold``
    plus :data:`FRAME_COPY` after the frame's publication, the previous step long done).
    None of these threads was busy then: only the host (or a busier real-time thread) held
    it up."""
    times = []
    steps = run.steps
    if {"t_publish", "t_command"} <= set(steps.columns) and len(steps) > 1:
        t, published = steps["t"].to_numpy(float), steps["t_publish"].to_numpy(float)
        done_before = np.concatenate([[np.inf], steps["t_command"].to_numpy(float)[:-1]])
        waiting = done_before < published  # (NaN compares False: no frame, no wake-up)
        times.append(t[waiting & (t - published > threshold + FRAME_COPY)])
    if not run.fri.empty and "t_arrival" in run.fri:
        woken = run.fri["t_recv"].to_numpy(float)
        times.append(woken[woken - run.fri["t_arrival"].to_numpy(float) > threshold])
    end = [e for e in run.events if e.get("kind") == "end"]
    rig = (end[0].get("rig") or {}) if end else {}
    times.append(np.array([t for t, late in rig.get("krc_late_at", []) if late > threshold],
                          dtype=float))
    return np.sort(np.concatenate(times))


def latencies(run: Any) -> dict[str, np.ndarray]:
    """Per-step frame -> FRI command and per-packet FRI answer times (s), see the docstring;
    ``frame_to_fri_clear``: frame -> FRI command of the frames with no host stall in the
    :data:`STALL_REACH` s before their command was sent."""
    steps = run.steps
    framed = steps[steps["frame_ok"] == 1]
    arrival = framed["t_publish"].to_numpy(float)
    arrival = np.where(np.isfinite(arrival), arrival, framed["t"].to_numpy(float))
    out = {"loop": (framed["t_command"] - framed["t"]).to_numpy(float),
           "frame_to_fri": np.full(len(framed), np.nan), "fri_answer": np.zeros(0),
           "fri_wakeup": np.zeros(0)}
    if not run.fri.empty:
        send, receive = run.fri["t_send"].to_numpy(float), run.fri["t_recv"].to_numpy(float)
        out["fri_answer"] = send - receive
        if "t_arrival" in run.fri:  # (journals written before the column have no stamp)
            out["fri_wakeup"] = receive - run.fri["t_arrival"].to_numpy(float)
        index = np.searchsorted(send, framed["t_command"].to_numpy(float), side="left")
        ok = index < len(send)
        out["frame_to_fri"][ok] = send[index[ok]] - arrival[ok]
    stalls = host_stalls(run)
    sent = arrival + out["frame_to_fri"]
    stalled = (np.searchsorted(stalls, sent, side="right")
               > np.searchsorted(stalls, sent - STALL_REACH, side="right"))
    out["frame_to_fri_clear"] = out["frame_to_fri"][~stalled]
    out["host_stalls"] = stalls
    return out
