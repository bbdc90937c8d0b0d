"""What the figures of a run show, as plain arrays: :class:`RunFigures`.

The figures (``report.sim_plots``) are drawn from this record, not from the run itself, so that
they can be drawn in another process (``report.figure_worker``): the record pickles as numpy
arrays and numbers, and unpickling it imports this module only, not the simulation, its kernels
or matplotlib. It is built from a ``sim.closed_loop.SimulationResult`` or anything of its shape
(``rig.analysis``' ``RunSeries``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ballbal.model.state import OUT_BALL

#: The figures of a run, in two groups that take about as long to draw (ballbal simulate's
#: default, warm: plate.png + path.png 0.5 s, ball.png + estimate.png 0.45 s).
FIGURE_GROUPS = (("plate.png", "path.png"), ("ball.png", "estimate.png"))
#: Every figure of a run, by file name.
FIGURE_NAMES = tuple(name for group in FIGURE_GROUPS for name in group)


@dataclass(frozen=True)
class RunFigures:
    """The data of a run's figures. S output samples, F control instants, n states.

    ``states``, ``reference`` and ``linear_states`` (None without the linearised twin) are
    (S, n) with the columns named by ``names``; ``commands`` (S, 5) the commands held over each
    control period; ``ball_measurements`` and ``ball_estimates`` (F, 2) the camera's ball
    position (m, in P) at each control instant and the estimate then; ``rejected`` (F,) the
    measurements the estimator's gate refused; ``fused`` how many it used; ``plate_half_size`` m.
    """

    title: str
    names: tuple[str, ...]
    t: np.ndarray
    states: np.ndarray
    reference: np.ndarray
    linear_states: np.ndarray | None
    commands: np.ndarray
    frame_t: np.ndarray
    ball_measurements: np.ndarray
    ball_estimates: np.ndarray
    rejected: np.ndarray
    fused: int
    plate_half_size: float


def run_figures(result: Any) -> RunFigures:
    """The figure data of a simulated run (or of anything with its fields, ``held`` included)."""
    from ballbal.estimation.replay_kernel import FUSED, INNOVATION, JUMP

    status = result.status
    delay = result.experiment.delay.ball_frames
    rejected = np.zeros(len(result.frame_t), dtype=bool)
    for k in np.flatnonzero(np.isin(status, (JUMP, INNOVATION))):
        if k - delay >= 0:  # the gate refused at arrival what was measured `delay` frames before
            rejected[k - delay] = True
    ball = [result.names.index("x_B"), result.names.index("y_B")]
    return RunFigures(
        title=result.experiment.name, names=tuple(result.names), t=result.t,
        states=result.states, reference=result.reference, linear_states=result.linear_states,
        commands=result.held(result.commands), frame_t=result.frame_t,
        ball_measurements=result.measurements[:, OUT_BALL], ball_estimates=result.estimates[:, ball],
        rejected=rejected, fused=int(np.sum(status == FUSED)),
        plate_half_size=result.experiment.plate.half_size)
