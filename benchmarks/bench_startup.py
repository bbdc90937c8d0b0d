"""Start-up of the command line: whole commands, wall clock, as a user waits for them.

    python benchmarks/bench_startup.py [--runs 5]

Targets: ``ballbal --help`` <= 0.3 s; ``ballbal design --ball basketball`` <= 1.25 x
``python -c "import control"`` (the library the design needs); ``ballbal simulate`` of the
embedded default (10 s simulated) <= 2 s with the compiled kernels cached. Peers, measured in the
same run: ``python -c "import control"`` and ``python -c "import numpy"``; every command is
printed as a ratio to both. One untimed run of each first (it fills the kernel cache, Python's
bytecode cache and the file cache), then the commands in turn, ``--runs`` times, so a load on the
host falls on all of them alike; min and median in seconds, and the load average before and after.
The commands run without ``PYTHONDONTWRITEBYTECODE``: an install has its bytecode, and without
it every start compiles ballbal's sources again (0.2-0.3 s of ``simulate``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def ballbal_command() -> list[str]:
    """The ``ballbal`` entry point of this interpreter's environment, else ``python -m ballbal``."""
    script = Path(sys.executable).with_name("ballbal")
    return [str(script)] if script.exists() else [sys.executable, "-m", "ballbal"]


def commands(out: Path) -> dict[str, list[str]]:
    """What is timed, by name: the two peers, then the commands."""
    ballbal = ballbal_command()
    return {"python -c 'import control'": [sys.executable, "-c", "import control"],
            "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
            "ballbal --help": [*ballbal, "--help"],
            "ballbal design --ball basketball": [*ballbal, "design", "--ball", "basketball",
                                                 "--out", str(out)],
            "ballbal simulate (10 s)": [*ballbal, "simulate", "--out", str(out)]}


#: Each command's target: (seconds, or a factor of the first peer, or None), as printed.
TARGETS = {"ballbal --help": ("s", 0.3), "ballbal design --ball basketball": ("x control", 1.25),
           "ballbal simulate (10 s)": ("s", 2.0)}


#: The commands' environment: this one, with Python's bytecode cache written and read.
ENVIRONMENT = {key: value for key, value in os.environ.items()
               if key != "PYTHONDONTWRITEBYTECODE"}


def wall_time(argv: list[str]) -> float:
    """Seconds from starting ``argv`` to its exit (a failure is an error, not a number)."""
    start = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=True,
                   env=ENVIRONMENT)
    return time.perf_counter() - start


def measure(argvs: dict[str, list[str]], runs: int) -> dict[str, list[float]]:
    """Each command's wall times: one untimed run each, then ``runs`` rounds in turn."""
    for argv in argvs.values():
        wall_time(argv)
    times: dict[str, list[float]] = {name: [] for name in argvs}
    for _ in range(runs):
        for name, argv in argvs.items():
            times[name].append(wall_time(argv))
    return times


def verdict(name: str, median: float, control: float) -> str:
    """The target of ``name`` and whether the median meets it."""
    if name not in TARGETS:
        return "peer"
    unit, bound = TARGETS[name]
    limit = bound * control if unit == "x control" else bound
    met = "met" if median <= limit else f"NOT met by {median - limit:.2f} s"
    return f"<= {bound:g} {unit} ({limit:.2f} s): {met}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed runs of each command")
    args = parser.parse_args()
    env_note = os.environ.get("NUMBA_CACHE_DIR", "the default kernel cache")
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        times = measure(commands(Path(out)), args.runs)
    medians = {name: statistics.median(values) for name, values in times.items()}
    control, numpy = medians["python -c 'import control'"], medians["python -c 'import numpy'"]
    print(f"{args.runs} runs each, load average {load_before:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after, kernels from {env_note}")
    print(f"{'command':34} {'min s':>6} {'median s':>8} {'/control':>8} {'/numpy':>7}  target")
    for name, values in times.items():
        median = medians[name]
        print(f"{name:34} {min(values):6.2f} {median:8.2f} {median / control:8.2f} "
              f"{median / numpy:7.2f}  {verdict(name, median, control)}")


if __name__ == "__main__":
    main()
