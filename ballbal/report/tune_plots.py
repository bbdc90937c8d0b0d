"""Tuning figures: ``tune_history.png``, the objective of every trial with the best so far as a
step line (the base, trial 0, starred; trials outside a bound as crosses; failed trials, which
have no value, as ticks along the top), and for one or two searched parameters
``tune_params.png``: the objective over the parameter (one), or the trials over both
parameters coloured by their objective (two). Log axes for log-searched parameters.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ballbal.report.sweep_plots import _save  # noqa: E402


def _history(trials: pd.DataFrame, label: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4))
    ok, bound = trials[trials["status"] == "ok"], trials[trials["status"] == "bound"]
    ax.plot(ok["trial"], ok["objective"], "o", color="C0", ms=4, label="trial")
    if len(bound):
        ax.plot(bound["trial"], bound["objective"], "x", color="0.6", label="outside a bound")
    ax.step(trials["trial"], trials["best_so_far"], where="post", color="C3", label="best so far")
    base = trials[trials["trial"] == 0]
    ax.plot(base["trial"], base["objective"], "*", color="k", ms=11, label="base (trial 0)")
    failed = trials[trials["status"] == "failed"]
    if len(failed):
        ax.plot(failed["trial"], np.ones(len(failed)), "|", color="C1", ms=10,
                transform=ax.get_xaxis_transform(), clip_on=False, label="failed")
    ax.set_xlabel("trial")
    ax.set_ylabel(label)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _parameters(trials: pd.DataFrame, names: list[str], logs: list[bool], label: str,
                path: Path) -> Path:
    feasible = trials[trials["feasible"]]
    other = trials[~trials["feasible"] & np.isfinite(trials["objective"].to_numpy(dtype=float))]
    best = (trials.loc[trials["best_so_far"].idxmin()] if trials["best_so_far"].notna().any()
            else None)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    if len(names) == 1:
        ax.plot(feasible[names[0]], feasible["objective"], "o", color="C0", ms=4, label="trial")
        ax.plot(other[names[0]], other["objective"], "x", color="0.6",
                label="failed or outside a bound")
        if best is not None:
            ax.plot(best[names[0]], best["objective"], "*", color="C3", ms=12, label="best")
        ax.set_ylabel(label)
    else:
        points = ax.scatter(feasible[names[0]], feasible[names[1]], c=feasible["objective"],
                            cmap="viridis_r", s=22)
        fig.colorbar(points, ax=ax, label=label)
        ax.plot(other[names[0]], other[names[1]], "x", color="0.6",
                label="failed or outside a bound")
        if best is not None:
            ax.plot(best[names[0]], best[names[1]], "*", color="C3", ms=14, label="best")
        ax.set_ylabel(names[1])
        if logs[1]:
            ax.set_yscale("log")
    if logs[0]:
        ax.set_xscale("log")
    ax.set_xlabel(names[0])
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def write_tune_figures(trials: pd.DataFrame, names: list[str], logs: list[bool], label: str,
                       directory: Path) -> list[Path]:
    """The figures (module docstring) of ``trials`` (``tune.trial_rows``) in ``directory``;
    ``names`` and ``logs``: the searched parameters and whether each was log-searched;
    ``label``: the objective's axis label."""
    figures = [_history(trials, label, directory / "tune_history.png")]
    if 1 <= len(names) <= 2:
        figures.append(_parameters(trials, names, logs, label, directory / "tune_params.png"))
    return figures
