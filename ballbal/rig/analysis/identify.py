"""The robot's inner loop identified from a run: per axis three real poles and a delay.

The model's robot (:mod:`ballbal.model.robot`, thesis eq. 2.4-2.8) is per axis the integrator
chain ``dddq = -k_0 (q - r) - k_1 dq - k_2 ddq`` with three closed-loop poles. The thesis
identified its KUKA's Cartesian dynamics from commanded and measured poses; :func:`identify`
does the same from a run directory of ``ballbal run``: per axis (x_P, y_P, z_P, alpha_x,
alpha_y) the poles p_1 <= p_2 <= p_3 < 0 (rad/s; a repeated pole allowed), a pure command ->
pose delay tau >= 0 (s) and a static offset (m or rad) by simulating the model's response to
the recorded command and least squares on the measured pose (``scipy.optimize.least_squares``).

What a run records, and what is used
------------------------------------
- ``fri.csv`` (:mod:`ballbal.rig.runtime.fri_tap`): one row per FRI answer, 2 ms apart, with the
  ``cartPos`` sent -- the command the KRC really received, after the FRI session's shaping by
  the Cartesian limits (which turns a step of the loop's target into an acceleration-limited
  ramp of tens of milliseconds), also in a ``--shadow`` run (where the session mirrors the
  KRC's own command). It holds no measured pose.
- the step journal, ``journal.parquet`` or ``journal.csv`` (:mod:`ballbal.rig.runtime.journal`):
  one row per control step, 20 ms apart, with the measured pose ``msr_*`` of the newest FRI
  packet at the step's time ``t``, and the loop's target ``cmd_*`` (handed to the session at
  ``t_command``).

So the command comes from ``fri.csv`` (``source="fri"``, the default: the command the KRC
followed, the best excitation and the KRC's own time base), and the measured pose from the
journal, each sample placed at the FRI cycle of the packet it came from: the newest row of
``fri.csv`` sent at or before the journal's ``t`` (the FRI process publishes a packet's
feedback right after answering it; a step that read the feedback in the microseconds between
the answer and its publication is placed one cycle late, which only adds noise). The FRI
cycles are put on a regular grid (:func:`fri_grid`: the period and phase fitted to the receive
times, so the host's wake-up jitter does not move a command by a cycle); a missed answer holds
the previous command, as the KRC does. ``source="journal"`` takes the loop's target instead
(from the FRI cycle that carried it on; before the first, the FRI's command): what the model's
input ``r`` is in ``simulate``, so the fit then lumps the session's shaping (acceleration and
velocity bounds, not linear) into the poles and the delay. Only the steps where the loop
commanded count, so a shadow run has none.

The fit
-------
Per axis the command is simulated exactly on the grid of period h (zero-order hold) with the
delay tau = m h + f, 0 <= f < h: the input of cycle i acts over its last h - f, the one before
over its first f (the modified z-transform), so tau is a continuous parameter; the model is
one third-order recursion run by ``scipy.signal.lfilter``. Parameters: c = -p_3 > 0 and the
gaps p_3 - p_2 >= 0, p_2 - p_1 >= 0 of the patterns with a repeated pole (bounds: a repeated
pole is an active bound, not a singular point), tau in [0, ``max_delay``]; the offset is the
residuals' mean. Three distinct poles are searched as the gains k_0, k_1, k_2 instead: the
poles' valley is flat and curved, and searched as poles the fit stopped up to 6 % off the
optimum, while the gains converge in a few steps from anywhere. The robot is taken at rest at
the first command (a run starts with the plate held still).

Three poles near each other are weakly determined by a response sampled at 50 Hz: splitting a
repeated pole changes the response at second order only, so with the simulated KRC's 0.03 mm
of noise a double pole at -20 and a single one at -26 fit 60 s of random 5 cm steps as well as
-23.6, -23.6, -18.6 (in two of three noise draws) -- two sets of nearly the same gains
(s^3 + 66 s^2 + 1440 s + 10400 against 65.8, 1435, 10359), so nearly the same model. Hence
every pole pattern (:data:`STRUCTURES`: triple, double slow, double fast, distinct) is fitted
and the simplest one the data support is taken (the smallest BIC); and the confidence is
judged on the gains, which parametrise the response smoothly whatever the pattern: their
covariance from the Jacobian at the optimum (residuals taken as white, the measurement noise
of samples 20 ms apart; model errors make it optimistic) gives the standard errors of the
gains and the delay, and, through the roots of gains drawn from it, the poles' uncertainty
(large at a repeated pole, which only a pattern's prior pins down) -- or, where larger, the
spread of the poles over the patterns that fit as well (:data:`EQUIVALENT_CHI2`: the example
above, where the linearisation in the gains is still too narrow); plus the share of the
measured pose's variance the model explains.

An axis whose command moved less than ``min_motion`` (1 mm, 2 mrad peak to peak) is not
excited: it keeps the experiment's poles. One whose gains' standard errors exceed 5 % of them,
or whose model explains less than 90 % of the variance, is reported as poorly determined and
keeps them too.

Pure apart from :func:`read_run`, the thin reader of the two CSV files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal
from threadpoolctl import threadpool_limits

from ballbal.errors import UserError
from ballbal.model import robot
from ballbal.model.plant import discretize
from ballbal.model.state import ACCEL, N_AXES, POSE, POSE_NAMES, RATE, unit
from ballbal.robot import limits as lim

#: Where the command comes from: the FRI answers (``fri.csv``) or the loop's target (journal).
COMMAND_SOURCES = ("fri", "journal")
#: Peak-to-peak command below which an axis counts as not excited: m for positions, rad for
#: angles.
MIN_MOTION = {"m": 1e-3, "rad": 2e-3}
#: An axis whose gains k_0, k_1, k_2 have a standard error above this share of them is poorly
#: determined.
MAX_GAIN_STD = 0.05
#: The model must explain at least this share of the measured pose's variance.
MIN_EXPLAINED = 0.90
#: Other pole patterns whose sum of squares exceeds the best one's by less than this many
#: residual variances (chi-square, 1 degree of freedom, 95 %) fit as well: how far their
#: poles lie from the best one's counts as uncertainty.
EQUIVALENT_CHI2 = 4.0
#: Fewer measured samples than this cannot identify an axis.
MIN_SAMPLES = 50
#: Upper bound on the fitted pole magnitudes, rad/s (far above what 50 Hz samples resolve).
MAX_POLE = 2000.0
FRI_NAME = "fri.csv"
_CART_COLUMNS = tuple(f"cart_{r}{c}" for r in range(3) for c in range(4))
#: The robot states of axis 0 (pose, rate, acceleration) in the 15 robot states.
_AXIS_STATES = np.array([POSE.start, RATE.start, ACCEL.start])


@dataclass(frozen=True)
class PoseRecord:
    """Commanded and measured poses of a run on the FRI cycle grid ``t0 + i period``.

    Attributes
    ----------
    t0 : time of grid cycle 0 on the run's clock, s.
    period : the FRI cycle h, s.
    command : (n, 5) the pose commanded over cycle i, [t0 + i h, t0 + (i + 1) h), m and rad.
    sample_index : (m,) int, the grid cycle of each measured pose (ascending, in [0, n)).
    measured : (m, 5) the measured pose at ``t0 + sample_index h``, m and rad.
    source : where the command came from, one of :data:`COMMAND_SOURCES`.
    """

    t0: float
    period: float
    command: np.ndarray
    sample_index: np.ndarray
    measured: np.ndarray
    source: str = "fri"

    @property
    def duration(self) -> float:
        """Length of the commanded record, s."""
        return len(self.command) * self.period

    @property
    def sample_time(self) -> np.ndarray:
        """(m,) times of the measured poses on the run's clock, s."""
        return self.t0 + self.sample_index * self.period

    @property
    def command_time(self) -> np.ndarray:
        """(n,) start times of the grid cycles, s."""
        return self.t0 + np.arange(len(self.command)) * self.period


