"""The disturbance-acceleration observer: the ball's acceleration that the model does not know.

A constant force F on the ball (a plate mounted delta off level: m g sin delta; a draught)
accelerates a ball rolling without slip by a = F / (m + I / r^2) beyond the model's
equations. Unknown to the estimator, it biases the estimate (its model predicts the ball
rolling down the tilt that balances F), and the LQR, acting on the biased estimate, leaves the
ball off centre; integral action on the estimate cannot help, it integrates the biased estimate.
The observer (``controller.disturbance_observer``) estimates a_hat (2,) in P (m/s^2) and

1. gives it to the estimator's model: the EKF transition's force entries
   ``prm[6:8] = (m + I / r^2) a_hat`` (``ModelParams.vector``, ``model.ball``), so the EKF
   predicts with the estimated force and its estimate becomes unbiased;
2. compensates it in the command: the tilt that holds the ball still against a_hat on the flat
   plate (DESIGN.md sect. 3: ddx_B = zeta (g alpha_y - ddx_P), ddy_B = zeta (-g alpha_x -
   ddy_P)), to small angles :func:`compensation_tilt`
   ``alpha_y = -a_x / (zeta g)``, ``alpha_x = +a_y / (zeta g)``, is added to the reference plate
   pose r and to the reference state's tilt entries x_ref[alpha_x, alpha_y] of the frame, so the
   LQR's equilibrium is the compensated one (u = r - K (x_hat - x_ref) - K_i z).

The model. Per axis the 3-state model [p, v, a] of the ball in P over a frame of T s:
p' = v, v' = a + w_b, a' = w_a, the transition ``[[1, T, T^2/2], [0, 1, T], [0, 0, 1]]``; a is
a random walk (a Wiener process) of std ``process_noise_disturbance`` q_a (m/s^2 per sqrt(s)),
its white noise integrated exactly through the chain over the frame (Van Loan):
``Q_a = q_a^2 [[T^5/20, T^4/8, T^3/6], [T^4/8, T^3/3, T^2/2], [T^3/6, T^2/2, T]]``; the EKF's own
ball process noise (``estimator.process_noise_ball`` q_b, a random acceleration held over the
frame, as ``estimation.filter.process_noise``) adds ``q_b^2 g g^T``, g = [T^2/2, T, 0]; p is
measured with std ``estimator.measurement_noise_ball`` (:func:`disturbance_model`). Its
steady-state Kalman gain k3 = [k_p, k_v, k_a] (:func:`disturbance_gain`): k_a is the
observer's gain.

Two stages. The EKF stays as it is: its own gains on the ball, k2 = [k_p, k_v] of the 2-state
model without a (:func:`estimator_ball_gain`; the EKF's steady-state filter of the whole
plant has the same to 5e-8 for 5 cm and 0.02 m/s^2, to 0.2 % for 1.5 cm and 1e-4), are much
smaller (0.0177 and 0.0079 /frame for 5 cm and 0.02 m/s^2; 0.0023 and 0.00013 for 1.5 cm and
1e-4 m/s^2) than the 3-state k_p, k_v, and beside them the 3-state k_a alone
(a_hat += k_a nu) makes the error dynamics unstable (:func:`combined_covariance`: spectral
radius > 1; measured with 5 cm and 0.02: the loop with 0.05 N on the basketball oscillated with
a period of ~5 s, growing, and lost the ball after 15 s); a k_a small enough to be stable beside them learns
with a time constant of 7.5 s (5 cm, 0.02) or 60 s (1.5 cm, 1e-4). So the observer also
carries the difference c = [c_p, c_v] per axis between the 3-state filter's ball estimate and
the EKF's (Friedland's two-stage filter, with the bias fed into the EKF's model): both predict
with the same model, inputs and a_hat, so c moves as the ball chain, c_p += T c_v per frame;
on a fused measurement with the EKF's innovation nu, the 3-state filter's is nu3 = nu - c_p,

    a_hat += k_a nu3,    c += [k_p, k_v]_3 nu3 - k2 nu,

and the estimate the controller acts on is the EKF's with the ball's position and velocity
corrected by c carried over the ``ball_delay`` frames from the measurement's frame to the
present (:func:`corrected_into`; the EKF predicted those frames with the a_hat before this
frame's update, the correction adds the change). For the linearised flat plate and the EKF at
its steady state this is the 3-state Kalman filter exactly (the tests check it; on the rounded
plate, whose ball chain also feels g zeta x_B / (r_B + r_P), c's propagation is the flat
plate's). A ball measurement reaches the estimator ``delay`` frames late; its innovation is
taken against the prediction at the measurement's frame, where c is kept.

A push is not a force, but to the 3-state filter it looks like one for a while: a velocity step
dv teaches it about dv k_a / k_v (0.2 m/s: 0.007 m/s^2 with q_a = 0.001, 0.04 with 0.01),
unlearnt at the filter's pace. When the estimator declares a maneuver
(``estimator.maneuver_window`` > 0; its covariance inflated, its estimate re-fused: its gains
were not k2) c restarts at 0 (the EKF's estimate as it is) and a_hat goes back to its value
``ROLLBACK_TIME`` s before (the detection comes a window after the push, whose innovations
a_hat had begun to learn); ``FREEZE_TIME`` > 0 would also freeze it for that long (0: the
detector also fires on a force's onset, and a freeze then slows the learning). Measured,
``experiments/push.yaml`` without noise (the estimator's defaults detect every push): back
within 5 mm after 1.61-1.66 s without the observer; with it and no rollback, q_a = 0.001, two
pushes of eight never (a_hat up to 0.007 m/s^2), q_a = 0.01 none; with the rollback of 0.4 s
all eight after 1.60-1.63 s (0.001) and 1.58-1.60 s (0.01).

The update is made after each frame whose ball measurement was fused (status ``fused``).
|a_hat| (the vector) is bounded by ``zeta g sin(MAX_COMPENSATION_TILT)``: the compensation
never asks for more than 0.1 rad of tilt.

What it costs. The controller acts on the 3-state filter's ball, which trusts the cameras more
than the EKF does: measured with the thesis' 1.5 cm camera noise and the estimator's defaults
(1.5 cm, 1e-4 m/s^2, maneuver detection), seeds 0-9, no force, the estimate's error over the
last 5 s of 60 is 2.6-4.4 mm RMS with q_a = 0.001 and 4.3-6.6 mm with 0.01, against 0.5-1.6 mm
without the observer. ``process_noise_disturbance`` sets the balance. With 0.05 N on the
basketball and no noise, a_hat stays within 10 % of the truth from 22 s on with q_a = 0.01
(36 s with 0.001; the defaults' re-fusions after maneuvers absorb part of the force's
innovations; 5 s and 10 s with the thesis' estimator, which has no maneuver detection); with
the noise (seeds 0-4) the ball ends 1.2 mm (median) from the centre with 0.01, a_hat within
17 %, and 2.0 mm with 0.001, a_hat within 9 %. ``experiments/push.yaml`` with its noise
(seeds 0-4, 40 pushes) recovers 24 pushes within their 3 s without the observer (median
1.99 s), 24 with q_a = 0.001 (2.24 s), 16 with 0.01 (2.34 s).

The same compiled helpers (:func:`observer_step`, :func:`corrected_into`,
:func:`compensate_into`) run in the
simulation's loop (``sim.loop_kernel``) and, through :class:`DisturbanceObserver`, on the rig
(``rig.loop``). Observer parameters and state are flat float arrays (``P_*``, ``S_*`` index
them), so the compiled loop stays allocation-free.
"""

