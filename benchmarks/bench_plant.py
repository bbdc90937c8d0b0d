"""Plant evaluation speed: f for one state (target <= 20 us) and for 10,000 states (<= 5 ms),
and the compiled kernels as the simulation and the EKF call them (from compiled code, so
without Python's call overhead): ``rhs``, ``jacobians_into``, one ``rk4`` step, nanoseconds.

Peer: the same plant written as a plain numpy function of one state, called in a Python loop
(what a straightforward implementation costs), reported as a ratio.

    python benchmarks/bench_plant.py
"""

from __future__ import annotations

import time

import numba
import numpy as np

from ballbal.config import default_experiment
from ballbal.model import plant


@numba.njit
def _rhs_calls(x, u, gains, code, prm, out, calls):
    for _ in range(calls):
        x[15] += 1e-12  # a new state every call, so that nothing is hoisted out of the loop
        plant.rhs(x, u, gains, code, prm, out)
    return out[17]


@numba.njit
def _jacobian_calls(x, gains, code, prm, a, b, calls):
    for _ in range(calls):
        x[15] += 1e-12
        plant.jacobians_into(x, gains, code, prm, a, b)
    return a[17, 15]


@numba.njit
def _rk4_calls(x, u, gains, code, prm, calls):
    total = 0.0
    for _ in range(calls):
        total += plant.rk4(x, u, 0.02, 1, gains, code, prm)[15]
    return total


def kernel_ns(model: plant.CompiledModel, x: np.ndarray, u: np.ndarray) -> dict[str, float]:
    """CPU nanoseconds per call of the compiled kernels, called from compiled code (best of 5)."""
    out = np.empty_like(x)
    a, b = np.empty((len(x), len(x))), np.empty((len(x), 5))
    cases = {"rhs": (_rhs_calls, (x.copy(), u, model.gains, model.code, model.vector, out), 10**6),
             "jacobians_into": (_jacobian_calls, (x.copy(), model.gains, model.code, model.vector,
                                                  a, b), 2 * 10**5),
             "rk4, one step (4 rhs)": (_rk4_calls, (x, u, model.gains, model.code, model.vector),
                                       2 * 10**5)}
    result = {}
    for name, (kernel, args, calls) in cases.items():
        kernel(*args, 10)
        best = float("inf")
        for _ in range(5):
            start = time.process_time()
            kernel(*args, calls)
            best = min(best, time.process_time() - start)
        result[name] = best / calls * 1e9
    return result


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
    for variant in ("physical", "thesis"):
        m = plant.compiled(default_experiment(model={"variant": variant}).model_params)
        xv = rng.normal(scale=0.05, size=m.n_states)
        for name, ns in kernel_ns(m, xv, u).items():
            print(f"{variant:<9} {name:<22}: {ns:7.0f} ns CPU per call, from compiled code")


if __name__ == "__main__":
    main()