@dataclass(frozen=True)
class AxisFit:
    """The identification of one axis (NaN where not fitted: an axis that was not excited).

    Attributes
    ----------
    axis : its name (``x_P`` ... ``alpha_y``).
    identified : the fit determined the model (else ``poles`` are the experiment's).
    reason : why not identified ("" when identified).
    poles : (3,) p_1 <= p_2 <= p_3 < 0, rad/s: the fitted ones, or the experiment's.
    poles_std : (3,) the fitted poles' uncertainty, rad/s: the RMS distance of the roots of
        gains drawn from their covariance (no pattern assumed), or, where larger, how far the
        poles of other patterns that fit as well lie (:data:`EQUIVALENT_CHI2`).
    delay, delay_std : command -> pose delay and its standard error, s.
    offset : measured minus modelled pose at rest, m or rad.
    rms : RMS of the fit's residuals, m or rad.
    explained : share of the measured pose's variance the model explains.
    motion : peak-to-peak of the command, m or rad.
    fitted_poles : (3,) what the fit found, also when it was not trusted, rad/s.
    structure : the pole pattern taken (a key of :data:`STRUCTURES`; "" if not fitted).
    gains, gains_std : (3,) ``[k_0, k_1, k_2]`` of the fitted poles and their standard
        errors (1/s^3, 1/s^2, 1/s): what the model's response depends on.
    """

    axis: str
    identified: bool
    reason: str
    poles: np.ndarray
    poles_std: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    delay: float = math.nan
    delay_std: float = math.nan
    offset: float = math.nan
    rms: float = math.nan
    explained: float = math.nan
    motion: float = math.nan
    fitted_poles: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    structure: str = ""
    gains: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    gains_std: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    @property
    def unit(self) -> str:
        """The unit of the axis' pose: m or rad."""
        return unit(self.axis)

    @property
    def fitted(self) -> bool:
        """A fit ran (the axis was excited)."""
        return bool(np.isfinite(self.fitted_poles).all())

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (NaN as None); times in s, poles in rad/s, pose values in ``unit``."""
        def clean(value: Any) -> Any:
            if isinstance(value, np.ndarray):
                return [clean(v) for v in value.tolist()]
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value

        names = ("identified", "reason", "poles", "poles_std", "delay", "delay_std", "offset",
                 "rms", "explained", "motion", "fitted_poles", "structure", "gains",
                 "gains_std")
        return {"axis": self.axis, "unit": self.unit,
                **{name: clean(getattr(self, name)) for name in names}}


@dataclass(frozen=True)
class Identification:
    """All five axes (in ``POSE_NAMES`` order) and what they were identified from."""

    axes: tuple[AxisFit, ...]
    period: float
    duration: float
    samples: int
    source: str

    @property
    def poles(self) -> np.ndarray:
        """(5, 3) poles per axis, rad/s: identified, else the experiment's."""
        return np.stack([fit.poles for fit in self.axes])

    @property
    def axis_poles(self) -> dict[str, tuple[float, float, float]]:
        """The identified axes' poles, rad/s, as the experiment's ``robot.axis_poles``."""
        return {fit.axis: tuple(float(p) for p in fit.poles) for fit in self.axes
                if fit.identified}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"command_source": self.source, "fri_period_s": self.period,
                "duration_s": self.duration, "samples": self.samples,
                "axes": [fit.to_dict() for fit in self.axes]}


