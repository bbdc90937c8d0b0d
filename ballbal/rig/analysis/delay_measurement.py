"""The vision delay of a run, from its journal: when did the cameras see what the robot did?

The ball measured in W at arrival time t shows the scene at t - tau; the robot measured its plate
pose q at every step. For each candidate lag tau the measurements are compared with what a model
of the ball predicts from the plate's measured pose at t - tau, and the lag with the smallest
spread of the residuals is the delay. Two models, both linear in the plate pose (small tilts;
x, y in W):

* **fixed** (thesis 5.3.2: a ball fixed to the plate): the ball's centre is the plate's
  ``[x_P, y_P] + h [alpha_y, -alpha_x]`` (h = r_B + pivot depth) plus a constant;
* **rolling** (a ball balanced on the plate, rolling without slip): its motion on the plate
  follows x_B'' = zeta (g alpha_y - x_P'') - r_B alpha_y'' (and y_B'' likewise with -alpha_x),
  so, integrated twice, its centre in W is ``(1 - zeta) [x_P, y_P] + d [alpha_y, -alpha_x] +
  zeta g [A_y, -A_x]`` (d the pivot depth, A the tilt integrated twice) plus the ball's initial
  position and velocity. A held ball trails a moving plate by millimetres (9 mm during a 0.2 m
  set-point step), which the fixed model would read as tens of milliseconds of extra delay.

Unknown offsets and velocities are fitted per window of :data:`WINDOW` s (each stretch of
BALANCE apart), which also absorbs slow model errors; the spread is the trimmed mean of the
squared residuals (the largest 10 % dropped), and the model with the smaller minimum is taken.
Only changes of the plate's speed inform the lag (a constant speed times a lag error is an
offset), so the delay needs plate motion: a set-point step, a circle. It is reported as
undetermined, with the reason, when the spread one frame off its minimum is less than
:data:`MIN_CONTRAST` times the minimum, or the minimum lies within a frame of the searched
range's ends.

This module measures the delay after a run; the estimator compensates the configured one
while it runs (:mod:`ballbal.estimation.delay`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ballbal.errors import UserError

#: s: the windows over which offsets and velocities are fitted.
WINDOW = 4.0
#: The spread one frame off the minimum must be this much larger for a determined delay: a ball
#: held at a still set-point leaves it flat within 3 % (virtual rig), the 0.2 m set-point step
#: of the end-to-end test makes it 1.4-1.5 times larger, a plate moving a few cm 3 to 16 times.
MIN_CONTRAST = 1.2
_GRAVITY = 9.81


def _double_integral(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral, twice, of samples (n,) at times t (n,)."""
    out = values
    for _ in range(2):
        steps = 0.5 * (out[1:] + out[:-1]) * np.diff(t)
        out = np.concatenate([[0.0], np.cumsum(steps)])
    return out


