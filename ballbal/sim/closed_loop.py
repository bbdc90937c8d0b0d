"""The simulation of ``ballbal simulate``: the closed loop of one experiment, seeded and deterministic.

The nonlinear plant (``model.plant``) is integrated between the 50 Hz control instants with the
command held (zero-order hold): adaptively by Dormand-Prince 5(4) to ``simulation.tolerance``
(``simulation.integrator: dopri5``, the default; ``sim.integrator``), or by RK4 at
``simulation.dt`` (``rk4``). At every instant
the simulated camera takes the ball position in P with Gaussian noise (``noise.ball_std``, the
thesis' 1-2 cm), outliers (``noise.outlier_rate``: an error of ``noise.outlier_magnitude`` in a
random direction, the thesis saw > 10 cm) and dropouts (``noise.dropout_rate``: no measurement);
the robot reports the plate pose with noise ``noise.robot_std`` (< 0.1 mm). Ball measurements
reach the estimator ``delay.ball_frames`` frames later, robot poses ``delay.robot_frames`` later.
The EKF (with the delay compensation of ``estimator.delay_compensation``) gives the estimate the
LQR acts on (``control.design``). The robot gets the controller's command as the rig's FRI
session shapes it (``simulation.command_limits``, on by default: the experiment's
``rig.limits``, 2 ms cycles, ``sim.command_limits``), held over each frame as the mean of its
cycles, and the estimator predicts with that command, as the rig's does; the limits' box is
about the plate's start position (``simulation.plant: linear``, the linear loop, is unlimited,
as the linearised twin is). Optionally the linearised plant runs beside it with the same
controller, the same measurement errors and the same (linear) estimator: thesis ch. 4 compares
both.

What the model does not know (``disturbances``, ``sim.scenario``): the plant is
``experiment.plant_params`` -- the true ball and robot poles of ``disturbances.mismatch`` and
the added force, damping and rolling resistance -- while the design and the estimator use
``experiment.model_params``; the ball and robot measurements arrive after the true delays
(``delay`` + the mismatch's frames) while the estimator compensates the model's (``delay``);
pushes and placements change the plant's ball state at their control instants. With
``controller.disturbance_observer`` the loop learns the ball's unmodelled acceleration, gives
it to the EKF's model and compensates it by tilt (``control.disturbance_observer``; each run
gets its own copy of the EKF transition's parameters, which the observer writes); the
linearised twin runs without it (its plant carries no force).

Randomness: every measurement error is drawn up front from ``numpy.random.default_rng(seed)``
in a fixed order, so a seed gives the same run bit for bit. The estimator starts as on the rig,
from the first measurements that reach it (``simulation.estimator_start: measurement``, see
``sim.scenario``), or at the true initial state (``truth``).

The loop itself is compiled (``sim.loop_kernel``). Output samples are taken at an integer
multiple of the control rate, at least ``simulation.sample_rate_hz``. A run stops early when the
ball's centre passes the plate's edge (``plate.half_size``) or the state stops being finite;
``completed`` is then False and the arrays end there.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ballbal.control import disturbance_observer as dob
from ballbal.control.design import Design, design_experiment
from ballbal.estimation import filter as est_filter
from ballbal.estimation import replay_kernel
from ballbal.estimation.gating import chi2_threshold
from ballbal.estimation.steady_state import steady_state_filter
from ballbal.model import plant
from ballbal.model.params import PlantDisturbance
from ballbal.model.state import ACCEL, BALL_POS, POSE, state_names
from ballbal.sim import command_limits, loop_kernel
from ballbal.sim.loop_kernel import (LoopCarry, LoopControl, LoopErrors, LoopFilter, LoopOutputs,
                                     LoopPlant)
from ballbal.sim.contact import ContactCheck, contact_check
from ballbal.sim.measurements import MeasurementErrors, draw_errors
from ballbal.sim.metrics import Metrics, compute_metrics
from ballbal.sim.scenario import (ScheduledEvent, apply_event, estimator_start,
                                  initial_state, sample_grid, schedule)

SUPPORTED_DELAY_MODES = ("replay", "none")
#: RK4 steps per frame of the EKF's prediction (as ``estimation.filter.plant_model``'s default).
EKF_SUBSTEPS = 1
@dataclass(frozen=True)
class SimulationResult:
    """A simulated run. S samples at ``t``, F frames at ``frame_t``; n states (``state_names``).

    Attributes
    ----------
    experiment, design : what was simulated.
    t : (S,) sample times, s. states : (S, n) true state of the nonlinear plant (plate pose,
        rates, accelerations, ball). reference : (S, n) reference state. linear_states : (S, n)
        the linearised plant, or None.
    frame_t : (F,) control instants, s. measurements : (F, 7) plate pose and ball position taken
        at each instant (what the robot and camera saw, before the delay; NaN: dropped).
    estimates : (F, n) the EKF's estimate at each instant. commands : (F, 5) the controller's
        command u at each instant (its target for the robot). robot_commands : (F, 5) the
        command the robot got, held from each instant: u shaped by the FRI session's limits
        over the frame (its mean; ``simulation.command_limits``), u itself without them.
        command_reference : (F, 5) the reference plate pose r.
    linear_estimates, linear_commands : the twin's, or None.
    errors : the drawn measurement errors. status : (F,) ball measurement status codes
        (``replay_kernel.STATUS_NAMES``). counters : status counts.
    completed : False if the run stopped early (ball off the plate or non-finite state).
    metrics, linear_metrics : ``sim.metrics`` of the nonlinear run and the twin.
    contact : the rolling-contact check of the nonlinear run.
    wall_time : seconds the loop took.
    integrator_steps : (accepted, rejected) steps of ``dopri5`` ((0, 0) for ``rk4``).
    mpc_fallbacks : instants the model predictive controller's QP failed and the bounded LQR
        move was used (None without ``controller.kind: mpc``).
    events : the disturbance events applied, at their control instants (``sim.scenario``).
    disturbance_estimates : (F, 2) the disturbance observer's a_hat (m/s^2, in P) after each
        frame's estimate, or None without ``controller.disturbance_observer``.
    command_shaping : frames in which the limits shaped the command (``frames``) and in which
        each bound was active (``command_limits.shaping_counts``), or None without them.
    """

    experiment: Any
    design: Design
    t: np.ndarray
    states: np.ndarray
    reference: np.ndarray
    linear_states: np.ndarray | None
    frame_t: np.ndarray
    measurements: np.ndarray
    estimates: np.ndarray
    commands: np.ndarray
    command_reference: np.ndarray
    linear_estimates: np.ndarray | None
    linear_commands: np.ndarray | None
    errors: MeasurementErrors
    status: np.ndarray
    counters: dict[str, int]
    completed: bool
    metrics: Metrics
    linear_metrics: Metrics | None
    contact: ContactCheck
    wall_time: float
    integrator_steps: tuple[int, int] = (0, 0)
    mpc_fallbacks: int | None = None
    events: tuple[ScheduledEvent, ...] = ()
    disturbance_estimates: np.ndarray | None = None
    robot_commands: np.ndarray | None = None
    command_shaping: dict[str, int] | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """State names in column order."""
        return state_names(self.states.shape[1] == 20)

    def held(self, frame_values: np.ndarray) -> np.ndarray:
        """Per-frame values (F, ...) held over each period, at the sample times: (S, ...)."""
        period = self.design.sample_time
        index = np.minimum(np.floor(self.t / period + 1e-9).astype(int), len(self.frame_t) - 1)
        return frame_values[index]


@dataclass(frozen=True)
class LoopSetup:
    """Everything the compiled loop needs, derived once from an experiment and a design."""

    arrays: dict[str, Any]
    n_frames: int
    samples_per_frame: int
    substeps_per_sample: int
    integrator: int
    tolerance: float
    period: float
    x0: np.ndarray
    P0: np.ndarray
    mpc: Callable[[], Any] | None = None  # makes the model predictive controller of a run
    events: tuple[ScheduledEvent, ...] = ()  # disturbance events at their frames
    truth_start: bool = False  # the estimator starts at the true state (else as on the rig)

    @functools.cached_property
    def records(self) -> tuple[LoopPlant, LoopControl, LoopFilter]:
        """The fixed arguments of the compiled loop (``loop_kernel``), typed as it is compiled:
        an int, float or bool setting is one whatever number the file gave."""
        a = self.arrays
        return (LoopPlant(int(self.n_frames), float(self.period), int(self.samples_per_frame),
                          int(self.substeps_per_sample), int(self.integrator),
                          float(self.tolerance), a["gains"], int(a["code"]), a["prm"],
                          float(a["stop_bound"]), bool(a["linear_twin"]), a["ad_sample"],
                          a["bd_sample"], a["ad_frame"], a["bd_frame"]),
                LoopControl(a["K"], a["Ki"], a["x_ref"], a["r_ref"], a["observer"],
                            int(a["limit_cycles"]), float(a["limit_dt"]), a["limits"]),
                LoopFilter(int(a["robot_delay"]), int(a["ball_delay"]), int(a["comp_robot"]),
                           int(a["comp_ball"]), a["Q"], a["H"], a["R"], a["R_ball"],
                           float(a["d_max"]), float(a["nis_max"]), int(a["max_consecutive"])))

    def estimator_start(self, x0: np.ndarray, errors: MeasurementErrors) -> np.ndarray:
        """(n,) the estimator's initial estimate for a run from the true state x0 (n,)."""
        if self.truth_start:
            return x0
        return estimator_start(x0, errors.robot[0], errors.start_ball,
                               self.arrays["ball_delay"], self.period)