from __future__ import annotations

import math
from typing import Any

from ballbal._numba import numba
import numpy as np
import scipy.linalg

_jit = numba.njit(cache=True)

#: The largest compensation tilt (rad): |a_hat| <= zeta g sin(MAX_COMPENSATION_TILT).
MAX_COMPENSATION_TILT = 0.1
#: After a declared maneuver a_hat stays frozen this long (s; 0: not at all).
FREEZE_TIME = 0.0
#: A declared maneuver takes a_hat back to its value this long (s) before it (0: it does not).
ROLLBACK_TIME = 0.4

#: Indices of the observer parameters (:func:`observer_parameters`): on (1.0) or off (0.0),
#: k_a (1/s^2), the bound on |a_hat| (m/s^2), the effective mass m + I / r^2 (kg), zeta g
#: (m/s^2), frames frozen after a maneuver, frames rolled back at a maneuver, the 3-state
#: filter's k_p, k_v (/frame, 1/s per m), the EKF's k_p, k_v, the frame period T (s), the
#: compensated ball delay (frames).
(P_ON, P_GAIN, P_BOUND, P_MASS, P_ZETA_G, P_FREEZE, P_ROLLBACK, P_KP3, P_KV3, P_KP2, P_KV2,
 P_PERIOD, P_DELAY) = range(13)
