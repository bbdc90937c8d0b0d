"""Experiments: YAML files -> validated, frozen ``Experiment`` objects.

An experiment names the ball (a preset in ``balls/`` or inline), the plate, the model variant,
the robot inner loop, the controller (rate, Q/R), the estimator, noise and delay, the simulation
(length, seed, initial state) and the trajectory. Every key is optional except ``name``; missing
ones take the defaults below. Unknown keys, wrong types and non-physical values are errors that
name the file, the key path, the bad value and what is allowed.

Example::

    name: basketball-displaced
    ball: basketball                    # or {radius: 0.1, mass: 0.5, inertia: 0.002}
    plate: {shape: flat, pivot_depth: 0.0, half_size: 0.3}
    model: {variant: physical}          # physical | thesis
    robot: {poles: [-20, -20, -20]}     # rad/s, every axis; axis_poles: {z_P: [...]}
    controller: {rate_hz: 50, design: discrete, q: {x_B: 20}, r: 0.3}
    estimator: {kind: ekf, delay_compensation: replay}   # kind: steady_state (constant gains)
    #   d_max: 0.04, jump_reference: measurement (the thesis) | prediction, mahalanobis_gate: 0.999
    #   preset: thesis (the thesis' noise numbers; estimation/presets.py), maneuver_window: ...
    noise: {ball_std: 0.015, outlier_rate: 0.0, dropout_rate: 0.0}
    delay: {ball_frames: 3, robot_frames: 1}
    simulation: {duration: 20, seed: 0, integrator: dopri5, tolerance: 1.0e-6}  # rk4: dt: 0.001
    #   plant: nonlinear | linear (the linearisation, stepped exactly)
    initial: {x_B: 0.1, y_B: 0.1}
    trajectory:
      ball: [{kind: circle, radius: 0.1, period: 10}]
      plate: [{kind: step, coordinate: y_P, steps: [[2.0, 0.2]]}]
    vision: {colour_model: ../balls/basketball.colour.yaml}  # relative to this file
    disturbances:                       # what the model does not know (ballbal/disturbances.py)
      pushes: [{time: 3.0, dv: [0.2, 0.0]}]
      placements: [{time: 0.0, position: [0.1, 0.0], velocity: [-0.2, 0.0]}]
      force: [0.0, 0.0]                 # N; viscous_damping N s/m; rolling_resistance
      mismatch: {mass_factor: 1.3, ball_delay_frames: 1}
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ballbal.config_schema import build, construct, describe, finite, join
from ballbal.control import trajectory as traj
from ballbal.disturbances import Disturbances, plant_params
from ballbal.errors import ConfigError
from ballbal.estimation.settings import EstimatorSettings
from ballbal.estimation.presets import ESTIMATOR_PRESETS, EXPERIMENT_DEFAULTS
from ballbal.model.params import BallParams, ModelParams, PlateParams
from ballbal.experiment_sections import (ControllerSettings, DelaySettings,  # noqa: F401
                                         ModelSection, NoiseSettings, RobotSection,
                                         SimulationSettings, TrajectorySection,
                                         VisionSection)
from ballbal.model.state import state_names
from ballbal.packaged import (BALLS_DIR, EXPERIMENTS_DIR, ball_presets,  # noqa: F401
                              find_ball_preset, find_experiment)
from ballbal.rig.runtime.settings import RigSettings
from ballbal.sim.metrics import MetricsSpec
from ballbal.yaml_files import read_yaml


_TRAJECTORY_KINDS: dict[str, type] = {
    "step": traj.StepSpec,
    "circle": traj.CircleSpec,
    "heart": traj.HeartSpec,
    "rectangle": traj.RectangleSpec,
}


@dataclass(frozen=True)
class Experiment:
    """A whole experiment, validated. Build with ``load_experiment`` or ``default_experiment``."""

    name: str
    ball: BallParams
    description: str = ""
    plate: PlateParams = field(default_factory=PlateParams)
    model: ModelSection = field(default_factory=ModelSection)
    robot: RobotSection = field(default_factory=RobotSection)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    delay: DelaySettings = field(default_factory=DelaySettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    initial: dict[str, float] = field(default_factory=dict)
    trajectory: TrajectorySection = field(default_factory=TrajectorySection)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    rig: RigSettings = field(default_factory=RigSettings)
    vision: VisionSection = field(default_factory=VisionSection)
    disturbances: Disturbances = field(default_factory=Disturbances)
    source: str = "<defaults>"

    @property
    def model_params(self) -> ModelParams:
        """The plant's parameters."""
        return ModelParams(ball=self.ball, plate=self.plate, variant=self.model.variant,
                           robot_poles=self.robot.table)

    @property
    def plant_params(self) -> ModelParams:
        """The true plant's parameters: ``model_params`` with the disturbances' mismatch and
        added terms (force, damping, rolling resistance). The design and the estimator use
        ``model_params``; the simulated plant and the virtual rig use these."""
        return plant_params(self.model_params, self.disturbances)

    @property
    def reference(self) -> traj.Reference:
        """The reference trajectory (ball in P, plate in W)."""
        feedforward = (traj.FeedforwardSpec(zeta=self.ball.zeta)
                       if self.trajectory.feedforward else None)
        return traj.Reference(ball=self.trajectory.ball, plate=self.trajectory.plate,
                              feedforward=feedforward)

    @property
    def design_hash(self) -> str:
        """SHA-256 (16 hex digits) of everything a controller design depends on."""
        parts = {key: self.to_dict()[key] for key in ("ball", "plate", "model", "robot",
                                                       "controller")}
        for key in ("disturbance_observer", "process_noise_disturbance"):  # not in the gains
            parts["controller"].pop(key, None)
        return digest(parts)

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved experiment (every default filled in), YAML/JSON-ready."""
        out = _plain(dataclasses.asdict(self))
        out.pop("source")
        out["trajectory"] = {
            "ball": [_spec_to_dict(s) for s in self.trajectory.ball],
            "plate": [_spec_to_dict(s) for s in self.trajectory.plate],
            "feedforward": self.trajectory.feedforward,
        }
        out["controller"]["q"] = self.controller.state_weights
        out["controller"]["r"] = self.controller.input_weights
        # set in one place only: the delays by ``delay``, the plate's size by ``plate``
        for key in ("ball_delay_frames", "robot_delay_frames"):
            out["estimator"].pop(key)
        out["metrics"].pop("plate_half_size")
        return out


def digest(data: Any) -> str:
    """Stable short hash of JSON-able data."""
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _spec_to_dict(spec: Any) -> dict[str, Any]:
    kind = next(k for k, cls in _TRAJECTORY_KINDS.items() if isinstance(spec, cls))
    return {"kind": kind, **_plain(dataclasses.asdict(spec))}


def load_ball(spec: Any, file: str = "<defaults>", path: str = "ball") -> BallParams:
    """A ball from a preset name or an inline mapping {name?, radius, mass, inertia}."""
    if isinstance(spec, str):
        preset = find_ball_preset(spec)
        if preset is None:
            raise ConfigError(file, path, f"no ball preset {spec!r}; presets: "
                                          f"{', '.join(ball_presets())} (./balls/ or shipped)")
        data = read_yaml(preset)
        if isinstance(data, dict):
            data = {"name": spec, **data}
        return build(BallParams, data, str(preset), "")
    if isinstance(spec, dict):
        return build(BallParams, {"name": "custom", **spec}, file, path)
    raise ConfigError(file, path, f"expected a preset name or a mapping, got {describe(spec)}")


def _trajectory(data: Any, file: str, path: str) -> TrajectorySection:
    if data is None:
        return TrajectorySection()
    if not isinstance(data, dict):
        raise ConfigError(file, path, f"expected a mapping, got {describe(data)}")
    allowed = ("ball", "plate", "feedforward")
    for key in data:
        if key not in allowed:
            raise ConfigError(file, join(path, str(key)), f"unknown key; allowed: {', '.join(allowed)}")
    specs: dict[str, tuple[Any, ...]] = {}
    for part in ("ball", "plate"):
        items = data.get(part) or []
        part_path = join(path, part)
        if isinstance(items, dict):
            items = [items]
        if not isinstance(items, list):
            raise ConfigError(file, part_path, f"expected a list of trajectory specs, got {describe(items)}")
        built = []
        for i, item in enumerate(items):
            item_path = join(part_path, i)
            if not isinstance(item, dict) or "kind" not in item:
                raise ConfigError(file, item_path,
                                  f"expected a mapping with 'kind' ({', '.join(_TRAJECTORY_KINDS)})")
            kind = item["kind"]
            if kind not in _TRAJECTORY_KINDS:
                raise ConfigError(file, join(item_path, "kind"),
                                  f"{describe(kind)} is not one of {', '.join(_TRAJECTORY_KINDS)}")
            fields = {k: v for k, v in item.items() if k != "kind"}
            if part == "plate" and kind != "step" and "coordinates" not in fields:
                fields["coordinates"] = ["x_P", "y_P"]
            spec = build(_TRAJECTORY_KINDS[kind], fields, file, item_path)
            _check_coordinates(spec, part, file, join(item_path, "coordinate" if kind == "step"
                                                      else "coordinates"))
            built.append(spec)
        specs[part] = tuple(built)
    feedforward = data.get("feedforward", False)
    if not isinstance(feedforward, bool):
        raise ConfigError(file, join(path, "feedforward"), f"expected true or false, got {describe(feedforward)}")
    return TrajectorySection(ball=specs["ball"], plate=specs["plate"], feedforward=feedforward)


def _check_coordinates(spec: Any, part: str, file: str, path: str) -> None:
    """A ball trajectory drives ball coordinates (in P), a plate trajectory plate ones (in W)."""
    allowed = traj.BALL_COORDINATES if part == "ball" else traj.PLATE_COORDINATES
    wrong = [c for c in spec.coordinates if c not in allowed]
    if wrong:
        raise ConfigError(file, path, f"{', '.join(wrong)} is not a {part} coordinate; a {part} "
                                      f"trajectory drives {', '.join(allowed)}")


#: The ball reference is checked at this spacing (s) over the simulation, at most this often.
_CHECK_STEP_S, _CHECK_SAMPLES = 0.01, 200_000


def _check_ball_reference(experiment: Experiment, file: str) -> None:
    """The whole ball stays on the plate along its reference: |x_B|, |y_B| + r_B <= half_size
    for every set-point, every shape and their sum over the simulation."""
    reach = experiment.plate.half_size - experiment.ball.radius
    rule = (f"with the ball's radius {experiment.ball.radius:g} m on the plate of half size "
            f"{experiment.plate.half_size:g} m, |x_B|, |y_B| <= {reach:.4g} m are allowed")
    if reach <= 0:
        raise ConfigError(file, "plate.half_size", f"{experiment.plate.half_size:g} m is smaller "
                          f"than the ball's radius {experiment.ball.radius:g} m")
    n = int(min(experiment.simulation.duration / _CHECK_STEP_S, _CHECK_SAMPLES)) + 1
    t = np.linspace(0.0, experiment.simulation.duration, n)
    for i, spec in enumerate(experiment.trajectory.ball):
        path = f"trajectory.ball[{i}]"
        if isinstance(spec, traj.StepSpec):
            points = [("initial", spec.initial)] + [(f"steps[{j}]", value)
                                                    for j, (_, value) in enumerate(spec.steps)]
            for key, value in points:
                if abs(value) > reach:
                    raise ConfigError(file, f"{path}.{key}", f"the set-point {spec.coordinate} = "
                                      f"{value:g} m is off the plate; {rule}")
        farthest = float(np.abs(spec.evaluate(t).position).max())
        if farthest > reach:
            raise ConfigError(file, path, f"reaches {farthest:.4g} m from the plate's centre; "
                                          f"{rule}")
    if len(experiment.trajectory.ball) > 1:
        farthest = float(np.abs(experiment.reference.ball_samples(t).position).max())
        if farthest > reach:
            raise ConfigError(file, "trajectory.ball", f"the sum of the references reaches "
                                                       f"{farthest:.4g} m; {rule}")
    for name in ("x_B", "y_B"):
        value = experiment.initial.get(name, 0.0)
        if abs(value) >= experiment.plate.half_size:
            raise ConfigError(file, f"initial.{name}", f"{value:g} m is off the plate; "
                              f"|{name}| < plate.half_size = {experiment.plate.half_size:g} m")


def _initial(data: Any, file: str, spin: bool) -> dict[str, float]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(file, "initial", f"expected a mapping of state names to values, got {describe(data)}")
    allowed = state_names(spin)
    out = {}
    for name, value in data.items():
        key = join("initial", str(name))
        if name not in allowed:
            raise ConfigError(file, key, f"unknown state; allowed: {', '.join(allowed)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not finite(value):
            raise ConfigError(file, key, f"expected a finite number, got {describe(value)}")
        out[name] = float(value)
    return out


_SECTIONS = {
    "plate": PlateParams, "model": ModelSection, "robot": RobotSection,
    "controller": ControllerSettings, "noise": NoiseSettings, "delay": DelaySettings,
    "simulation": SimulationSettings, "metrics": MetricsSpec, "rig": RigSettings,
    "disturbances": Disturbances, "vision": VisionSection,
}
_TOP_KEYS = ("name", "description", "ball", *_SECTIONS, "estimator", "initial", "trajectory")


def experiment_from_mapping(data: Any, file: str = "<defaults>") -> Experiment:
    """Validate a parsed experiment mapping; ConfigError names the first problem found."""
    if not isinstance(data, dict):
        raise ConfigError(file, "", f"expected a mapping of sections, got {describe(data)}")
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(file, str(key), f"unknown key; allowed: {', '.join(_TOP_KEYS)}")
    name = data.get("name", Path(file).stem if file != "<defaults>" else "default")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise ConfigError(file, "name", f"expected a name without spaces or slashes, got {describe(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(file, "description", f"expected a string, got {describe(description)}")
    sections = {key: build(cls, data.get(key), file, key)
                for key, cls in _SECTIONS.items() if key != "metrics"}
    # the ball is off the plate where the plate ends: one number, from the plate section
    sections["metrics"] = build(MetricsSpec, data.get("metrics"), file, "metrics",
                                exclude=("plate_half_size",),
                                extra={"plate_half_size": sections["plate"].half_size})
    delay = sections["delay"]
    estimator = build(EstimatorSettings, _estimator_mapping(data.get("estimator"), file), file,
                      "estimator",
                      exclude=("ball_delay_frames", "robot_delay_frames"),
                      extra={"ball_delay_frames": delay.ball_frames,
                             "robot_delay_frames": delay.robot_frames})
    ball = load_ball(data.get("ball", "basketball"), file)
    experiment = construct(Experiment, dict(
        name=name, description=description, ball=ball, estimator=estimator,
        initial=_initial(data.get("initial"), file, sections["model"].variant == "physical"),
        trajectory=_trajectory(data.get("trajectory"), file, "trajectory"),
        source=file, **sections), file, "")
    try:
        experiment.model_params
    except ValueError as error:
        message = str(error)
        key, _, text = message.partition(": ")
        path = {"plate": "plate.radius", "variant": "model.variant",
                "robot_poles": "robot.poles"}.get(key, key)
        raise ConfigError(file, path, text or message) from None
    _check_ball_reference(experiment, file)
    _check_disturbances(experiment, file)
    return experiment


def _estimator_mapping(data: Any, file: str) -> Any:
    """The ``estimator`` mapping over an experiment's defaults (``presets.EXPERIMENT_DEFAULTS``)
    and its ``preset`` (``presets.ESTIMATOR_PRESETS``), the keys the file gives last."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        return data  # (build names the mistake)
    base = dict(EXPERIMENT_DEFAULTS)
    if "preset" in data:
        name = data["preset"]
        if not isinstance(name, str) or name not in ESTIMATOR_PRESETS:
            raise ConfigError(file, "estimator.preset", f"{describe(name)} is not one of "
                              f"{', '.join(ESTIMATOR_PRESETS)}")
        base |= ESTIMATOR_PRESETS[name]
    if data.get("maneuver_window") == 0:  # off: its companions are off too
        base |= {"maneuver_refusion_frames": 0, "maneuver_onset_frames": None}
    return base | {k: v for k, v in data.items() if k != "preset"}