def loop_setup(experiment: Any, design: Design) -> LoopSetup:
    """Matrices, timing and reference arrays of the loop (independent of the seed)."""
    if experiment.estimator.delay_compensation not in SUPPORTED_DELAY_MODES:
        from ballbal.errors import ConfigError
        raise ConfigError(experiment.source, "estimator.delay_compensation",
                          f"simulate supports {', '.join(SUPPORTED_DELAY_MODES)}, got "
                          f"{experiment.estimator.delay_compensation!r}")
    dob.require_supported(experiment)
    params = experiment.model_params
    model = plant.compiled(experiment.plant_params)  # the true plant; params: the model's
    settings, sim = experiment.estimator, experiment.simulation
    period = design.sample_time
    n_frames = int(round(sim.duration / period))
    spf, sub = sample_grid(sim, period)
    spin = params.has_spin
    transition = est_filter.PlantTransition(params, period, EKF_SUBSTEPS)
    frame_t = np.arange(n_frames + 1) * period
    reference = experiment.reference
    a, b, _, _ = plant.linearize(params)
    ad_f, bd_f = plant.discretize(a, b, period)  # the twin's filter: the model's
    # the linear plant (and the twin's): the true plant linearised (its added terms are
    # nonlinear or affine: ``simulation.plant: linear`` refuses them)
    a, b, _, _ = plant.linearize(replace(experiment.plant_params, disturbance=PlantDisturbance()))
    ad_s, bd_s = plant.discretize(a, b, period / spf)
    R = est_filter.measurement_noise(settings)
    compensate = settings.delay_compensation != "none"
    mismatch = experiment.disturbances.mismatch
    ki = design.integral_gain if design.integral_gain is not None else np.zeros((5, 2))
    arrays = dict(
        gains=model.gains, code=model.code, prm=model.vector, K=np.ascontiguousarray(design.gain),
        Ki=np.ascontiguousarray(ki),
        x_ref=np.ascontiguousarray(reference.states(frame_t, spin)),
        r_ref=np.ascontiguousarray(reference.command(frame_t)),
        robot_delay=experiment.delay.robot_frames + mismatch.robot_delay_frames,
        ball_delay=experiment.delay.ball_frames + mismatch.ball_delay_frames,
        comp_robot=experiment.delay.robot_frames if compensate else 0,
        comp_ball=experiment.delay.ball_frames if compensate else 0,
        targs=transition.kernel_args,
        Q=est_filter.process_noise(settings, period, spin), H=plant.output_matrix(params.n_states),
        R=R, R_ball=np.ascontiguousarray(R[5:7, 5:7]),
        d_max=settings.d_max if settings.d_max is not None else -1.0,
        nis_max=(chi2_threshold(settings.mahalanobis_gate, 2)
                 if settings.mahalanobis_gate is not None else np.inf),
        max_consecutive=settings.max_consecutive_rejections,
        jump_from_prediction=settings.jump_reference == "prediction",
        linear_twin=sim.linear and sim.plant == "nonlinear" and experiment.controller.kind == "lqr",
        ad_sample=ad_s, bd_sample=bd_s,
        ad_frame=ad_f, bd_frame=bd_f,
        stop_bound=experiment.plate.half_size,
        maneuver=est_filter.maneuver_parameters(settings, period),
        observer=dob.observer_parameters(experiment, period),
        limit_cycles=(command_limits.cycles_per_frame(period)
                      if sim.command_limits and sim.plant == "nonlinear" else 0),
        limit_dt=command_limits.FRI_CYCLE_TIME,
        limits=command_limits.arrays(experiment.rig.limits, 5))
    if settings.kind == "steady_state":
        arrays["steady_state"] = (ad_f, bd_f) + steady_state_filter(ad_f, arrays["Q"],
                                                                   arrays["H"], R)
    integrator = "linear" if sim.plant == "linear" else sim.integrator
    new_mpc = None  # a fresh controller per run: its solver warm-starts from its last solution
    if experiment.controller.kind == "mpc":
        from ballbal.control.mpc import mpc_for_design

        new_mpc = functools.partial(mpc_for_design, params, design, experiment.controller.mpc)
    return LoopSetup(arrays, n_frames, spf, sub, loop_kernel.INTEGRATORS[integrator],
                     sim.tolerance, period, initial_state(experiment),
                     est_filter.initial_covariance(settings, spin), new_mpc,
                     schedule(experiment.disturbances, period, n_frames),
                     sim.estimator_start == "truth")