N_PARAMETERS = 13
#: Indices of the observer state (:func:`new_state`): a_hat (2,); c = [c_p (x, y), c_v (x, y)]
#: (4,), the 3-state filter's ball estimate less the EKF's at the last measurement's frame; the
#: change of a_hat in the last step (2,); the estimator's maneuver count last seen, frames still
#: frozen, entries in the ring, its next slot; then the ring of a_hat at the start of each of
#: the last ``rollback`` frames (rollback, 2) flattened.
S_A, S_C, S_DA, S_MANEUVERS, S_FROZEN, S_FILLED, S_NEXT, S_RING = 0, 2, 6, 8, 9, 10, 11, 12
#: State rows of the ball's position and velocity (``model.state``: x_B 15, y_B 16, dx_B 17,
#: dy_B 18) and of the plate's tilts (alpha_x 3, alpha_y 4).
_BALL_POS, _BALL_VEL, _ALPHA_X, _ALPHA_Y = 15, 17, 3, 4


def disturbance_model(period: float, process_noise_disturbance: float,
                      process_noise_ball: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(F (3, 3), Q (3, 3)) of one axis' [p, v, a] over a frame of ``period`` s (module
    docstring: a a random walk of std ``process_noise_disturbance`` m/s^2 per sqrt(s), exact;
    the ball's random acceleration ``process_noise_ball`` m/s^2 held over the frame)."""
    T = float(period)
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"period: must be a positive time in s, got {period!r}")
    for name, value in (("process_noise_disturbance", process_noise_disturbance),
                        ("process_noise_ball", process_noise_ball)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: must be a finite std >= 0, got {value!r}")
    F = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Q = process_noise_disturbance**2 * np.array([[T**5 / 20, T**4 / 8, T**3 / 6],
                                                 [T**4 / 8, T**3 / 3, T**2 / 2],
                                                 [T**3 / 6, T**2 / 2, T]])
    g = np.array([T * T / 2, T, 0.0])
    return F, Q + process_noise_ball**2 * np.outer(g, g)


def disturbance_gain(period: float, measurement_noise_ball: float,
                     process_noise_disturbance: float, process_noise_ball: float = 0.0
                     ) -> np.ndarray:
    """The steady-state Kalman gain [k_p, k_v, k_a] (3,) of :func:`disturbance_model` with p
    measured with std ``measurement_noise_ball`` (m): the gain of the update after the
    prediction, x+ = x- + k (z - p-); k_a in 1/s^2 (m/s^2 per m of innovation)."""
    if not (math.isfinite(measurement_noise_ball) and measurement_noise_ball > 0):
        raise ValueError("measurement_noise_ball: must be a positive std in m, got "
                         f"{measurement_noise_ball!r}")
    if not process_noise_disturbance > 0:
        raise ValueError("process_noise_disturbance: must be > 0 (m/s^2 per sqrt(s)), got "
                         f"{process_noise_disturbance!r}")
    F, Q = disturbance_model(period, process_noise_disturbance, process_noise_ball)
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[float(measurement_noise_ball) ** 2]])
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)  # the predicted (prior) covariance
    return (P @ H.T / (H @ P @ H.T + R)[0, 0]).ravel()


def estimator_ball_gain(period: float, measurement_noise_ball: float,
                        process_noise_ball: float) -> np.ndarray:
    """The EKF's steady-state gain [k_p, k_v] (2,) on one axis of the ball at rest: the 2-state
    model [p, v] of :func:`disturbance_model` without a (q_a = 0), p measured with std
    ``measurement_noise_ball`` (m)."""
    F, Q = disturbance_model(period, 0.0, process_noise_ball)
    H = np.array([[1.0, 0.0]])
    R = np.array([[float(measurement_noise_ball) ** 2]])
    P = scipy.linalg.solve_discrete_are(F[:2, :2].T, H.T, Q[:2, :2], R)
    return (P @ H.T / (H @ P @ H.T + R)[0, 0]).ravel()


