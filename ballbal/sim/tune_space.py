"""What ``ballbal tune`` searches and how it scores a trial: the search space over experiment
keys, the objective and its bounds, and the tuned experiment file -- pure, no Optuna, no I/O.

The search space
    ``--search KEY=LOW:HIGH[:log]``: ``KEY`` a dotted path of the resolved experiment, as in
    ``ballbal sweep`` (``controller.q.x_B``, ``delay.ball_frames``; list items by index), that
    holds a number there; ``:log`` draws log-uniformly (natural for Q/R weights, which act by
    their ratios). Several keys joined by commas (``controller.q.x_B,controller.q.y_B=1:500:log``)
    are one parameter written to each: the x and y weights of a symmetric plant stay equal and
    the search has one dimension fewer. A key whose value is an integer is searched over the
    integers. Without ``--search`` the space is every non-zero ``controller.q.*`` and
    ``controller.r.*`` weight from a tenth to ten times its value, log-uniform. Both ends of
    every range are validated as experiments before any run.

The score of a trial
    A trial runs the experiment with the trial's values for N seeds (``simulation.seed + j``,
    the same seeds in every trial, so that trials differ by their values alone). Its
    ``objective`` is a metric of ``batch.KEYS`` aggregated over the runs (``mean``, ``max`` or
    ``p90``), to be minimised. A bound ``METRIC<=VALUE`` holds when the metric's worst run
    (the largest value) stays within it. A run *fails* when the ball leaves the plate, the
    run stops early, or the objective or a bound's metric is undefined in it (never settled,
    never back after a push); a trial with a failed run is failed. A failed trial or one
    outside a bound is infeasible: never the best, and told to the sampler as a violated
    constraint (the failed runs, the excess over each bound), so that it learns where not to
    look instead of ignoring the trial.

The tuned file
    ``tuned_mapping`` writes the best values into the base experiment's own file mapping
    (creating the sub-mappings it lacks, spelling out a preset it must change), so that
    ``tuned.yaml`` reads like the file it came from and loads as the experiment tuned.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ballbal.errors import UserError

#: Aggregates of the objective over a trial's runs.
AGGREGATES = ("mean", "max", "p90")
#: The default search range of a weight: its value divided and multiplied by this.
DEFAULT_SPAN = 10.0
#: Sections whose every non-zero key the default search covers.
DEFAULT_SECTIONS = ("controller.q", "controller.r")


@dataclass(frozen=True)
class Parameter:
    """One searched parameter: the keys it is written to, its range, log or not, integer or
    not, and the base experiment's value (of its first key)."""

    keys: tuple[str, ...]
    low: float
    high: float
    log: bool = False
    integer: bool = False
    base: float | None = None

    @property
    def name(self) -> str:
        """The parameter's name: its keys joined by commas."""
        return ",".join(self.keys)

    def at_edge(self, value: float, margin: float = 0.02) -> str:
        """``'low'`` or ``'high'`` if ``value`` lies within ``margin`` of the range (in log
        where the range is log) of that end, else ``''``: the best there asks for a wider
        range."""
        scale = math.log if self.log else (lambda v: v)
        where = (scale(value) - scale(self.low)) / (scale(self.high) - scale(self.low))
        return "low" if where <= margin else "high" if where >= 1 - margin else ""

    def values(self, value: float) -> dict[str, Any]:
        """{key: value} of a drawn value, an ``int`` for an integer parameter."""
        value = int(value) if self.integer else float(value)
        return {key: value for key in self.keys}


def value_at(document: Any, key: str) -> Any:
    """The value at a dotted ``key`` of a resolved experiment mapping (list items by index);
    a KeyError if there is none."""
    node = document
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            raise KeyError(key)
    return node


def _number(text: str, where: str) -> int | float:
    """The finite number ``text`` (an ``int`` if written as one); else a UserError
    ``<where> '<text>' is not a number``."""
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise UserError(f"{where} {text!r} is not a number")
    return value