_THREADPOOLS: list[Any] = []


def single_threaded_blas() -> Any:
    """A context in which BLAS runs on one thread. The simulation's matrices are small (n <= 20):
    OpenBLAS' extra threads (behind numpy, scipy and numba's ``@``) only wake up and spin, which
    doubles the CPU time and, on a busy machine, slows the run (measured: ``loop_setup`` 28 ms
    wall with two threads, 2 ms with one)."""
    if not _THREADPOOLS:
        from threadpoolctl import ThreadpoolController

        _THREADPOOLS.append(ThreadpoolController())
    return _THREADPOOLS[0].limit(limits=1, user_api="blas")


def run_frames(setup: LoopSetup, errors: MeasurementErrors, x0: np.ndarray | None = None,
               progress: Callable[[float], None] | None = None, chunk: int = 50
               ) -> dict[str, Any]:
    """Run the compiled loop; returns the raw arrays and the number of frames completed.

    ``progress(fraction)`` is called after every ``chunk`` frames (None: one call of the loop).
    """
    x0 = setup.x0 if x0 is None else np.asarray(x0, dtype=float)
    n, f = len(x0), setup.n_frames + 1
    s = setup.n_frames * setup.samples_per_frame + 1
    delay = max(setup.arrays["comp_robot"], setup.arrays["comp_ball"])
    out = _outputs(s, f, n, setup.arrays["linear_twin"])
    out["xs"][0] = out["xls"][0] = x0
    _apply_events(setup, out, 0)  # a ball put down at 0 s is where the cameras first see it
    xhat0 = setup.estimator_start(out["xs"][0], errors)
    # the loop feeds back x only: the present frame's covariance is not needed
    jump = setup.arrays["jump_from_prediction"]
    maneuver = setup.arrays["maneuver"]
    state = _carry(setup, x0,
                   replay_kernel.new_estimator(xhat0, setup.P0, delay, present_covariance=False,
                                               steady_state=setup.arrays.get("steady_state"),
                                               jump_from_prediction=jump, maneuver=maneuver),
                   replay_kernel.new_estimator(xhat0, setup.P0, delay,
                                               jump_from_prediction=jump, maneuver=maneuver))
    total = setup.n_frames + 1
    if setup.mpc is not None:
        stopped, out["mpc_fallbacks"] = _run_mpc_frames(setup, errors, state, out, progress,
                                                        chunk)
    else:
        step = total if progress is None else chunk
        stops = sorted({*range(step, total, step), *(e.frame for e in setup.events), total})
        stopped, k, reported = -1, 0, 0
        for stop in stops:
            if stop <= k:
                continue
            if k > 0:
                _apply_events(setup, out, k)
            stopped = _call_loop(setup, errors, state, out, k, stop)
            k = stop
            if progress is not None and (k - reported >= step or k == total):
                reported = k
                progress(k / total)
            if stopped >= 0:
                break
    out["frames_done"] = setup.n_frames if stopped < 0 else int(stopped)
    out["counters"] = dict(zip(replay_kernel.STATUS_NAMES, (int(c) for c in state.est[7])))
    out["counters"]["maneuvers"] = replay_kernel.maneuvers(state.est)
    out["events"] = tuple(e for e in setup.events if e.frame <= out["frames_done"])
    out["steps"] = (int(state.steps[0]), int(state.steps[1]))
    if not setup.arrays["observer"][dob.P_ON]:
        out.pop("ahat")
    if setup.arrays["limit_cycles"]:
        out["command_shaping"] = command_limits.shaping_counts(state.shaping)
    return out


