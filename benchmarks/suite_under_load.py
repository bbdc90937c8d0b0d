"""The test suite on a busy machine: N busy-loop processes beside ``python -m pytest``.

Every test that is not about real time must pass however busy the machine is; the real-time
ones may skip, with the host's reason. This starts ``--busy`` processes that spin on the CPU,
runs pytest on the given paths beside them, and prints pytest's summary line, the load
average before, during (sampled every second) and after, and pytest's exit status (which it
returns too). The busy processes end with the run (also on Ctrl-C, SIGTERM, or when this
process is killed).

    python benchmarks/suite_under_load.py [--busy N] [PATH ...] [-- PYTEST-OPTION ...]

e.g. ``python benchmarks/suite_under_load.py --busy 2 tests/rig tests/robot tests/control``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import threading
import time

#: pytest's final line: ``== 12 passed, 3 skipped in 61.02s (0:01:01) ==`` (bare with -q).
SUMMARY = re.compile(r"^=* ?(\d+ \w+.* in [0-9.]+s.*?) ?=*$")


def _spin(parent: int) -> None:
    """Busy loop, until killed or its parent is gone."""
    while os.getppid() == parent:
        for _ in range(1_000_000):
            pass


def _sample_load(stop: threading.Event, samples: list[float], period: float = 1.0) -> None:
    while not stop.wait(period):
        samples.append(os.getloadavg()[0])


def run_under_load(busy: int, paths: list[str], options: list[str]) -> int:
    """Run pytest on ``paths`` beside ``busy`` spinning processes; print and return its status."""
    before = os.getloadavg()[0]
    context = multiprocessing.get_context("spawn")
    spinners = [context.Process(target=_spin, args=(os.getpid(),), daemon=True,
                                name=f"busy-{k}") for k in range(busy)]
    for spinner in spinners:
        spinner.start()
    samples: list[float] = []
    stop = threading.Event()
    sampler = threading.Thread(target=_sample_load, args=(stop, samples), daemon=True)
    sampler.start()
    started = time.monotonic()
    summary = "(no summary line)"
    try:
        with subprocess.Popen([sys.executable, "-m", "pytest", *paths, *options],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"}) as pytest:
            for line in pytest.stdout:
                sys.stdout.write(line)
                match = SUMMARY.match(line.strip())
                if match:
                    summary = match.group(1)
        status = pytest.returncode
    finally:
        stop.set()
        for spinner in spinners:
            spinner.kill()
            spinner.join()
    elapsed = time.monotonic() - started
    during = (f"mean {sum(samples) / len(samples):.1f}, max {max(samples):.1f}" if samples
              else "not sampled")
    print(f"\nunder load: {summary}")
    print(f"busy processes {busy} on {os.cpu_count()} cores, {elapsed:.0f} s; load average "
          f"(1 min) before {before:.1f}, during {during}, after {os.getloadavg()[0]:.1f}; "
          f"pytest exit status {status}")
    return status


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the busy processes end too
    argv = sys.argv[1:] if argv is None else argv
    split = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--busy", type=int, default=2, help="busy-loop processes (default 2)")
    parser.add_argument("paths", nargs="*", default=["tests"], help="test paths (default tests)")
    args = parser.parse_args(argv[:split])
    if args.busy < 0:
        parser.error(f"--busy: {args.busy}; must be >= 0")
    return run_under_load(args.busy, args.paths, argv[split + 1:])


if __name__ == "__main__":
    sys.exit(main())
