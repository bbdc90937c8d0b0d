"""Monte Carlo: many seeded runs of one experiment, in parallel threads.

Each run is the closed loop of :mod:`ballbal.sim.closed_loop` (same compiled kernel, same
estimator) with its own seed ``simulation.seed + i`` and, if asked, an initial state drawn around
the experiment's (Gaussian, std per state name). The runs are split into one contiguous block
per worker thread: the compiled loop releases the GIL, so the threads' loops run in parallel
(no processes to start, nothing to pickle) and only their short Python set-up and metrics
take turns. The linearised twin is off and the output is sampled at the control rate, since
only the metrics are kept. A run's result does not depend on the thread it ran in.

``simulate_batch`` returns a :class:`BatchResult` (per-run metrics as arrays);
``batch_summary`` turns it into text and a JSON-ready document.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from ballbal.control.design import Design
from ballbal.model.state import state_names
from ballbal.sim.closed_loop import (assemble, draw_errors, initial_state, loop_setup,
                                     run_frames, single_threaded_blas, warm_up)
from ballbal.sim.output import ball_estimation_rms

#: Per-run quantities kept (metrics.json keys, plus the estimator's ball error).
KEYS = ("settling_time_s", "overshoot_percent", "steady_state_error_m", "rms_error_m",
        "max_tilt_rad", "max_plate_acceleration_m_s2", "rejected_total_count",
        "ball_estimation_rms_m")


@dataclass(frozen=True)
class BatchResult:
    """Per-run results of a batch (R runs).

    Attributes
    ----------
    experiment : the experiment. seeds : (R,) seeds. initial : (R, n) initial states.
    values : name -> (R,) array of each ``KEYS`` quantity (NaN where undefined, e.g. never settled).
    ball_on_plate : (R,) bool. completed : (R,) bool.
    simulated_seconds : total simulated time. wall_time : s. workers : threads used.
    """

    experiment: Any
    seeds: np.ndarray
    initial: np.ndarray
    values: dict[str, np.ndarray]
    ball_on_plate: np.ndarray
    completed: np.ndarray
    simulated_seconds: float
    wall_time: float
    workers: int


def _batch_experiment(experiment: Any) -> Any:
    sim = dataclasses.replace(experiment.simulation, linear=False,
                              sample_rate_hz=experiment.controller.rate_hz)
    return dataclasses.replace(experiment, simulation=sim)


def _run_block(experiment: Any, design: Design, setup: Any, seeds: np.ndarray,
               initial: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    for seed, x0 in zip(seeds, initial):
        errors = draw_errors(experiment.noise, setup.n_frames + 1, np.random.default_rng(seed))
        raw = run_frames(setup, errors, x0=x0)
        result = assemble(experiment, design, setup, errors, raw, 0.0)
        m = result.metrics.to_dict()
        m["ball_estimation_rms_m"] = ball_estimation_rms(result)
        rows.append({"values": [m.get(k) for k in KEYS], "on": m["ball_on_plate"],
                     "completed": result.completed, "seconds": float(result.t[-1])})
    return rows


def simulate_batch(experiment: Any, design: Design, runs: int, workers: int = 2,
                   initial_spread: dict[str, float] | None = None) -> BatchResult:
    """Simulate ``runs`` seeded runs of ``experiment`` on ``workers`` threads.

    Parameters
    ----------
    experiment, design : what to simulate.
    runs : number of runs; run i uses seed ``simulation.seed + i``.
    workers : threads (one per core is best).
    initial_spread : std (SI) by state name of a Gaussian spread of the initial state around the
        experiment's, drawn from ``default_rng(simulation.seed)``; None for none.
    """
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs}")
    experiment = _batch_experiment(experiment)
    names = state_names(experiment.model_params.has_spin)
    base = initial_state(experiment)
    initial = np.tile(base, (runs, 1))
    rng = np.random.default_rng(experiment.simulation.seed)
    for name, std in (initial_spread or {}).items():
        if name not in names:
            raise ValueError(f"initial_spread.{name}: unknown state; allowed: {', '.join(names)}")
        initial[:, names.index(name)] += rng.normal(0.0, std, runs)
    seeds = experiment.simulation.seed + np.arange(runs)
    workers = max(1, min(workers, runs))
    bounds = np.linspace(0, runs, workers + 1).astype(int)
    with single_threaded_blas():
        setup = loop_setup(experiment, design)
        warm_up(setup)
        start = time.perf_counter()
        with ThreadPoolExecutor(workers) as pool:
            parts = [pool.submit(_run_block, experiment, design, setup, seeds[a:b], initial[a:b])
                     for a, b in zip(bounds, bounds[1:])]
            rows = [row for part in parts for row in part.result()]
        wall = time.perf_counter() - start
    values = {key: np.array([np.nan if r["values"][j] is None else r["values"][j] for r in rows],
                            dtype=float) for j, key in enumerate(KEYS)}
    return BatchResult(experiment, seeds, initial, values,
                       np.array([r["on"] for r in rows]), np.array([r["completed"] for r in rows]),
                       float(sum(r["seconds"] for r in rows)), wall, workers)


def batch_summary(result: BatchResult) -> tuple[str, dict[str, Any]]:
    """One-screen text and a JSON-ready document of a batch's statistics."""
    runs = len(result.seeds)
    stats: dict[str, dict[str, float | int | None]] = {}
    for key, v in result.values.items():
        finite = v[np.isfinite(v)]
        stats[key] = {"defined": int(finite.size)} | ({
            "mean": float(finite.mean()), "std": float(finite.std()), "min": float(finite.min()),
            "p50": float(np.percentile(finite, 50)), "p95": float(np.percentile(finite, 95)),
            "max": float(finite.max())} if finite.size else {})
    rate = result.simulated_seconds / result.wall_time if result.wall_time > 0 else None
    doc = {"experiment": result.experiment.name, "runs": runs,
           "seeds": [int(result.seeds[0]), int(result.seeds[-1])],
           "ball_on_plate_fraction": float(result.ball_on_plate.mean()),
           "completed_fraction": float(result.completed.mean()), "statistics": stats,
           "simulated_seconds": result.simulated_seconds, "wall_time_s": result.wall_time,
           "simulated_seconds_per_wall_second": rate, "workers": result.workers}
    lines = [f"{result.experiment.name}: {runs} runs (seeds {doc['seeds'][0]}..{doc['seeds'][1]}) "
             f"on {result.workers} threads, {result.simulated_seconds:.0f} s simulated in "
             f"{result.wall_time:.1f} s ({rate:.0f} simulated s per s)",
             f"  ball stayed on the plate in {100 * doc['ball_on_plate_fraction']:.1f} % of runs",
             "",
             f"  {'quantity':<30}{'runs':>6}{'mean':>11}{'std':>11}{'p50':>11}{'p95':>11}{'max':>11}"]
    for key, s in stats.items():
        if s["defined"]:
            lines.append(f"  {key:<30}{s['defined']:>6}" + "".join(
                f"{s[q]:>11.4g}" for q in ("mean", "std", "p50", "p95", "max")))
        else:
            lines.append(f"  {key:<30}{0:>6}  (undefined in every run)")
    return "\n".join(lines), doc
