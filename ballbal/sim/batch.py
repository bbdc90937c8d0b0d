"""Monte Carlo: many seeded runs of one experiment, in parallel threads.

Run i uses seed ``simulation.seed + i`` (its measurement errors are those ``simulate`` draws
for that seed) and, if asked, an initial state drawn around the experiment's (Gaussian, std per
state name). The runs are split into blocks, handed to worker threads; the compiled loops
release the GIL, so the threads run in parallel (no processes to start, nothing to pickle) and
only their short Python set-up and metrics take turns. The linearised twin is off and the output
is sampled at the control rate, since only the metrics are kept. A run's result does not depend
on the thread or the block it ran in.

Two engines:

- the closed loop of :mod:`ballbal.sim.closed_loop`, run after run (same compiled kernel, same
  estimator as ``simulate``): any plant, integrator and estimator;
- for ``simulation.plant: linear`` with ``estimator.kind: steady_state``, the replay and the LQR,
  :mod:`ballbal.sim.lockstep`: all runs of a block advance together, vectorised over runs, and
  their metrics are computed together (``metrics.batch_metrics``). It gives the same runs (a
  test compares them) at a fraction of the cost.

``simulate_batch`` returns a :class:`BatchResult` (per-run metrics as arrays);
``batch_summary`` turns it into text and a JSON-ready document.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from ballbal.control.design import Design
from ballbal.estimation.replay_kernel import STATUS_NAMES
from ballbal.model.sparse_step import sparse_affine
from ballbal.model.state import ACCEL, BALL_POS, POSE, state_names
from ballbal.sim.closed_loop import (LoopSetup, assemble, initial_state, loop_setup,
                                     run_frames, single_threaded_blas, warm_up)
from ballbal.sim.lockstep import run_lockstep
from ballbal.sim.measurements import draw_errors
from ballbal.sim.metrics import batch_metrics, compute_metrics
from ballbal.sim.event_metrics import summarise
from ballbal.sim.output import ball_estimation_rms, event_responses_of

#: Per-run quantities kept (metrics.json keys, plus the estimator's ball error).
KEYS = ("settling_time_s", "overshoot_percent", "steady_state_error_m", "rms_error_m",
        "max_tilt_rad", "max_plate_acceleration_m_s2", "rejected_total_count",
        "ball_estimation_rms_m", "max_peak_excursion_m", "max_recovery_time_s")


@dataclass(frozen=True)
class BatchResult:
    """Per-run results of a batch (R runs).

    Attributes
    ----------
    experiment : the experiment. seeds : (R,) seeds. initial : (R, n) initial states.
    values : name -> (R,) array of each ``KEYS`` quantity (NaN where undefined, e.g. never settled).
    ball_on_plate : (R,) bool. completed : (R,) bool.
    simulated_seconds : total simulated time. wall_time : s. workers : threads used.
    engine : ``'lockstep'`` (vectorised over runs) or ``'per-run'``.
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
    engine: str = "per-run"


#: Runs a block of the lockstep engine advances together.
LOCKSTEP_BLOCK = 64
#: Runs a block of the per-run engine hands to a thread at once.
PER_RUN_BLOCK = 8


def lockstep_applies(experiment: Any) -> bool:
    """Whether the vectorised engine simulates this experiment (see the module docstring)."""
    return (experiment.simulation.plant == "linear" and experiment.estimator.kind == "steady_state"
            and experiment.estimator.delay_compensation == "replay"
            and experiment.controller.kind == "lqr" and experiment.disturbances.is_zero
            and not experiment.controller.disturbance_observer)


def batch_experiment(experiment: Any) -> Any:
    """The experiment as a batch runs it: no linearised twin, sampled at the control rate (only
    the metrics are kept). ``simulate`` of it gives a batch run's metrics."""
    sim = dataclasses.replace(experiment.simulation, linear=False,
                              sample_rate_hz=experiment.controller.rate_hz)
    return dataclasses.replace(experiment, simulation=sim)


def _row(metrics: dict[str, Any], estimation_rms: float, completed: bool, seconds: float
         ) -> dict[str, Any]:
    """A run's row: ``values`` (``KEYS``, None where undefined), ``on`` (ball on the plate),
    ``completed``, ``seconds`` simulated, ``settled`` (inside the settling band at the end, or
    no band to settle into), ``events`` and ``all_recovered`` (every disturbance event back
    inside its band)."""
    metrics = metrics | {"ball_estimation_rms_m": estimation_rms}
    return {"values": [metrics.get(k) for k in KEYS], "on": metrics["ball_on_plate"],
            "completed": completed, "seconds": seconds,
            "settled": metrics.get("settling_time_s") is not None
            or metrics.get("band_m") == 0.0,
            "events": int(metrics.get("events", 0)),
            "all_recovered": bool(metrics.get("all_recovered", True))}