def _windows(t: np.ndarray) -> np.ndarray:
    """(n,) window index of sample times t (sorted): stretches split at gaps > 0.1 s, then
    into :data:`WINDOW` s pieces."""
    stretch = np.concatenate([[0], np.cumsum(np.diff(t) > 0.1)])
    out = np.empty(len(t), np.int64)
    base = 0
    for k in range(stretch[-1] + 1):
        mine = stretch == k
        piece = ((t[mine] - t[mine][0]) // WINDOW).astype(np.int64)
        out[mine] = base + piece
        base += int(piece.max()) + 1
    return out


def _detrended(values: np.ndarray, s: np.ndarray, window: np.ndarray, n: int) -> np.ndarray:
    """``values`` (m, k) minus their least-squares line a + b s per window (n windows)."""
    count = np.bincount(window, minlength=n)
    s_mean = np.bincount(window, s, n) / np.maximum(count, 1)
    ds = s - s_mean[window]
    ss = np.bincount(window, ds * ds, n)
    out = np.empty_like(values)
    for k in range(values.shape[1]):
        v = values[:, k]
        v_mean = np.bincount(window, v, n) / np.maximum(count, 1)
        slope = np.bincount(window, ds * v, n) / np.maximum(ss, 1e-300)
        out[:, k] = v - v_mean[window] - slope[window] * ds
    return out


def _spread(residual: np.ndarray) -> float:
    squared = np.sort(np.sum(residual**2, axis=1))
    return float(np.mean(squared[:max(1, int(0.9 * len(squared)))]))


def estimate_delay(t: np.ndarray, pose: np.ndarray, t_ball: np.ndarray, ball_xy: np.ndarray,
                   ball: Any, pivot_depth: float, max_delay: float = 0.25, step: float = 0.0005,
                   frame: float = 0.02) -> dict[str, Any]:
    """The vision delay (see the module docstring).

    Parameters
    ----------
    t, pose : (n,) times (s) and (n, 5) measured plate poses q of the robot.
    t_ball, ball_xy : (m,) arrival times (s) and (m, 2) x, y in W (m) of the ball measurements.
    ball : the ball's parameters (``radius``, ``zeta``).
    pivot_depth : m, the plate's pivot below its surface.
    max_delay, step : searched lags 0..max_delay, s, in steps of ``step``.
    frame : s, the frame period (the contrast is taken one frame off the minimum).

    Returns
    -------
    ``delay_s`` (None when undetermined; ``undetermined`` then says why), ``model`` ("fixed" or
    "rolling"), ``contrast``, ``lags_s`` and the chosen model's ``cost`` per lag.
    """
    if len(t_ball) < 20:
        raise UserError(f"too few ball measurements ({len(t_ball)}) while the ball was held "
                        f"(BALANCE) for the delay")
    zeta, h = ball.zeta, ball.radius + pivot_depth
    tilt = np.column_stack([pose[:, 4], -pose[:, 3]])  # [alpha_y, -alpha_x]: rolls to +x, +y
    twice = np.column_stack([_double_integral(t, tilt[:, k]) for k in range(2)])
    models = {"fixed": pose[:, :2] + h * tilt,
              "rolling": (1 - zeta) * pose[:, :2] + pivot_depth * tilt + zeta * _GRAVITY * twice}
    window = _windows(t_ball)
    n = int(window.max()) + 1
    keep = np.bincount(window, minlength=n)[window] >= 5
    t_ball, ball_xy, window = t_ball[keep], ball_xy[keep], window[keep]
    lags = np.arange(0.0, max_delay + step / 2, step)
    costs = {}
    for name, predicted in models.items():
        cost = np.empty(len(lags))
        for i, lag in enumerate(lags):
            s = t_ball - lag
            at = np.column_stack([np.interp(s, t, predicted[:, k]) for k in range(2)])
            cost[i] = _spread(_detrended(ball_xy - at, s, window, n))
        costs[name] = cost
    model = min(costs, key=lambda name: costs[name].min())
    cost = costs[model]
    best = int(np.argmin(cost))
    estimate = float(lags[best])
    if 0 < best < len(lags) - 1:  # parabola through the minimum and its neighbours
        c0, c1, c2 = cost[best - 1:best + 2]
        if c0 - 2 * c1 + c2 > 0:
            estimate += step * 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2)
    off = int(round(frame / step))
    contrast = float(min(cost[max(best - off, 0)], cost[min(best + off, len(lags) - 1)])
                     / max(cost[best], 1e-300))
    undetermined = None
    if contrast < MIN_CONTRAST:
        undetermined = (f"the fit one frame off the best lag is only {100 * (contrast - 1):.1f} % "
                        f"worse (needs {100 * (MIN_CONTRAST - 1):.0f} %): the plate moved too "
                        f"little; a set-point step or a circle in the experiment excites it")
    elif not off <= best < len(lags) - off:
        undetermined = (f"the best lag {1e3 * lags[best]:.1f} ms lies within a frame of the "
                        f"searched range's end (0..{1e3 * max_delay:g} ms)")
    return {"delay_s": None if undetermined else estimate, "undetermined": undetermined,
            "model": model, "contrast": contrast, "lags_s": lags, "cost": cost}
