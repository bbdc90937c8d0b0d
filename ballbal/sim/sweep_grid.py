"""What a sweep runs: the points of a grid (or a random sample) over experiment keys, each an
``Experiment`` validated before any run starts.

A sweep is an experiment file plus one ``--set KEY=VALUES`` per swept key:

- ``KEY`` is a dotted path into the experiment as resolved (every default filled in, the ball
  preset spelt out: ``Experiment.to_dict``), so every key the file may hold can be swept, given
  in the file or not: ``ball.mass``, ``delay.ball_frames``, ``controller.q.x_B``,
  ``initial.x_B``. A list item is named by its index: ``disturbances.pushes.0.dv.0`` is the
  x-component of the first push's velocity change (m/s), ``disturbances.pushes.0.time`` its
  time. The last part of a path may be a key the resolved experiment lacks (``initial.x_B``);
  the experiment's own validation then says whether it is allowed.
- ``VALUES`` is ``a:b:n`` (``n`` values from ``a`` to ``b``, evenly spaced; integers where ``a``
  and ``b`` are integers and every value is whole), ``v1,v2,...`` (a list of YAML scalars:
  numbers, ``1e-3`` too, strings, ``true``/``false``) or, with a random sample
  (``sample > 0``), ``a~b``: a value drawn uniformly from ``[a, b]`` (integers if both are
  integers).

Without a sample the points are the full grid, the first key varying slowest. With
``sample = N`` they are N points, each key's value drawn from ``default_rng(sample_seed)``:
uniformly from its list or its ``a:b:n`` values, or from its ``a~b`` range.

A point's values, applied to the resolved mapping, go through ``experiment_from_mapping``, the
validation of an experiment file: a bad key or value is one ``UserError`` naming the ``--set``,
the key, the value and what is allowed. Every point is built before the first run.

Each point has a ``point_id`` (a hash of its values), and ``definition_id`` hashes the whole
sweep (the resolved experiment, the axes, the sample and the seeds per point), so that finished
runs can be found again and a directory of another sweep refused (``ballbal.sim.sweep``).
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from ballbal.config import Experiment, digest, experiment_from_mapping
from ballbal.errors import UserError

#: The most points a sweep may have (a grid's product, or a sample).
MAX_POINTS = 100_000
#: The most values of one ``a:b:n`` axis.
MAX_AXIS_VALUES = 10_000


@dataclass(frozen=True)
class Axis:
    """One swept key: its dotted path and its values (``values``), or, in a random sample
    only, a range ``low~high`` (``values`` empty)."""

    key: str
    values: tuple[Any, ...] = ()
    low: float | None = None
    high: float | None = None

    @property
    def is_range(self) -> bool:
        """A ``low~high`` range (drawn from in a random sample)."""
        return not self.values

    @property
    def integer(self) -> bool:
        """A range of integers."""
        return self.is_range and isinstance(self.low, int) and isinstance(self.high, int)

    def to_dict(self) -> dict[str, Any]:
        """YAML-ready: ``{key, values}`` or ``{key, range: [low, high]}``."""
        if self.is_range:
            return {"key": self.key, "range": [self.low, self.high]}
        return {"key": self.key, "values": list(self.values)}


def _scalar(text: str, item: str) -> Any:
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError:
        value = None
    if isinstance(value, str):
        try:  # YAML 1.1 reads 1e-3 (no dot) as a string; here it is the number
            value = float(value)
        except ValueError:
            return value
    if isinstance(value, (bool, int)):
        return value
    if isinstance(value, float) and math.isfinite(value):
        return value
    raise UserError(f"--set {item}: {text.strip()!r} is not a value; allowed: a number, a word "
                    "or true/false")


def _number(text: str, item: str, what: str) -> int | float:
    value = _scalar(text, item)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"--set {item}: {what} {text.strip()!r} is not a number")
    return value


def parse_axis(item: str, sample: bool = False) -> Axis:
    """``KEY=VALUES`` (see the module docstring) -> Axis; a mistake is one UserError."""
    key, equals, text = item.partition("=")
    key = key.strip()
    if not equals or not key:
        raise UserError(f"--set {item}: expected KEY=VALUES, e.g. ball.mass=0.7:1.3:7 or "
                        "delay.ball_frames=2,3,4")
    if any(not part for part in key.split(".")):
        raise UserError(f"--set {item}: {key!r} is not a dotted key path (e.g. controller.q.x_B)")
    text = text.strip()
    if "~" in text:
        if not sample:
            raise UserError(f"--set {item}: a range a~b is drawn from in a random sample only "
                            "(--sample N); a grid takes a:b:n or a list v1,v2,...")
        low_text, _, high_text = text.partition("~")
        low, high = _number(low_text, item, "low end"), _number(high_text, item, "high end")
        if not low < high:
            raise UserError(f"--set {item}: the range needs low < high, got {low} ~ {high}")
        return Axis(key, low=low, high=high)
    if text.count(":") == 2 and "," not in text:
        a_text, b_text, n_text = text.split(":")
        a, b = _number(a_text, item, "start"), _number(b_text, item, "end")
        n = _scalar(n_text, item)
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_AXIS_VALUES:
            raise UserError(f"--set {item}: a:b:n needs a whole number of values n in "
                            f"[1, {MAX_AXIS_VALUES}], got {n_text.strip()!r}")
        values = np.linspace(a, b, n).tolist()
        if isinstance(a, int) and isinstance(b, int) and all(v == round(v) for v in values):
            values = [int(round(v)) for v in values]
        return Axis(key, tuple(values))
    if not text:
        raise UserError(f"--set {item}: no values; give a:b:n, v1,v2,... or (with --sample) a~b")
    values = tuple(_scalar(part, item) for part in text.split(","))
    if len(set(map(repr, values))) < len(values):
        raise UserError(f"--set {item}: a value is given twice")
    return Axis(key, values)


def parse_axes(items: list[str], sample: int = 0) -> tuple[Axis, ...]:
    """Every ``--set``; a key swept twice, or a key inside another swept key, is a UserError."""
    axes = tuple(parse_axis(item, sample > 0) for item in items)
    if not axes:
        raise UserError("--set: nothing to sweep; give at least one --set KEY=VALUES")
    keys = [axis.key for axis in axes]
    for i, key in enumerate(keys):
        for other in keys[:i]:
            if key == other or key.startswith(other + ".") or other.startswith(key + "."):
                raise UserError(f"--set {key}: swept twice (also --set {other}=...)")
    return axes


def grid_size(axes: tuple[Axis, ...]) -> int:
    """Points of the full grid over ``axes`` (every axis a list)."""
    return math.prod(len(axis.values) for axis in axes)


def point_values(axes: tuple[Axis, ...], sample: int = 0, sample_seed: int = 0
                 ) -> list[dict[str, Any]]:
    """The points, each {key: value}: the grid (first key slowest), or ``sample`` random ones."""
    if sample < 0 or sample > MAX_POINTS:
        raise UserError(f"--sample: must lie in [0, {MAX_POINTS}], got {sample}")
    if sample == 0:
        size = grid_size(axes)
        if size > MAX_POINTS:
            raise UserError(f"--set: the grid has {size} points; at most {MAX_POINTS} (or draw "
                            "a random sample: --sample N)")
        return [dict(zip((a.key for a in axes), combo))
                for combo in itertools.product(*(a.values for a in axes))]
    rng = np.random.default_rng(sample_seed)
    columns = []
    for axis in axes:
        if axis.integer:
            column = rng.integers(axis.low, axis.high, size=sample, endpoint=True).tolist()
        elif axis.is_range:
            column = rng.uniform(axis.low, axis.high, size=sample).tolist()
        else:
            column = [axis.values[i] for i in rng.integers(0, len(axis.values), size=sample)]
        columns.append(column)
    return [dict(zip((a.key for a in axes), row)) for row in zip(*columns)]


def point_id(values: dict[str, Any]) -> str:
    """A short hash of a point's values: the key of its runs (with the seed)."""
    return digest(values)


