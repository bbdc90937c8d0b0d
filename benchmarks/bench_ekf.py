"""EKF step time on the combined plant: ballbal vs filterpy's ExtendedKalmanFilter, same model.

Both filters use the same discrete transition (``PlantTransition``: the plant's RK4 step and its
Jacobian), the same Q, R, H and the same measurements. Measured:

- plain step: one predict + one update with the 7 outputs;
- delay-compensated step as the estimator runs it (ball 3 frames late, robot 1 frame, FIFO
  replay: 4 predicts + 3 updates per frame). ballbal's step also gates the ball (jump test and
  innovation gate); the filterpy loop replays the same frames without gating. ballbal's rows:
  ``BallPlateEstimator.step`` (the compiled replay kernel called from Python, as ``run`` does),
  the same estimator on its generic Python path (``compiled=False``: FifoReplay over
  ``ekf.predict``/``ekf.update``), and the kernel called from compiled code (as ``simulate``
  does); then the steady-state filter (``estimator.kind: steady_state``).

    python benchmarks/bench_ekf.py [--steps N] [--variant physical|thesis]
"""

from __future__ import annotations

import argparse
import os
import time
from collections import deque

import numba
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ballbal.estimation import ekf, replay_kernel
from ballbal.estimation.filter import (BallPlateEstimator, initial_covariance,
                                       plant_model)
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.gating import chi2_threshold
from ballbal.model import state
from ballbal.model.params import BallParams, ModelParams

DT = 0.02


class PlantEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear transition plugged in (its documented override)."""

    def __init__(self, transition, dim_x: int, dim_z: int) -> None:
        super().__init__(dim_x, dim_z)
        self._transition = transition

    def predict_x(self, u=0):
        x_next, self.F = self._transition(self.x[:, 0], u)
        self.x = x_next[:, None]


def _data(steps: int, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    inputs = 0.02 * rng.standard_normal((steps, 5))
    robot = 0.001 * rng.standard_normal((steps, 5))
    ball = 0.01 * rng.standard_normal((steps, 2))
    return inputs, robot, ball


def _best_of(run, repeats: int = 5) -> float:
    """Best per-step CPU time (process time: less disturbed by other processes than wall time)."""
    times = []
    for _ in range(repeats):
        start = time.process_time()
        steps = run()
        times.append((time.process_time() - start) / steps)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--variant", default="physical", choices=("physical", "thesis"))
    args = parser.parse_args()
    params = ModelParams(BallParams("basketball", 0.122, 0.94, 0.0093), variant=args.variant)
    settings = EstimatorSettings()
    model = plant_model(params, settings, DT)
    n, m = params.n_states, state.N_OUTPUTS
    P0 = initial_covariance(settings, params.has_spin)
    inputs, robot, ball = _data(args.steps, n)
    z_all = np.hstack([robot, ball])
    H = model.H

    def ours_plain() -> int:
        x, P = np.zeros(n), P0
        for k in range(args.steps):
            x, P = ekf.predict(x, P, inputs[k], model.transition, model.Q)
            result = ekf.update(x, P, z_all[k], None, H, model.R)
            x, P = result.x, result.P
        return args.steps

    def filterpy_plain() -> int:
        f = PlantEKF(model.transition, n, m)
        f.x, f.P, f.Q, f.R = np.zeros((n, 1)), P0.copy(), model.Q, model.R
        for k in range(args.steps):
            f.predict(u=inputs[k])
            f.update(z_all[k][:, None], lambda x: H, lambda x: H @ x)
        return args.steps

    def ours_estimator(mode: str, compiled: bool | None = None, kind: str = "ekf"):
        def run() -> int:
            est = BallPlateEstimator(model, EstimatorSettings(delay_compensation=mode, kind=kind),
                                     np.zeros(n), P0, compiled=compiled)
            for k in range(args.steps):
                est.step(inputs[k], robot[k], ball[k])
            return args.steps
        return run

    def filterpy_replay() -> int:
        """The same FIFO replay (ball 3, robot 1 frame late) driving filterpy's EKF."""
        f = PlantEKF(model.transition, n, m)
        f.Q, f.R = model.Q, model.R
        anchor = (np.zeros((n, 1)), P0.copy())
        frames: deque = deque()
        for k in range(args.steps):
            frames.append([inputs[k], None, None])
            if len(frames) >= 2:
                frames[-2][1] = robot[k]
            if len(frames) >= 4:
                frames[-4][2] = ball[k]
            f.x, f.P = anchor
            for i, (u, z_r, z_b) in enumerate(tuple(frames)):
                f.predict(u=u)
                rows = [r for r, z in ((range(0, 5), z_r), (range(5, 7), z_b)) if z is not None]
                if rows:
                    idx = np.concatenate([np.fromiter(r, int) for r in rows])
                    z = np.concatenate([z for z in (z_r, z_b) if z is not None])[:, None]
                    Hs = H[idx]
                    f.update(z, lambda x, Hs=Hs: Hs, lambda x, Hs=Hs: Hs @ x,
                             R=model.R[np.ix_(idx, idx)])
                if i == 0 and len(frames) == 4:
                    anchor = (f.x.copy(), f.P.copy())
            if len(frames) == 4:
                frames.popleft()
        return args.steps

    ours_plain()  # compile
    ours_estimator("replay")()
    rows = [
        ("plain predict+update", _best_of(ours_plain), _best_of(filterpy_plain)),
        ("replay (ball 3, robot 1 frame late)", _best_of(ours_estimator("replay")),
         _best_of(filterpy_replay)),
    ]
    augmented = _best_of(ours_estimator("augmented"))
    generic = _best_of(ours_estimator("replay", compiled=False))
    steady = _best_of(ours_estimator("replay", kind="steady_state"))
    kernel = _kernel_step(model, settings, P0, inputs, robot, ball)

    def transition_only() -> int:
        x = np.zeros(n)
        for k in range(args.steps):
            model.transition(x, inputs[k])
        return args.steps

    shared = _best_of(transition_only)
    print(f"EKF on the combined plant ({args.variant}, {n} states, 7 outputs), "
          f"{args.steps} frames, best of 5, CPU time per frame; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'':40s} {'ballbal':>10s} {'filterpy':>10s} {'ratio':>7s}")
    for name, ours, theirs in rows:
        print(f"{name:40s} {ours * 1e6:8.1f}us {theirs * 1e6:8.1f}us {theirs / ours:6.2f}x")
    print(f"{'  the same on the generic Python path':40s} {generic * 1e6:8.1f}us {'':10s} "
          f"{rows[1][2] / generic:6.2f}x")
    print(f"{'  the kernel alone, from compiled code':40s} {kernel * 1e6:8.1f}us {'':10s} "
          f"{rows[1][2] / kernel:6.2f}x")
    print(f"{'steady-state filter, replay':40s} {steady * 1e6:8.1f}us")
    print(f"{'augmented state (' + str(n + 11) + ' states)':40s} {augmented * 1e6:8.1f}us")
    print(f"{'(the shared transition x_next, F alone)':40s} {shared * 1e6:8.1f}us")
    print(f"target: delay-compensated step <= 100 us: "
          f"{'met' if rows[1][1] <= 100e-6 else 'NOT met'}")


@numba.njit
def _kernel_frames(est, inputs, robot, ball, targs, Q, H, R, R_ball, nis_max):
    empty_a, empty_b = np.zeros((Q.shape[0], Q.shape[0])), np.zeros((Q.shape[0], 5))
    for k in range(inputs.shape[0]):
        replay_kernel.estimator_step(est, inputs[k], robot[k], True, ball[k], True, k + 1, 1, 3,
                                     False, empty_a, empty_b, targs, Q, H, R, R_ball, 0.04,
                                     nis_max, 25)


def _kernel_step(model, settings, P0, inputs, robot, ball) -> float:
    """Per-frame time of the replay kernel called from compiled code (best of 5, CPU time)."""
    args = (inputs, robot, ball, model.transition.kernel_args, model.Q, model.H, model.R,
            np.ascontiguousarray(model.R[5:, 5:]), chi2_threshold(settings.mahalanobis_gate, 2))

    def run() -> int:
        _kernel_frames(replay_kernel.new_estimator(np.zeros(model.n_states), P0, 3), *args)
        return inputs.shape[0]
    run()
    return _best_of(run)


if __name__ == "__main__":
    main()
