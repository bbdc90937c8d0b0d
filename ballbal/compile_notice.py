"""One line on stderr when a process starts compiling ballbal's kernels (an empty cache).

numba compiles a kernel on its first call and keeps the machine code in ``NUMBA_CACHE_DIR``
(``ballbal/__init__.py``); later runs load it in milliseconds. The first run on a machine, or
after an update, compiles instead -- tens of seconds in which a command would look hung. The
line appears when the first compiler pass starts, so a run that only loads cached kernels
prints nothing.
"""

from __future__ import annotations

import os
import sys
from typing import TextIO

from ballbal._numba import numba  # noqa: F401  (the compiled-code cache first)
from numba.core import event

#: What the user reads before the first compilation of a process.
MESSAGE = ("compiling ballbal's kernels for this machine, once: about half a minute for a "
           "simulation, longer for the rig; then they load from {cache}")


class _FirstCompile(event.Listener):
    """Writes ``MESSAGE`` to a stream when the first compiler pass of the process starts."""

    def __init__(self, stream: TextIO | None) -> None:
        self.stream = stream
        self.told = False

    def on_start(self, ev: event.Event) -> None:
        if not self.told:
            self.told = True
            stream = self.stream or sys.stderr
            stream.write(MESSAGE.format(cache=os.environ.get("NUMBA_CACHE_DIR", "numba's cache"))
                         + "\n")
            stream.flush()

    def on_end(self, ev: event.Event) -> None:
        pass


_installed: list[_FirstCompile] = []


def announce_compiling(stream: TextIO | None = None) -> None:
    """Install (once per process) the listener that prints ``MESSAGE`` before the first
    compilation; ``stream`` defaults to ``sys.stderr`` at the time of printing."""
    if not _installed:
        _installed.append(_FirstCompile(stream))
        event.register("numba:run_pass", _installed[0])