def parse_parameter(item: str, resolved: dict[str, Any]) -> Parameter:
    """``KEYS=LOW:HIGH[:log]`` (module docstring) -> Parameter, checked against the resolved
    experiment ``resolved``; a mistake is one UserError naming the --search."""
    keys_text, equals, text = item.partition("=")
    keys = tuple(k.strip() for k in keys_text.split(","))
    if not equals or not all(keys):
        raise UserError(f"--search {item}: expected KEY=LOW:HIGH or KEY=LOW:HIGH:log, e.g. "
                        "controller.q.x_B=1:500:log")
    parts = [p.strip() for p in text.split(":")]
    log = len(parts) == 3 and parts[2] == "log"
    if len(parts) not in (2, 3) or (len(parts) == 3 and not log):
        raise UserError(f"--search {item}: expected LOW:HIGH or LOW:HIGH:log after the =, got "
                        f"{text.strip()!r}")
    low = _number(parts[0], f"--search {item}: low end")
    high = _number(parts[1], f"--search {item}: high end")
    if not low < high:
        raise UserError(f"--search {item}: the range needs LOW < HIGH, got {low}:{high}")
    if log and low <= 0:
        raise UserError(f"--search {item}: a log range needs LOW > 0, got {low}")
    bases = []
    for key in keys:
        if any(not part for part in key.split(".")):
            raise UserError(f"--search {item}: {key!r} is not a dotted key path (e.g. "
                            "controller.q.x_B)")
        try:
            base = value_at(resolved, key)
        except KeyError:
            raise UserError(f"--search {item}: the experiment has no key {key!r} (keys are "
                            "dotted paths of the resolved experiment, e.g. controller.q.x_B, "
                            "ball.mass, delay.ball_frames)") from None
        if isinstance(base, bool) or not isinstance(base, (int, float)):
            shown = (f"a mapping (keys {', '.join(base)})" if isinstance(base, dict) else
                     f"a list of {len(base)} items" if isinstance(base, list) else repr(base))
            raise UserError(f"--search {item}: {key} is {shown} in the experiment, not a "
                            "number; only numbers can be searched")
        bases.append(base)
    integer = all(isinstance(b, int) for b in bases)
    if integer and not (isinstance(low, int) and isinstance(high, int)):
        raise UserError(f"--search {item}: {keys[0]} is an integer; give integer ends, got "
                        f"{low}:{high}")
    return Parameter(keys, low, high, log, integer, bases[0])


def default_space(resolved: dict[str, Any]) -> tuple[Parameter, ...]:
    """Every non-zero ``controller.q.*`` / ``controller.r.*`` weight, ``DEFAULT_SPAN`` either
    way of its value, log-uniform."""
    parameters = []
    for section in DEFAULT_SECTIONS:
        for name, weight in value_at(resolved, section).items():
            if weight > 0:
                parameters.append(Parameter((f"{section}.{name}",), weight / DEFAULT_SPAN,
                                            weight * DEFAULT_SPAN, log=True, base=weight))
    return tuple(parameters)


def search_space(base: Any, items: list[str]) -> tuple[Parameter, ...]:
    """The parameters of ``--search`` items (or the default space), each range's ends
    validated as experiments of ``base``; a key searched twice is a UserError."""
    from ballbal.sim.sweep_grid import point_experiment

    resolved = base.to_dict()
    space = (tuple(parse_parameter(item, resolved) for item in items) if items
             else default_space(resolved))
    seen: dict[str, str] = {}
    for parameter in space:
        for key in parameter.keys:
            if key in seen:
                raise UserError(f"--search {parameter.name}: {key} is searched twice (also "
                                f"in --search {seen[key]}=...)")
            seen[key] = parameter.name
    for parameter in space:
        for end in (parameter.low, parameter.high):
            point_experiment(base, parameter.values(end), resolved, option="--search")
    return space


@dataclass(frozen=True)
class Bound:
    """``metric <= limit`` on the worst run of a trial."""

    metric: str
    limit: float

    @property
    def text(self) -> str:
        """As given: ``metric<=limit``."""
        return f"{self.metric}<={self.limit:g}"


def _metric(name: str, option: str, item: str) -> str:
    from ballbal.sim.batch import KEYS

    if name not in KEYS:
        raise UserError(f"{option} {item}: {name!r} is not a metric; allowed: {', '.join(KEYS)}")
    return name


def parse_bound(item: str) -> Bound:
    """``METRIC<=VALUE`` -> Bound; a mistake is one UserError naming the --bound."""
    metric, sign, text = item.partition("<=")
    if not sign:
        raise UserError(f"--bound {item}: expected METRIC<=VALUE, e.g. max_tilt_rad<=0.15")
    limit = float(_number(text, f"--bound {item}:"))
    return Bound(_metric(metric.strip(), "--bound", item), limit)


@dataclass(frozen=True)
class Objective:
    """What a trial is scored by: ``aggregate`` of ``metric`` over its runs (minimised) and
    the bounds its worst run must meet."""

    metric: str
    aggregate: str = "mean"
    bounds: tuple[Bound, ...] = field(default=())

    @property
    def text(self) -> str:
        """``mean max_recovery_time_s`` with the bounds, for headers and figures."""
        bounds = "; worst run " + ", ".join(b.text for b in self.bounds) if self.bounds else ""
        return f"{self.aggregate} {self.metric}{bounds}"


def parse_objective(metric: str, aggregate: str = "mean", bounds: list[str] | None = None
                    ) -> Objective:
    """The Objective of ``--objective``, ``--aggregate`` and ``--bound`` items."""
    if aggregate not in AGGREGATES:
        raise UserError(f"--aggregate {aggregate}: allowed: {', '.join(AGGREGATES)}")
    return Objective(_metric(metric, "--objective", metric), aggregate,
                     tuple(parse_bound(b) for b in bounds or ()))