def _carry(setup: LoopSetup, x0: np.ndarray, est: tuple, est_lin: tuple) -> LoopCarry:
    """A run's own state for the compiled loop from the plate pose x0[:5] and its estimators:
    the EKF transition's arguments with a copy of its parameter vector (the disturbance
    observer writes the estimated force into it; the threads of a batch share ``setup``), a
    fresh observer, and the command limiter at rest at the start pose, its coordinates'
    origin the start position, level."""
    targs = setup.arrays["targs"]
    origin = np.zeros(5)
    origin[:3] = x0[:3]
    limiter = np.zeros((2, 5))
    limiter[0] = x0[:5] - origin
    return LoopCarry(est=est, est_lin=est_lin, targs=(*targs[:4], targs[4].copy(), *targs[5:]),
                     integ=np.zeros(4),
                     step_size=np.array([setup.period / setup.samples_per_frame]),
                     steps=np.zeros(2, dtype=np.int64),
                     obs=dob.new_state(setup.arrays["observer"]), limiter=limiter,
                     origin=origin,
                     shaping=np.zeros(1 + len(command_limits.SHAPING_BITS), dtype=np.int64))


def _apply_events(setup: LoopSetup, out: dict[str, Any], k: int) -> None:
    """The events of frame k on the plant (and the linear twin) before the frame starts."""
    i = k * setup.samples_per_frame
    for scheduled in setup.events:
        if scheduled.frame == k:
            apply_event(out["xs"][i], scheduled.event)
            if setup.arrays["linear_twin"]:
                apply_event(out["xls"][i], scheduled.event)


