"""Aravis' fake GigE Vision camera (``arv-fake-gv-camera-0.8``) for the ``aravis://`` tests.

The fake camera is a real GVCP/GVSP peer: discovery, register access and a streamed test
pattern, over UDP. It listens on one interface address and GigE Vision's fixed control port
(3956), so one address holds one camera: the tests run it on 127.0.0.1, and a second one on
127.0.0.2 inside a network namespace of their own (:func:`in_network_namespace`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

BINARY = "arv-fake-gv-camera-0.8"
HERE = Path(__file__).parent
#: Discovery rounds (Aravis' own timeout each, ~1 s at most) before a started camera counts as
#: not coming up.
DISCOVERY_ROUNDS = 20


def missing() -> str | None:
    """Why the fake camera cannot run here (the reason a test skips with), or None."""
    if shutil.which(BINARY) is None:
        return f"{BINARY} not found (Debian: apt-get install --no-install-recommends aravis-tools)"
    from ballbal.errors import UserError
    from ballbal.vision.aravis_source import import_aravis

    try:
        import_aravis()
    except UserError as error:
        return str(error)
    return None


def device_id(serial: str) -> str:
    """The device id Aravis gives the fake camera of serial number ``serial``."""
    return f"Aravis-Fake-{serial}"


def start(serial: str, address: str = "127.0.0.1", image: Path | None = None
          ) -> subprocess.Popen:
    """A fake camera of serial number ``serial`` on ``address``, once Aravis sees it there
    (RuntimeError if it does not come up: the address is not this host's, or another camera
    holds its control port). It streams Aravis' test pattern, or with ``image`` (a ``.npy``
    of the raw frame) that image (:mod:`fake_gige_image`)."""
    from ballbal.vision.aravis_source import device_ids

    command = ([BINARY, "-i", address, "-s", serial] if image is None else
               [sys.executable, str(HERE / "fake_gige_image.py"), address, serial, str(image)])
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
    wanted = f"{device_id(serial)} ({address})"
    for _ in range(DISCOVERY_ROUNDS):
        if process.poll() is not None:
            raise RuntimeError(f"{command[0]} {address} {serial}: "
                               f"{process.stderr.read().strip()}")
        if wanted in device_ids():
            return process
    stop(process)
    raise RuntimeError(f"fake camera {serial} on {address}: not seen by Aravis (another "
                       f"GigE Vision device holding {address}:3956?)")


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
    process.wait(timeout=10)
    if process.stderr is not None:
        process.stderr.close()


def in_network_namespace(command: list[str]) -> list[str]:
    """``command`` run in a network namespace of its own, its loopback up with 127.0.0.2
    beside 127.0.0.1 (``unshare``: root, or an unprivileged user namespace as root)."""
    script = 'ip link set lo up && ip addr add 127.0.0.2/8 dev lo && exec "$@"'
    user = [] if os.geteuid() == 0 else ["--map-root-user"]
    return ["unshare", "--net", *user, "sh", "-c", script, "sh", *command]
