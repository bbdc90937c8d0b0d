"""The safety supervisor: every transition with its cause, the 0.5 s catch rule, hold and smooth
levelling, and (property test) no command jump over random observation sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ballbal.rig.runtime.quintic import quintic, quintic_duration
from ballbal.rig.runtime.supervisor import Observation, State, Supervisor, SupervisorSettings

DT = 0.02  # one camera frame at 50 Hz
HOME = np.array([0.5, 0.0, 0.8, 0.0, 0.0])
TILTED = HOME + np.array([0.01, -0.02, 0.005, 0.15, -0.1])


def obs(seen=True, position=(0.0, 0.0), quality=3, finite=True, command=TILTED, violations=0):
    return Observation(seen, np.asarray(position, float), quality, finite,
                       np.asarray(command, float), violations)


def run(sup, observation, t0, n, dt=DT):
    """Step ``n`` times from ``t0``; return (decisions, next time)."""
    decisions = [sup.step(t0 + k * dt, observation) for k in range(n)]
    return decisions, t0 + n * dt


def transitions(decisions):
    return [tr for d in decisions for tr in d.transitions]


def balancing(settings_=None, **overrides):
    """A supervisor already in BALANCE (past the blend) and the next step time."""
    sup = Supervisor(settings_ or SupervisorSettings(**overrides), HOME)
    decisions, t = run(sup, obs(), 0.0, 40)
    assert sup.state is State.BALANCE
    return sup, t


# -- settings and inputs --------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"catch_radius": 0.0}, "catch_radius must be > 0"),
    ({"hold_time": -1.0}, "hold_time must be finite and >= 0"),
    ({"level_speed_rot": math.inf}, "level_speed_rot must be finite"),
    ({"max_lost_frames": 2.5}, "max_lost_frames must be an integer"),
    ({"max_lost_frames": True}, "max_lost_frames must be an integer"),
    ({"catch_time": "0.5"}, "catch_time must be a number"),
    ({"latch_faults": 1}, "latch_faults must be true or false"),
    ({"catch_radius": 0.3, "plate_half_size": 0.25}, "must be smaller than plate_half_size"),
])
def test_settings_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SupervisorSettings(**kwargs)


def test_inputs_are_checked():
    with pytest.raises(ValueError, match="home_pose"):
        Supervisor(SupervisorSettings(), np.zeros(4))
    with pytest.raises(ValueError, match=r"ball_position_P must have shape \(2,\)"):
        obs(position=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"controller_command must have shape \(5,\)"):
        obs(command=np.zeros(6))
    sup = Supervisor(SupervisorSettings(), HOME)
    sup.step(1.0, obs())
    with pytest.raises(ValueError, match="non-decreasing"):
        sup.step(0.9, obs())


def test_levelling_speed_and_acceleration_per_axis():
    s = SupervisorSettings(level_speed_lin=0.05, level_speed_rot=0.1,
                           level_accel_lin=0.2, level_accel_rot=0.4)
    np.testing.assert_array_equal(s.level_speed, [0.05, 0.05, 0.05, 0.1, 0.1])
    np.testing.assert_array_equal(s.level_accel, [0.2, 0.2, 0.2, 0.4, 0.4])


def test_quintic_duration_meets_speed_and_acceleration_exactly():
    # one axis, distance 1: speed bound 15/8 / v, acceleration bound sqrt(10/sqrt(3) / a)
    start, end = np.zeros(5), np.array([0.0, 0.0, 0.0, 1.0, 0.0])
    speed, accel = np.ones(5), np.full(5, 100.0)
    assert quintic_duration(start, end, speed, accel) == pytest.approx(15 / 8)
    accel = np.full(5, 0.01)
    assert quintic_duration(start, end, speed, accel) == pytest.approx(
        math.sqrt(10 / math.sqrt(3) / 0.01))
    assert quintic(0.0) == 0.0 and quintic(1.0) == 1.0 and quintic(0.5) == 0.5
    assert quintic(-1.0) == 0.0 and quintic(2.0) == 1.0


# -- WAIT -> BALANCE: the catch rule --------------------------------------------------------------

def test_starts_in_wait_commanding_home():
    sup = Supervisor(SupervisorSettings(), HOME)
    d = sup.step(0.0, obs(position=(0.1, 0.1)))
    assert d.state is State.WAIT and d.transitions == ()
    np.testing.assert_array_equal(d.command, HOME)


def test_a_start_pose_away_from_home_is_levelled_first():
    s = SupervisorSettings()
    sup = Supervisor(s, HOME, start_pose=TILTED)
    assert sup.state is State.LEVEL
    decisions, _ = run(sup, obs(), 1.0, 200)
    np.testing.assert_array_equal(decisions[0].command, TILTED)
    k_wait = [d.state for d in decisions].index(State.WAIT)
    assert k_wait * DT == pytest.approx(quintic_duration(TILTED, HOME, s.level_speed,
                                                         s.level_accel), abs=DT)
    assert [(tr.from_state, tr.to_state, tr.cause) for tr in transitions(decisions)][0] == (
        State.LEVEL, State.WAIT, "plate home")
    rate = np.diff([d.command for d in decisions[:k_wait + 1]], axis=0) / DT
    assert np.all(np.abs(rate) <= s.level_speed * (1 + 1e-9))
    with pytest.raises(ValueError, match="start_pose must be 5 finite values"):
        Supervisor(s, HOME, start_pose=np.full(5, math.nan))


def test_catch_after_exactly_half_a_second_near_the_centre():
    sup = Supervisor(SupervisorSettings(catch_radius=0.03), HOME)
    decisions, _ = run(sup, obs(position=(0.02, -0.02)), 0.0, 30)  # |p| = 0.028 < 0.03
    changed = [k for k, d in enumerate(decisions) if d.transitions]
    assert changed == [25]  # t = 0.50 s after the first sighting at t = 0
    (tr,) = decisions[25].transitions
    assert (tr.t, tr.from_state, tr.to_state) == (0.5, State.WAIT, State.BALANCE)
    assert tr.cause == "ball within 0.03 m of the centre for 0.5 s"
    assert all(d.state is State.WAIT for d in decisions[:25])


@pytest.mark.parametrize("spoiler", [
    obs(position=(0.04, 0.0)),  # outside the catch radius
    obs(quality=1),  # FRI quality BAD
    obs(finite=False),  # estimate not finite
    obs(position=(math.nan, 0.0)),
])
def test_a_bad_sighting_restarts_the_catch_timer(spoiler):
    sup = Supervisor(SupervisorSettings(), HOME)
    _, t = run(sup, obs(), 0.0, 20)  # 0.38 s caught
    sup.step(t, spoiler)
    decisions, _ = run(sup, obs(), t + DT, 30)
    changed = [k for k, d in enumerate(decisions) if d.transitions]
    assert changed == [25]  # a full 0.5 s again from the next good sighting


def test_a_few_missed_frames_keep_the_catch_timer_more_restart_it():
    settings_ = SupervisorSettings(max_lost_frames=3)
    sup = Supervisor(settings_, HOME)
    _, t = run(sup, obs(), 0.0, 10)
    _, t = run(sup, obs(seen=False), t, 3)  # tolerated
    decisions, _ = run(sup, obs(), t, 20)
    assert [k for k, d in enumerate(decisions) if d.transitions] == [12]  # at 0.50 s overall

    sup = Supervisor(settings_, HOME)
    _, t = run(sup, obs(), 0.0, 10)
    _, t = run(sup, obs(seen=False), t, 4)  # one too many
    decisions, _ = run(sup, obs(), t, 30)
    assert [k for k, d in enumerate(decisions) if d.transitions] == [25]


def test_entering_balance_blends_in_the_controller_command():
    sup = Supervisor(SupervisorSettings(engage_time=0.2), HOME)
    decisions, _ = run(sup, obs(), 0.0, 40)
    commands = np.array([d.command for d in decisions])
    np.testing.assert_array_equal(commands[:26], np.tile(HOME, (26, 1)))  # WAIT, and the entry
    np.testing.assert_allclose(commands[30], HOME + 0.5 * (TILTED - HOME))  # mid-blend (0.1 s)
    np.testing.assert_array_equal(commands[35:], np.tile(TILTED, (5, 1)))
    steps = np.abs(np.diff(commands, axis=0))
    assert np.all(steps <= 15 / 8 * DT / 0.2 * np.abs(TILTED - HOME) + 1e-15)


# -- BALANCE -> FAULT: every cause ----------------------------------------------------------------

@pytest.mark.parametrize("bad, cause", [
    (obs(position=(0.26, 0.0)), "ball off the plate at (0.260, 0.000) m, half-size 0.25 m"),
    (obs(position=(0.0, -0.3)), "ball off the plate at (0.000, -0.300) m, half-size 0.25 m"),
    (obs(quality=1), "FRI quality 1 below OK (2)"),
    (obs(quality=0), "FRI quality 0 below OK (2)"),
    (obs(finite=False), "non-finite estimate"),
    (obs(position=(0.0, math.inf)), "non-finite ball position"),
    (obs(command=np.where(np.arange(5) == 3, math.nan, TILTED)), "non-finite controller command"),
])
def test_each_fault_cause_moves_balance_to_fault(bad, cause):
    sup, t = balancing()
    last_sent = sup.step(t, obs()).command
    d = sup.step(t + DT, bad)
    assert d.state is State.FAULT
    (tr,) = d.transitions
    assert (tr.t, tr.from_state, tr.to_state, tr.cause) == (t + DT, State.BALANCE, State.FAULT,
                                                            cause)
    np.testing.assert_array_equal(d.command, last_sent)  # held, never the bad command


def test_quality_ok_and_plate_edge_are_not_faults():
    sup, t = balancing(plate_half_size=0.25)
    decisions, _ = run(sup, obs(quality=2, position=(0.25, -0.25)), t, 10)
    assert all(d.state is State.BALANCE for d in decisions)


def test_vision_lost_after_more_than_max_lost_frames():
    sup, t = balancing(max_lost_frames=5)
    decisions, _ = run(sup, obs(seen=False), t, 6)
    assert [d.state for d in decisions] == [State.BALANCE] * 5 + [State.FAULT]
    assert decisions[-1].transitions[0].cause == "vision lost: 6 frames > 5"


def test_vision_lost_counter_restarts_on_a_sighting():
    sup, t = balancing(max_lost_frames=5)
    for _ in range(4):
        _, t = run(sup, obs(seen=False), t, 5)
        _, t = run(sup, obs(), t, 1)
    assert sup.state is State.BALANCE


def test_repeated_limit_violations_within_the_window():
    sup, t = balancing(max_limit_violations=4, violation_window=1.0)
    # 4 in the window are tolerated, spread so that old ones leave the window
    for _ in range(3):
        _, t = run(sup, obs(violations=2), t, 2)  # 4 within 0.04 s
        _, t = run(sup, obs(), t, 50)  # 1 s quiet: they leave the window
    assert sup.state is State.BALANCE
    decisions, _ = run(sup, obs(violations=1), t, 5)
    assert [d.state for d in decisions] == [State.BALANCE] * 4 + [State.FAULT]
    assert decisions[-1].transitions[0].cause == "5 limit violations in 1 s > 4"


# -- FAULT -> LEVEL -> WAIT: hold, then a smooth return home --------------------------------------

def test_lost_vision_holds_then_levels_smoothly_then_waits():
    s = SupervisorSettings(max_lost_frames=5, hold_time=0.5, level_speed_lin=0.05,
                           level_speed_rot=0.1, level_accel_lin=0.25, level_accel_rot=0.5)
    sup, t = balancing(s)
    before = sup.step(t, obs()).command
    np.testing.assert_array_equal(before, TILTED)
    dt = 0.002  # a fine step to see the path's rate and acceleration
    decisions, _ = run(sup, obs(seen=False), t + dt, 6000, dt)
    states = [d.state for d in decisions]
    commands = np.array([before] + [d.command for d in decisions])
    k_fault = states.index(State.FAULT)
    k_level = states.index(State.LEVEL)
    k_wait = states.index(State.WAIT)
    assert k_fault == 5  # the 6th missed frame
    assert (k_level - k_fault) * dt == pytest.approx(s.hold_time, abs=dt)
    causes = [(tr.from_state, tr.to_state, tr.cause) for tr in transitions(decisions)]
    assert causes == [(State.BALANCE, State.FAULT, "vision lost: 6 frames > 5"),
                      (State.FAULT, State.LEVEL, "held 0.5 s"),
                      (State.LEVEL, State.WAIT, "plate home")]
    # held exactly during FAULT
    np.testing.assert_array_equal(commands[1:k_level + 1], np.tile(TILTED, (k_level, 1)))
    # the levelling path: duration from the settings, rate and acceleration within them
    duration = quintic_duration(TILTED, HOME, s.level_speed, s.level_accel)
    assert (k_wait - k_level) * dt == pytest.approx(duration, abs=dt)
    assert duration == pytest.approx(15 / 8 * 0.15 / 0.1)  # the largest tilt sets it
    rate = np.diff(commands, axis=0) / dt
    accel = np.diff(rate, axis=0) / dt
    assert np.all(np.abs(rate) <= s.level_speed * (1 + 1e-9))
    assert np.all(np.abs(accel[k_level + 1:]) <= s.level_accel * (1 + 1e-6))
    assert np.abs(rate[k_level + 1:k_wait]).max(axis=0)[3] == pytest.approx(0.1, rel=1e-3)
    assert np.all(commands[k_wait + 1:] == HOME)


def test_faults_can_latch_in_stopped_until_reset():
    sup, t = balancing(latch_faults=True, hold_time=0.1)
    decisions, t = run(sup, obs(quality=0), t, 500)
    assert sup.state is State.STOPPED
    assert transitions(decisions)[-1].cause == "plate home; faults latch"
    decisions, t = run(sup, obs(), t, 50)  # no re-catch while stopped
    assert all(d.state is State.STOPPED for d in decisions)
    sup.reset()
    d = sup.step(t, obs())
    assert [(tr.from_state, tr.to_state, tr.cause) for tr in d.transitions] == [
        (State.STOPPED, State.WAIT, "reset requested")]
    decisions, _ = run(sup, obs(), t + DT, 30)
    assert sup.state is State.BALANCE


def test_zero_hold_and_home_already_pass_through_in_one_step():
    sup = Supervisor(SupervisorSettings(hold_time=0.0), HOME)
    run(sup, obs(command=HOME), 0.0, 26)  # caught at the 26th step, command home
    d = sup.step(0.52, obs(quality=1, command=HOME))
    assert [tr.to_state for tr in d.transitions] == [State.FAULT, State.LEVEL, State.WAIT]
    assert d.state is State.WAIT and all(tr.t == 0.52 for tr in d.transitions)


# -- stop (Ctrl-C) --------------------------------------------------------------------------------

def test_stop_while_balancing_levels_at_once_and_ends_stopped():
    sup, t = balancing()
    sup.step(t, obs())
    sup.stop()
    decisions, _ = run(sup, obs(), t + DT, 400)
    states = [d.state for d in decisions]
    assert states[0] is State.LEVEL and states[-1] is State.STOPPED
    causes = [(tr.from_state, tr.to_state, tr.cause) for tr in transitions(decisions)]
    assert causes == [(State.BALANCE, State.LEVEL, "stop requested"),
                      (State.LEVEL, State.STOPPED, "plate home after stop")]
    np.testing.assert_array_equal(decisions[0].command, TILTED)
    np.testing.assert_array_equal(decisions[-1].command, HOME)


def test_stop_while_waiting_stops_at_once():
    sup = Supervisor(SupervisorSettings(), HOME)
    sup.step(0.0, obs())
    sup.stop()
    d = sup.step(DT, obs())
    assert d.state is State.STOPPED
    assert [(tr.from_state, tr.to_state, tr.cause) for tr in d.transitions] == [
        (State.WAIT, State.STOPPED, "stop requested")]


def test_stop_while_levelling_keeps_the_path_and_ends_stopped():
    sup, t = balancing(hold_time=0.0)
    decisions, t = run(sup, obs(quality=0), t, 10)
    assert sup.state is State.LEVEL
    path = decisions[-1].command
    sup.stop()
    d = sup.step(t, obs(quality=0))
    assert [(tr.from_state, tr.to_state, tr.cause) for tr in d.transitions] == [
        (State.LEVEL, State.LEVEL, "stop requested")]
    assert np.abs(d.command - path).max() < 0.1 * DT  # same path, one step further
    decisions, _ = run(sup, obs(), t + DT, 300)
    assert sup.state is State.STOPPED
    assert transitions(decisions)[-1].cause == "plate home after stop"


def test_transition_as_event():
    sup, t = balancing()
    (tr,) = sup.step(t, obs(quality=1)).transitions
    assert tr.as_event() == {"t": t, "kind": "transition", "from": "BALANCE", "to": "FAULT",
                             "cause": "FRI quality 1 below OK (2)"}


# -- property: never a jump -----------------------------------------------------------------------

SPAN = np.array([0.05, 0.05, 0.05, 0.3, 0.3])  # controller commands within HOME +- SPAN

segment = st.tuples(
    st.sampled_from(["good", "good", "good", "dropout", "off", "quality", "nan", "violations",
                     "stop", "reset"]),
    st.integers(1, 40),  # steps
    st.floats(0.001, 0.05),  # dt, s
)


def segment_observations(kind, n, rng):
    for _ in range(n):
        command = HOME + rng.uniform(-1, 1, 5) * SPAN * rng.uniform(0, 1)
        near = rng.uniform(-0.02, 0.02, 2)
        yield {
            "good": obs(position=near, command=command),
            "dropout": obs(seen=False, position=near, command=command),
            "off": obs(position=(0.3, 0.0), command=command),
            "quality": obs(quality=int(rng.integers(0, 2)), position=near, command=command),
            "nan": obs(finite=False, position=near, command=np.full(5, math.nan)),
            "violations": obs(position=near, command=command,
                              violations=int(rng.integers(0, 4))),
            "stop": obs(position=near, command=command),
            "reset": obs(position=near, command=command),
        }[kind]


@settings(max_examples=150, deadline=None)
@given(segments=st.lists(segment, min_size=1, max_size=25), seed=st.integers(0, 2**32 - 1))
def test_no_command_jump_over_random_observation_sequences(segments, seed):
    s = SupervisorSettings(hold_time=0.1, level_speed_rot=0.5, level_speed_lin=0.2,
                           level_accel_rot=2.0, level_accel_lin=1.0, engage_time=0.1,
                           max_limit_violations=3, violation_window=0.2)
    rng = np.random.default_rng(seed)
    sup = Supervisor(s, HOME)
    t, state, sent, proposed = 0.0, State.WAIT, HOME.copy(), None
    for kind, n, dt in segments:
        if kind == "stop":
            sup.stop()
        if kind == "reset":
            sup.reset()
        for observation in segment_observations(kind, n, rng):
            t += dt
            d = sup.step(t, observation)
            # the transitions chain from the previous state to the new one, at this step's time
            chain = [state] + [tr.to_state for tr in d.transitions]
            assert all(tr.from_state is a for tr, a in zip(d.transitions, chain))
            assert chain[-1] is d.state and all(tr.t == t for tr in d.transitions)
            assert np.isfinite(d.command).all()
            change = np.abs(d.command - sent)
            if state is State.BALANCE and d.state is State.BALANCE:
                # the controller's own change, plus the blend's bounded share
                bound = (np.abs(observation.controller_command - proposed)
                         + 15 / 8 * dt / s.engage_time * np.abs(proposed - HOME))
            else:
                bound = s.level_speed * dt  # holding: 0; levelling: within the speed
            assert np.all(change <= bound + 1e-12), (kind, state, d.state, change, bound)
            state, sent, proposed = d.state, d.command, observation.controller_command