def run_row(experiment: Any, design: Design, setup: LoopSetup, seed: int,
            x0: np.ndarray) -> dict[str, Any]:
    """One run of the per-run engine from ``x0`` (n,) with the errors of ``seed``: its row
    (see ``_row``). ``experiment`` is a ``batch_experiment``, ``setup`` its ``loop_setup``."""
    errors = draw_errors(experiment.noise, setup.n_frames + 1, np.random.default_rng(seed))
    raw = run_frames(setup, errors, x0=x0)
    result = assemble(experiment, design, setup, errors, raw, 0.0)
    events = summarise(event_responses_of(result))  # the worst disturbance event's
    return _row(result.metrics.to_dict() | events, ball_estimation_rms(result),
                result.completed, float(result.t[-1]))


def _run_block(experiment: Any, design: Design, setup: LoopSetup, seeds: np.ndarray,
               initial: np.ndarray) -> list[dict[str, Any]]:
    return [run_row(experiment, design, setup, seed, x0) for seed, x0 in zip(seeds, initial)]


def _lockstep_arrays(setup: LoopSetup) -> dict[str, Any]:
    """The lockstep kernel's fixed arguments from a loop set-up (plant sampled per period)."""
    a = setup.arrays
    ad, bd, P, gains = a["steady_state"]
    rows = np.argmax(a["H"], axis=1)
    return dict(plant_rows=sparse_affine(a["ad_sample"], a["bd_sample"]),
                frame_rows=sparse_affine(ad, bd), gains=gains, state_row=rows.astype(np.int64),
                s_ball=np.ascontiguousarray(P[np.ix_(rows[5:], rows[5:])] + a["R_ball"]))


def _run_lockstep_block(experiment: Any, setup: LoopSetup, fixed: dict[str, Any],
                        reference: np.ndarray, seeds: np.ndarray, initial: np.ndarray
                        ) -> list[dict[str, Any]]:
    f, runs, a = setup.n_frames + 1, len(seeds), setup.arrays
    errors = [draw_errors(experiment.noise, f, np.random.default_rng(seed)) for seed in seeds]
    n = initial.shape[1]
    xs, xhat, us = np.empty((f, n, runs)), np.empty((f, 2, runs)), np.empty((f, 5, runs))
    status = np.zeros((f, runs), dtype=np.int64)
    counts, done = np.zeros((len(STATUS_NAMES), runs), dtype=np.int64), np.zeros(runs, np.int64)
    start = np.stack([setup.estimator_start(x0, e) for x0, e in zip(initial, errors)])
    run_lockstep(np.ascontiguousarray(initial.T), np.ascontiguousarray(start.T),
                 np.stack([e.ball for e in errors]),
                 ~np.stack([e.dropout for e in errors]), np.stack([e.robot for e in errors]),
                 fixed["plant_rows"],
                 fixed["frame_rows"], fixed["gains"], fixed["state_row"], fixed["s_ball"],
                 a["K"], a["Ki"], a["x_ref"], a["r_ref"], setup.period, a["robot_delay"],
                 a["ball_delay"], a["d_max"], a["jump_from_prediction"], a["nis_max"],
                 a["max_consecutive"],
                 a["stop_bound"], xs, xhat, us, status, counts, done)
    t = np.arange(f) * setup.period
    spec, plate_ref = experiment.metrics, reference[:, POSE] if experiment.trajectory.plate else None
    rejected = counts[STATUS_NAMES.index("jump")] + counts[STATUS_NAMES.index("innovation")]
    complete = np.flatnonzero(done == setup.n_frames)
    estimation = np.sqrt(np.nanmean(np.sum((xhat - xs[:, BALL_POS]) ** 2, axis=1), axis=0))
    def per_run(rows: slice) -> np.ndarray:  # (F, runs completed, k), contiguous
        return np.ascontiguousarray(xs[:, rows][:, :, complete].transpose(0, 2, 1))

    ball = per_run(BALL_POS)
    batch = batch_metrics(t, ball, reference[:, BALL_POS], per_run(POSE), per_run(ACCEL), spec)
    on = np.all(np.abs(ball) <= spec.plate_half_size, axis=(0, 2))
    rows: list[dict[str, Any]] = [{}] * runs
    for j, r in enumerate(complete):
        m = {"settling_time_s": batch["settling_time"][j],
             "overshoot_percent": batch["overshoot_percent"][j],
             "steady_state_error_m": batch["steady_state_error"][j],
             "rms_error_m": batch["rms_error"][j], "max_tilt_rad": batch["max_tilt"][j],
             "max_plate_acceleration_m_s2": batch["max_plate_acceleration"][j],
             "rejected_total_count": rejected[r], "ball_on_plate": bool(on[j])}
        rows[r] = _row({k: (float(v) if np.isfinite(v) else None) if k != "ball_on_plate"
                        else v for k, v in m.items()}, float(estimation[r]), True, float(t[-1]))
    for r in np.flatnonzero(done < setup.n_frames):  # stopped early: each on its own samples
        samples = int(np.flatnonzero(np.isfinite(xs[:, :, r]).all(axis=1))[-1]) + 1
        cut = xs[:samples, :, r]
        m = compute_metrics(t[:samples], cut[:, BALL_POS], reference[:samples, BALL_POS],
                            cut[:, POSE], cut[:, ACCEL], spec,
                            plate_reference=None if plate_ref is None else plate_ref[:samples],
                            rejected={"jump": int(counts[STATUS_NAMES.index("jump"), r]),
                                      "innovation": int(counts[STATUS_NAMES.index("innovation"),
                                                               r])})
        error = xhat[:samples, :, r] - cut[:, BALL_POS]
        rows[r] = _row(m.to_dict(), float(np.sqrt(np.mean(np.sum(error ** 2, axis=1)))), False,
                       float(t[samples - 1]))
    return rows


