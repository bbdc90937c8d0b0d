"""BallPlate-v0: Gymnasium's checker, registration, seeding, the measurement model (delays,
dropouts), the reward, termination and truncation, the vectorised batch against the single
environment, autoreset, and the LQR through the environment against the independent loop."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import ballbal.gym as bgym  # noqa: E402
from ballbal.config import default_experiment  # noqa: E402
from ballbal.errors import UserError  # noqa: E402
from ballbal.gym.example import lqr_reference_loop, lqr_through_env  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

QUIET = dict(noise={"ball_std": 0.0, "robot_std": 0.0})


def _check(env) -> None:
    with warnings.catch_warnings():  # the unbounded observation Box is deliberate
        warnings.filterwarnings("ignore", message=".*(infinity|render modes).*")
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("action, observation", [("pose", "camera"), ("tilt", "state")])
def test_gymnasium_checker_passes(action, observation):
    _check(bgym.BallPlateEnv(action=action, observation=observation))


def test_registered_for_make_and_make_vec():
    env = gymnasium.make("BallPlate-v0", observation="state")
    assert isinstance(env.unwrapped, bgym.BallPlateEnv)
    assert env.observation_space.shape == (22,)  # the physical model's 20 states + reference
    vec = gymnasium.make_vec("BallPlate-v0", num_envs=3)
    assert isinstance(vec, bgym.BallPlateVectorEnv)
    assert vec.observation_space.shape == (3, 10) and vec.action_space.shape == (3, 5)


def _episode(env, seed, steps=40):
    actions = np.random.default_rng(5).uniform(-0.02, 0.02, (steps, 5))
    out = [env.reset(seed=seed)[0]]
    for a in actions:
        obs, reward, *_ = env.step(a)
        out.append(np.append(obs, reward))
    return out


def test_a_seed_gives_the_same_episode_and_another_seed_another():
    env = bgym.BallPlateEnv()
    first, again, other = _episode(env, 3), _episode(env, 3), _episode(env, 4)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not np.allclose(first[-1], other[-1])


def test_camera_reading_arrives_after_the_ball_delay_and_the_pose_after_the_robot_delay():
    experiment = default_experiment(**QUIET, delay={"ball_frames": 3, "robot_frames": 1},
                                    initial={"x_B": 0.05, "dx_B": 0.2})
    camera, truth = bgym.BallPlateEnv(experiment), bgym.BallPlateEnv(experiment,
                                                                      observation="state")
    camera.reset(seed=0)
    states = [truth.reset(seed=0)[0][:20]]
    tilt = np.array([0.0, 0.0, 0.0, 0.02, -0.03])
    for k in range(1, 8):
        obs = camera.step(tilt)[0]
        states.append(truth.step(tilt)[0][:20])
        if k >= 3:
            np.testing.assert_array_equal(obs[:2], states[k - 3][15:17])
            assert obs[2] == 1.0
        np.testing.assert_array_equal(obs[3:8], states[k - 1][:5])
    assert abs(states[-1][4] - states[-2][4]) > 1e-4  # the plate moved: the delay is visible


def test_a_dropped_frame_keeps_the_last_reading_and_says_so():
    env = bgym.BallPlateEnv(default_experiment(noise={"dropout_rate": 1.0}))
    start = env.reset(seed=0)[0]
    assert start[2] == 1.0  # the reading the estimator starts from
    for _ in range(5):
        obs = env.step(np.zeros(5))[0]
        assert obs[2] == 0.0
        np.testing.assert_array_equal(obs[:2], start[:2])


def test_reward_is_the_documented_formula_on_the_true_state():
    weights = bgym.RewardWeights(ball=50.0, tilt=7.0, command=3.0, alive=2.0)
    experiment = default_experiment(trajectory={"ball": [{"kind": "step", "coordinate": "x_B",
                                                          "steps": [[0.0, 0.05]]}]})
    env = bgym.BallPlateEnv(experiment, observation="state", reward=weights)
    env.reset(seed=0, options={"state": np.r_[np.zeros(15), 0.1, -0.05, 0.0, 0.0, 0.0]})
    u = np.array([0.01, 0.0, 0.0, 0.03, -0.02])
    obs, reward, terminated, _, _ = env.step(u)
    x = obs[:20]
    assert obs[20] == pytest.approx(0.05) and obs[21] == 0.0  # the ball's reference
    expected = (2.0 - 50.0 * ((x[15] - 0.05) ** 2 + x[16] ** 2) - 7.0 * (x[3] ** 2 + x[4] ** 2)
                - 3.0 * np.sum(u ** 2))
    assert not terminated and reward == pytest.approx(expected, rel=1e-12)


def test_terminates_when_the_ball_leaves_the_plate_and_truncates_at_the_duration():
    env = bgym.BallPlateEnv(default_experiment(simulation={"duration": 10.0},
                                               initial={"x_B": 0.25, "dx_B": 0.5}),
                            observation="state")
    obs = env.reset(seed=0)[0]
    for _ in range(20):
        before = obs[15]
        obs, reward, terminated, truncated, _ = env.step(np.zeros(5))
        if terminated:
            break
    assert terminated and not truncated
    assert before <= 0.3 < obs[15] < 0.3 + 0.5 * 0.01  # stopped at the sample it left
    assert reward < 0  # no bonus for the step that lost the ball
    short = bgym.BallPlateEnv(default_experiment(simulation={"duration": 0.1}))
    short.reset(seed=0)
    ends = [short.step(np.zeros(5))[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(False, True)]


def test_the_batch_steps_each_environment_as_the_single_one():
    experiment = default_experiment(initial={"x_B": 0.1, "dy_B": -0.1})
    actions = np.random.default_rng(1).uniform(-0.03, 0.03, (30, 4, 2))
    vec = bgym.BallPlateVectorEnv(4, experiment, action="tilt", observation="state")
    vec.reset(seed=0, options={"state": np.r_[np.zeros(15), 0.1, 0.0, 0.0, -0.1, 0.0]})
    singles = [bgym.BallPlateEnv(experiment, action="tilt", observation="state")
               for _ in range(4)]
    for env in singles:
        env.reset(seed=9)
    for a in actions:
        obs, reward, *_ = vec.step(a)
        for i, env in enumerate(singles):
            o, r, *_ = env.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert reward[i] == r


def test_vector_autoreset_is_next_step():
    experiment = default_experiment(initial={"x_B": 0.28, "dx_B": 0.5})
    vec = bgym.BallPlateVectorEnv(2, experiment, observation="state")
    first, _ = vec.reset(seed=0)
    for _ in range(10):
        obs, reward, terminated, truncated, _ = vec.step(np.zeros((2, 5)))
        if terminated.any():
            break
    assert terminated.all()
    obs, reward, terminated, truncated, _ = vec.step(np.zeros((2, 5)))
    np.testing.assert_array_equal(obs, first)
    assert not terminated.any() and not truncated.any() and (reward == 0).all()


def test_vector_env_on_many_cores_matches_the_single_thread_batch():
    vec = bgym.BallPlateVectorEnv(64)  # >= PARALLEL_FROM: the parallel kernels
    few = bgym.BallPlateVectorEnv(64)
    few.batch._step, few.batch._observe = (bgym.kernel.step_serial, bgym.kernel.observe_serial)
    actions = np.random.default_rng(2).uniform(vec.single_action_space.low,
                                               vec.single_action_space.high, (60, 64, 5))
    for env in (vec, few):
        env.reset(seed=1)
    for a in actions:
        a_out, b_out = vec.step(a), few.step(a)
        for x, y in zip(a_out[:4], b_out[:4]):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("sections", [
    {},  # simulate's embedded default: dopri5, command limits, a rolling ball
    dict(simulation={"integrator": "rk4", "dt": 0.002, "command_limits": False, "duration": 6},
         controller={"integral": True}, initial={"y_B": -0.1},
         disturbances={"pushes": [{"time": 1.0, "dv": [0.3, 0.1]}],
                       "force": [0.05, 0.0]}),
])
def test_lqr_through_the_environment_is_the_independent_closed_loop(sections):
    experiment = (bgym.core.load(None) if not sections else default_experiment(**sections))
    through_env, reference = lqr_through_env(experiment), lqr_reference_loop(experiment)
    assert through_env.shape == reference.shape
    assert len(reference) == round(experiment.simulation.duration * 50) + 1
    np.testing.assert_allclose(through_env, reference, rtol=0, atol=1e-9)
    assert np.abs(reference[-1, 15:17]).max() < 0.01  # the LQR balanced the ball


def test_tilt_actions_leave_the_position_to_the_reference_plate_pose():
    experiment = default_experiment(trajectory={"plate": [{"kind": "step", "coordinate": "y_P",
                                                           "steps": [[0.0, 0.05]]}]})
    env = bgym.BallPlateEnv(experiment, action="tilt", observation="state")
    env.reset(seed=0)
    for _ in range(50):
        obs = env.step(np.array([0.01, 0.0]))[0]
    assert obs[1] == pytest.approx(0.05, abs=1e-3)  # y_P followed the reference
    assert obs[3] == pytest.approx(0.01, abs=1e-3)  # alpha_x the agent's
    assert obs[0] == pytest.approx(0.0, abs=1e-9)


def test_ball_spread_draws_the_start_about_the_experiments():
    env = bgym.BallPlateEnv(default_experiment(initial={"x_B": 0.1}), observation="state",
                            ball_spread=0.05)
    starts = np.array([env.reset(seed=s)[0][15:17] for s in range(20)])
    assert np.all(np.abs(starts - [0.1, 0.0]) <= 0.05)
    assert starts.std(axis=0).min() > 0.01
    np.testing.assert_array_equal(env.reset(seed=3)[0][15:17], starts[3])


def test_bad_options_are_one_line_errors():
    with pytest.raises(UserError, match="action: must be pose or tilt"):
        bgym.BallPlateEnv(action="force")
    with pytest.raises(UserError, match="ball_spread"):
        bgym.BallPlateEnv(ball_spread=1.0)
    with pytest.raises(UserError, match="reward weight tilt"):
        bgym.RewardWeights(tilt=-1.0)
    with pytest.raises(UserError, match=r"reset option state: expected \(20,\)"):
        bgym.BallPlateEnv().reset(options={"state": np.zeros(19)})


def test_ballbal_imports_no_gymnasium_and_its_absence_is_one_line():
    code = ("import sys, ballbal, ballbal.cli; assert 'gymnasium' not in sys.modules; "
            "sys.modules['gymnasium'] = None\n"
            "try:\n    import ballbal.gym\nexcept Exception as e:\n"
            "    print(type(e).__name__, e)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "UserError ballbal.gym needs Gymnasium: pip install 'ballbal[gym]'"
