"""Cold compile of the first ``ballbal simulate``: CPU seconds, per compiled kernel and in all.

Runs ``ballbal simulate`` (the embedded default experiment) in a fresh interpreter with an empty
compiled-code cache (a temporary ``NUMBA_CACHE_DIR``), so every kernel it needs is compiled,
then once more on the now warm cache. CPU time, not wall time: the numbers mean the same on a
loaded machine. The per-kernel table is exclusive time (a kernel's own compilation, without the
kernels it calls, which get their own rows), from numba's ``numba:compile`` events.

    python benchmarks/bench_compile.py [--top 25] [--keep DIR] [-- simulate arguments]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

#: Runs in the child: records each compilation's CPU time, then runs the command line.
_CHILD = r"""
import json, os, sys, time
from numba.core import event

stack, rows = [], {}

class Recorder(event.Listener):
    def on_start(self, ev):
        stack.append([time.process_time(), 0.0])

    def on_end(self, ev):
        start, inner = stack.pop()
        total = time.process_time() - start
        if stack:
            stack[-1][1] += total
        d = ev.data["dispatcher"]
        name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
        row = rows.setdefault(name, [0.0, 0])
        row[0] += total - inner
        row[1] += 1

event.register("numba:compile", Recorder())
from ballbal.cli import main
sys.argv = ["ballbal", "simulate", *sys.argv[2:]]
try:
    main()
except SystemExit as stop:
    if stop.code:
        raise
with open(os.environ["BENCH_COMPILE_OUT"], "w") as f:
    json.dump(rows, f)
"""


def run_simulate(cache: Path, out: Path, args: list[str]) -> tuple[float, dict, str]:
    """(CPU s of the child, {kernel: [exclusive CPU s, compilations]}, its stderr)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), BENCH_COMPILE_OUT=str(out / "rows.json"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, "-c", _CHILD, "-", "--out", str(out / "runs"), *args],
                          env=env, capture_output=True, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode:
        sys.exit(f"simulate failed:\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, json.loads((out / "rows.json").read_text()), done.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=25, help="kernels listed (most expensive first)")
    parser.add_argument("--keep", type=Path, help="use (and keep) this cache directory")
    parser.add_argument("simulate_args", nargs="*", help="arguments of `ballbal simulate`")
    a = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = a.keep or Path(tmp) / "cache"
        cold, rows, stderr = run_simulate(cache, Path(tmp), a.simulate_args)
        warm, warm_rows, _ = run_simulate(cache, Path(tmp), a.simulate_args)
    total = sum(r[0] for r in rows.values())
    print(f"{'kernel':64s} {'CPU s':>7s} {'compiles':>8s}")
    for name, (cpu, count) in sorted(rows.items(), key=lambda kv: -kv[1][0])[: a.top]:
        print(f"{name:64s} {cpu:7.2f} {count:8d}")
    print(f"{'all compilations (' + str(sum(r[1] for r in rows.values())) + ')':64s} {total:7.2f}")
    print(f"first simulate, cold cache: {cold:.1f} CPU s; warm cache: {warm:.1f} CPU s "
          f"({sum(r[1] for r in warm_rows.values())} compilations)")
    progress = [line for line in stderr.splitlines() if "compiling" in line]
    print("progress line:", progress[0] if progress else "(none)")


if __name__ == "__main__":
    main()
