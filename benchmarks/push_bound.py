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

    python benchmarks/push_bound.py [--sigma 0.015] [--delay 3] [--band 0.005]
"""

from __future__ import annotations

import argparse
import math

import numpy as np


def position_std(tau: np.ndarray, sigma: float, period: float, delay: int) -> np.ndarray:
    """Per-axis std (m) of the best estimate of the ball position tau s after the push."""
    n = np.floor(np.asarray(tau) / period + 1e-9) - delay
    n = np.maximum(n, 0)
    sum_sq = period ** 2 * n * (n + 1) * (2 * n + 1) / 6.0
    with np.errstate(divide="ignore"):
        return np.where(n > 0, sigma * tau / np.sqrt(np.maximum(sum_sq, 1e-300)), np.inf)


def outside_probability(tau: np.ndarray, sigma: float, period: float, delay: int,
                        band: float) -> np.ndarray:
    """Lower bound on P(ball farther than ``band`` from the reference at tau after the push)."""
    s = position_std(tau, sigma, period, delay)
    return np.exp(-band ** 2 / (2.0 * s ** 2))


def first_time_below(probability: float, sigma: float, period: float, delay: int,
                     band: float, horizon: float = 20.0) -> float:
    """The first tau (s, on the frame grid) at which the bound drops to ``probability``."""
    tau = np.arange(1, int(horizon / period) + 1) * period
    below = np.nonzero(outside_probability(tau, sigma, period, delay, band) <= probability)[0]
    return float(tau[below[0]]) if below.size else math.inf


def monte_carlo_std(tau: float, sigma: float, period: float, delay: int, trials: int = 20000,
                    seed: int = 0) -> float:
    """The same std from simulated data: least-squares dv from noisy positions i T dv + noise."""
    n = int(math.floor(tau / period + 1e-9)) - delay
    rng = np.random.default_rng(seed)
    times = np.arange(1, n + 1) * period
    dv = rng.uniform(-0.3, 0.3, size=(trials, 1))
    measured = times * dv + rng.normal(0.0, sigma, size=(trials, n))
    dv_hat = measured @ times / (times @ times)
    return float(np.std(tau * (dv_hat - dv[:, 0])))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sigma", type=float, default=0.015, help="camera noise std, m")
    parser.add_argument("--delay", type=int, default=3, help="vision delay, frames")
    parser.add_argument("--period", type=float, default=0.02, help="frame period, s")
    parser.add_argument("--band", type=float, default=0.005, help="recovery band, m")
    args = parser.parse_args()
    print(f"camera noise {1e3 * args.sigma:g} mm, {args.delay}-frame delay, "
          f"{1e3 * args.period:g} ms frames, band {1e3 * args.band:g} mm")
    print("   tau [s]   position std [mm] (Monte Carlo)   P(outside band) >=")
    for tau in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        s = position_std(np.array(tau), args.sigma, args.period, args.delay)
        p = outside_probability(np.array(tau), args.sigma, args.period, args.delay, args.band)
        check = monte_carlo_std(tau, args.sigma, args.period, args.delay)
        print(f"   {tau:6.1f}   {1e3 * float(s):12.2f} ({1e3 * check:5.2f})"
              f"             {100 * float(p):6.1f} %")
    for sigma in sorted({args.sigma, 0.005, 0.0015}, reverse=True):
        median = first_time_below(0.5, sigma, args.period, args.delay, args.band)
        worst = first_time_below(1 / 16, sigma, args.period, args.delay, args.band)
        print(f"sigma {1e3 * sigma:5.1f} mm: best possible median back within the band "
              f"{median:.2f} s after the push, best possible worst of 16 {worst:.2f} s "
              f"(plus the controller's own response)")


if __name__ == "__main__":
    main()
