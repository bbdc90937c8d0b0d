"""Sweep speed on Dask: the same sweep on a local cluster of 1 and of 2 worker processes.

The case: ``--experiment`` (default the push scenario: nonlinear plant, EKF with the rig's
delays compensated by replay, 1.5 cm camera noise, pushes) cut to ``--duration`` s, swept over
``ball.mass`` (``--points`` values from 0.7 to 1.3 kg) with ``--seeds`` seeds per point -- by
default 8 points x 4 seeds x 10 s = 320 simulated s. For each cluster size a fresh
``LocalCluster`` (one single-threaded process per worker, 127.0.0.1) starts, its workers load
the compiled kernels (timed apart), then ``sim.sweep.run_sweep`` runs every run into a fresh
directory. Printed: simulated seconds per wall second of the runs (the warm-up excluded) for
each size, best of ``--repeat``, beside the same tasks run in this process without Dask (one
core's speed, the yardstick), the ratios 2 workers / 1 worker and 1 worker / in-process (what
Dask costs), and the load average, since the host is shared.

    python benchmarks/bench_sweep.py [--points 8] [--seeds 4] [--duration 10] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from ballbal.config import load_experiment
from ballbal.sim.sweep import dask_client, missing_tasks, run_point, run_sweep, warm_worker
from ballbal.sim.sweep_grid import sweep_points


def in_process(points, repeat: int) -> tuple[float, float]:
    """(best simulated s per wall s, its wall s) of the same tasks run here, one after the
    other, without Dask: the speed of one core the workers are measured against."""
    warm_worker(points.experiments[0])
    best = (0.0, 0.0)
    for _ in range(repeat):
        start, simulated = time.perf_counter(), 0.0
        for point, seeds in missing_tasks(points, set()):
            simulated += sum(r["seconds"] for r in run_point(points.experiments[point], seeds))
        wall = time.perf_counter() - start
        best = max(best, (simulated / wall, wall))
    return best


def measure(points, workers: int, repeat: int) -> tuple[float, float, float]:
    """(best simulated s per wall s, its wall s, the first warm-up s) on ``workers`` workers."""
    best, warm = (0.0, 0.0), None
    with dask_client(None, workers) as client:
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as folder:
                run = run_sweep(points, Path(folder) / "sweep", client)
            warm = run.warm_up_s if warm is None else warm
            best = max(best, (run.rate, run.wall_s))
    return (*best, warm)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="push")
    parser.add_argument("--points", type=int, default=8)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    base = load_experiment(args.experiment)
    points = sweep_points(base, [f"simulation.duration={args.duration}",
                                 f"ball.mass=0.7:1.3:{args.points}"], seeds=args.seeds)
    runs = args.points * args.seeds
    print(f"{base.name}: {args.points} points x {args.seeds} seeds x {args.duration:g} s = "
          f"{runs * args.duration:g} simulated s per sweep")
    rate, wall = in_process(points, args.repeat)
    print(f"  in-process, no Dask: {rate:7.0f} simulated s per wall s ({wall:.2f} s)")
    rates = {0: rate}
    for workers in (1, 2):
        start = time.perf_counter()
        rate, wall, warm = measure(points, workers, args.repeat)
        rates[workers] = rate
        print(f"  {workers} Dask worker{'s' if workers > 1 else ' '}: {rate:7.0f} simulated s per "
              f"wall s ({wall:.2f} s for {runs} runs; warm-up {warm:.1f} s, cluster start to "
              f"close {time.perf_counter() - start:.1f} s)")
    print(f"  2 workers / 1 worker: {rates[2] / rates[1]:.2f}x; 1 worker / in-process: "
          f"{rates[1] / rates[0]:.2f}x")
    print("  load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