def _set_path(document: dict[str, Any], key: str, value: Any, item: str,
              option: str = "--set") -> None:
    """Put ``value`` at the dotted ``key`` of ``document`` (list items by index); a mistake is
    a UserError naming ``option`` and ``item``."""
    parts = key.split(".")
    node: Any = document
    for depth, part in enumerate(parts):
        where = ".".join(parts[:depth]) or "the experiment"
        last = depth == len(parts) - 1
        if isinstance(node, dict):
            if part not in node and not last:
                raise UserError(f"{option} {item}: {where} has no key {part!r}; keys there: "
                                f"{', '.join(map(str, node)) or '(none)'}")
            if last:
                node[part] = value
            else:
                node = node[part]
        elif isinstance(node, list):
            if not node:
                raise UserError(f"{option} {item}: {where} is an empty list (give its items in "
                                "the file, then sweep them by index)")
            if not part.isdigit() or int(part) >= len(node):
                raise UserError(f"{option} {item}: {where} is a list of {len(node)} items; name "
                                f"one by its index 0..{len(node) - 1}, got {part!r}")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        else:
            raise UserError(f"{option} {item}: {where} is the value {node!r}, it has no key "
                            f"{part!r}")


def point_experiment(base: Experiment, values: dict[str, Any],
                     resolved: dict[str, Any] | None = None, option: str = "--set"
                     ) -> Experiment:
    """The experiment of one point: ``base`` resolved (``resolved``: its ``to_dict()``, if at
    hand), ``values`` put at their keys, validated as an experiment file is (a mistake: a
    UserError naming ``option`` -- the --set --, the key and the value)."""
    document = copy.deepcopy(base.to_dict() if resolved is None else resolved)
    for key, value in values.items():
        _set_path(document, key, value, f"{key}={value}", option)
    try:
        return experiment_from_mapping(document, base.source)
    except UserError as error:
        shown = ", ".join(f"{k}={v}" for k, v in values.items())
        raise UserError(f"{option} {shown}: {error}") from None