def _run_mpc_frames(setup: LoopSetup, errors: MeasurementErrors, state: LoopCarry,
                    out: dict[str, Any], progress: Callable[[float], None] | None,
                    chunk: int) -> tuple[int, int]:
    """The loop frame by frame with the model predictive controller between the compiled
    estimate and the plant: (the ``run_loop`` stop code, the controller's fallbacks to the LQR)."""
    from ballbal.control.mpc import mpc_command

    mpc, a = setup.mpc(), setup.arrays
    total = setup.n_frames + 1
    stopped = -1
    for k in range(total):
        if k > 0:  # (frame 0's: before the estimator's start, in run_frames)
            _apply_events(setup, out, k)
        _call_loop(setup, errors, state, out, k, k + 1, estimate_only=True)
        x_ref, r_ref = a["x_ref"][k], a["r_ref"][k]
        if a["observer"][dob.P_ON]:  # the compensation tilt, as the compiled loop's
            x_ref, r_ref = np.empty_like(x_ref), np.empty_like(r_ref)
            dob.compensate_into(state.obs, a["observer"], a["x_ref"][k], a["r_ref"][k],
                                x_ref, r_ref)
        out["us"][k] = mpc_command(mpc, out["xhat"][k], x_ref, r_ref)
        stopped = _call_loop(setup, errors, state, out, k, k + 1, command_given=True)
        if progress is not None and ((k + 1) % chunk == 0 or k + 1 == total):
            progress((k + 1) / total)
        if stopped >= 0:
            break
    return stopped, mpc.failures


def _outputs(s: int, f: int, n: int, linear: bool) -> dict[str, np.ndarray]:
    """The loop's output arrays for s samples and f frames (the twin's (1, n) when it is off)."""
    twin = s if linear else 1
    return dict(xs=np.full((s, n), np.nan), xls=np.full((twin, n), np.nan),
                meas=np.full((f, 7), np.nan), xhat=np.full((f, n), np.nan),
                xhat_lin=np.full((f if linear else 1, n), np.nan), us=np.full((f, 5), np.nan),
                held=np.full((f, 5), np.nan),
                us_lin=np.full((f if linear else 1, 5), np.nan),
                status=np.zeros(f, dtype=np.int64), ahat=np.full((f, 2), np.nan))


def warm_up(setup: LoopSetup) -> None:
    """Load (or compile) the loop's kernel for this setup's types without simulating."""
    n = len(setup.x0)
    errors = MeasurementErrors(np.zeros((1, 2)), np.zeros(1, dtype=bool), np.zeros(1, dtype=bool),
                               np.zeros((1, 5)))
    est = replay_kernel.new_estimator(setup.x0, setup.P0, 0)
    _call_loop(setup, errors, _carry(setup, setup.x0, est, est), _outputs(1, 1, n, True), 0, 0)


