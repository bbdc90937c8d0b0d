"""A hostile peer of the FRI client: other ports of 127.0.0.1 sending stray valid measurement
packets, garbage and a flood, and counting every datagram that comes back to them.

Run as a process of its own (no interpreter lock shared with the client under test)::

    python tests/robot/hostile_peer.py CLIENT_PORT SECONDS RATE

sends ``RATE`` datagrams/s for ``SECONDS`` s to ``127.0.0.1:CLIENT_PORT`` from ``SOCKETS``
ports (on a 1 ms grid: a late burst is caught up at once, so the rate holds on average),
one in ten a valid measurement packet (CMD, PERFECT, any counter), the rest garbage (random
bytes of any length, or 916 bytes with a measurement header), reads whatever reaches its ports
and prints ``sent=... valid=... answers=...``: ``answers`` are datagrams the client sent to
a source that is not the KRC (must be 0).

:func:`flood_beside_krc` is the whole scenario (the test's, and at length
``benchmarks/bench_fri_hostile.py``'s): ``ballbal virtual-krc`` at 2 ms in a process of its
own, the FRI client (``FriClient``) here in command mode, the hostile peer beside them.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fri_helpers import measurement

LOOPBACK = "127.0.0.1"
SOCKETS = 4
VALID_SHARE = 0.1


def datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` datagrams: valid measurement packets, random bytes, and 916 bytes of garbage
    behind a measurement header."""
    out = []
    for kind in rng.random(n):
        if kind < VALID_SHARE:
            out.append(measurement(int(rng.integers(65536)), state=2))
        elif kind < 0.55:
            out.append(rng.bytes(int(rng.integers(1, 1200))))
        else:
            out.append(measurement(0)[:8] + rng.bytes(908))
    return out


def run(client_port: int, seconds: float, rate: float, seed: int = 0) -> dict[str, int]:
    """Send and listen for ``seconds``; return the counts (see the module docstring)."""
    rng = np.random.default_rng(seed)
    socks = []
    for _ in range(SOCKETS):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((LOOPBACK, 0))
        sock.setblocking(False)
        socks.append(sock)
    pool = datagrams(rng, 2000)
    valid = {id(d) for d in pool if len(d) == 916 and d[144] == 2 and d[146] == 3}
    destination = (LOOPBACK, client_port)
    counts = {"sent": 0, "valid": 0, "answers": 0, "refused": 0}
    start = time.perf_counter()
    k = 0
    while (now := time.perf_counter()) - start < seconds:
        due = int((now - start) * rate)
        while counts["sent"] < due:
            data = pool[k % len(pool)]
            try:
                socks[k % SOCKETS].sendto(data, destination)
            except OSError:  # the client's socket queue full, or it is gone
                counts["refused"] += 1
            counts["sent"] += 1
            counts["valid"] += id(data) in valid
            k += 1
        counts["answers"] += _read_all(socks)
        time.sleep(max(0.0, start + (due + rate * 1e-3) / rate - time.perf_counter()))
    time.sleep(0.05)  # an answer still on its way
    counts["answers"] += _read_all(socks)
    for sock in socks:
        sock.close()
    return counts


def _read_all(socks: list[socket.socket]) -> int:
    n = 0
    for sock in socks:
        while True:
            try:
                sock.recv(2048)
            except (BlockingIOError, ConnectionRefusedError):
                break
            n += 1
    return n


def _counts(text: str) -> dict[str, int]:
    return {key: int(value) for key, value in re.findall(r"(\w+)=(\d+)", text)}


def flood_beside_krc(seconds: float, rate: float, cycle_ms: int = 2) -> dict[str, object]:
    """The simulated KRC and the client in command mode while the hostile peer floods the
    client's port for ``seconds`` at ``rate`` datagrams/s. Returns what happened during the
    flood: the hostile peer's counts (``flood``), the answers the KRC missed (its own miss
    counter as the client last saw it, so the teardown's are not among them:
    ``krc_missed``), the client's ``lost_while_busy``, ``late_answers``, ``held_up_stale``
    and ``dropped_foreign`` over the same span, ``host_stalls`` (the misses not lost while
    busy), the KRC's report at the end (``krc``), whether the kernel filters the sources
    (``kernel_filter``) and the FRI thread runs real-time (``realtime``)."""
    from ballbal.robot import fri_protocol as fp
    from ballbal.robot.fri_thread import FriClient
    from ballbal.robot.transport import UdpTransport

    transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
    port = transport.local_address[1]
    krc = subprocess.Popen(
        [sys.executable, "-m", "ballbal", "virtual-krc", "--port", "0", "--client-port",
         str(port), "--duration", str(seconds + 60), "--seed", "5", "--cycle-ms",
         str(cycle_ms)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = FriClient(transport).start()
    hostile = None
    try:
        if not client.wait_for(lambda f: f.state == fp.FriState.MON, 15.0):
            raise RuntimeError("the simulated KRC never opened FRI")
        client.session.request_command_mode()
        if not client.wait_for(lambda f: f.state == fp.FriState.CMD, 10.0):
            raise RuntimeError(f"no command mode: {client.session.feedback()}")
        before = client.statistics()
        hostile = subprocess.Popen([sys.executable, str(Path(__file__)), str(port),
                                    str(seconds), str(rate)], stdout=subprocess.PIPE, text=True)
        flood = _counts(hostile.communicate(timeout=seconds + 30)[0])
        after = client.statistics()
    finally:
        client.stop()
        transport.close()
        if hostile is not None and hostile.poll() is None:
            hostile.kill()
        krc.send_signal(signal.SIGINT)
        report = _counts(krc.communicate(timeout=10)[0])
    span = {name: getattr(after, name) - getattr(before, name)
            for name in ("krc_miss_counter", "lost_while_busy", "late_answers", "held_up_stale",
                         "dropped_foreign", "answered")}
    return {"flood": flood, "krc_missed": span.pop("krc_miss_counter"), **span,
            "host_stalls": after.krc_miss_counter - before.krc_miss_counter
            - span["lost_while_busy"], "krc": report, "kernel_filter": transport.kernel_filter,
            "realtime": after.realtime}


if __name__ == "__main__":
    port, seconds, rate = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
    counts = run(port, seconds, rate)
    print(" ".join(f"{key}={value}" for key, value in counts.items()), flush=True)