def _check_range_ends(base: Experiment, axes: tuple[Axis, ...]) -> None:
    """A range's two ends, one key at a time, must make valid experiments (the draws lie
    between them)."""
    for axis in axes:
        if axis.is_range:
            for end in (axis.low, axis.high):
                point_experiment(base, {axis.key: end})


@dataclass(frozen=True)
class SweepPoints:
    """A sweep's definition and its points, every one validated.

    Attributes
    ----------
    base : the experiment swept. axes : the swept keys. seeds : runs per point; run j of a
    point uses seed ``simulation.seed + j`` of the point's experiment.
    sample, sample_seed : 0 for the full grid, else the size and seed of the random sample.
    values : (P,) the points' {key: value}. experiments : (P,) their experiments.
    ids : (P,) their ``point_id``.
    """

    base: Experiment
    axes: tuple[Axis, ...]
    seeds: int
    sample: int
    sample_seed: int
    values: tuple[dict[str, Any], ...]
    experiments: tuple[Experiment, ...]
    ids: tuple[str, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        """The swept keys, in ``--set`` order."""
        return tuple(axis.key for axis in self.axes)

    def run_seeds(self, point: int) -> list[int]:
        """The seeds of a point's runs."""
        first = self.experiments[point].simulation.seed
        return [first + j for j in range(self.seeds)]

    def definition(self) -> dict[str, Any]:
        """YAML-ready: what was swept (``sweep.yaml``)."""
        return {"experiment": self.base.name, "source": self.base.source,
                "axes": [axis.to_dict() for axis in self.axes], "seeds_per_point": self.seeds,
                "sample": self.sample, "sample_seed": self.sample_seed,
                "points": len(self.values), "definition_id": self.definition_id,
                "base_experiment": self.base.to_dict()}

    @property
    def definition_id(self) -> str:
        """A hash of everything that decides the runs (not the file's name)."""
        return digest({"experiment": self.base.to_dict(),
                       "axes": [axis.to_dict() for axis in self.axes], "seeds": self.seeds,
                       "sample": self.sample, "sample_seed": self.sample_seed})


def sweep_points(base: Experiment, items: list[str], seeds: int = 1, sample: int = 0,
                 sample_seed: int = 0) -> SweepPoints:
    """Parse the ``--set`` items and build and validate every point (module docstring)."""
    if not 1 <= seeds <= 10_000:
        raise UserError(f"--seeds: must lie in [1, 10000], got {seeds}")
    axes = parse_axes(items, sample)
    _check_range_ends(base, axes)
    values = point_values(axes, sample, sample_seed)
    resolved = base.to_dict()
    experiments = tuple(point_experiment(base, v, resolved) for v in values)
    return SweepPoints(base, axes, seeds, sample, sample_seed, tuple(values), experiments,
                       tuple(point_id(v) for v in values))
