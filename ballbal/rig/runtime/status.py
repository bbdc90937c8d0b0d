"""The live status line of ``ballbal run``: one line on stderr, rewritten about 5 times a second.

    BALANCE  t 12.3 s  ball +0.004 -0.002 m  FRI PERFECT cmd  loop 2.1 ms  FRI 0.08/0.31 ms
    held 0  frames 615 lost 3 rej 2 lim 0

The line shows the supervisor state, the estimated ball position in P, the FRI quality and whether
the robot is in command mode, the latest frame arrival -> command latency of the loop, the FRI
answer turnaround (p50/p99 of the client's window), how often the host held the FRI thread up
(``Statistics.held_up``: a PC that does this often loses FRI answers) and the counters. On a terminal it is redrawn
in place (carriage return); elsewhere (a log file, a pipe) a line is printed every 2 s instead,
so logs stay readable.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

QUALITY_NAMES = ("UNACCEPTABLE", "BAD", "OK", "PERFECT")


def status_text(t: float, last: dict[str, Any], counts: dict[str, int],
                turnaround: tuple[float, ...] | None) -> str:
    """The status line for the loop's ``last`` step summary and ``counts``; ``turnaround``:
    the FRI answer's p50 and p99 (s) and, if known, the FRI thread's hold-ups."""
    state = last.get("state")
    name = getattr(state, "value", str(state)) if state is not None else "-"
    ball = last.get("ball")
    ball_text = (f"ball {ball[0]:+.3f} {ball[1]:+.3f} m" if ball is not None
                 else "ball   -      -   ")
    quality = last.get("quality", 0)
    fri = f"FRI {QUALITY_NAMES[quality] if 0 <= quality < 4 else quality}"
    latency = last.get("latency", math.nan)
    turn = ("FRI -" if turnaround is None or not all(map(math.isfinite, turnaround[:2]))
            else f"FRI {1e3 * turnaround[0]:.2f}/{1e3 * turnaround[1]:.2f} ms")
    if turnaround is not None and len(turnaround) > 2:
        turn += f"  held {turnaround[2]}"
    return (f"{name:<8} t {t:6.1f} s  {ball_text}  {fri:<16} loop {1e3 * latency:4.1f} ms  "
            f"{turn}  frames {counts.get('frames', 0)} lost {counts.get('missing_frames', 0)} "
            f"rej {counts.get('rejected', 0)} lim {counts.get('limit_violations', 0)}")


class StatusLine:
    """Redraws :func:`status_text` at most ``rate_hz`` times a second.

    Parameters
    ----------
    stream : where to write (stderr).
    rate_hz : refresh rate on a terminal.
    clock : monotonic clock, s.
    """

    def __init__(self, stream: TextIO | None = None, rate_hz: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = 1.0 / rate_hz if self.interactive else 2.0
        self._clock = clock
        self._start = clock()
        self._next = self._start
        self._width = 0
        self.lines = 0

    def update(self, last: dict[str, Any], counts: dict[str, int],
               turnaround: Callable[[], tuple[float, ...]] | None = None) -> bool:
        """Redraw if due; ``turnaround`` is only called then. Returns True if it drew."""
        now = self._clock()
        if now < self._next:
            return False
        self._next = now + self.period
        text = status_text(now - self._start, last, counts,
                           turnaround() if turnaround is not None else None)
        if self.interactive:
            pad = max(self._width - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.lines += 1
        return True

    def close(self) -> None:
        """End the line (on a terminal) so that what follows starts on a fresh one."""
        if self.interactive and self._width:
            self.stream.write("\n")
            self.stream.flush()