def combined_covariance(gain: np.ndarray, period: float, measurement_noise_ball: float,
                        process_noise_disturbance: float, process_noise_ball: float
                        ) -> tuple[np.ndarray, float]:
    """(P, spectral radius): the steady-state error covariance (3, 3) after the update of the
    filter x+ = x- + gain (z - p-) on :func:`disturbance_model` with any constant ``gain`` (3,)
    (the Joseph form of the posterior, (I - k H) P- (I - k H)^T + r^2 k k^T, P- the solution of
    P- = A P- A^T + r^2 F k k^T F^T + Q, A = F (I - k H)), and the spectral radius of A; P is
    infinite unless the radius is below 1."""
    F, Q = disturbance_model(period, process_noise_disturbance, process_noise_ball)
    k = np.asarray(gain, dtype=float).reshape(3, 1)
    H = np.array([[1.0, 0.0, 0.0]])
    r2 = float(measurement_noise_ball) ** 2
    I_KH = np.eye(3) - k @ H
    A = F @ I_KH
    radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    if not radius < 1.0:
        return np.full((3, 3), np.inf), radius
    prior = scipy.linalg.solve_discrete_lyapunov(A, r2 * F @ k @ k.T @ F.T + Q)
    return I_KH @ prior @ I_KH.T + r2 * k @ k.T, radius


def effective_mass(ball: Any) -> float:
    """m + I / r^2 (kg) of a ball (``BallParams``): a force F accelerates it by F / that."""
    return float(ball.mass + ball.inertia / ball.radius**2)


@_jit
def compensation_tilt(a_x, a_y, zeta_g):
    """(alpha_x, alpha_y) (rad) that hold a ball still against the extra acceleration (a_x, a_y)
    (m/s^2, in P) on the flat plate, small angles: alpha_x = a_y / (zeta g), alpha_y =
    -a_x / (zeta g) (``zeta_g`` = zeta g, m/s^2)."""
    return a_y / zeta_g, -a_x / zeta_g


def observer_parameters(experiment: Any, period: float) -> np.ndarray:
    """The observer's parameters (``P_*``, (N_PARAMETERS,)) for an experiment at frame period
    ``period`` (s): the gains from ``controller.process_noise_disturbance`` and the estimator's
    ball noise, its compensated ball delay, the ball of the **model**
    (``experiment.model_params``). All zeros (the observer off) unless
    ``controller.disturbance_observer``."""
    out = np.zeros(N_PARAMETERS)
    controller = experiment.controller
    if not controller.disturbance_observer:
        return out
    settings = experiment.estimator
    params = experiment.model_params
    ball = params.ball
    zeta_g = ball.zeta * params.gravity
    k3 = disturbance_gain(period, settings.measurement_noise_ball,
                          controller.process_noise_disturbance, settings.process_noise_ball)
    k2 = estimator_ball_gain(period, settings.measurement_noise_ball, settings.process_noise_ball)
    out[P_ON] = 1.0
    out[P_GAIN] = k3[2]
    out[P_BOUND] = zeta_g * math.sin(MAX_COMPENSATION_TILT)
    out[P_MASS] = effective_mass(ball)
    out[P_ZETA_G] = zeta_g
    out[P_FREEZE] = round(FREEZE_TIME / period)
    out[P_ROLLBACK] = round(ROLLBACK_TIME / period) if settings.maneuver_window > 0 else 0
    out[P_KP3], out[P_KV3] = k3[0], k3[1]
    out[P_KP2], out[P_KV2] = k2[0], k2[1]
    out[P_PERIOD] = period
    out[P_DELAY] = settings.ball_delay_frames if settings.delay_compensation != "none" else 0
    return out


def new_state(parameters: np.ndarray) -> np.ndarray:
    """A fresh observer state (``S_*``): a_hat = 0, nothing seen, the ring empty."""
    return np.zeros(S_RING + 2 * max(int(parameters[P_ROLLBACK]), 1))


