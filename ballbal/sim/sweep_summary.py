"""A sweep's runs, point by point: the success rate and the median and worst of the key metrics
(``point_table``), and the text of ``summary.txt`` (``summary_text``).

"Worst" is the largest value: every metric kept is an error, a time or a size where more is
worse. A run that never settled or never came back has no settling or recovery time (NaN): it
counts in the success rate, not in those medians.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

#: The metrics summarised and plotted, with how they are shown: (column, label, scale, unit).
METRICS = (
    ("rms_error_m", "RMS error", 1000.0, "mm"),
    ("settling_time_s", "settling time", 1.0, "s"),
    ("max_peak_excursion_m", "peak excursion", 1000.0, "mm"),
    ("max_recovery_time_s", "recovery time", 1.0, "s"),
    ("max_tilt_rad", "max tilt", 1.0, "rad"),
    ("ball_estimation_rms_m", "estimate RMS error", 1000.0, "mm"),
)


def defined_metrics(runs: pd.DataFrame) -> list[tuple[str, str, float, str]]:
    """The ``METRICS`` defined in at least one run."""
    return [m for m in METRICS if m[0] in runs and np.isfinite(runs[m[0]]).any()]


def point_table(runs: pd.DataFrame, keys: tuple[str, ...]) -> pd.DataFrame:
    """One row per point: its keys' values, ``runs``, ``success_rate`` (0..1), and per metric
    ``<metric>_median`` and ``<metric>_worst`` (over the runs where it is defined)."""
    groups = runs.groupby("point", sort=True)
    table = groups[list(keys)].first()
    table["runs"] = groups.size()
    table["success_rate"] = groups["success"].mean()
    for column, *_ in defined_metrics(runs):
        table[f"{column}_median"] = groups[column].median()
        table[f"{column}_worst"] = groups[column].max()
    return table.reset_index()


def _cell(value: Any, scale: float = 1.0) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(value)
    if isinstance(value, (float, np.floating)):
        return "-" if not np.isfinite(value) else f"{scale * value:.4g}"
    return str(value)


def summary_text(table: pd.DataFrame, keys: tuple[str, ...], header: str,
                 limit: int | None = None) -> str:
    """The point table as text under ``header``; with ``limit``, only the ``limit`` points of
    the lowest success rate (the whole table goes to ``summary.txt``)."""
    metrics = [m for m in METRICS if f"{m[0]}_median" in table]
    shown = table
    note = ""
    if limit is not None and len(table) > limit:
        shown = table.sort_values(["success_rate", "point"], kind="stable").head(limit)
        note = (f"  ({limit} of {len(table)} points, lowest success rate first; every point is "
                "in summary.txt)")
    head = ["point", *keys, "runs", "success"]
    for _, label, _, unit in metrics:
        head += [f"{label} median [{unit}]", "worst"]
    rows = [[_cell(r["point"]), *(_cell(r[k]) for k in keys), _cell(r["runs"]),
             f"{100 * r['success_rate']:.0f} %"]
            + [_cell(r[f"{column}_{q}"], scale) for column, _, scale, _ in metrics
               for q in ("median", "worst")]
            for _, r in shown.iterrows()]
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    lines = [header] + ([note] if note else []) + [""]
    lines.append("  " + "  ".join(h.rjust(w) for h, w in zip(head, widths)))
    lines += ["  " + "  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in rows]
    return "\n".join(lines)
