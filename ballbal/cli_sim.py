"""``ballbal simulate`` and ``ballbal batch``: the closed loop of an experiment, once or Monte Carlo."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ballbal.cli_common import (BallOption, ExperimentArgument, check_out_directory,
                                experiment_argument, progress_bar, report_user_errors)
from ballbal.cli_core import load_experiment_or_default
from ballbal.cli_view import RecordOption, ViewOption


def _design(experiment: Any, design_path: Path | None):
    from ballbal.control.design import DesignError, design_experiment
    from ballbal.designs import check_design_matches, load_design
    from ballbal.errors import UserError

    if design_path is not None:
        design = load_design(design_path)
        check_design_matches(design, experiment.design_hash, design_path)
        return design
    try:
        return design_experiment(experiment)
    except DesignError as error:
        raise UserError(f"{experiment.source}: controller: {error}") from None


def summary(result: Any, directory: Path) -> str:
    """The one-screen summary of a run."""
    from ballbal.sim.contact import FRICTION_COEFFICIENT
    from ballbal.sim.output import ball_estimation_rms, event_responses_of

    m = result.metrics.to_dict()
    e = result.experiment

    def mm(value: float | None) -> str:
        return "-" if value is None else f"{1000 * value:.2f} mm"

    def s(value: float | None) -> str:
        return "never (not inside the band at the end)" if value is None else f"{value:.2f} s"

    text = " ".join(e.description.split())
    headline = text.split(". ")[0][:110] if text else ""
    if m["band_m"] == 0:
        settle = "- (nothing to settle: no step and no initial error; set metrics.band_m)"
    else:
        settle = f"{s(m['settling_time_s'])} (band {mm(m['band_m'])})"
    over = "-" if m["overshoot_percent"] is None else f"{m['overshoot_percent']:.1f} %"
    lines = [
        f"{e.name}: {headline}",
        f"  ball {e.ball.name} (r {e.ball.radius} m, m {e.ball.mass} kg, I {e.ball.inertia} kg m^2),"
        f" model {e.model.variant}, plate {e.plate.shape}",
        f"  {m['duration_s']:.2f} s simulated in {result.wall_time:.2f} s "
        f"({result.t[-1] / max(result.wall_time, 1e-9):.0f}x real time); noise "
        f"{1000 * e.noise.ball_std:.0f} mm, delay {e.delay.ball_frames}/{e.delay.robot_frames} "
        f"frames, compensation {e.estimator.delay_compensation}",
        "",
        f"  ball on the plate      {'yes' if m['ball_on_plate'] else 'NO'}"
        + ("" if result.completed else f"  (run stopped at t = {result.t[-1]:.2f} s: the ball "
           "left the plate)"),
        f"  settling time          {settle}",
        f"  overshoot              {over}",
        f"  steady-state error     {mm(m['steady_state_error_m'])} (last {m['steady_state_window_s']:g} s)",
        f"  RMS tracking error     {mm(m['rms_error_m'])} (from {m['rms_from_s']:g} s)",
        f"  max tilt               {m['max_tilt_rad']:.4f} rad; max plate acceleration "
        f"{m['max_plate_acceleration_m_s2']:.2f} m/s^2",
        f"  ball estimate RMS err  {mm(ball_estimation_rms(result))}",
        f"  rolling contact        {'holds' if result.contact.holds else 'FAILS'} (needs friction "
        f"{result.contact.max_friction_ratio:.2f}, assumed {FRICTION_COEFFICIENT})",
        "  ball measurements      " + ", ".join(f"{k} {v}" for k, v in result.counters.items()),
    ]
    responses = event_responses_of(result)
    if responses:
        band = mm(e.metrics.event_band_m)
        lines.append(f"  disturbance events     {len(responses)} (peak excursion, back within "
                     f"{band}):")
        lines += [f"    {r.time:6.2f} s {r.kind:<9} " + ("BALL LOST" if r.lost else
                  f"peak {mm(r.peak_excursion)}, back in {s(r.recovery_time if r.recovered else None)}")
                  for r in responses]
    if result.linear_metrics is not None:
        lin = result.linear_metrics.to_dict()
        lines.append(f"  linearised twin        settling {s(lin['settling_time_s'])}, RMS "
                     f"{mm(lin['rms_error_m'])}, on plate {'yes' if lin['ball_on_plate'] else 'NO'}")
    lines += ["", f"  wrote {directory}/ (trajectory.csv, metrics.json, experiment.yaml, "
              "design.json, *.png)"]
    return "\n".join(lines)


def run_simulate(experiment_path: Path | None, ball: str | None, out: Path,
                 design_path: Path | None, progress: bool = True, record: Path | None = None,
                 view: bool = False) -> Path:
    """Simulate an experiment, write its run directory and print the summary; with ``record``
    (a ``.rrd`` file) or ``view`` also show the run in Rerun (``report.rerun_view``), after it.

    The figures are drawn by a worker forked first (``report.figure_worker``): it imports
    matplotlib while this process loads the experiment, designs and simulates."""
    check_out_directory(out)
    if record is not None or view:
        from ballbal.report.rerun_view import check_view

        check_view(record, view)  # before the run, not after it
    from ballbal.report.figure_worker import start_worker

    with start_worker("ballbal.report.sim_plots") as figures:
        experiment = load_experiment_or_default(experiment_path, ball, demo=True)
        check_out_directory(out / experiment.name)
        design = _design(experiment, design_path)
        from ballbal.sim.closed_loop import simulate
        from ballbal.sim.output import write_run

        if progress:
            bar, callback = progress_bar(f"simulating {experiment.name}")
            with bar:
                result = simulate(experiment, design, progress=callback)
        else:
            result = simulate(experiment, design)
        directory = write_run(result, out, worker=figures)
    print(summary(result, directory))
    if record is not None or view:
        from ballbal.report.rerun_view import show_simulation

        show_simulation(result, record, view)
        if record is not None:
            print(f"  wrote {record} (open it with `rerun {record}`)")
    return directory


def _with_models(experiment: Any, plant: str | None, estimator: str | None) -> Any:
    """The experiment with ``simulation.plant`` / ``estimator.kind`` replaced where given."""
    import dataclasses

    from ballbal.errors import UserError
    from ballbal.estimation.settings import KINDS
    from ballbal.experiment_sections import PLANTS

    for option, value, allowed in (("--plant", plant, PLANTS), ("--estimator", estimator, KINDS)):
        if value is not None and value not in allowed:
            raise UserError(f"{option}: {value!r} is not one of {', '.join(allowed)}")
    try:
        if plant is not None:
            experiment = dataclasses.replace(experiment, simulation=dataclasses.replace(
                experiment.simulation, plant=plant))
        if estimator is not None:
            experiment = dataclasses.replace(experiment, estimator=dataclasses.replace(
                experiment.estimator, kind=estimator))
    except ValueError as error:
        raise UserError(f"{experiment.source}: {error}") from None
    return experiment


def parse_spread(text: str | None, spin: bool) -> dict[str, float]:
    """``--spread x_B=0.02,dx_B=0.05`` -> {state name: std (SI)}; a mistake is one UserError."""
    from ballbal.errors import UserError
    from ballbal.model.state import state_names, unit

    names = state_names(spin)
    spread: dict[str, float] = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in names:
            raise UserError(f"--spread: {name!r} is not a state; allowed: {', '.join(names)}")
        try:
            std = float(value)
        except ValueError:
            raise UserError(f"--spread: {name}={value!r} needs a number (std in "
                            f"{unit(name)})") from None
        if not (std >= 0 and std < float("inf")):
            raise UserError(f"--spread: {name}={value!r} must be a finite std >= 0 "
                            f"({unit(name)})")
        spread[name] = std
    return spread


def run_batch(experiment_path: Path, runs: int, out: Path | None, workers: int,
              plant: str | None = None, estimator: str | None = None,
              spread: str | None = None, progress: bool = True) -> dict:
    """Monte Carlo over seeds and, with ``spread``, initial states; prints statistics."""
    from ballbal.config import load_experiment
    from ballbal.sim.batch import batch_summary, simulate_batch

    check_out_directory(out)
    experiment = _with_models(load_experiment(experiment_path), plant, estimator)
    if out is not None:
        check_out_directory(out / f"{experiment.name}-batch")
    initial_spread = parse_spread(spread, experiment.model_params.has_spin)
    design = _design(experiment, None)
    if progress:
        bar, callback = progress_bar(f"{runs} runs of {experiment.name}")
        with bar:
            result = simulate_batch(experiment, design, runs=runs, workers=workers,
                                    initial_spread=initial_spread, progress=callback)
    else:
        result = simulate_batch(experiment, design, runs=runs, workers=workers,
                                initial_spread=initial_spread)
    text, document = batch_summary(result)
    print(text)
    if out is not None:
        import json

        directory = out / f"{experiment.name}-batch"
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "batch.json").write_text(json.dumps(document, indent=2) + "\n")
        print(f"wrote {directory / 'batch.json'}", file=sys.stderr)
    return document


def register(app: typer.Typer) -> None:
    """Add ``simulate`` and ``batch`` to ``app``."""

    @app.command()
    @report_user_errors
    def simulate(
        experiment: ExperimentArgument = None,
        ball: BallOption = None,
        out: Annotated[Path, typer.Option(help="Where to write the run.")] = Path("runs"),
        design: Annotated[Optional[Path], typer.Option(
            exists=True, dir_okay=False, help="Design file from `ballbal design` (default: design now).")] = None,
        record: RecordOption = None,
        view: ViewOption = False,
    ) -> None:
        """Simulate the closed loop of an experiment; write plots, metrics and the trajectory."""
        run_simulate(experiment, ball, out, design, progress=sys.stderr.isatty(),
                     record=record, view=view)

    @app.command()
    @report_user_errors
    def batch(
        experiment: Annotated[Path, experiment_argument(
            "Experiment YAML, or a shipped experiment's name.")],
        runs: Annotated[int, typer.Option(min=1, max=100000, help="Number of runs (seeds).")] = 100,
        workers: Annotated[int, typer.Option(min=1, max=64, help="Worker threads (one per core is best).")] = 2,
        out: Annotated[Optional[Path], typer.Option(help="Also write DIR/<name>-batch/batch.json.")] = None,
        plant: Annotated[Optional[str], typer.Option(
            help="Override simulation.plant: nonlinear | linear.")] = None,
        estimator: Annotated[Optional[str], typer.Option(
            help="Override estimator.kind: ekf | steady_state (linear + steady_state + replay: "
                 "the fast lockstep engine).")] = None,
        spread: Annotated[Optional[str], typer.Option(
            help="Initial states drawn around the experiment's: Gaussian std per state, SI, "
                 "e.g. x_B=0.02,dx_B=0.05.")] = None,
    ) -> None:
        """Monte Carlo: many seeded runs of an experiment; summary statistics of the metrics."""
        run_batch(experiment, runs, out, workers, plant, estimator, spread,
                  progress=sys.stderr.isatty())
