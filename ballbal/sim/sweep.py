"""Sweeps on Dask: the runs of every point of a :class:`~ballbal.sim.sweep_grid.SweepPoints`,
spread over the workers of a Dask cluster, kept in a directory as they finish.

The engine
    A task is one point and up to ``SEEDS_PER_TASK`` of its seeds: the worker builds the point's
    design and loop set-up once (0.1 s: LQR 70 ms, loop set-up 25 ms; a design is kept by its
    ``design_hash``, so a sweep over a push or the noise designs once per worker) and then runs
    each seed (a 20 s run: about 0.1 s). One task per run would spend as long on set-up as on
    simulation. The runs are those of ``ballbal batch`` (``batch.run_row``: nonlinear or linear
    plant, any estimator, sampled at the control rate, the same metric row). A run depends on
    its point and its seed alone, never on the worker or the task it ran in, so every row can
    be reproduced with ``simulate(batch_experiment(point), seed=seed)``.
    By default the cluster is a ``LocalCluster`` of one single-threaded worker process per core
    on 127.0.0.1 (its dashboard on a free port of 127.0.0.1); ``scheduler`` names an existing
    cluster instead. Every worker loads the compiled kernels (a short run) before the first
    task, so the timed work is simulation only.

The directory
    ``sweep.yaml`` holds the definition (``SweepPoints.definition``, with its
    ``definition_id``). Finished rows are appended as Parquet part files in ``parts/`` (every
    ``FLUSH_ROWS`` rows or ``FLUSH_SECONDS``), each written to a temporary name and renamed, so
    a Ctrl-C or a kill keeps every part written. At the end the parts and any earlier
    ``runs.parquet`` are merged into ``runs.parquet`` (one row per run, sorted by point and
    seed). Started again on the same directory, a sweep reads what is there and computes only
    the (point, seed) pairs missing; a directory of another definition is refused.

The row of a run: ``point`` (its index), ``point_id`` (hash of its values), one column per swept
key (named by the key), ``seed``, the metrics of ``batch.KEYS`` (NaN where undefined),
``ball_on_plate``, ``completed``, ``settled``, ``events``, ``all_recovered``, ``success`` and
``simulated_s``. A run succeeds when the ball stayed on the plate for the whole run, settled
(ended inside the settling band, where there is one) and came back after every disturbance
event.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ballbal.errors import UserError
from ballbal.sim.sweep_grid import SweepPoints

#: Seeds of one point a task runs (the point's design and set-up are built once per task).
SEEDS_PER_TASK = 10
#: Finished rows are written as a part file once this many are waiting ...
FLUSH_ROWS = 200
#: ... or this long (s) after the last part.
FLUSH_SECONDS = 5.0
#: Simulated duration (s) of each worker's warm-up run.
WARM_UP_DURATION = 0.1

#: Columns after the swept keys, in order (``batch.KEYS`` between ``seed`` and these).
FLAGS = ("ball_on_plate", "completed", "settled", "events", "all_recovered", "success",
         "simulated_s")


class SweepInterrupted(UserError):
    """The sweep was stopped (Ctrl-C) after ``done`` of ``total`` runs; the finished rows are
    kept in the directory."""

    def __init__(self, directory: Path, done: int, total: int) -> None:
        self.directory, self.done, self.total = directory, done, total
        super().__init__(f"interrupted: {done} of {total} runs kept in {directory}; run the "
                         f"same command with --out {directory} to compute the rest")


# --- the workers ------------------------------------------------------------------------------

#: A worker's designs by ``Experiment.design_hash``: points that differ in what the design does
#: not depend on (a push, the noise, a delay) share one.
_DESIGNS: dict[str, Any] = {}
#: The most designs a worker keeps.
MAX_DESIGNS = 64


def _design(experiment: Any) -> Any:
    from ballbal.control.design import DesignError, design_experiment

    key = experiment.design_hash
    if key not in _DESIGNS:
        try:
            design = design_experiment(experiment)
        except DesignError as error:
            raise UserError(f"{experiment.source}: controller: {error}") from None
        if len(_DESIGNS) >= MAX_DESIGNS:
            _DESIGNS.pop(next(iter(_DESIGNS)))
        _DESIGNS[key] = design
    return _DESIGNS[key]


def run_point(experiment: Any, seeds: list[int]) -> list[dict[str, Any]]:
    """The rows (``batch.run_row``) of ``experiment``'s runs with ``seeds``: one design (the
    worker's, if it has designed this one before) and one loop set-up."""
    from ballbal.sim.batch import batch_experiment, run_row
    from ballbal.sim.closed_loop import initial_state, loop_setup, single_threaded_blas

    experiment = batch_experiment(experiment)
    with single_threaded_blas():
        design = _design(experiment)
        setup = loop_setup(experiment, design)
        x0 = initial_state(experiment)
        return [run_row(experiment, design, setup, seed, x0) for seed in seeds]


