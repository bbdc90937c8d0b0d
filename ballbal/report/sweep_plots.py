"""Sweep figures, ``sweep_<metric>.png``: the success rate and each metric defined, over the
swept keys.

One key: curves over the key's values, the median of a point's runs with a band from their 10th
to their 90th percentile (the success rate as a plain curve). Two keys: heat maps of the median
(and of the success rate) over the grid of both keys' values; a random sample, which has no
grid, as a scatter coloured the same way. More keys: no figure (the summary table says it).
Values that are not numbers (a preset's name, a setting) sit at even steps, labelled.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ballbal.sim.sweep_summary import defined_metrics  # noqa: E402


def _positions(values: pd.Series) -> tuple[np.ndarray, list[str] | None, list[float] | None]:
    """Axis positions of a key's values: the numbers, or even steps with labels."""
    if pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values):
        return values.to_numpy(dtype=float), None, None
    levels = list(dict.fromkeys(values.astype(str)))
    return (np.array([levels.index(v) for v in values.astype(str)], dtype=float), levels,
            list(range(len(levels))))


def _per_point(runs: pd.DataFrame, column: str) -> pd.DataFrame:
    groups = runs.groupby("point", sort=True)[column]
    return pd.DataFrame({"median": groups.median(), "p10": groups.quantile(0.1),
                         "p90": groups.quantile(0.9)})


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _curve(runs: pd.DataFrame, key: str, column: str | None, label: str, scale: float,
           unit: str, path: Path) -> Path:
    points = runs.groupby("point", sort=True)[key].first()
    x, labels, ticks = _positions(points)
    order = np.argsort(x, kind="stable")
    fig, ax = plt.subplots(figsize=(6, 4))
    if column is None:
        rate = 100 * runs.groupby("point", sort=True)["success"].mean().to_numpy()
        ax.plot(x[order], rate[order], "o-", color="C2")
        ax.set_ylim(-3, 103)
    else:
        stats = _per_point(runs, column)
        ax.fill_between(x[order], scale * stats["p10"].to_numpy()[order],
                        scale * stats["p90"].to_numpy()[order], color="C0", alpha=0.25,
                        lw=0, label="10th-90th percentile of the seeds")
        ax.plot(x[order], scale * stats["median"].to_numpy()[order], "o-", color="C0",
                label="median")
        ax.legend(fontsize=8)
    if labels is not None:
        ax.set_xticks(ticks, labels)
    ax.set_xlabel(key)
    ax.set_ylabel(f"{label} [{unit}]")
    ax.grid(True, lw=0.3)
    ax.set_title(f"{label} over {key}")
    return _save(fig, path)


#: The most tick labels along a heat map's side (every k-th cell is labelled beyond).
MAX_TICKS = 10


def _cell_ticks(set_ticks, values: np.ndarray, labels: list[str] | None, **style) -> None:
    step = -(-len(values) // MAX_TICKS)
    cells = range(0, len(values), step)
    set_ticks(cells, [labels[i] if labels is not None else f"{values[i]:.3g}" for i in cells],
              **style)


def _map(runs: pd.DataFrame, keys: tuple[str, str], column: str | None, label: str,
         scale: float, unit: str, path: Path) -> Path:
    points = runs.groupby("point", sort=True)[list(keys)].first()
    if column is None:
        value = 100 * runs.groupby("point", sort=True)["success"].mean()
    else:
        value = scale * _per_point(runs, column)["median"]
    x, x_labels, x_ticks = _positions(points[keys[0]])
    y, y_labels, y_ticks = _positions(points[keys[1]])
    fig, ax = plt.subplots(figsize=(6.5, 5))
    xs, ys = np.unique(x), np.unique(y)
    cmap = "RdYlGn" if column is None else "viridis"
    scale_range = {"vmin": 0.0, "vmax": 100.0} if column is None else {}
    if len(xs) * len(ys) == len(points) and len(set(zip(x, y))) == len(points):  # a grid
        grid = np.full((len(ys), len(xs)), np.nan)
        grid[np.searchsorted(ys, y), np.searchsorted(xs, x)] = value.to_numpy()
        mesh = ax.pcolormesh(np.arange(len(xs) + 1) - 0.5, np.arange(len(ys) + 1) - 0.5,
                             np.ma.masked_invalid(grid), cmap=cmap, shading="flat",
                             **scale_range)
        _cell_ticks(ax.set_xticks, xs, x_labels, rotation=45, ha="right")
        _cell_ticks(ax.set_yticks, ys, y_labels)
        if grid.size <= 100:
            for (i, j), v in np.ndenumerate(grid):
                ax.text(j, i, "-" if not np.isfinite(v) else f"{v:.3g}", ha="center",
                        va="center", fontsize=7, color="w" if column is not None else "k")
    else:  # a random sample: no grid
        mesh = ax.scatter(x, y, c=value.to_numpy(), cmap=cmap, s=30, **scale_range)
        if x_labels is not None:
            ax.set_xticks(x_ticks, x_labels)
        if y_labels is not None:
            ax.set_yticks(y_ticks, y_labels)
    fig.colorbar(mesh, ax=ax, label=f"{label} [{unit}]" + ("" if column is None else
                                                           ", median of the seeds"))
    ax.set_xlabel(keys[0])
    ax.set_ylabel(keys[1])
    ax.set_title(label)
    return _save(fig, path)


def write_sweep_figures(runs: pd.DataFrame, keys: tuple[str, ...], directory: Path
                        ) -> list[Path]:
    """The figures of a sweep's runs (one row per run) over its ``keys``, into ``directory``;
    none for more than two keys."""
    if len(keys) > 2 or runs.empty:
        return []
    panels = [("success_rate", None, "success rate", 1.0, "%")]
    panels += [(column, column, label, scale, unit)
               for column, label, scale, unit in defined_metrics(runs)]
    paths = []
    for name, column, label, scale, unit in panels:
        path = directory / f"sweep_{name}.png"
        if len(keys) == 1:
            paths.append(_curve(runs, keys[0], column, label, scale, unit, path))
        else:
            paths.append(_map(runs, (keys[0], keys[1]), column, label, scale, unit, path))
    return paths
