"""``BallPlate-v0`` environment steps per second: the compiled batch against Gymnasium's
``SyncVectorEnv`` of the single environment (the peer), printed as a ratio.

Both run ``simulate``'s embedded default experiment (dopri5, command limits, camera noise and
delays) with the camera observation and the same pre-drawn random plate pose commands, uniform
in the action box (the ball leaves the plate within a second or so, so resets are part of the
count, as early in training), or zero commands with ``--policy zero``. Target (issue 17): at
least 100,000 env steps/s vectorised on 2 cores. Wall time; the load average is printed.

    python benchmarks/bench_gym.py [--envs 1024 4096] [--seconds 3] [--policy random|zero]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium
import numpy as np

from ballbal.gym import BallPlateEnv, BallPlateVectorEnv
from ballbal._numba import numba


def steps_per_second(env, actions: np.ndarray, seconds: float) -> float:
    """Env steps per wall second of ``env`` (num_envs N) over ``actions`` (T, N, m), repeated."""
    env.reset(seed=0)
    env.step(actions[0])  # warm
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            env.step(a)
        done += len(actions)
    return done * env.num_envs / (time.perf_counter() - start)


def actions_for(env, steps: int, policy: str, rng: np.random.Generator) -> np.ndarray:
    space = env.single_action_space
    shape = (steps, env.num_envs) + space.shape
    if policy == "zero":
        return np.broadcast_to((space.low + space.high) / 2, shape).copy()
    return rng.uniform(space.low, space.high, shape)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--peer-envs", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--policy", choices=("random", "zero"), default="random")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, "
          f"{numba.config.NUMBA_NUM_THREADS} threads, policy {args.policy}")
    peer = gymnasium.vector.SyncVectorEnv([BallPlateEnv] * args.peer_envs)
    peer_rate = steps_per_second(peer, actions_for(peer, 50, args.policy, rng), args.seconds)
    print(f"peer SyncVectorEnv of {args.peer_envs} BallPlateEnv: {peer_rate:,.0f} env steps/s")
    for n in args.envs:
        env = BallPlateVectorEnv(n)
        rate = steps_per_second(env, actions_for(env, 50, args.policy, rng), args.seconds)
        print(f"BallPlateVectorEnv({n}): {rate:,.0f} env steps/s, {rate / peer_rate:.0f}x the "
              f"peer")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
