"""How fast *any* loop can bring a pushed ball back, given the cameras: the information bound.

A push changes the ball's velocity by an unknown dv at a known instant t0; before it the ball's
state is known exactly, and the model is exact. Whatever the plate does afterwards, the ball's
position at t0 + tau is a known function of the data plus ``tau * dv`` (a push moves the
rolling ball like a free particle on top of what the tilt does: the ball's dynamics are linear in
its state, and dv enters as a velocity). The cameras see the position with white noise of std
sigma per axis, ``d`` frames late. With the measurements of the frames i = 1 .. n taken after the
push (n = floor(tau / T) - d), the smallest variance of any unbiased estimate of dv per axis is
``sigma^2 / sum((i T)^2)`` (the Cramer-Rao bound of a straight line through the origin), so the
position at t0 + tau is uncertain by at least

    s(tau) = sigma * tau / sqrt(sum_{i=1..n} (i T)^2)      per axis.

No controller can put the ball where it does not know it is: whatever it does, the ball's
distance from the reference at t0 + tau exceeds the band b with probability at least
``exp(-b^2 / (2 s^2))`` (a 2-D Gaussian's tail, smallest when centred on the reference). The
times printed are those at which that probability falls to 50 % (the best possible median of
"back within the band") and to 1/16 (the best possible worst of 16 pushes, as
``push_study.py`` counts them). The bound is optimistic: the push's instant is known, the state
before it exact, the controller infinitely fast; a real loop also needs the ~1.2 s its LQR
takes with a perfect estimate.

A ball put down rolling (``experiments/rolling-in.yaml``) is worse off: neither its position nor
its velocity is known before the cameras see it. From the images taken at i T, i = 0 .. n - 1
(n = floor(tau / T) - d + 1) the best estimate of the position at tau is the straight line's
(intercept and slope unknown), uncertain by

    s(tau) = sigma * sqrt(1 / n + (tau - t_mean)^2 / S_tt)      per axis,

with t_mean the images' mean time and S_tt the sum of (i T - t_mean)^2; the same 50 % and 1/16
times follow. Both cases print their table and times.

    python benchmarks/push_bound.py [--sigma 0.015] [--delay 3] [--band 0.005]
"""

from __future__ import annotations

import argparse
import math

import numpy as np


#: The two cases: a push (the state before it known) and a ball put down rolling (nothing known).
CASES = {"push": "a push (dv unknown, the state before it known)",
         "rolling-in": "a ball put down rolling (position and velocity unknown)"}


def position_std(tau: np.ndarray, sigma: float, period: float, delay: int,
                 case: str = "push") -> np.ndarray:
    """Per-axis std (m) of the best estimate of the ball position tau s after the event."""
    tau = np.asarray(tau, dtype=float)
    n = np.floor(tau / period + 1e-9) - delay
    if case == "push":  # images at i T, i = 1 .. n: a line through the origin
        n = np.maximum(n, 0)
        sum_sq = period ** 2 * n * (n + 1) * (2 * n + 1) / 6.0
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(n > 0, sigma * tau / np.sqrt(np.maximum(sum_sq, 1e-300)), np.inf)
    n = np.maximum(n + 1, 0)  # images at i T, i = 0 .. n - 1: intercept and slope unknown
    mean = period * (n - 1) / 2.0
    s_tt = period ** 2 * n * (n ** 2 - 1) / 12.0
    with np.errstate(divide="ignore", invalid="ignore"):
        var = 1.0 / np.maximum(n, 1) + (tau - mean) ** 2 / np.maximum(s_tt, 1e-300)
        return np.where(n > 1, sigma * np.sqrt(var), np.inf)


def outside_probability(tau: np.ndarray, sigma: float, period: float, delay: int,
                        band: float, case: str = "push") -> np.ndarray:
    """Lower bound on P(ball farther than ``band`` from the reference at tau after the event)."""
    s = position_std(tau, sigma, period, delay, case)
    return np.exp(-band ** 2 / (2.0 * s ** 2))


def first_time_below(probability: float, sigma: float, period: float, delay: int,
                     band: float, case: str = "push", horizon: float = 20.0) -> float:
    """The first tau (s, on the frame grid) at which the bound drops to ``probability``."""
    tau = np.arange(1, int(horizon / period) + 1) * period
    below = np.nonzero(outside_probability(tau, sigma, period, delay, band, case)
                       <= probability)[0]
    return float(tau[below[0]]) if below.size else math.inf


def monte_carlo_std(tau: float, sigma: float, period: float, delay: int, case: str = "push",
                    trials: int = 20000, seed: int = 0) -> float:
    """The same std from simulated data: the least-squares line through noisy positions (the
    push: slope dv through the origin; rolling in: intercept and slope), evaluated at tau."""
    n = int(math.floor(tau / period + 1e-9)) - delay
    rng = np.random.default_rng(seed)
    if case == "push":
        times = np.arange(1, n + 1) * period
        basis = times[:, None]
    else:
        times = np.arange(0, n + 1) * period
        basis = np.column_stack([np.ones_like(times), times])
    truth = rng.uniform(-0.3, 0.3, size=(trials, basis.shape[1]))
    measured = truth @ basis.T + rng.normal(0.0, sigma, size=(trials, times.size))
    fitted = np.linalg.lstsq(basis, measured.T, rcond=None)[0].T
    at_tau = np.array([1.0, tau])[-basis.shape[1]:]
    return float(np.std((fitted - truth) @ at_tau))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sigma", type=float, default=0.015, help="camera noise std, m")
    parser.add_argument("--delay", type=int, default=3, help="vision delay, frames")
    parser.add_argument("--period", type=float, default=0.02, help="frame period, s")
    parser.add_argument("--band", type=float, default=0.005, help="recovery band, m")
    args = parser.parse_args()
    print(f"camera noise {1e3 * args.sigma:g} mm, {args.delay}-frame delay, "
          f"{1e3 * args.period:g} ms frames, band {1e3 * args.band:g} mm")
    for case, title in CASES.items():
        print(f"{title}:")
        print("   tau [s]   position std [mm] (Monte Carlo)   P(outside band) >=")
        for tau in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
            s = position_std(np.array(tau), args.sigma, args.period, args.delay, case)
            p = outside_probability(np.array(tau), args.sigma, args.period, args.delay,
                                    args.band, case)
            check = monte_carlo_std(tau, args.sigma, args.period, args.delay, case)
            print(f"   {tau:6.1f}   {1e3 * float(s):12.2f} ({1e3 * check:5.2f})"
                  f"             {100 * float(p):6.1f} %")
        for sigma in sorted({args.sigma, 0.005, 0.0015}, reverse=True):
            median = first_time_below(0.5, sigma, args.period, args.delay, args.band, case)
            worst = first_time_below(1 / 16, sigma, args.period, args.delay, args.band, case)
            print(f"sigma {1e3 * sigma:5.1f} mm: best possible median back within the band "
                  f"{median:.2f} s after the event, best possible worst of 16 {worst:.2f} s "
                  f"(plus the controller's own response)")

if __name__ == "__main__":
    main()