#: Dask's nanny starts its workers with this glibc setting (64 KiB), which also switches off
#: glibc's sliding mmap threshold: every large array is then mapped and unmapped afresh, and a
#: run takes 1.7x as long (measured: 32 runs of 10 s, 0.80 s vs 1.37 s in one process). The
#: local cluster starts its workers without it; ``warm_worker`` reports a worker that has it.
TRIM_VARIABLE = "MALLOC_TRIM_THRESHOLD_"
TRIM_SETTING = f"distributed.nanny.pre-spawn-environ.{TRIM_VARIABLE}"


def warm_worker(experiment: Any) -> tuple[float, str | None]:
    """Load (or compile) the kernels in this process with a short run: its wall time (s) and
    this process's ``TRIM_VARIABLE`` (None if unset)."""
    start = time.perf_counter()
    short = dataclasses.replace(experiment, simulation=dataclasses.replace(
        experiment.simulation, duration=WARM_UP_DURATION))
    run_point(short, [0])
    return time.perf_counter() - start, os.environ.get(TRIM_VARIABLE)


# --- the directory ----------------------------------------------------------------------------

def _column_type(values: list[Any]) -> Any:
    import pyarrow as pa

    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def row_schema(points: SweepPoints) -> Any:
    """The ``pyarrow.Schema`` of a run's row (module docstring)."""
    import pyarrow as pa

    from ballbal.sim.batch import KEYS

    axes = [pa.field(key, _column_type([v[key] for v in points.values])) for key in points.keys]
    types = {"events": pa.int64(), "simulated_s": pa.float64()}
    return pa.schema([pa.field("point", pa.int64()), pa.field("point_id", pa.string()), *axes,
                      pa.field("seed", pa.int64()),
                      *(pa.field(k, pa.float64()) for k in KEYS),
                      *(pa.field(k, types.get(k, pa.bool_())) for k in FLAGS)])


def text_keys(points: SweepPoints) -> frozenset[str]:
    """The swept keys whose column holds text (words, or numbers mixed with words)."""
    import pyarrow as pa

    return frozenset(k for k in points.keys
                     if _column_type([v[k] for v in points.values]) == pa.string())


def flat_row(points: SweepPoints, point: int, seed: int, row: dict[str, Any],
             text: frozenset[str] = frozenset()) -> dict[str, Any]:
    """A ``batch`` row of (point, seed) as a sweep row (module docstring); the values of the
    ``text`` keys (``text_keys``) as strings."""
    from ballbal.sim.batch import KEYS

    success = (row["completed"] and bool(row["on"]) and row["settled"]
               and row["all_recovered"])
    values = {key: str(v) if key in text else v for key, v in points.values[point].items()}
    return {"point": point, "point_id": points.ids[point], **values, "seed": seed,
            **{k: float("nan") if v is None else float(v) for k, v in zip(KEYS, row["values"])},
            "ball_on_plate": bool(row["on"]), "completed": bool(row["completed"]),
            "settled": bool(row["settled"]), "events": row["events"],
            "all_recovered": bool(row["all_recovered"]), "success": bool(success),
            "simulated_s": row["seconds"]}


