"""Tuning on Optuna: experiment keys (by default the LQR's Q/R weights) chosen to minimise an
objective built from the metrics, on the engine of ``ballbal sweep`` and ``ballbal batch``.

A trial is one point of the search space (``ballbal.sim.tune_space``): its experiment is built
and validated as a sweep's point is (``sweep_grid.point_experiment``) and its N runs are those
of a sweep's point (``sweep.run_point``: one design, one loop set-up, ``batch.run_row`` per
seed), scored by ``tune_space.score``. Trial 0 is the base experiment's own values (enqueued),
so the study always says how much it improved on them, and the best trial is never worse than
the base when the base is feasible.

The sampler is Optuna's TPE (multivariate: Q/R weights act together), seeded by ``seed``; the
first ``startup`` trials after the base are drawn at random. Infeasible trials carry their
violations as Optuna constraints (``Trial.set_constraint``), which TPE ranks below every
feasible trial; their value is ``inf`` when the objective is undefined.

The trials run one after another in this process (a trial of 3 runs of the 26 s push takes
about 0.35 s: the design 0.1 s, each run 0.08 s), so a study is reproducible with its seed:
the same seed, space and objective give the same trials, value for value. A study of 30
trials is over in well under a minute, less than a Dask cluster takes to start and warm its
workers; a larger study can give more seeds per trial instead.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ballbal.errors import UserError
from ballbal.sim.tune_space import Objective, Parameter, Score, best_trial, score

#: Random trials (after the base) before TPE models the results.
STARTUP_TRIALS = 10
#: The most trials of a study.
MAX_TRIALS = 100_000


def require_optuna() -> Any:
    """The ``optuna`` module, quiet; a UserError telling how to install it if it is missing."""
    try:
        import optuna
    except ImportError:
        raise UserError("ballbal tune needs Optuna: pip install 'ballbal[tune]' (or "
                        "pip install optuna)") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


@dataclass(frozen=True)
class Trial:
    """One trial: its number (0: the base), values {parameter name: value}, Score, and the
    error that stopped it ('' if none: a design that failed, say)."""

    number: int
    values: dict[str, Any]
    score: Score
    error: str = ""


@dataclass(frozen=True)
class Study:
    """A finished study.

    Attributes
    ----------
    space : the parameters. objective : what was minimised. seeds : the runs' seeds.
    trials : every trial, in order (trial 0: the base). best : index of the best feasible
    trial (None if none is). wall_s : s the trials took. simulated_s : s simulated.
    """

    space: tuple[Parameter, ...]
    objective: Objective
    seeds: tuple[int, ...]
    trials: tuple[Trial, ...]
    best: int | None
    wall_s: float
    simulated_s: float

    def key_values(self, trial: int) -> dict[str, Any]:
        """{experiment key: value} of a trial (a parameter of several keys gives each)."""
        values = self.trials[trial].values
        return {k: v for p in self.space for k, v in p.values(values[p.name]).items()}


def _distribution(optuna: Any, parameter: Parameter) -> Any:
    if parameter.integer:
        return optuna.distributions.IntDistribution(int(parameter.low), int(parameter.high),
                                                    log=parameter.log)
    return optuna.distributions.FloatDistribution(parameter.low, parameter.high,
                                                  log=parameter.log)


def run_study(base: Any, space: tuple[Parameter, ...], objective: Objective, trials: int,
              seeds: int, seed: int = 0,
              evaluate: Callable[[Any, list[int]], list[dict[str, Any]]] | None = None,
              progress: Callable[[float], None] | None = None,
              clock: Callable[[], float] = time.perf_counter) -> Study:
    """Run ``trials`` trials (the base first) of ``seeds`` runs each (module docstring).

    Parameters
    ----------
    base : the experiment tuned. space : its parameters (``tune_space.search_space``).
    objective : what to minimise. trials : trials in all, the base's included (>= 1).
    seeds : runs per trial; run j has seed ``base.simulation.seed + j``.
    seed : the sampler's seed. evaluate : (experiment, seeds) -> rows, ``sweep.run_point``
    by default. progress : called with the fraction of trials done. clock : s.
    """
    from ballbal.sim.sweep_grid import point_experiment

    if not 1 <= trials <= MAX_TRIALS:
        raise UserError(f"--trials: must lie in [1, {MAX_TRIALS}], got {trials}")
    if not 1 <= seeds <= 10_000:
        raise UserError(f"--seeds: must lie in [1, 10000], got {seeds}")
    if evaluate is None:
        from ballbal.sim.sweep import run_point as evaluate
    optuna = require_optuna()
    run_seeds = [base.simulation.seed + j for j in range(seeds)]
    distributions = {p.name: _distribution(optuna, p) for p in space}
    with warnings.catch_warnings():
        # multivariate TPE is "experimental"; a base value may lie outside a --search range
        warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Fixed parameter .* is out of range")
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                             n_startup_trials=STARTUP_TRIALS)
        study = optuna.create_study(direction="minimize", sampler=sampler)
        study.enqueue_trial({p.name: p.base for p in space})
        resolved = base.to_dict()
        done: list[Trial] = []
        simulated = 0.0
        start = clock()
        for number in range(trials):
            asked = study.ask(distributions)
            values = dict(asked.params)
            keys = {k: v for p in space for k, v in p.values(values[p.name]).items()}
            error = ""
            try:
                rows = evaluate(point_experiment(base, keys, resolved, option="--search"),
                                run_seeds)
            except UserError as failure:
                if number == 0:
                    raise
                rows, error = [], str(failure)
            if rows:
                result = score(objective, rows)
            else:
                result = Score(math.nan, tuple(math.nan for _ in objective.bounds), seeds,
                               seeds, error, tuple(b.limit for b in objective.bounds))
            simulated += sum(row["seconds"] for row in rows)
            asked.set_constraint("failed_runs", float(result.failed_runs))
            for bound, excess in zip(objective.bounds, result.violations):
                asked.set_constraint(bound.text, excess)
            study.tell(asked, math.inf if math.isnan(result.objective) else result.objective)
            done.append(Trial(number, values, result, error))
            if progress is not None:
                progress((number + 1) / trials)
        wall = clock() - start
    return Study(space, objective, tuple(run_seeds), tuple(done),
                 best_trial([t.score for t in done]), wall, simulated)


def trial_rows(study: Study) -> list[dict[str, Any]]:
    """One row per trial (``trials.csv``): ``trial``, ``status`` (``base`` marks trial 0 in
    ``role``), each parameter, ``objective``, each bound's worst run, ``failed_runs``,
    ``feasible``, ``best_so_far`` (the lowest feasible objective up to this trial) and
    ``note``."""
    rows, best = [], math.inf
    for trial in study.trials:
        s = trial.score
        if s.feasible:
            best = min(best, s.objective)
        rows.append({"trial": trial.number, "role": "base" if trial.number == 0 else "",
                     "status": s.status, **trial.values, "objective": s.objective,
                     **{f"worst_{b.metric}": v for b, v in zip(study.objective.bounds, s.bounds)},
                     "failed_runs": s.failed_runs, "feasible": s.feasible,
                     "best_so_far": best if math.isfinite(best) else math.nan,
                     "note": trial.error or s.note})
    return rows


def tuned_header(study: Study, source: str, sampler_seed: int) -> list[str]:
    """The comment lines that open ``tuned.yaml``: what was minimised, the best value
    against the base's, the trials and the searched keys."""
    best, base = study.trials[study.best].score, study.trials[0].score
    base_text = (f"{base.objective:.6g}" if base.feasible
                 else f"{base.objective:.6g}, infeasible: {base.note or 'outside a bound'}")
    objective = study.objective
    return [f"tuned by ballbal tune from {source}",
            f"objective: {objective.aggregate} of {objective.metric} over {len(study.seeds)} "
            f"seeds ({study.seeds[0]}..{study.seeds[-1]})"
            + (f", worst run {', '.join(b.text for b in objective.bounds)}"
               if objective.bounds else ""),
            f"value: {best.objective:.6g} (trial {study.best} of {len(study.trials)}; the base "
            f"experiment's own values, trial 0: {base_text})",
            f"trials: {len(study.trials)}, TPE sampler seed {sampler_seed}; searched: "
            + ", ".join(f"{p.name} in [{p.low:g}, {p.high:g}]{' log' if p.log else ''}"
                        for p in study.space)]