#: ``simulate_batch`` engines.
ENGINES = ("auto", "lockstep", "per-run")


def simulate_batch(experiment: Any, design: Design, runs: int, workers: int = 2,
                   initial_spread: dict[str, float] | None = None, engine: str = "auto",
                   progress: Callable[[float], None] | None = None) -> BatchResult:
    """Simulate ``runs`` seeded runs of ``experiment`` on ``workers`` threads.

    Parameters
    ----------
    experiment, design : what to simulate.
    runs : number of runs; run i uses seed ``simulation.seed + i``.
    workers : threads (one per core is best).
    initial_spread : std (SI) by state name of a Gaussian spread of the initial state around the
        experiment's, drawn from ``default_rng(simulation.seed)``; None for none.
    engine : ``'auto'`` (lockstep where it applies, see ``lockstep_applies``), ``'lockstep'``
        or ``'per-run'``.
    progress : called with the fraction of runs done after each block.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine: must be one of {', '.join(ENGINES)}, got {engine!r}")
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs}")
    experiment = batch_experiment(experiment)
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
    lockstep = lockstep_applies(experiment) and engine != "per-run"
    if engine == "lockstep" and not lockstep:
        raise ValueError("engine: lockstep needs simulation.plant: linear, estimator.kind: "
                         "steady_state, estimator.delay_compensation: replay and "
                         "controller.kind: lqr")
    size = LOCKSTEP_BLOCK if lockstep else PER_RUN_BLOCK
    blocks = [(a, min(a + size, runs)) for a in range(0, runs, size)]
    with single_threaded_blas():
        setup = loop_setup(experiment, design)
        if lockstep:
            fixed = _lockstep_arrays(setup)
            t = np.arange(setup.n_frames + 1) * setup.period
            reference = experiment.reference.states(t, experiment.model_params.has_spin)
            _run_lockstep_block(experiment, setup, fixed, reference, seeds[:1], initial[:1])

            def block(a: int, b: int) -> list[dict[str, Any]]:
                return _run_lockstep_block(experiment, setup, fixed, reference, seeds[a:b],
                                           initial[a:b])
        else:
            warm_up(setup)

            def block(a: int, b: int) -> list[dict[str, Any]]:
                return _run_block(experiment, design, setup, seeds[a:b], initial[a:b])
        start = time.perf_counter()
        with ThreadPoolExecutor(workers) as pool:
            parts = [pool.submit(block, a, b) for a, b in blocks]
            finished = 0
            for part in as_completed(parts):
                finished += len(part.result())
                if progress is not None:
                    progress(finished / runs)
            rows = [row for part in parts for row in part.result()]
        wall = time.perf_counter() - start
    values = {key: np.array([np.nan if r["values"][j] is None else r["values"][j] for r in rows],
                            dtype=float) for j, key in enumerate(KEYS)}
    return BatchResult(experiment, seeds, initial, values,
                       np.array([r["on"] for r in rows]), np.array([r["completed"] for r in rows]),
                       float(sum(r["seconds"] for r in rows)), wall, workers,
                       "lockstep" if lockstep else "per-run")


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
    spread = result.initial.std(axis=0) if runs > 1 else np.zeros(result.initial.shape[1])
    names = state_names(result.initial.shape[1] == 20)
    doc = {"experiment": result.experiment.name, "runs": runs,
           "initial_state_std": {names[i]: float(v) for i, v in enumerate(spread) if v > 0},
           "seeds": [int(result.seeds[0]), int(result.seeds[-1])],
           "ball_on_plate_fraction": float(result.ball_on_plate.mean()),
           "completed_fraction": float(result.completed.mean()), "statistics": stats,
           "simulated_seconds": result.simulated_seconds, "wall_time_s": result.wall_time,
           "simulated_seconds_per_wall_second": rate, "workers": result.workers,
           "engine": result.engine, "plant": result.experiment.simulation.plant,
           "estimator": result.experiment.estimator.kind}
    lines = [f"{result.experiment.name}: {runs} runs (seeds {doc['seeds'][0]}..{doc['seeds'][1]}) "
             f"on {result.workers} threads ({result.engine} engine), "
             f"{result.simulated_seconds:.0f} s simulated in "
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
