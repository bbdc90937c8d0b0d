"""``ballbal tune``: experiment keys (by default the Q/R weights) chosen by Optuna for an
objective built from the metrics, N seeds per trial; the tuned experiment file, a table of the
trials and figures.

The search space, the objective and every ``--set`` are parsed and validated
(``ballbal.sim.tune_space``) before any run; the study is ``ballbal.sim.tune``. Optuna,
pandas and matplotlib are imported only here, when the command runs.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ballbal.cli_common import (check_out_directory, experiment_argument, progress_bar,
                                report_user_errors)


def _directory(out: Path | None, name: str, now: Callable[[], datetime]) -> Path:
    if out is not None:
        return out
    return Path("tunes") / f"{name}-{now().strftime('%Y%m%dT%H%M%SZ')}"


def _base(experiment_path: Path, sets: list[str]) -> tuple[Any, dict[str, Any]]:
    """The experiment to tune, with the ``--set KEY=VALUE`` settings, and the settings."""
    from ballbal.config import load_experiment
    from ballbal.errors import UserError
    from ballbal.sim.sweep_grid import parse_axes, point_experiment

    experiment = load_experiment(experiment_path)
    if not sets:
        return experiment, {}
    settings = {}
    for axis in parse_axes(sets):
        if len(axis.values) != 1:
            raise UserError(f"--set {axis.key}: tune takes one value per key (a setting); "
                            "search a range with --search KEY=LOW:HIGH")
        settings[axis.key] = axis.values[0]
    return point_experiment(experiment, settings), settings


def write_outputs(study: Any, base: Any, settings: dict[str, Any], sampler_seed: int,
                  directory: Path) -> str:
    """``tuned.yaml`` (if a trial was feasible), ``trials.csv`` and the figures; the text
    to print."""
    import pandas as pd

    from ballbal.config import experiment_from_mapping
    from ballbal.report.tune_plots import write_tune_figures
    from ballbal.sim.sweep_grid import point_experiment
    from ballbal.sim.tune import trial_rows, tuned_header
    from ballbal.sim.tune_space import tuned_mapping, value_at
    from ballbal.yaml_files import dump_yaml, read_yaml

    directory.mkdir(parents=True, exist_ok=True)
    trials = pd.DataFrame(trial_rows(study))
    trials.to_csv(directory / "trials.csv", index=False)
    objective = study.objective
    label = f"{objective.aggregate} {objective.metric}"
    figures = write_tune_figures(trials, [p.name for p in study.space],
                                 [p.log for p in study.space], label, directory)
    runs = len(study.trials) * len(study.seeds)
    lines = [f"tune {base.name}: {len(study.trials)} trials x {len(study.seeds)} seeds = {runs} "
             f"runs, {study.simulated_s:.0f} s simulated in {study.wall_s:.1f} s one after "
             f"another in this process ({study.simulated_s / max(study.wall_s, 1e-9):.0f} "
             "simulated s per wall s)",
             f"  minimised: {objective.text}"]
    base_score = study.trials[0].score
    base_text = (f"{base_score.objective:.4g}" if base_score.feasible
                 else f"infeasible ({base_score.note or 'outside a bound'})")
    written = ["trials.csv", *(f.name for f in figures)]
    if study.best is None:
        lines.append(f"  base (trial 0): {base_text}; no trial was feasible: no tuned.yaml "
                     "(see trials.csv: widen the ranges, loosen a --bound, add trials)")
    else:
        best = study.trials[study.best].score
        change = (f" ({100 * (best.objective - base_score.objective) / base_score.objective:+.1f}"
                  " %)" if base_score.feasible and base_score.objective else "")
        lines.append(f"  base (trial 0): {base_text}  ->  best (trial {study.best}): "
                     f"{best.objective:.4g}{change}")
        resolved = base.to_dict()
        values = study.key_values(study.best)
        for key, value in values.items():
            lines.append(f"    {key}: {value_at(resolved, key):.4g} -> {value:.4g}")
        for parameter in study.space:
            edge = parameter.at_edge(study.trials[study.best].values[parameter.name])
            if edge:
                lines.append(f"  the best {parameter.name} lies at the {edge} end of its "
                             "range: a wider --search range may do better")
        written_in = {**settings, **values, "name": f"{base.name}-tuned"}
        document = tuned_mapping(read_yaml(base.source), resolved, written_in, base.source)
        tuned = directory / "tuned.yaml"
        expected = point_experiment(base, written_in).to_dict()
        if experiment_from_mapping(document, str(tuned)).to_dict() != expected:
            document = expected  # a file the keys cannot be written into: the resolved form
        header = "".join(f"# {line}\n" for line in tuned_header(study, base.source,
                                                                  sampler_seed))
        tuned.write_text(header + dump_yaml(document))
        written.insert(0, "tuned.yaml")
    lines.append(f"  wrote {directory}/ ({', '.join(written)})")
    return "\n".join(lines)


def run_tune_command(experiment_path: Path, objective: str, aggregate: str, bounds: list[str],
                     search: list[str], sets: list[str], trials: int, seeds: int, seed: int,
                     out: Path | None, progress: bool = True,
                     now: Callable[[], datetime] = lambda: datetime.now(UTC)) -> Path:
    """Validate everything, run the study, write and print the results."""
    from ballbal.sim.tune import require_optuna, run_study
    from ballbal.sim.tune_space import parse_objective, search_space

    check_out_directory(out)
    scored = parse_objective(objective, aggregate, bounds)
    base, settings = _base(experiment_path, sets)
    space = search_space(base, search)
    require_optuna()  # missing: one line before any run
    directory = _directory(out, base.name, now)
    check_out_directory(directory)
    print(f"tune {base.name}: {trials} trials x {seeds} seeds over {len(space)} "
          f"parameter{'s' if len(space) != 1 else ''}", file=sys.stderr)
    if progress:
        bar, callback = progress_bar(f"{trials} trials")
        with bar:
            study = run_study(base, space, scored, trials, seeds, seed, progress=callback)
    else:
        study = run_study(base, space, scored, trials, seeds, seed)
    print(write_outputs(study, base, settings, seed, directory))
    return directory


def register(app: typer.Typer) -> None:
    """Add ``tune`` to ``app``."""

    @app.command()
    @report_user_errors
    def tune(
        experiment: Annotated[Path, experiment_argument(
            "Experiment YAML, or a shipped experiment's name.")],
        objective: Annotated[str, typer.Option(
            help="The metric to minimise (a batch metric, e.g. max_recovery_time_s, "
                 "rms_error_m, max_peak_excursion_m).")],
        aggregate: Annotated[str, typer.Option(
            help="Over a trial's seeds: mean, max or p90.")] = "mean",
        bound: Annotated[Optional[list[str]], typer.Option(
            help="METRIC<=VALUE, repeatable: a bound on every run of a trial (e.g. "
                 "max_tilt_rad<=0.15).")] = None,
        search: Annotated[Optional[list[str]], typer.Option(
            help="KEY=LOW:HIGH[:log], repeatable: a dotted key of the experiment and its "
                 "range (keys joined by commas share one value). Default: every non-zero "
                 "controller.q.* and controller.r.* weight, /10 to x10, log.")] = None,
        set_: Annotated[Optional[list[str]], typer.Option(
            "--set", help="KEY=VALUE, repeatable: a setting of the experiment for the whole "
                          "study (written into tuned.yaml too), e.g. simulation.duration=10.")
        ] = None,
        trials: Annotated[int, typer.Option(
            min=1, max=100000, help="Trials, the base experiment's own values (trial 0) "
                                    "included.")] = 30,
        seeds: Annotated[int, typer.Option(min=1, max=10000, help="Runs (seeds) per trial.")
                         ] = 3,
        seed: Annotated[int, typer.Option(min=0, help="Seed of the sampler.")] = 0,
        out: Annotated[Optional[Path], typer.Option(
            help="Output directory (default tunes/<name>-<UTC time>/).")] = None,
    ) -> None:
        """Tune: experiment keys (by default Q/R) chosen by Optuna to minimise a metric."""
        run_tune_command(experiment, objective, aggregate, bound or [], search or [],
                         set_ or [], trials, seeds, seed, out, progress=sys.stderr.isatty())