class SweepStore:
    """A sweep's directory (module docstring): definition, part files, merged runs."""

    def __init__(self, directory: Path, points: SweepPoints) -> None:
        self.directory = directory
        self.points = points
        self.schema = row_schema(points)
        self.text_keys = text_keys(points)
        self.parts = directory / "parts"
        self._next_part = 0

    def check(self) -> None:
        """Refuse a directory that holds another sweep (its ``sweep.yaml``'s id differs)."""
        definition = self.directory / "sweep.yaml"
        if definition.exists():
            try:
                there = yaml.safe_load(definition.read_text()) or {}
                there_id = there.get("definition_id") if isinstance(there, dict) else None
            except (OSError, yaml.YAMLError):
                there_id = None
            if there_id != self.points.definition_id:
                raise UserError(f"--out: {self.directory} holds another sweep (definition "
                                f"{there_id}, this one {self.points.definition_id}); give "
                                "another --out, or the same experiment, --set and --seeds")

    def open(self) -> None:
        """Write ``sweep.yaml``, or check that the one there is this sweep's."""
        self.check()
        definition = self.directory / "sweep.yaml"
        if not definition.exists():
            self.directory.mkdir(parents=True, exist_ok=True)
            definition.write_text(yaml.safe_dump(self.points.definition(), sort_keys=False))
        self.parts.mkdir(exist_ok=True)
        existing = sorted(self.parts.glob("part-*.parquet"))
        self._next_part = 1 + max((int(p.stem.split("-")[1]) for p in existing), default=-1)

    def _files(self) -> list[Path]:
        merged = self.directory / "runs.parquet"
        return ([merged] if merged.exists() else []) + sorted(self.parts.glob("part-*.parquet"))

    def read(self) -> Any:
        """Every row kept so far, one per (point, seed), as a ``pyarrow.Table``."""
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        tables = [pq.read_table(path, schema=self.schema) for path in self._files()]
        table = pa.concat_tables(tables) if tables else self.schema.empty_table()
        if table.num_rows == 0:
            return table
        table = table.sort_by([("point", "ascending"), ("seed", "ascending")])
        key = pc.add(pc.multiply(table["point"], 1 << 32), table["seed"]).to_numpy()
        keep = [0] + [i for i in range(1, len(key)) if key[i] != key[i - 1]]
        return table.take(keep)

    def done(self) -> set[tuple[int, int]]:
        """The (point, seed) pairs kept; a row whose point_id disagrees is not one of them."""
        table = self.read()
        ids = self.points.ids
        return {(p, s) for p, pid, s in zip(table["point"].to_pylist(),
                                            table["point_id"].to_pylist(),
                                            table["seed"].to_pylist())
                if 0 <= p < len(ids) and ids[p] == pid}

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Write ``rows`` as the next part file (written under a temporary name, then renamed)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            return
        path = self.parts / f"part-{self._next_part:06d}.parquet"
        temporary = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist(rows, schema=self.schema), temporary)
        os.replace(temporary, path)
        self._next_part += 1

    def merge(self) -> Any:
        """Merge everything kept into ``runs.parquet`` and remove the parts; the table."""
        import pyarrow.parquet as pq

        table = self.read()
        merged = self.directory / "runs.parquet"
        temporary = merged.with_suffix(".tmp")
        pq.write_table(table, temporary)
        os.replace(temporary, merged)
        for part in self.parts.glob("part-*.parquet"):
            part.unlink()
        return table


# --- the cluster and the loop -----------------------------------------------------------------

@contextmanager
def _ctrl_c_ignored() -> Iterator[None]:
    """SIGINT ignored while the local workers are spawned: they inherit it, so a Ctrl-C in the
    terminal (sent to every process of the group) reaches this process alone, which stops the
    sweep and closes the cluster, instead of a traceback from each worker."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A ``distributed.Client``: of ``scheduler``'s cluster, or of a new ``LocalCluster`` of
    ``workers`` single-threaded processes on 127.0.0.1 (closed on exit), started without
    ``TRIM_VARIABLE``."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as error:
            raise UserError(f"--scheduler: cannot reach {scheduler}: "
                            f"{str(error).splitlines()[0]}") from None
        try:
            yield client
        finally:
            client.close()
        return
    import dask

    # CRITICAL: a worker whose heartbeat meets the closing scheduler logs a traceback; what
    # fails in a task reaches the client as the task's exception anyway
    with dask.config.set({TRIM_SETTING: None}), _ctrl_c_ignored():  # see TRIM_VARIABLE
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               silence_logs=logging.CRITICAL)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


@dataclass(frozen=True)
class SweepRun:
    """What one call of ``run_sweep`` did.

    Attributes
    ----------
    table : every row kept (``pyarrow.Table``). computed : runs computed by this call.
    tasks : tasks this call ran. total : runs of the sweep. workers : Dask workers used.
    warm_up_s : s to warm the workers. wall_s : s of the runs (after the warm-up).
    simulated_s : seconds simulated by this call.
    """

    table: Any
    computed: int
    tasks: int
    total: int
    workers: int
    warm_up_s: float
    wall_s: float
    simulated_s: float

    @property
    def rate(self) -> float | None:
        """Simulated seconds per wall second of this call's runs."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else None