# -- the record --------------------------------------------------------------------------------

def fri_grid(t_recv: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The FRI cycle of each answer: its receive times put on a regular grid.

    Consecutive receive times give each answer's cycle count (missed answers skip cycles), a
    least-squares line through (count, time) the period and phase, and the cycle of each answer
    is its time's nearest grid instant (so a packet received late by less than half a cycle
    keeps its cycle); where two answers fall on one cycle the later is kept.

    Parameters
    ----------
    t_recv : (k,) receive times, ascending, s (k >= 2).

    Returns
    -------
    index : (k,) int grid cycle of each answer (non-decreasing from 0; -1 for a dropped
        duplicate), t0 : time of cycle 0, s, period : the cycle, s.
    """
    t = np.asarray(t_recv, dtype=float)
    if t.ndim != 1 or len(t) < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError("receive times must be >= 2 finite ascending values")
    steps = np.diff(t)
    h0 = float(np.median(steps))
    if not h0 > 0:
        raise ValueError("receive times must advance")
    counts = np.concatenate([[0], np.cumsum(np.maximum(1, np.rint(steps / h0)))])
    period, t0 = np.polyfit(counts, t, 1)
    for _ in range(2):  # refine on the rounded cycles (a late packet no longer shifts the rest)
        counts = np.rint((t - t0) / period)
        period, t0 = np.polyfit(counts, t, 1)
    index = np.rint((t - t0) / period).astype(np.int64)
    index -= index[0]
    t0 = float(t0 + (np.rint((t[0] - t0) / period)) * period)
    duplicate = np.concatenate([index[:-1] >= index[1:], [False]])  # keep the later
    index[duplicate] = -1
    return index, t0, float(period)


def poses_from_frames(frames: np.ndarray) -> np.ndarray:
    """(k, 5) plate poses of (k, 3, 4) or (k, 12) frames (row-major ``cartPos``)."""
    frames = np.asarray(frames, dtype=float).reshape(-1, 3, 4)
    return np.array([lim.pose_from_frame(frame) for frame in frames]).reshape(-1, N_AXES)


def _hold(index: np.ndarray, values: np.ndarray, n: int, before: np.ndarray) -> np.ndarray:
    """(n, 5) ``values`` (k, 5) placed at grid cycles ``index`` (k,), held between them;
    ``before`` (5,) before the first."""
    out = np.empty((n, N_AXES))
    source = np.searchsorted(index, np.arange(n), side="right") - 1
    out[:] = before
    known = source >= 0
    out[known] = values[source[known]]
    return out


def pose_record(t_recv: np.ndarray, t_send: np.ndarray, cart: np.ndarray, t_step: np.ndarray,
                msr: np.ndarray, *, source: str = "fri", t_command: np.ndarray | None = None,
                target: np.ndarray | None = None, commanding: np.ndarray | None = None
                ) -> PoseRecord:
    """A run's commanded and measured poses on the FRI grid (see the module docstring).

    Parameters
    ----------
    t_recv, t_send : (k,) receive and send time of each FRI answer, s (``fri.csv``).
    cart : (k, 12) or (k, 3, 4) the ``cartPos`` sent, m.
    t_step : (j,) the control steps' times, s (journal ``t``).
    msr : (j, 5) measured pose at each step, m and rad (NaN rows are dropped).
    source : ``fri`` (command = ``cart``) or ``journal`` (command = ``target``).
    t_command : (j,) when each step handed its target to the FRI session, s (``journal``).
    target : (j, 5) the loop's target per step, m and rad (``journal``).
    commanding : (j,) bool, the KRC was commanded at the step (``journal``; default all).

    Raises
    ------
    ValueError : a record that cannot be identified from (too short, nothing measured).
    """
    if source not in COMMAND_SOURCES:
        raise ValueError(f"command source {source!r}; allowed: {', '.join(COMMAND_SOURCES)}")
    t_recv, t_send = np.asarray(t_recv, float), np.asarray(t_send, float)
    cart = np.asarray(cart, float).reshape(-1, 12)
    keep = np.isfinite(t_recv) & np.isfinite(t_send) & np.isfinite(cart).all(axis=1)
    order = np.argsort(t_recv[keep], kind="stable")
    t_recv, t_send = t_recv[keep][order], t_send[keep][order]
    commanded = poses_from_frames(cart[keep][order])
    if len(t_recv) < 2:
        raise ValueError("fewer than 2 FRI answers")
    index, t0, period = fri_grid(t_recv)
    valid = index >= 0
    n = int(index[valid][-1]) + 1
    command = _hold(index[valid], commanded[valid], n, commanded[0])
    if source == "journal":  # the loop's targets from their first, the FRI's command before
        if t_command is None or target is None:
            raise ValueError("the journal source needs t_command and target")
        target = np.asarray(target, float)
        use = np.isfinite(np.asarray(t_command, float)) & np.isfinite(target).all(axis=1)
        if commanding is not None:
            use &= np.asarray(commanding, bool)
        # a target rides on the answer to the first packet received after it was handed over
        row = np.searchsorted(t_recv, np.asarray(t_command, float)[use], side="left")
        inside = row < len(t_recv)
        if not inside.any():
            raise ValueError("no step commanded the robot within the FRI record (a shadow run?)")
        cycles = np.rint((t_recv[row[inside]] - t0) / period).astype(np.int64)
        first = int(cycles[0])
        command[first:] = _hold(cycles, target[use][inside], n,
                                np.full(N_AXES, np.nan))[first:]
    t_step, msr = np.asarray(t_step, float), np.asarray(msr, float)
    good = np.isfinite(t_step) & np.isfinite(msr).all(axis=1)
    t_step, msr = t_step[good], msr[good]
    # the newest answer sent by the step's time carried the packet the step read
    row = np.searchsorted(t_send, t_step, side="right") - 1
    inside = row >= 0
    cycles = np.rint((t_recv[row[inside]] - t0) / period).astype(np.int64)
    measured = msr[inside]
    order = np.argsort(cycles, kind="stable")
    if len(cycles) < MIN_SAMPLES:
        raise ValueError(f"{len(cycles)} measured poses within the FRI record; "
                         f"at least {MIN_SAMPLES} needed")
    return PoseRecord(t0, period, command, cycles[order], measured[order], source)


def read_run(directory: str | Path, source: str = "fri") -> PoseRecord:
    """Read ``fri.csv`` and the step journal (``journal.parquet`` if the run wrote one, else
    ``journal.csv``: ``journal.find_journal``) of a run directory into a :class:`PoseRecord`.

    Raises
    ------
    UserError : a missing directory or file, missing columns, a record too short.
    """
    from ballbal.rig.runtime.journal import JOURNAL_NAME, find_journal, read_journal

    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"{directory}: no such run directory")
    fri_path = directory / FRI_NAME
    journal_path = find_journal(directory) or directory / JOURNAL_NAME
    frames = {}
    for name, path, columns in ((FRI_NAME, fri_path, ("t_recv", "t_send") + _CART_COLUMNS),
                                (JOURNAL_NAME, journal_path, ("t", "t_command", "commanding")
                                 + tuple(f"{kind}_{n}" for kind in ("cmd", "msr")
                                         for n in POSE_NAMES))):
        if not path.exists():
            raise UserError(f"{path}: no such file (identify needs {FRI_NAME} and "
                            f"{JOURNAL_NAME} of `ballbal run`)")
        try:
            frame = read_journal(path)
        except (OSError, ValueError, UnicodeDecodeError) as error:
            raise UserError(f"{path}: cannot read: {error}") from None
        missing = [c for c in columns if c not in frame.columns]
        if missing:
            raise UserError(f"{path}: missing columns {', '.join(missing)}; expected the "
                            f"format of `ballbal run`")
        frames[name] = frame
    fri, steps = frames[FRI_NAME], frames[JOURNAL_NAME]

    def numbers(frame: Any, columns: Any, path: Path) -> np.ndarray:
        try:
            return frame[list(columns)].to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise UserError(f"{path}: non-numeric values in {', '.join(columns)}") from None

    times = numbers(fri, ("t_recv", "t_send"), fri_path)
    try:
        return pose_record(
            times[:, 0], times[:, 1], numbers(fri, _CART_COLUMNS, fri_path),
            numbers(steps, ("t",), journal_path)[:, 0],
            numbers(steps, [f"msr_{n}" for n in POSE_NAMES], journal_path), source=source,
            t_command=numbers(steps, ("t_command",), journal_path)[:, 0],
            target=numbers(steps, [f"cmd_{n}" for n in POSE_NAMES], journal_path),
            commanding=numbers(steps, ("commanding",), journal_path)[:, 0] > 0)
    except ValueError as error:
        raise UserError(f"{directory}: {error}") from None


# -- the model ---------------------------------------------------------------------------------

def axis_matrices(axis_gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (3, 3), B (3,)) of one axis' inner loop, state [q, dq, ddq], input r, for its gains
    ``[k_0, k_1, k_2]`` (the block of :func:`ballbal.model.robot.inner_loop_matrices`)."""
    a, b = robot.inner_loop_matrices(np.broadcast_to(np.asarray(axis_gains, float), (N_AXES, 3)))
    return a[np.ix_(_AXIS_STATES, _AXIS_STATES)], b[_AXIS_STATES, 0]


