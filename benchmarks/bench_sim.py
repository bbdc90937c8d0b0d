"""Closed-loop simulation speed: ballbal's compiled loop vs the same loop on python-control.

The case: the README's ``experiments/basketball.yaml`` for 20 s -- nonlinear plant, EKF with the
rig's delays (ball 3 frames, robot 1) compensated by replay, camera noise, LQR at 50 Hz; the
linearised twin off. Measured in one run and printed as ratios:

1. ballbal: the whole ``sim.closed_loop.simulate`` call (set-up, the compiled loop -- plant
   integrated adaptively between the control instants, EKF, controller -- reference, metrics,
   contact check), and the compiled loop alone. Best of ``--repeat``.
2. python-control: the plant as ``control.NonlinearIOSystem`` (its update function is
   ``model.plant.f``, the compiled right-hand side), advanced by ``control.input_output_response``
   from one 50 Hz instant to the next with the command held (python-control cannot mix a
   continuous plant with a discrete controller), the same measurements, ballbal's
   ``BallPlateEstimator`` (replay) and the same LQR; ``--peer-seconds`` simulated, the rate scaled.
3. where the time of one 20 ms control step goes (each kernel timed alone from Python, and the
   estimator's step from compiled code too, as the loop calls it: its Python call costs more
   than its work).
4. batch: ``sim.batch.simulate_batch`` on ``--workers`` threads, simulated seconds per wall
   second: the nonlinear plant with the EKF and with the steady-state filter (``--runs`` runs,
   the per-run engine), and the linear plant with the steady-state filter (``--lockstep-runs``,
   the lockstep engine vectorised over runs).

    python benchmarks/bench_sim.py [--repeat 3] [--peer-seconds 2] [--runs 40] [--workers 2]
                                   [--lockstep-runs 2000]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import control
import numpy as np

from ballbal.config import EXPERIMENTS_DIR, load_experiment
from ballbal.control.design import design_experiment
from ballbal.estimation import filter as est_filter
from ballbal.estimation import replay_kernel
from ballbal.estimation.replay_kernel import run_time
from ballbal.model import plant
from ballbal.sim import closed_loop, loop_kernel
from ballbal.sim.batch import simulate_batch
from ballbal.sim.measurements import draw_errors
from ballbal.sim.integrator import dopri5_hold
from ballbal._numba import numba

_ESTIMATOR_CALL = replay_kernel.ESTIMATOR.call


def experiment(seconds: float):
    e = load_experiment(EXPERIMENTS_DIR / "basketball.yaml")
    sim = dataclasses.replace(e.simulation, duration=seconds, linear=False)
    return dataclasses.replace(e, simulation=sim)


def ballbal_loop(e, design, repeat: int) -> tuple[float, float, float]:
    """Best wall time, best CPU time (s) of ``simulate`` and best wall time of its loop alone
    (without setting up, evaluating the reference, metrics and the contact check)."""
    closed_loop.simulate(e, design)  # load the compiled kernel
    walls, cpus, loops = [], [], []
    for _ in range(repeat):
        start, cpu = time.perf_counter(), time.process_time()
        result = closed_loop.simulate(e, design)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
        loops.append(result.wall_time)
    return min(walls), min(cpus), min(loops)


def python_control_loop(e, design) -> tuple[float, float]:
    """Wall and CPU time (s) of the same loop built on python-control's input_output_response."""
    params = e.model_params
    model = plant.compiled(params)
    period = design.sample_time
    n = params.n_states
    sys = control.NonlinearIOSystem(lambda t, x, u, p: plant.f(x, u, model), None,
                                    inputs=5, outputs=n, states=n, name="plant")
    settings = e.estimator
    est = est_filter.BallPlateEstimator(
        est_filter.plant_model(params, settings, period), settings,
        closed_loop.initial_state(e), est_filter.initial_covariance(settings, params.has_spin))
    frames = int(round(e.simulation.duration / period))
    errors = draw_errors(e.noise, frames + 1, np.random.default_rng(0))
    t_frames = np.arange(frames + 1) * period
    x_ref = e.reference.states(t_frames, params.has_spin)
    r_ref = e.reference.command(t_frames)
    substeps = int(round(period / e.simulation.dt))
    t_local = np.linspace(0.0, period, substeps + 1)
    x = closed_loop.initial_state(e)
    meas = np.zeros((frames + 1, 7))
    u_prev = np.zeros(5)
    db, dr = e.delay.ball_frames, e.delay.robot_frames
    # load the compiled kernels it calls (plant.f, the estimator) before timing
    plant.f(x, np.zeros(5), model)
    est_filter.BallPlateEstimator(est_filter.plant_model(params, settings, period), settings,
                                  x, est.P).step(np.zeros(5), x[:5], x[15:17])
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(frames + 1):
        meas[k, :5] = x[:5] + errors.robot[k]
        meas[k, 5:] = x[15:17] + errors.ball[k]
        if k > 0:
            z_robot = meas[k - dr, :5] if k >= dr else None
            z_ball = meas[k - db, 5:] if k >= db and not errors.dropout[k - db] else None
            x_hat = est.step(u_prev, z_robot, z_ball).x
        else:
            x_hat = est.x
        u = r_ref[k] - design.gain @ (x_hat - x_ref[k])
        if k == frames:
            break
        response = control.input_output_response(sys, t_local, np.tile(u, (substeps + 1, 1)).T,
                                                  x, solve_ivp_method="RK45")
        x = response.states[:, -1]
        u_prev = u
    return time.perf_counter() - start, time.process_time() - cpu