def _call_loop(setup: LoopSetup, errors: MeasurementErrors, state: LoopCarry,
               out: dict[str, Any], k_start: int, k_stop: int, estimate_only: bool = False,
               command_given: bool = False) -> int:
    plant_, control, filt = setup.records
    return loop_kernel.run(
        k_start, k_stop, estimate_only, command_given, plant_, control, filt,
        LoopErrors(errors.ball, ~errors.dropout, errors.robot), state,
        LoopOutputs(*(out[name] for name in LoopOutputs._fields)))


def simulate(experiment: Any, design: Design | None = None, seed: int | None = None,
             progress: Callable[[float], None] | None = None) -> SimulationResult:
    """Simulate an experiment's closed loop.

    Parameters
    ----------
    experiment : a validated ``config.Experiment``.
    design : the controller; None designs it from the experiment (``design_experiment``).
    seed : overrides ``simulation.seed``.
    progress : called with the fraction done (0..1] every simulated second.

    Returns
    -------
    SimulationResult with the sampled true states, measurements, estimates, commands, metrics.
    """
    with single_threaded_blas():
        design = design_experiment(experiment) if design is None else design
        setup = loop_setup(experiment, design)
        rng = np.random.default_rng(experiment.simulation.seed if seed is None else seed)
        errors = draw_errors(experiment.noise, setup.n_frames + 1, rng)
        warm_up(setup)
        start = time.perf_counter()
        raw = run_frames(setup, errors, progress=progress)
        wall = time.perf_counter() - start
        return assemble(experiment, design, setup, errors, raw, wall)


def assemble(experiment: Any, design: Design, setup: LoopSetup, errors: MeasurementErrors,
             raw: dict[str, Any], wall: float) -> SimulationResult:
    """Cut the raw arrays to the completed part, evaluate the reference, compute the metrics."""
    done = raw["frames_done"]
    completed = done == setup.n_frames
    frames = done + 1
    samples = done * setup.samples_per_frame + 1
    if not completed:  # the loop stopped inside period `done - 1`: keep up to the last sample
        finite = np.flatnonzero(np.isfinite(raw["xs"]).all(axis=1))
        samples = int(finite[-1]) + 1
    t = np.arange(samples) * (setup.period / setup.samples_per_frame)
    spin = experiment.model_params.has_spin
    reference = experiment.reference.states(t, spin)
    linear = setup.arrays["linear_twin"]
    xs = raw["xs"][:samples]
    xls = raw["xls"][:samples] if linear else None
    plate_ref = reference[:, POSE] if experiment.trajectory.plate else None
    rejected = {name: raw["counters"][name] for name in ("jump", "innovation")}
    spec = experiment.metrics

    def metrics(states: np.ndarray) -> Metrics:
        return compute_metrics(t, states[:, BALL_POS], reference[:, BALL_POS], states[:, POSE],
                               states[:, ACCEL], spec, plate_reference=plate_ref,
                               rejected=rejected)

    frame_t = np.arange(frames) * setup.period
    return SimulationResult(
        experiment=experiment, design=design, t=t, states=xs, reference=reference,
        linear_states=xls, frame_t=frame_t, measurements=raw["meas"][:frames],
        estimates=raw["xhat"][:frames], commands=raw["us"][:frames],
        command_reference=setup.arrays["r_ref"][:frames],
        linear_estimates=raw["xhat_lin"][:frames] if linear else None,
        linear_commands=raw["us_lin"][:frames] if linear else None,
        errors=replace(errors, ball=errors.ball[:frames], outlier=errors.outlier[:frames],
                       dropout=errors.dropout[:frames], robot=errors.robot[:frames]),
        status=raw["status"][:frames], counters=raw["counters"], completed=completed,
        metrics=metrics(xs), linear_metrics=metrics(xls) if linear else None,
        contact=contact_check(t, xs, experiment.plant_params, impulses=[
            e.frame * setup.samples_per_frame for e in raw.get("events", ())]), wall_time=wall,
        integrator_steps=raw["steps"], mpc_fallbacks=raw.get("mpc_fallbacks"),
        events=raw.get("events", ()),
        disturbance_estimates=raw["ahat"][:frames] if "ahat" in raw else None,
        robot_commands=raw["held"][:frames], command_shaping=raw.get("command_shaping"))