def _characteristic(phi: np.ndarray) -> np.ndarray:
    """(4,) ``det(zI - phi) = z^3 + a_1 z^2 + a_2 z + a_3`` of a (3, 3) matrix, from traces
    (exact also for a repeated eigenvalue, where computed eigenvalues are not)."""
    trace = np.trace(phi)
    return np.array([1.0, -trace, 0.5 * (trace ** 2 - np.trace(phi @ phi)),
                     -np.linalg.det(phi)])


def _transfer_numerator(phi: np.ndarray, gamma: np.ndarray, den: np.ndarray) -> np.ndarray:
    """(4,) numerator of the pose's transfer function ``e_1 (zI - phi)^-1 gamma`` in powers
    of z^-1, for phi (3, 3), gamma (3,) and phi's characteristic polynomial ``den`` (4,)
    (Faddeev-LeVerrier: adj(zI - phi) = z^2 I + z (phi + a_1 I) + phi^2 + a_1 phi + a_2 I)."""
    v1 = phi @ gamma + den[1] * gamma
    v2 = phi @ v1 + den[2] * gamma
    return np.array([0.0, gamma[0], v1[0], v2[0]])


def gain_response(command: np.ndarray, axis_gains: np.ndarray, delay: float,
                  period: float) -> np.ndarray:
    """Pose of one axis at the grid instants, driven by its command held per cycle, delayed.

    The robot is at rest at ``command[0]`` before the record (and the command was
    ``command[0]`` before it). Exact for the zero-order hold of each cycle and any delay >= 0
    (the modified z-transform: with tau = m h + f, the command of cycle i - m acts over the
    last h - f of cycle i, that of i - m - 1 over its first f).

    Parameters
    ----------
    command : (n,) commanded pose per cycle, m or rad.
    axis_gains : (3,) ``[k_0, k_1, k_2]`` of the axis (1/s^3, 1/s^2, 1/s).
    delay : command -> pose delay tau >= 0, s.
    period : the cycle h, s.

    Returns
    -------
    (n,) the pose at ``t0 + i h``, i = 0 .. n - 1 (sample i has seen the commands of cycles
    before i only).
    """
    command = np.asarray(command, dtype=float)
    whole, fraction = divmod(max(float(delay), 0.0), period)
    if period - fraction < 1e-12 * period:  # divmod's float edge: a whole cycle
        whole, fraction = whole + 1, 0.0
    a, b = axis_matrices(axis_gains)
    phi_rest, gamma_rest = discretize(a, b[:, None], period - fraction)
    phi_first, gamma_first = discretize(a, b[:, None], fraction)
    phi = phi_rest @ phi_first
    den = _characteristic(phi)
    # x_{i+1} = phi x_i + gamma_0 w_i + gamma_1 w_{i-1}, pose_i = x_i[0]
    numerator = (np.concatenate([_transfer_numerator(phi, gamma_rest[:, 0], den), [0.0]])
                 + np.concatenate([[0.0], _transfer_numerator(phi, phi_rest @ gamma_first[:, 0],
                                                              den)]))
    shift = int(whole)
    w = np.zeros(len(command))
    if shift < len(command):
        w[shift:] = command[:len(command) - shift] - command[0]
    return command[0] + scipy.signal.lfilter(numerator, den, w)


