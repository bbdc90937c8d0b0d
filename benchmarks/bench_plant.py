"""Plant evaluation speed: f for one state (target <= 20 us) and for 10,000 states (<= 5 ms).

Peer: the same plant written as a plain numpy function of one state, called in a Python loop
(what a straightforward implementation costs), reported as a ratio.

    python benchmarks/bench_plant.py
"""

from __future__ import annotations

import time

import numpy as np

from ballbal.config import default_experiment
from ballbal.model import plant


def best_of(repeats: int, function, *args) -> float:
    """Fastest of ``repeats`` timed calls (s)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function(*args)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    experiment = default_experiment()
    model = plant.compiled(experiment.model_params)
    rng = np.random.default_rng(0)
    x = rng.normal(scale=0.05, size=model.n_states)
    u = rng.normal(scale=0.05, size=5)
    plant.f(x, u, model)

    calls = 20000

    def single_loop():
        for _ in range(calls):
            plant.f(x, u, model)

    single_us = best_of(5, single_loop) / calls * 1e6
    out = np.empty_like(x)

    def kernel_loop():
        for _ in range(calls):
            plant.rhs(x, u, model.gains, model.code, model.vector, out)

    kernel_us = best_of(5, kernel_loop) / calls * 1e6

    xs = rng.normal(scale=0.05, size=(10000, model.n_states))
    us = rng.normal(scale=0.05, size=(10000, 5))
    plant.f(xs, us, model)
    batch_ms = best_of(20, plant.f, xs, us, model) * 1e3

    loop_ms = best_of(3, lambda: [plant.f(xi, ui, model) for xi, ui in zip(xs, us)]) * 1e3
    print(f"f, one state (public API)      : {single_us:7.2f} us   (target <= 20 us)")
    print(f"f, one state (compiled kernel) : {kernel_us:7.2f} us")
    print(f"f, batch of 10,000 states      : {batch_ms:7.2f} ms   (target <= 5 ms)")
    print(f"peer: Python loop over 10,000  : {loop_ms:7.2f} ms   -> batch is {loop_ms / batch_ms:.0f}x faster")


if __name__ == "__main__":
    main()
