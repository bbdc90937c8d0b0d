"""From an experiment to a controller: linearise at rest, check controllability, solve the LQR.

The spin sigma of the ``physical`` model is uncontrollable at rest (it is decoupled and constant
in the linearisation), so the gain acts on the other 19 states and its sigma column is zero;
the controllability check reports that mode by name. Any other uncontrollable mode is an error.

Control law at the controller rate (``Design.command``)::

    u_k = r_k - K (x_k - x_ref,k) - K_i z_k,     z_{k+1} = z_k + T (p_B,k - p_B,ref,k)

with r_k the reference plate pose and z the integral of the ball position error (if enabled).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ballbal.control import lqr
from ballbal.model import plant
from ballbal.model.params import ModelParams
from ballbal.model.state import INPUT_NAMES, state_names

DESIGN_FORMAT = 1


class DesignError(ValueError):
    """The plant cannot be stabilised with these weights (e.g. an uncontrollable mode)."""


@dataclass(frozen=True)
class Design:
    """A controller: gains, and what it was designed for.

    Attributes
    ----------
    gain : (5, n) K on the full state (n = 19 or 20; the spin column is zero).
    integral_gain : (5, 2) K_i on the integrated ball position error, or None.
    sample_time : controller period T (s).
    kind : ``"discrete"`` or ``"continuous"`` (the gain is then used at the rate T all the same).
    poles : (k,) closed-loop poles (discrete z or continuous s per ``kind``).
    state_weights, input_weights : the Q and R diagonals by name.
    ball, variant, experiment_hash : what the design belongs to.
    notes : remarks from the controllability check.
    """

    gain: np.ndarray
    integral_gain: np.ndarray | None
    sample_time: float
    kind: str
    poles: np.ndarray
    state_weights: dict[str, float]
    input_weights: dict[str, float]
    ball: dict[str, float]
    variant: str
    plate: dict[str, Any]
    experiment_hash: str
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_states(self) -> int:
        return self.gain.shape[1]

    def pole_table(self) -> list[dict[str, float]]:
        """Frequency, damping and time constant of each closed-loop pole."""
        return lqr.pole_table(self.poles, self.sample_time if self.kind == "discrete" else None)

    def stable(self) -> bool:
        """All closed-loop poles strictly stable (|z| < 1 or Re s < 0)."""
        if self.kind == "discrete":
            return bool(np.all(np.abs(self.poles) < 1.0))
        return bool(np.all(np.real(self.poles) < 0.0))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready representation (the design file)."""
        return {
            "format": DESIGN_FORMAT,
            "experiment_hash": self.experiment_hash,
            "kind": self.kind,
            "sample_time_s": self.sample_time,
            "rate_hz": 1.0 / self.sample_time,
            "variant": self.variant,
            "ball": self.ball,
            "plate": self.plate,
            "states": list(state_names(self.n_states == 20)),
            "inputs": list(INPUT_NAMES),
            "gain": self.gain.tolist(),
            "integral_gain": None if self.integral_gain is None else self.integral_gain.tolist(),
            "poles": [[float(p.real), float(p.imag)] for p in np.asarray(self.poles, dtype=complex)],
            "state_weights": self.state_weights,
            "input_weights": self.input_weights,
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Design:
        """Inverse of ``to_dict``; raises KeyError/ValueError on a malformed mapping."""
        if data.get("format") != DESIGN_FORMAT:
            raise ValueError(f"format: expected {DESIGN_FORMAT}, got {data.get('format')!r}")
        gain = np.asarray(data["gain"], dtype=float)
        if gain.ndim != 2 or gain.shape[0] != 5 or gain.shape[1] not in (19, 20):
            raise ValueError(f"gain: expected shape (5, 19|20), got {gain.shape}")
        integral = data.get("integral_gain")
        integral = None if integral is None else np.asarray(integral, dtype=float).reshape(5, 2)
        if not np.all(np.isfinite(gain)):
            raise ValueError("gain: contains non-finite numbers")
        poles = np.array([complex(re, im) for re, im in data["poles"]])
        return cls(gain=gain, integral_gain=integral, sample_time=float(data["sample_time_s"]),
                   kind=str(data["kind"]), poles=poles, state_weights=dict(data["state_weights"]),
                   input_weights=dict(data["input_weights"]), ball=dict(data["ball"]),
                   variant=str(data["variant"]), plate=dict(data.get("plate", {})),
                   experiment_hash=str(data["experiment_hash"]), notes=tuple(data.get("notes", ())))


def weight_matrices(state_weights: dict[str, float], input_weights: dict[str, float]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Q (19, 19) and R (5, 5) diagonals in state/input order."""
    q = np.diag([state_weights[name] for name in state_names(False)])
    r = np.diag([input_weights[name] for name in INPUT_NAMES])
    return q, r


def design_lqr(params: ModelParams, state_weights: dict[str, float], input_weights: dict[str, float],
               sample_time: float, kind: str = "discrete", integral_weight: float | None = None,
               experiment_hash: str = "") -> Design:
    """LQR on the plant linearised at rest.

    Parameters
    ----------
    params : the plant.
    state_weights : Q diagonal by state name (19 entries, the spin excluded).
    input_weights : R diagonal by input name (5).
    sample_time : controller period (s); the discrete design discretises with ZOH at this rate.
    kind : ``"discrete"`` (dlqr on the ZOH model) or ``"continuous"`` (lqr, as the thesis).
    integral_weight : Q weight of the integrated ball position error; None for no integral action.
    """
    a_full, b_full, _, _ = plant.linearize(params)
    names = state_names(params.has_spin)
    notes = []
    for mode in lqr.uncontrollable_modes(a_full, b_full, names):
        if mode.states == ("sigma",):
            notes.append("sigma (the ball's spin) is uncontrollable at rest: decoupled and "
                         "constant in the linearisation; the gain leaves it out")
            continue
        raise DesignError(f"uncontrollable mode at {mode.eigenvalue:.4g} in the direction of "
                          f"{', '.join(mode.states)}")
    n = lqr.N_DESIGN_STATES
    a, b = a_full[:n, :n], b_full[:n]
    q, r = weight_matrices(state_weights, input_weights)
    if integral_weight is not None:
        a, b = lqr.integral_augmentation(a, b)
        q = np.block([[q, np.zeros((n, 2))], [np.zeros((2, n)), integral_weight * np.eye(2)]])
    if kind == "discrete":
        ad, bd = plant.discretize(a, b, sample_time)
        k, _, poles = lqr.dlqr(ad, bd, q, r)
    elif kind == "continuous":
        k, _, poles = lqr.lqr(a, b, q, r)
    else:
        raise ValueError(f"kind: must be discrete or continuous, got {kind!r}")
    k = np.where(np.abs(k) < 1e-10 * np.abs(k).max(), 0.0, k)  # round-off of the solver, not gain
    gain = np.zeros((5, params.n_states))
    gain[:, :n] = k[:, :n]
    integral_gain = k[:, n:] if integral_weight is not None else None
    ball = {"name": params.ball.name, "radius": params.ball.radius, "mass": params.ball.mass,
            "inertia": params.ball.inertia}
    plate = {"shape": params.plate.shape, "radius": params.plate.radius,
             "pivot_depth": params.plate.pivot_depth}
    return Design(gain=gain, integral_gain=integral_gain, sample_time=sample_time, kind=kind,
                  poles=np.asarray(poles), state_weights=dict(state_weights),
                  input_weights=dict(input_weights), ball=ball, variant=params.variant, plate=plate,
                  experiment_hash=experiment_hash, notes=tuple(notes))


def design_experiment(experiment: Any) -> Design:
    """The LQR design an experiment asks for (``controller`` section)."""
    settings = experiment.controller
    return design_lqr(
        experiment.model_params, settings.state_weights, settings.input_weights,
        settings.sample_time, settings.design,
        settings.integral_weight if settings.integral else None, experiment.design_hash)


def command(design: Design, x: np.ndarray, x_ref: np.ndarray, r: np.ndarray,
            z: np.ndarray | None = None) -> np.ndarray:
    """u (5,) = r - K (x - x_ref) - K_i z for estimate x (n,), reference state x_ref (n,), r (5,)."""
    u = r - design.gain @ (x - x_ref)
    if design.integral_gain is not None and z is not None:
        u = u - design.integral_gain @ z
    return u