def aggregate(values: np.ndarray, how: str) -> float:
    """``mean``, ``max`` or ``p90`` (linear interpolation) of ``values`` (R,); NaN if empty."""
    if values.size == 0:
        return math.nan
    if how == "mean":
        return float(np.mean(values))
    if how == "max":
        return float(np.max(values))
    if how == "p90":
        return float(np.percentile(values, 90))
    raise ValueError(f"aggregate: must be one of {', '.join(AGGREGATES)}, got {how!r}")


@dataclass(frozen=True)
class Score:
    """A trial's score (module docstring).

    Attributes
    ----------
    objective : the aggregate over the runs the objective is defined in (NaN if none).
    bounds : each bound's worst run (NaN if defined in none). failed_runs : runs failed.
    runs : runs of the trial. note : why runs failed ('' if none did).
    limits : each bound's limit.
    """

    objective: float
    bounds: tuple[float, ...]
    failed_runs: int
    runs: int
    note: str = ""
    limits: tuple[float, ...] = ()

    @property
    def violations(self) -> tuple[float, ...]:
        """How far the worst run lies beyond each bound (<= 0: met)."""
        return tuple(0.0 if math.isnan(v) else v - limit
                     for v, limit in zip(self.bounds, self.limits))

    @property
    def feasible(self) -> bool:
        """No failed run and every bound met."""
        return self.failed_runs == 0 and all(v <= 0 for v in self.violations)

    @property
    def status(self) -> str:
        """``ok``, ``bound`` (a bound is not met) or ``failed``."""
        return "failed" if self.failed_runs else "ok" if self.feasible else "bound"


def score(objective: Objective, rows: list[dict[str, Any]]) -> Score:
    """The Score of a trial's runs, ``rows`` as ``batch.run_row`` gives them."""
    from ballbal.sim.batch import KEYS

    metrics = [objective.metric, *(b.metric for b in objective.bounds)]
    table = np.array([[math.nan if row["values"][KEYS.index(m)] is None
                       else row["values"][KEYS.index(m)] for m in metrics] for row in rows],
                     dtype=float).reshape(len(rows), len(metrics))
    lost = np.array([not (row["on"] and row["completed"]) for row in rows], dtype=bool)
    undefined = np.isnan(table)
    failed = lost | undefined.any(axis=1)
    reasons = []
    if lost.any():
        reasons.append(f"ball lost in {int(lost.sum())} of {len(rows)} runs")
    for name in dict.fromkeys(metrics):
        count = int((undefined[:, metrics.index(name)] & ~lost).sum())
        if count:
            reasons.append(f"{name} undefined in {count} of {len(rows)} runs")
    worst = [aggregate(column[~np.isnan(column)], "max") for column in table[:, 1:].T]
    values = table[:, 0]
    return Score(aggregate(values[~np.isnan(values)], objective.aggregate), tuple(worst),
                 int(failed.sum()), len(rows), "; ".join(reasons),
                 tuple(b.limit for b in objective.bounds))


def best_trial(scores: list[Score]) -> int | None:
    """The index of the feasible score with the lowest objective (the first of equals); None
    if none is feasible."""
    feasible = [i for i, s in enumerate(scores) if s.feasible]
    return min(feasible, key=lambda i: scores[i].objective) if feasible else None


def tuned_mapping(file_mapping: dict[str, Any], resolved: dict[str, Any],
                  values: dict[str, Any], source: str) -> dict[str, Any]:
    """The experiment file's mapping ``file_mapping`` with ``values`` {dotted key: value} put
    in (module docstring): a sub-mapping the file lacks is created, a value the path must go
    through that is not a mapping or list (a ball preset's name) is replaced by its resolved
    form from ``resolved``. A relative ``vision.colour_model`` is made absolute (``source``,
    the file's path, is where it was relative to), so that the file can be written anywhere."""
    document = copy.deepcopy(file_mapping)
    for key, value in values.items():
        parts = key.split(".")
        node, here = document, resolved
        for depth, part in enumerate(parts):
            index: Any = int(part) if isinstance(here, list) else part
            here = here[index]
            if depth == len(parts) - 1:
                node[index] = value
                break
            if isinstance(node, dict) and part not in node:
                node[part] = {} if isinstance(here, dict) else copy.deepcopy(here)
            elif not isinstance(node[index], (dict, list)):
                node[index] = copy.deepcopy(here)
            node = node[index]
    colour_model = (document.get("vision") or {}).get("colour_model")
    if isinstance(colour_model, str) and not os.path.isabs(colour_model):
        folder = os.path.dirname(os.path.abspath(source))
        document["vision"]["colour_model"] = os.path.normpath(os.path.join(folder, colour_model))
    return document