@numba.njit
def _estimator_steps(n, first_frame, est, u, zr, zb, comp_robot, comp_ball, empty, empty_b, targs,
                     Q, H, R, R_ball, d_max, nis_max, max_consecutive):
    """n estimator steps from frame ``first_frame`` on, each fusing a robot pose and a ball
    measurement, called by name as ``sim.loop_kernel`` calls it."""
    for k in range(n):
        _ESTIMATOR_CALL(est, u, zr, True, zb, True, first_frame + k, comp_robot, comp_ball,
                        run_time(False), empty, empty_b, targs, Q, H, R, R_ball, d_max, nis_max,
                        max_consecutive)


def breakdown(e, design, reps: int = 2000) -> dict[str, float]:
    """CPU microseconds per call of the pieces of one control step (timed from Python)."""
    setup = closed_loop.loop_setup(e, design)
    a = setup.arrays
    x = setup.x0.copy()
    u = np.zeros(5)
    spf, sub = setup.samples_per_frame, setup.substeps_per_sample

    def timed(fn) -> float:  # CPU time, so that other processes on the machine do not count
        fn()
        start = time.process_time()
        for _ in range(reps):
            fn()
        return (time.process_time() - start) / reps * 1e6

    x_plant, k1 = x.copy(), np.empty(len(x))
    step_size, steps = np.array([setup.period / spf]), np.zeros(2, dtype=np.int64)
    h_sample = setup.period / spf

    def plant_period():  # what run_loop does between two control instants
        if setup.integrator == loop_kernel.INTEGRATORS["dopri5"]:
            plant.rhs(x_plant, u, a["gains"], a["code"], a["prm"], k1)
            for _ in range(spf):
                step_size[0] = dopri5_hold(x_plant, u, h_sample, step_size[0], a["gains"],
                                           a["code"], a["prm"], setup.tolerance, k1, steps)
        else:
            plant.rk4_inplace(x_plant, u, h_sample / sub, sub * spf, a["gains"], a["code"],
                              a["prm"])

    plant_us = timed(plant_period)
    # as the loop's: the present covariance not kept; measurements where the state is (each
    # fused, none gated)
    est = replay_kernel.new_estimator(x, setup.P0, max(a["comp_robot"], a["comp_ball"]),
                                      present_covariance=False)
    z = x[15:17].copy()
    frame = [0]
    empty = np.zeros((len(x), len(x)))
    empty_b = np.zeros((len(x), 5))

    def estimator():
        frame[0] += 1
        replay_kernel.estimator_step(est, u, x[:5], True, z, True, frame[0], a["comp_robot"],
                                   a["comp_ball"], False, empty, empty_b, a["targs"], a["Q"],
                                   a["H"], a["R"], a["R_ball"], a["d_max"], a["nis_max"],
                                   a["max_consecutive"])

    est_us = timed(estimator)
    # the same step from compiled code, as the loop calls it: no Python call (the dispatcher's
    # typing of 20 arguments, the estimator's a tuple of ~40 arrays, is most of the time above)
    replay_kernel.ESTIMATOR.ensure()
    args = (est, u, x[:5].copy(), z, a["comp_robot"], a["comp_ball"], empty, empty_b, a["targs"],
            a["Q"], a["H"], a["R"], a["R_ball"], float(a["d_max"]), float(a["nis_max"]),
            int(a["max_consecutive"]))
    _estimator_steps(1, frame[0] + 1, *args)
    start = time.process_time()
    _estimator_steps(reps, frame[0] + 2, *args)
    kernel_us = (time.process_time() - start) / reps * 1e6
    transition = est_filter.PlantTransition(e.model_params, setup.period)
    step_us = timed(lambda: transition(x, u))
    name = ("dopri5, tolerance %g" % setup.tolerance
            if setup.integrator == loop_kernel.INTEGRATORS["dopri5"] else "RK4 at %g s" % (h_sample / sub))
    return {f"plant over one period ({name})": plant_us,
            "estimator step (replay: 4 predicts, 3 updates)": est_us,
            "  the same, the kernel alone (from compiled code)": kernel_us,
            "  of which one EKF transition (RK4 + Jacobian)": step_us}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--peer-seconds", type=float, default=2.0)
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--lockstep-runs", type=int, default=2000)
    args = parser.parse_args()

    e20 = experiment(20.0)
    design = design_experiment(e20)
    ours, ours_cpu, loop_only = ballbal_loop(e20, design, args.repeat)
    e_peer = experiment(args.peer_seconds)
    scale = 20.0 / args.peer_seconds
    with closed_loop.single_threaded_blas():  # as ballbal's loop: idle BLAS threads would spin
        # a short run first: every specialisation of the compiled kernels the peer calls (the
        # strided states python-control hands back, the steps without a measurement) is
        # compiled or loaded there, not in the timed run
        python_control_loop(experiment(0.2), design)
        peer, peer_cpu = (v * scale for v in python_control_loop(e_peer, design))
    print(f"machine load average (1 min): {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("20 s nonlinear closed loop, EKF (replay) + delay, noise, LQR at 50 Hz (wall | CPU):")
    print(f"  ballbal compiled loop      {ours * 1e3:9.1f} | {ours_cpu * 1e3:9.1f} ms   "
          f"{20.0 / ours:6.0f}x | {20.0 / ours_cpu:6.0f}x real time")
    print(f"  python-control loop        {peer * 1e3:9.1f} | {peer_cpu * 1e3:9.1f} ms   "
          f"{20.0 / peer:6.1f}x | {20.0 / peer_cpu:6.1f}x real time "
          f"(measured over {args.peer_seconds:g} s, scaled)")
    print(f"  ratio python-control / ballbal: {peer / ours:.1f}x wall, {peer_cpu / ours_cpu:.1f}x CPU"
          f" (target >= 20x); real-time factor {20.0 / ours:.0f}x wall, {20.0 / ours_cpu:.0f}x CPU"
          " (target >= 400x)")
    print(f"  per 20 ms control step: {ours_cpu / 1000 * 1e6:.1f} us CPU; the compiled loop alone "
          f"{loop_only * 1e3:.1f} ms wall ({20.0 / loop_only:.0f}x real time), the rest is set-up "
          "and post-processing (reference, metrics, contact check)")
    print("where the CPU time of one control step goes (each piece alone, incl. call overhead):")
    for name, us in breakdown(e20, design).items():
        print(f"  {name:<50} {us:8.1f} us")
    print("batch: 20 s runs of the same experiment, seeds 0.. (target >= 20,000 simulated s per"
          " wall s on 2 cores); wall rate | rate from CPU time on idle cores:")
    for plant_kind, kind, runs in (("nonlinear", "ekf", args.runs),
                                   ("nonlinear", "steady_state", args.runs),
                                   ("linear", "steady_state", args.lockstep_runs)):
        batch_rate(e20, design, plant_kind, kind, runs, args.workers)


def batch_rate(e, design, plant_kind: str, kind: str, runs: int, workers: int) -> None:
    """One batch of ``runs`` runs: simulated seconds per wall second, and per CPU second x workers."""
    e = dataclasses.replace(e, simulation=dataclasses.replace(e.simulation, plant=plant_kind),
                            estimator=dataclasses.replace(e.estimator, kind=kind))
    simulate_batch(e, design, runs=min(runs, 4), workers=workers)  # load the compiled kernels
    cpu_before = time.process_time()
    result = simulate_batch(e, design, runs=runs, workers=workers)
    cpu = time.process_time() - cpu_before
    rate = result.simulated_seconds / result.wall_time
    cpu_rate = result.simulated_seconds / max(cpu, 1e-9) * result.workers
    print(f"  {plant_kind:>9} plant, {kind:<12} ({result.engine:>8} engine) {runs:6d} runs in "
          f"{result.wall_time:6.2f} s: {rate:8.0f} | {cpu_rate:8.0f} simulated s per s "
          f"({cpu / runs * 1e3:.2f} ms CPU per run)")


if __name__ == "__main__":
    main()