def missing_tasks(points: SweepPoints, done: set[tuple[int, int]]) -> list[tuple[int, list[int]]]:
    """(point, seeds) tasks of every run not in ``done``, ``SEEDS_PER_TASK`` seeds at most."""
    tasks = []
    for point in range(len(points.values)):
        seeds = [s for s in points.run_seeds(point) if (point, s) not in done]
        tasks += [(point, seeds[i:i + SEEDS_PER_TASK])
                  for i in range(0, len(seeds), SEEDS_PER_TASK)]
    return tasks


def run_sweep(points: SweepPoints, directory: Path, client: Any,
              progress: Callable[[float], None] | None = None,
              status: Callable[[str], None] | None = None,
              clock: Callable[[], float] = time.perf_counter) -> SweepRun:
    """Run every missing run of ``points`` on ``client``'s cluster, keeping rows in
    ``directory`` (module docstring); Ctrl-C raises ``SweepInterrupted`` after the finished
    rows are written.

    Parameters
    ----------
    points : the sweep. directory : its directory (created, or resumed).
    client : a ``distributed.Client`` (see ``dask_client``).
    progress : called with the fraction of the sweep's runs kept, after each task.
    status : called with a line of what is happening (the warm-up, the resume).
    clock : s, for the wall times and the flushes.
    """
    from distributed import as_completed

    say = status or (lambda line: None)
    store = SweepStore(directory, points)
    store.open()
    done = store.done()
    total = len(points.values) * points.seeds
    tasks = missing_tasks(points, done)
    workers = len(client.scheduler_info(n_workers=-1)["workers"])
    if done:
        say(f"resuming: {len(done)} of {total} runs already in {directory}")
    if not tasks:
        return SweepRun(store.merge(), 0, 0, total, workers, 0.0, 0.0, 0.0)
    say(f"warming {workers} Dask worker{'s' if workers != 1 else ''} (loading the compiled "
        "kernels; compiling them on an empty cache takes minutes)")
    start = clock()
    try:
        warmed = client.run(warm_worker, points.experiments[tasks[0][0]])
    except UserError:
        raise
    except Exception as error:  # e.g. a remote worker without ballbal
        raise UserError(f"the Dask workers cannot run ballbal: {type(error).__name__}: "
                        f"{str(error).splitlines()[0] if str(error) else ''}") from None
    trims = [trim for _, trim in warmed.values() if trim is not None]
    warm = clock() - start
    if trims:
        say(f"{len(trims)} of {workers} workers run with {TRIM_VARIABLE}={trims[0]} (Dask's "
            "default), which makes every run about 1.7x slower; start them with "
            f"DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__{TRIM_VARIABLE}=134217728 or "
            "unset")
    say(f"running {sum(len(s) for _, s in tasks)} runs in {len(tasks)} tasks on {workers} "
        f"worker{'s' if workers != 1 else ''}")
    kept, waiting, computed, simulated = len(done), [], 0, 0.0
    start = last_flush = clock()
    futures = [client.submit(run_point, points.experiments[p], seeds, pure=False)
               for p, seeds in tasks]
    task_of = {future.key: task for future, task in zip(futures, tasks)}
    try:
        for future in as_completed(futures):
            point, seeds = task_of[future.key]
            rows = future.result()
            waiting += [flat_row(points, point, s, r, store.text_keys)
                        for s, r in zip(seeds, rows)]
            computed += len(rows)
            simulated += sum(r["seconds"] for r in rows)
            if len(waiting) >= FLUSH_ROWS or clock() - last_flush >= FLUSH_SECONDS:
                store.append(waiting)
                kept, waiting, last_flush = kept + len(waiting), [], clock()
            if progress is not None:
                progress((kept + len(waiting)) / total)
    except KeyboardInterrupt:
        client.cancel(futures)
        store.append(waiting)
        raise SweepInterrupted(directory, kept + len(waiting), total) from None
    except BaseException:
        client.cancel(futures)
        store.append(waiting)
        raise
    wall = clock() - start
    store.append(waiting)
    return SweepRun(store.merge(), computed, len(tasks), total, workers, warm, wall, simulated)
