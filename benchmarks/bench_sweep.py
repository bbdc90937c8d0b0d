"""Sweep speed on Dask: the same sweep on a local cluster of 1 and of 2 worker processes.

The case: ``--experiment`` (default the push scenario: nonlinear plant, EKF with the rig's
delays compensated by replay, 1.5 cm camera noise, pushes) cut to ``--duration`` s, swept over
``ball.mass`` (``--points`` values from 0.7 to 1.3 kg) with ``--seeds`` seeds per point -- by
default 8 points x 4 seeds x 10 s = 320 simulated s. For each cluster size a fresh
``LocalCluster`` (one single-threaded process per worker, 127.0.0.1) starts, its workers load
the compiled kernels (timed apart), then ``sim.sweep.run_sweep`` runs every run into a fresh
directory. Both clusters stay up and the measurements take turns, ``--repeat`` rounds of: the
same tasks in this process without Dask (one core's speed, the yardstick), 1 worker, 2
workers, so that a neighbour's load falls on all three alike. Printed: simulated seconds per
wall second of the runs (the warm-up excluded), median and range, and per CPU second of the
processes that simulate (which a neighbour's load does not change: equal per-CPU rates on 1
and 2 workers mean the work scales, and the wall ratio is then the cores the host gave); the
ratios 2 workers /
1 worker and 1 worker / in-process (what Dask costs), per round; and the load average, since
the host is shared.

    python benchmarks/bench_sweep.py [--points 8] [--seeds 4] [--duration 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ballbal.config import load_experiment
from ballbal.sim.sweep import dask_client, missing_tasks, run_point, run_sweep, warm_worker
from ballbal.sim.sweep_grid import sweep_points


def in_process(points) -> tuple[float, float]:
    """Simulated s per wall s and per CPU s of the sweep's tasks run here, one after the other,
    without Dask: the speed of one core the workers are measured against."""
    start, cpu, simulated = time.perf_counter(), time.process_time(), 0.0
    for point, seeds in missing_tasks(points, set()):
        simulated += sum(r["seconds"] for r in run_point(points.experiments[point], seeds))
    return (simulated / (time.perf_counter() - start),
            simulated / (time.process_time() - cpu))


def _cpu(client) -> float:
    """CPU s used so far by the cluster's worker processes, together."""
    return sum(client.run(time.process_time).values())


def on_cluster(points, client) -> tuple[float, float, float]:
    """(simulated s per wall s, simulated s per CPU s of the workers, warm-up s) of the sweep
    into a fresh directory."""
    cpu = _cpu(client)
    with tempfile.TemporaryDirectory() as folder:
        run = run_sweep(points, Path(folder) / "sweep", client)
    return run.rate, run.simulated_s / (_cpu(client) - cpu), run.warm_up_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="push")
    parser.add_argument("--points", type=int, default=8)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    base = load_experiment(args.experiment)
    points = sweep_points(base, [f"simulation.duration={args.duration}",
                                 f"ball.mass=0.7:1.3:{args.points}"], seeds=args.seeds)
    print(f"{base.name}: {args.points} points x {args.seeds} seeds x {args.duration:g} s = "
          f"{args.points * args.seeds * args.duration:g} simulated s per sweep, "
          f"{args.repeat} rounds (in-process, 1 worker, 2 workers in turn)")
    warm_worker(points.experiments[0])
    names = ("in-process, no Dask", "1 Dask worker", "2 Dask workers")
    rates: dict[str, list[float]] = {name: [] for name in names}
    per_cpu: dict[str, list[float]] = {name: [] for name in names}
    with dask_client(None, 1) as one, dask_client(None, 2) as two:
        warm = {1: on_cluster(points, one)[2], 2: on_cluster(points, two)[2]}  # + the designs
        for _ in range(args.repeat):
            for name, measured in zip(names, (in_process(points), on_cluster(points, one),
                                              on_cluster(points, two))):
                rates[name].append(measured[0])
                per_cpu[name].append(measured[1])
    for name in names:
        values = rates[name]
        print(f"  {name:<20} {np.median(values):6.0f} simulated s per wall s (median; "
              f"{min(values):.0f}-{max(values):.0f}), {np.median(per_cpu[name]):.0f} per CPU s "
              "of the processes that simulate")
    ratio = np.array(rates["2 Dask workers"]) / np.array(rates["1 Dask worker"])
    cost = np.array(rates["1 Dask worker"]) / np.array(rates["in-process, no Dask"])
    print(f"  2 workers / 1 worker: {np.median(ratio):.2f}x (rounds {min(ratio):.2f}-"
          f"{max(ratio):.2f}); 1 worker / in-process: {np.median(cost):.2f}x; first warm-up "
          f"{warm[1]:.1f} s (1 worker), {warm[2]:.1f} s (2)")
    print("  load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