def require_supported(experiment: Any) -> None:
    """Raise ``ConfigError`` if the observer is on with an estimator it cannot feed: the
    steady-state filter (``estimator.kind: steady_state``) predicts with its fixed linear model,
    which cannot take the estimated force."""
    if experiment.controller.disturbance_observer and experiment.estimator.kind != "ekf":
        from ballbal.errors import ConfigError

        raise ConfigError(experiment.source, "controller.disturbance_observer",
                          "needs estimator.kind ekf: the steady-state filter predicts with its "
                          f"fixed linear model, which cannot take the estimated force (got "
                          f"{experiment.estimator.kind!r})")


def warm_up() -> None:
    """Load (or compile) the observer's compiled helpers, e.g. before a real-time loop."""
    prm = np.zeros(N_PARAMETERS)
    prm[P_ON], prm[P_ZETA_G], prm[P_ROLLBACK] = 1.0, 1.0, 1.0
    obs, model_prm = new_state(prm), np.zeros(10)
    observer_step(obs, prm, True, 0.0, 0.0, 0, model_prm)
    corrected_into(obs, prm, np.zeros(20), np.zeros(20))
    compensate_into(obs, prm, np.zeros(20), np.zeros(5), np.zeros(20), np.zeros(5))


@_jit
def observer_step(obs, prm, fused, nu_x, nu_y, maneuvers, model_prm):
    """One frame of the observer, after the estimator's step (a no-op when it is off).

    obs : the state (``new_state``), updated in place. prm : ``observer_parameters``.
    fused : the frame's ball measurement was fused; nu_x, nu_y : the estimator's innovation of
    it (m). maneuvers : the estimator's maneuver count after the step. model_prm : the
    estimator transition's parameter vector (``ModelParams.vector``, (10,)): its force entries
    (6, 7, N) become (m + I / r^2) a_hat, for the estimator's next step.
    """
    if prm[P_ON] == 0.0:
        return
    T = prm[P_PERIOD]
    for axis in range(2):  # c from the last measurement's frame to this one's
        obs[S_C + axis] += T * obs[S_C + 2 + axis]
        obs[S_DA + axis] = 0.0
    rollback = int(prm[P_ROLLBACK])
    if rollback > 0:  # a_hat at the start of this frame, for a rollback
        s = int(obs[S_NEXT])
        obs[S_RING + 2 * s] = obs[S_A]
        obs[S_RING + 2 * s + 1] = obs[S_A + 1]
        obs[S_NEXT] = (s + 1) % rollback
        obs[S_FILLED] = min(obs[S_FILLED] + 1.0, float(rollback))
    if maneuvers > obs[S_MANEUVERS]:  # the estimator re-fused: its gains were not k2
        obs[S_MANEUVERS] = maneuvers
        for i in range(4):
            obs[S_C + i] = 0.0
        if rollback > 0 and obs[S_FILLED] > 0:
            oldest = (int(obs[S_NEXT]) - int(obs[S_FILLED])) % rollback
            obs[S_DA] = obs[S_RING + 2 * oldest] - obs[S_A]
            obs[S_DA + 1] = obs[S_RING + 2 * oldest + 1] - obs[S_A + 1]
            obs[S_A] += obs[S_DA]
            obs[S_A + 1] += obs[S_DA + 1]
            obs[S_FILLED] = 0.0
        obs[S_FROZEN] = prm[P_FREEZE]
    elif obs[S_FROZEN] > 0:
        obs[S_FROZEN] -= 1.0
        for i in range(4):
            obs[S_C + i] = 0.0
    elif fused:
        nu3_x = nu_x - obs[S_C]
        nu3_y = nu_y - obs[S_C + 1]
        ax = obs[S_A] + prm[P_GAIN] * nu3_x
        ay = obs[S_A + 1] + prm[P_GAIN] * nu3_y
        norm = math.sqrt(ax * ax + ay * ay)
        if norm > prm[P_BOUND]:
            ax *= prm[P_BOUND] / norm
            ay *= prm[P_BOUND] / norm
        obs[S_DA] = ax - obs[S_A]
        obs[S_DA + 1] = ay - obs[S_A + 1]
        obs[S_A] = ax
        obs[S_A + 1] = ay
        obs[S_C] += prm[P_KP3] * nu3_x - prm[P_KP2] * nu_x
        obs[S_C + 1] += prm[P_KP3] * nu3_y - prm[P_KP2] * nu_y
        obs[S_C + 2] += prm[P_KV3] * nu3_x - prm[P_KV2] * nu_x
        obs[S_C + 3] += prm[P_KV3] * nu3_y - prm[P_KV2] * nu_y
    model_prm[6] = prm[P_MASS] * obs[S_A]
    model_prm[7] = prm[P_MASS] * obs[S_A + 1]


