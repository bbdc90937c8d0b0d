"""The frame-level model of the FRI session's command shaping, and ``simulate`` with it: the model
against ``limit_step`` cycle by cycle and against the session's own cycles; the plant and the
estimator get the shaped command; ``simulation.command_limits: false`` is the unlimited loop."""

from __future__ import annotations

import numpy as np
import pytest

from ballbal.config import default_experiment, experiment_from_mapping
from ballbal.errors import ConfigError
from ballbal.rig.runtime.settings import RigLimits
from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.sim import command_limits as cl
from ballbal.sim.closed_loop import simulate
from ballbal.sim.output import metrics_document

DT = cl.FRI_CYCLE_TIME
LIMITS = RigLimits()


def _targets(rng: np.random.Generator, frames: int, scale: float) -> np.ndarray:
    """(frames, 6) targets that jump every few frames (and stay between): positions beyond the
    box and tilts beyond the bound included."""
    targets = np.empty((frames, 6))
    target = np.zeros(6)
    for k in range(frames):
        if k % 4 == 0:
            target = rng.uniform(-scale, scale, 6) * [1, 1, 0.5, 1, 1, 0]
        targets[k] = target
    return targets


def test_a_frame_is_limit_step_run_cycle_by_cycle():
    rng = np.random.default_rng(1)
    state, c, u = np.zeros((2, 6)), np.zeros(6), np.zeros(6)
    ramp, cycles = 0.5, cl.cycles_per_frame(0.02)
    active = set()
    for k, target in enumerate(_targets(rng, 150, 0.4)):
        mean = np.empty(6)
        bits = cl.shape_frame(state, target, cycles, DT, *cl.arrays(LIMITS), k * cycles, ramp,
                              mean)
        commands, expected = [], 0
        for j in range(cycles):
            scale = min(1.0, (k * cycles + j + 1) * DT / ramp)
            c, u, shaped = lim.limit_step(c, u, target, DT, LIMITS, scale)
            commands.append(c)
            expected |= int(shaped)
        np.testing.assert_array_equal(state, [c, u])
        assert bits == expected
        np.testing.assert_allclose(mean, np.mean(commands, axis=0), rtol=0, atol=1e-15)
        active |= {flag for flag in lim.Violation if flag and bits & flag}
    # every bound took part, the yaw's included (its target stays 0)
    assert active == {lim.Violation.WORKSPACE, lim.Violation.TILT, lim.Violation.VELOCITY,
                      lim.Violation.ACCELERATION}


def test_the_frame_limiter_follows_the_fri_sessions_cycles():
    """A session in lockstep with the simulated KRC, a target per 10 cycles: the limiter's frame
    means are those of the commands the KRC received (float32 on the wire)."""
    home = (0.6, 0.0, 0.5, 0.0, 0.0)
    krc = KrcSimulator(KrcConfig(home_pose=home), np.random.default_rng(0))
    config = ClientConfig(limits=LIMITS, ramp_time=0.1)
    session = FriSession(config, clock=lambda: t)
    t, sent = 0.0, []

    def cycle() -> None:
        nonlocal t
        t += DT
        packet = krc.tick(t)
        if packet is not None:
            answer = bytes(session.receive(packet, t))
            krc.receive(answer, t)
            sent.append(np.frombuffer(answer, "<f4", 12, 172).reshape(3, 4).astype(float))

    session.request_command_mode()
    while not (session.feedback() is not None and session.feedback().commanding):
        cycle()
        assert t < 2.0
    start = session.start_frame
    limiter = cl.FrameLimiter(LIMITS, 0.02, config.ramp_time)
    limiter.reset(lim.relative_coordinates(session.feedback().sent_frame, start))
    rng = np.random.default_rng(2)
    worst, shaped = 0.0, 0
    for target in _targets(rng, 60, 0.08):
        session.set_target_frame(lim.frame_from_relative(target, start))
        del sent[:]
        for _ in range(10):
            cycle()
        got = np.mean([lim.relative_coordinates(frame, start) for frame in sent], axis=0)
        mean, bits = limiter.frame(target)
        worst = max(worst, np.abs(mean - got).max())
        shaped += bool(bits & lim.Violation.VELOCITY)
    assert krc.faults == [] and len(sent) == 10
    assert worst < 1e-6, worst
    assert shaped > 10  # the targets' jumps were cut to the velocity bound


def _replayed(result) -> np.ndarray:
    """The robot's commands of a run, shaped again from its controller's commands (F, 5)."""
    e = result.experiment
    start = np.zeros(5)
    start[:3] = result.states[0, :3]
    limiter = cl.FrameLimiter(e.rig.limits, result.design.sample_time)
    limiter.reset(np.r_[result.states[0, :5] - start, 0.0])
    return np.array([limiter.frame(np.r_[u - start, 0.0])[0][:5] + start
                     for u in result.commands])


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_simulate_gives_the_plant_and_the_estimator_the_shaped_command(kind):
    e = default_experiment(simulation={"duration": 1.5, "linear": False},
                           initial={"x_B": 0.12, "y_B": -0.05}, controller={"kind": kind})
    result = simulate(e)
    np.testing.assert_allclose(result.robot_commands, _replayed(result), rtol=0, atol=1e-12)
    # the controller asked for tilt jumps the limits cut: the robot got less, later
    assert np.abs(result.robot_commands - result.commands).max() > 1e-3
    rate = np.abs(np.diff(result.robot_commands[:, 3:5], axis=0)) / result.design.sample_time
    assert rate.max() <= LIMITS.max_angular_velocity + 1e-9
    assert result.command_shaping["frames"] >= result.command_shaping["acceleration"] > 0
    assert metrics_document(result)["run"]["command_shaping"] == result.command_shaping


def test_without_command_limits_the_robot_gets_the_controllers_command():
    e = default_experiment(simulation={"duration": 1.0, "linear": False,
                                       "command_limits": False}, initial={"x_B": 0.12})
    result = simulate(e)
    np.testing.assert_array_equal(result.robot_commands, result.commands)
    assert result.command_shaping is None
    assert "command_shaping" not in metrics_document(result)["run"]


def test_command_limits_must_be_true_or_false():
    with pytest.raises(ConfigError, match="simulation.command_limits"):
        experiment_from_mapping({"name": "x", "simulation": {"command_limits": "yes"}})