def axis_response(command: np.ndarray, poles: np.ndarray, delay: float,
                  period: float) -> np.ndarray:
    """:func:`gain_response` for the axis' three poles (3,), rad/s (real, negative)."""
    return gain_response(command, robot.axis_gains(np.asarray(poles, dtype=float)), delay,
                         period)


#: The pole structures tried, simplest first, and which of the gaps [p_3 - p_2, p_2 - p_1]
#: each leaves free (the others are 0): the simplest the data support is taken (BIC). Three
#: distinct poles are searched as gains (:func:`_fit_gains`).
STRUCTURES = {"p1 = p2 = p3": (), "p1 < p2 = p3": (2,), "p1 = p2 < p3": (1,),
              "p1 < p2 < p3": (1, 2)}
#: d poles / d [c, p_3 - p_2, p_2 - p_1]
_POLE_JACOBIAN = np.array([[-1.0, -1.0, -1.0], [-1.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])
#: Draws of the gains whose roots give the poles' uncertainty (a fixed seed: reproducible).
POLE_DRAWS = 400


def _poles(theta: np.ndarray) -> np.ndarray:
    """(3,) p_1 <= p_2 <= p_3 from theta = [c, p_3 - p_2, p_2 - p_1, ...] (c = -p_3)."""
    return _POLE_JACOBIAN @ theta[:3]


def _centred(r: np.ndarray) -> np.ndarray:
    """Residuals less their mean: the offset, a linear parameter, eliminated."""
    return r - r.mean()


@dataclass(frozen=True)
class _Fit:
    """One structure's least-squares fit: theta = [c, gap_high, gap_low, delay] (4,), its
    free entries and the (centred) residuals (m,)."""

    structure: str
    theta: np.ndarray
    free: list[int]
    residuals: np.ndarray
    success: bool

    @property
    def ssr(self) -> float:
        return float(self.residuals @ self.residuals)

    def bic(self) -> float:
        """Bayesian information criterion (Gaussian residuals; the offset counts too)."""
        m = len(self.residuals)
        return m * math.log(max(self.ssr, 1e-300) / m) + (len(self.free) + 1) * math.log(m)


def _fit(structure: str, start: np.ndarray, command: np.ndarray, sample_index: np.ndarray,
         measured: np.ndarray, period: float, max_delay: float) -> _Fit:
    """Least squares of one pole structure from ``start`` [c, gap_high, gap_low, delay]; the
    offset is eliminated (the residuals' mean), so it is not a parameter of the search."""
    free = [0, *STRUCTURES[structure], 3]
    theta = np.asarray(start, dtype=float).copy()
    theta[[g for g in (1, 2) if g not in free]] = 0.0
    for g in STRUCTURES[structure]:  # off the bound, so that the gap can move either way
        theta[g] = max(theta[g], 0.1 * theta[0])

    def residuals(x: np.ndarray) -> np.ndarray:
        full = theta.copy()
        full[free] = x
        return _centred(axis_response(command, _poles(full), full[3], period)[sample_index]
                        - measured)

    lower = np.array([0.1, 0.0, 0.0, 0.0])[free]
    upper = np.array([MAX_POLE, MAX_POLE, MAX_POLE, max_delay])[free]
    result = scipy.optimize.least_squares(residuals, np.clip(theta[free], lower, upper),
                                          bounds=(lower, upper), x_scale="jac")
    theta[free] = result.x
    return _Fit(structure, theta, free, result.fun, bool(result.success))


def _fit_gains(start: np.ndarray, command: np.ndarray, sample_index: np.ndarray,
               measured: np.ndarray, period: float, max_delay: float) -> _Fit | None:
    """Three distinct poles, fitted as the gains [k_0, k_1, k_2] and the delay from ``start``
    (4,): a smooth, well-conditioned search where the poles' valley is flat and curved; None
    if the roots come out complex or unstable (then a repeated pole, a bound of the real
    poles, is the best real answer, and the double patterns have it)."""
    worst = np.full(len(measured), 10.0 * (np.ptp(measured) + 1.0))

    def residuals(x: np.ndarray) -> np.ndarray:
        r = _centred(gain_response(command, x[:3], x[3], period)[sample_index] - measured)
        return r if np.all(np.isfinite(r)) else worst  # gains of an unstable loop

    lower, upper = np.zeros(4), np.array([np.inf, np.inf, np.inf, max_delay])
    try:
        result = scipy.optimize.least_squares(residuals, np.clip(start, lower, upper),
                                              bounds=(lower, upper), x_scale="jac")
    except ValueError:  # the search left the stable gains for good
        return None
    k0, k1, k2, delay = result.x
    roots = np.roots([1.0, k2, k1, k0])
    if np.any(np.abs(roots.imag) > 1e-9 * np.abs(roots)) or np.any(roots.real >= 0):
        return None
    p = np.sort(roots.real)
    return _Fit("p1 < p2 < p3", np.array([-p[2], p[2] - p[1], p[1] - p[0], delay]),
                [0, 1, 2, 3], result.fun, bool(result.success))


def _fit_structures(command: np.ndarray, sample_index: np.ndarray, measured: np.ndarray,
                    period: float, prior: np.ndarray, max_delay: float) -> list[_Fit]:
    """The fits of the structures of :data:`STRUCTURES`: the triple pole from the prior's
    mean and the best delay of a scan; three distinct poles from it (:func:`_fit_gains`,
    where its roots are real); each double pattern from the triple and from the distinct
    poles, the better kept."""
    def spread(c: float, delay: float) -> float:
        r = axis_response(command, np.full(3, -c), delay, period)[sample_index] - measured
        return float(np.var(r))

    c0 = float(max(-np.mean(prior), 1.0))
    delays = np.linspace(0.0, max_delay, 11)
    delay0 = float(delays[np.argmin([spread(c0, d) for d in delays])])
    data = (command, sample_index, measured, period, max_delay)
    triple = _fit("p1 = p2 = p3", np.array([c0, 0.0, 0.0, delay0]), *data)
    distinct = _fit_gains(np.array([*robot.axis_gains(_poles(triple.theta)), triple.theta[3]]),
                          *data)
    fits = [triple] + ([distinct] if distinct is not None else [])
    for structure in ("p1 < p2 = p3", "p1 = p2 < p3"):
        fits.append(min((_fit(structure, start.theta, *data) for start in fits[:2]),
                        key=lambda fit: fit.ssr))
    return fits


def _gain_covariance(command: np.ndarray, sample_index: np.ndarray, measured: np.ndarray,
                     period: float, gains: np.ndarray, delay: float, max_delay: float
                     ) -> np.ndarray:
    """(4, 4) covariance of [k_0, k_1, k_2, delay] at a fit, from the Jacobian of the centred
    residuals (forward differences, backward at the delay's upper bound) and their variance.

    The gains parametrise the response smoothly whatever the poles' pattern, so this
    linearisation holds where the poles' own does not (at a repeated pole)."""
    theta = np.array([*gains, delay])

    def residuals(t: np.ndarray) -> np.ndarray:
        return _centred(gain_response(command, t[:3], t[3], period)[sample_index] - measured)

    r0 = residuals(theta)
    jacobian = np.empty((len(r0), 4))
    for j in range(4):
        step = 1e-6 * abs(theta[j]) if j < 3 else 1e-6 * period
        if j == 3 and theta[3] + step > max_delay:
            step = -step
        shifted = theta.copy()
        shifted[j] += step
        jacobian[:, j] = (residuals(shifted) - r0) / step
    sigma2 = float(r0 @ r0) / max(len(r0) - 5, 1)
    return sigma2 * np.linalg.pinv(jacobian.T @ jacobian)


def _pole_uncertainty(gains: np.ndarray, covariance: np.ndarray, poles: np.ndarray
                      ) -> np.ndarray:
    """(3,) RMS distance (rad/s) of the sorted roots of :data:`POLE_DRAWS` gains drawn from
    N(gains (3,), covariance (3, 3)) from the poles (3,): the poles' uncertainty without
    assuming their pattern (near a repeated pole, a small error of the gains moves the roots
    by its square or cube root, and may make them complex)."""
    draws = np.random.default_rng(0).multivariate_normal(gains, covariance, POLE_DRAWS,
                                                         method="eigh")
    companion = np.zeros((POLE_DRAWS, 3, 3))
    companion[:, 0, :] = -draws[:, ::-1]  # s^3 + k_2 s^2 + k_1 s + k_0
    companion[:, 1, 0] = companion[:, 2, 1] = 1.0
    roots = np.linalg.eigvals(companion)
    roots = np.take_along_axis(roots, np.argsort(roots.real, axis=1), axis=1)
    return np.sqrt(np.mean(np.abs(roots - poles) ** 2, axis=0))


def identify_axis(name: str, command: np.ndarray, sample_index: np.ndarray,
                  measured: np.ndarray, period: float, prior: np.ndarray, *,
                  max_delay: float = 0.1, min_motion: float | None = None) -> AxisFit:
    """Fit one axis' poles, delay and offset (see the module docstring).

    Every structure of :data:`STRUCTURES` is fitted and the one with the smallest BIC taken;
    the uncertainties come from the gains' covariance at that fit.

    Parameters
    ----------
    name : the axis (for the report and its unit).
    command : (n,) commanded pose per FRI cycle, m or rad.
    sample_index : (m,) grid cycles of the measured poses.
    measured : (m,) measured pose, m or rad.
    period : the FRI cycle, s.
    prior : (3,) the experiment's poles (real), rad/s: the start of the fit, and the answer
        when the axis is not excited or poorly determined.
    max_delay : upper bound on the delay, s.
    min_motion : peak-to-peak command below which the axis is not excited (default
        :data:`MIN_MOTION` by unit).
    """
    command = np.asarray(command, dtype=float)
    sample_index = np.asarray(sample_index, dtype=np.int64)
    measured = np.asarray(measured, dtype=float)
    kept = np.sort(np.asarray(prior, dtype=float))
    axis_unit = unit(name)
    motion = float(np.ptp(command)) if len(command) else 0.0
    threshold = MIN_MOTION[axis_unit] if min_motion is None else min_motion
    if motion < threshold:
        shown = "mm" if axis_unit == "m" else "mrad"
        return AxisFit(name, False, f"not excited: the command moved {1e3 * motion:.2f} "
                       f"{shown} peak to peak (< {1e3 * threshold:g} {shown})", kept,
                       motion=motion)
    fits = _fit_structures(command, sample_index, measured, period, kept, max_delay)
    best = min(fits, key=_Fit.bic)
    poles, delay = _poles(best.theta), float(best.theta[3])
    gains = robot.axis_gains(poles)
    covariance = _gain_covariance(command, sample_index, measured, period, gains, delay,
                                  max_delay)
    gains_std = np.sqrt(np.maximum(np.diag(covariance)[:3], 0.0))
    m = len(best.residuals)
    sigma2 = best.ssr / max(m - len(best.free) - 1, 1)
    spread = np.ptp([_poles(f.theta) for f in fits
                     if f.ssr - best.ssr <= EQUIVALENT_CHI2 * sigma2], axis=0)
    poles_std = np.maximum(_pole_uncertainty(gains, covariance[:3, :3], poles), spread)
    variance = float(np.var(measured))
    explained = 1.0 - best.ssr / m / variance if variance > 0 else math.nan
    relative = float(np.max(gains_std / gains))
    identified = bool(best.success and relative <= MAX_GAIN_STD and explained >= MIN_EXPLAINED)
    reason = "" if identified else (
        f"poorly determined: a gain's standard error is {100 * relative:.1f} % of it "
        f"(allowed {100 * MAX_GAIN_STD:g} %), the model explains {100 * explained:.2f} % "
        f"of the variance (needed {100 * MIN_EXPLAINED:g} %)")
    model = axis_response(command, poles, delay, period)[sample_index]
    return AxisFit(name, identified, reason, poles if identified else kept, poles_std, delay,
                   math.sqrt(max(covariance[3, 3], 0.0)), float(np.mean(measured - model)),
                   math.sqrt(best.ssr / m), explained, motion, poles, best.structure,
                   gains, gains_std)


def identify(record: PoseRecord, prior_poles: np.ndarray, *, max_delay: float = 0.1,
             min_motion: dict[str, float] | None = None) -> Identification:
    """Identify every axis of a run (see the module docstring).

    Parameters
    ----------
    record : the run's poses (:func:`read_run`, :func:`pose_record`).
    prior_poles : (5, 3) the experiment's poles per axis, rad/s (``RobotSection.table``).
    max_delay : upper bound on each axis' delay, s.
    min_motion : peak-to-peak command below which an axis is not excited, by unit (``m``,
        ``rad``; default :data:`MIN_MOTION`).
    """
    prior_poles = np.asarray(prior_poles, dtype=float)
    if prior_poles.shape != (N_AXES, 3):
        raise ValueError(f"prior poles must have shape (5, 3), got {prior_poles.shape}")
    thresholds = {**MIN_MOTION, **(min_motion or {})}
    with threadpool_limits(limits=1, user_api="blas"):  # 3x3 matrices: extra threads only spin
        fits = tuple(identify_axis(name, record.command[:, i], record.sample_index,
                                   record.measured[:, i], record.period, prior_poles[i],
                                   max_delay=max_delay, min_motion=thresholds[unit(name)])
                     for i, name in enumerate(POSE_NAMES))
    return Identification(fits, record.period, record.duration, len(record.sample_index),
                          record.source)


def modelled(record: PoseRecord, identification: Identification) -> np.ndarray:
    """(m, 5) the model's pose at the measured samples: each fitted axis with its fit (poles,
    delay and offset, also where it was not trusted), the others with their poles, no delay and
    the median offset."""
    out = np.empty_like(record.measured)
    for i, fit in enumerate(identification.axes):
        if fit.fitted:
            response = axis_response(record.command[:, i], fit.fitted_poles, fit.delay,
                                     record.period)
            out[:, i] = response[record.sample_index] + fit.offset
        else:
            response = axis_response(record.command[:, i], fit.poles, 0.0,
                                     record.period)[record.sample_index]
            out[:, i] = response + np.median(record.measured[:, i] - response)
    return out
