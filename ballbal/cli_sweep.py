"""``ballbal sweep``: an experiment over a grid (or a random sample) of its keys, N seeds per
point, on a Dask cluster; runs in Parquet, a summary table and figures.

The points are parsed and every point's experiment validated (``ballbal.sim.sweep_grid``)
before a cluster starts; the engine and the directory are ``ballbal.sim.sweep``. Dask, pyarrow,
pandas and matplotlib are imported only here, when the command runs.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ballbal.cli_common import (check_out_directory, experiment_argument, progress_bar,
                                report_user_errors)

#: Points printed by the command; ``summary.txt`` holds all of them.
PRINTED_POINTS = 30


def _directory(out: Path | None, name: str, now: Callable[[], datetime]) -> Path:
    if out is not None:
        return out
    return Path("sweeps") / f"{name}-{now().strftime('%Y%m%dT%H%M%SZ')}"


def _varying(runs: Any, keys: tuple[str, ...]) -> tuple[str, ...]:
    """The swept keys that take more than one value (a one-value key is a setting)."""
    return tuple(k for k in keys if runs[k].nunique() > 1)


def write_outputs(result: Any, points: Any, directory: Path, csv: bool) -> str:
    """``summary.txt``, the figures and (``csv``) ``runs.csv`` of a finished sweep; the text
    to print."""
    from ballbal.report.sweep_plots import write_sweep_figures
    from ballbal.sim.sweep_summary import point_table, summary_text

    runs = result.table.to_pandas()
    keys = points.keys
    table = point_table(runs, keys)
    name = points.base.name
    rate = "" if result.rate is None else f" ({result.rate:.0f} simulated s per wall s)"
    header = (f"{name}: {len(points.values)} points x {points.seeds} seeds = {result.total} "
              f"runs over {', '.join(keys)}; {result.computed} computed now in "
              f"{result.tasks} tasks on {result.workers} Dask workers, {result.wall_s:.1f} s"
              f"{rate}, warm-up {result.warm_up_s:.1f} s")
    (directory / "summary.txt").write_text(summary_text(table, keys, header) + "\n")
    if csv:
        runs.to_csv(directory / "runs.csv", index=False)
    figures = write_sweep_figures(runs, _varying(runs, keys), directory)
    written = ["runs.parquet", *(["runs.csv"] if csv else []), "sweep.yaml", "summary.txt"]
    written += [f"{len(figures)} figures sweep_*.png"] if figures else []
    return (summary_text(table, keys, header, limit=PRINTED_POINTS)
            + f"\n\n  wrote {directory}/ ({', '.join(written)})")


def run_sweep_command(experiment_path: Path, sets: list[str], seeds: int, sample: int,
                      sample_seed: int, out: Path | None, csv: bool, workers: int | None,
                      scheduler: str | None, progress: bool = True,
                      now: Callable[[], datetime] = lambda: datetime.now(UTC)) -> Path:
    """Validate the sweep, run what is missing on Dask, write and print the results."""
    from ballbal.config import load_experiment
    from ballbal.sim.sweep_grid import sweep_points

    check_out_directory(out)
    experiment = load_experiment(experiment_path)
    points = sweep_points(experiment, sets, seeds=seeds, sample=sample, sample_seed=sample_seed)
    directory = _directory(out, experiment.name, now)
    check_out_directory(directory)

    from ballbal.sim.sweep import SweepStore, dask_client, run_sweep

    SweepStore(directory, points).check()  # another sweep's directory: refused before a cluster
    workers = workers or os.cpu_count() or 1
    where = scheduler or f"a local cluster of {workers} worker processes"
    print(f"sweep {experiment.name}: {len(points.values)} points x {seeds} seeds on {where}",
          file=sys.stderr)

    def status(line: str) -> None:
        print(line, file=sys.stderr)

    with dask_client(scheduler, workers) as client:
        if client.dashboard_link:
            status(f"Dask dashboard: {client.dashboard_link}")
        if progress:
            bar, callback = progress_bar(f"{len(points.values) * seeds} runs")
            with bar:
                result = run_sweep(points, directory, client, progress=callback, status=status)
        else:
            result = run_sweep(points, directory, client, status=status)
    print(write_outputs(result, points, directory, csv))
    return directory


def register(app: typer.Typer) -> None:
    """Add ``sweep`` to ``app``."""

    @app.command()
    @report_user_errors
    def sweep(
        experiment: Annotated[Path, experiment_argument(
            "Experiment YAML, or a shipped experiment's name.")],
        set_: Annotated[list[str], typer.Option(
            "--set", help="KEY=VALUES, repeatable: a dotted key of the experiment (list items "
                          "by index: disturbances.pushes.0.dv.0) and a:b:n (n values), "
                          "v1,v2,... or, with --sample, a~b (a uniform range).")],
        seeds: Annotated[int, typer.Option(min=1, max=10000, help="Runs (seeds) per point.")] = 1,
        sample: Annotated[int, typer.Option(
            min=0, max=100000, help="Draw N random points instead of the full grid.")] = 0,
        sample_seed: Annotated[int, typer.Option(
            min=0, help="Seed of the random sample.")] = 0,
        out: Annotated[Optional[Path], typer.Option(
            help="Sweep directory (default sweeps/<name>-<UTC time>/); an existing one of the "
                 "same sweep is resumed.")] = None,
        csv: Annotated[bool, typer.Option("--csv", help="Also write runs.csv.")] = False,
        workers: Annotated[Optional[int], typer.Option(
            min=1, max=64, help="Workers of the local cluster (default: one per core).")] = None,
        scheduler: Annotated[Optional[str], typer.Option(
            help="Address of an existing Dask scheduler (e.g. tcp://10.0.0.5:8786) instead "
                 "of a local cluster.")] = None,
    ) -> None:
        """Sweep: an experiment over a grid of its keys, N seeds per point, on Dask."""
        from ballbal.errors import UserError

        try:
            run_sweep_command(experiment, set_, seeds, sample, sample_seed, out, csv, workers,
                              scheduler, progress=sys.stderr.isatty())
        except KeyboardInterrupt:
            raise UserError("interrupted; the finished runs are kept: run the same command "
                            "with --out DIR to compute the rest") from None