def _check_disturbances(experiment: Experiment, file: str) -> None:
    """What the ``disturbances`` section cannot know alone: the plate and the delays."""
    disturbances, half = experiment.disturbances, experiment.plate.half_size
    for i, placement in enumerate(disturbances.placements):
        if max(map(abs, placement.position)) >= half:
            raise ConfigError(file, f"disturbances.placements[{i}].position",
                              f"must lie on the plate, |x_B|, |y_B| < plate.half_size = {half:g} m,"
                              f" got {list(placement.position)!r}")
    terms = disturbances.plant_terms
    if experiment.simulation.plant == "linear" and not terms.is_zero:
        raise ConfigError(file, "disturbances", "the force, the viscous damping and the rolling "
                          "resistance act on the nonlinear plant; simulation.plant is linear")
    mismatch = disturbances.mismatch
    for name, frames in (("ball", experiment.delay.ball_frames),
                         ("robot", experiment.delay.robot_frames)):
        true = frames + getattr(mismatch, f"{name}_delay_frames")
        if not 0 <= true <= 50:
            raise ConfigError(file, f"disturbances.mismatch.{name}_delay_frames",
                              f"the true delay delay.{name}_frames + this = {true} frames must "
                              f"lie in [0, 50]")
    try:
        experiment.plant_params
    except ValueError as error:
        key, _, text = str(error).partition(": ")
        raise ConfigError(file, "disturbances.mismatch",
                          f"the true ball is not physical ({key}: {text})") from None


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment YAML file (``path``, or the shipped experiment it
    names: :func:`ballbal.packaged.find_experiment`)."""
    path = find_experiment(path)
    return experiment_from_mapping(read_yaml(path), str(path))


def default_experiment(ball: str = "basketball", **sections: Any) -> Experiment:
    """The embedded default experiment for a ball preset, sections overridable as mappings."""
    return experiment_from_mapping({"name": f"{ball}-default", "ball": ball, **sections})


#: What ``ballbal simulate`` runs without an experiment file: the ball displaced by 0.1 m in x
#: and y and rolling at 0.1 m/s, with the thesis' camera noise (1.5 cm) and delays (ball 3
#: frames, robot 1) compensated by replay; settling judged against a 1 cm band.
DEMO_SECTIONS: dict[str, Any] = {
    "description": "The embedded default: a displaced, rolling basketball with the thesis' camera "
                   "noise and vision delay.",
    "simulation": {"duration": 10.0},
    "initial": {"x_B": 0.1, "y_B": 0.1, "dx_B": 0.1},
    "metrics": {"band_m": 0.01},
}


def demo_experiment(ball: str = "basketball") -> Experiment:
    """The embedded default of ``ballbal simulate`` (``DEMO_SECTIONS``) for a ball preset."""
    return experiment_from_mapping({"name": f"{ball}-demo", "ball": ball, **DEMO_SECTIONS})


def dump_experiment(experiment: Experiment) -> str:
    """The resolved experiment as YAML text that ``load_experiment`` reads back unchanged."""
    header = (f"# resolved from {experiment.source}; ball zeta = m / (m + I / r^2) = "
              f"{experiment.ball.zeta:.4f}\n")
    return header + yaml.safe_dump(experiment.to_dict(), sort_keys=False)