@_jit
def corrected_into(obs, prm, x, out):
    """out (n,) <- the estimator's present estimate x (n,) with the ball's position and velocity
    those of the 3-state filter: c carried over the ball delay d frames (dT s) to the present,
    and the change of a_hat of this frame over them (the estimator predicted them with the
    a_hat before it); a plain copy when the observer is off."""
    out[:] = x
    if prm[P_ON] == 0.0:
        return
    h = prm[P_DELAY] * prm[P_PERIOD]
    for axis in range(2):
        cv = obs[S_C + 2 + axis] + obs[S_DA + axis] * h
        out[_BALL_POS + axis] += obs[S_C + axis] + obs[S_C + 2 + axis] * h \
            + 0.5 * obs[S_DA + axis] * h * h
        out[_BALL_VEL + axis] += cv


@_jit
def compensate_into(obs, prm, x_ref, r, x_out, r_out):
    """x_out (n,), r_out (5,) <- the reference state x_ref and plate pose r with the
    compensation tilt of a_hat added to their alpha_x, alpha_y entries; plain copies when the
    observer is off."""
    x_out[:] = x_ref
    r_out[:] = r
    if prm[P_ON] == 0.0:
        return
    alpha_x, alpha_y = compensation_tilt(obs[S_A], obs[S_A + 1], prm[P_ZETA_G])
    x_out[_ALPHA_X] += alpha_x
    x_out[_ALPHA_Y] += alpha_y
    r_out[_ALPHA_X] += alpha_x
    r_out[_ALPHA_Y] += alpha_y


class DisturbanceObserver:
    """The observer for a Python loop (the rig's): the same compiled helpers as the simulation.

    Parameters
    ----------
    experiment : the validated experiment (``controller.disturbance_observer`` on or off).
    period : the frame period (s).
    """

    def __init__(self, experiment: Any, period: float) -> None:
        self.parameters = observer_parameters(experiment, period)
        self.state = new_state(self.parameters)

    @property
    def on(self) -> bool:
        return bool(self.parameters[P_ON])

    @property
    def gain(self) -> float:
        """k_a (1/s^2)."""
        return float(self.parameters[P_GAIN])

    @property
    def acceleration(self) -> np.ndarray:
        """a_hat (2,) in P, m/s^2 (a copy)."""
        return self.state[S_A:S_A + 2].copy()

    def step(self, fused: bool, innovation: np.ndarray, maneuvers: int,
             model_prm: np.ndarray) -> None:
        """One frame after the estimator's: see :func:`observer_step`; ``innovation`` (2,) is
        read only when ``fused``."""
        nu_x, nu_y = (float(innovation[0]), float(innovation[1])) if fused else (0.0, 0.0)
        observer_step(self.state, self.parameters, bool(fused), nu_x, nu_y, int(maneuvers),
                      model_prm)

    def estimator_restarted(self) -> None:
        """A new estimator counts its maneuvers from 0 and starts from its own estimate (c = 0);
        a_hat (a property of the plate) stays."""
        self.state[S_MANEUVERS] = 0.0
        self.state[S_FROZEN] = 0.0
        self.state[S_FILLED] = 0.0
        self.forget_correction()

    def forget_correction(self) -> None:
        """c = 0: the estimator's ball as it is (while the observer does not learn, its second
        stage would only predict, and drift)."""
        self.state[S_C:S_C + 4] = 0.0
        self.state[S_DA:S_DA + 2] = 0.0

    def corrected(self, x: np.ndarray) -> np.ndarray:
        """The estimate x (n,) with the 3-state filter's ball (a new array)."""
        out = np.empty(len(x))
        corrected_into(self.state, self.parameters, np.ascontiguousarray(x, dtype=float), out)
        return out

    def compensated(self, x_ref: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_ref, r) with the compensation tilt added (new arrays)."""
        x_out, r_out = np.empty(len(x_ref)), np.empty(5)
        compensate_into(self.state, self.parameters, np.ascontiguousarray(x_ref, dtype=float),
                        np.ascontiguousarray(r, dtype=float), x_out, r_out)
        return x_out, r_out
