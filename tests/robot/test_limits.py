"""Command limits: the bounds hold for any target sequence, and a reachable target is reached."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ballbal.robot import limits as lim

DT = 0.002
LIMITS = lim.CartesianLimits(workspace_half_extent=(0.1, 0.1, 0.05), max_tilt=0.2, max_yaw=0.0,
                             max_linear_velocity=0.5, max_angular_velocity=2.0,
                             max_linear_acceleration=10.0, max_angular_acceleration=60.0)


def run(targets: np.ndarray, c0: np.ndarray | None = None) -> np.ndarray:
    """Commands (n + 1, 6) from targets (n, 6); every step checked."""
    c, u = (np.zeros(6) if c0 is None else c0), np.zeros(6)
    out = [c]
    for target in targets:
        c_new, u_new, _ = lim.limit_step(c, u, target, DT, LIMITS)
        assert lim.check_step(c, u, c_new, DT, LIMITS, tolerance=1e-12) == lim.Violation.NONE
        c, u = c_new, u_new
        out.append(c)
    return np.array(out)


def test_step_target_is_reached_without_overshoot_at_the_bounds() -> None:
    target = np.array([0.05, 0, 0, 0, math.radians(5), 0])
    path = run(np.tile(target, (400, 1)))
    np.testing.assert_allclose(path[-1], target, atol=1e-9)
    assert np.all(path[:, 0] <= 0.05 + 1e-12) and np.all(path[:, 4] <= target[4] + 1e-12)
    v = np.diff(path[:, 0]) / DT
    assert v.max() == pytest.approx(0.5, rel=1e-6)      # cruises at the velocity bound
    # time-optimal-ish: 5 cm at 0.5 m/s with 10 m/s^2 ramps takes 0.15 s
    arrival = np.argmax(np.abs(path[:, 0] - 0.05) < 1e-6) * DT
    assert 0.15 <= arrival <= 0.17


def test_target_outside_the_box_is_clipped_and_flagged() -> None:
    c, u, shaped = lim.limit_step(np.zeros(6), np.zeros(6), np.array([1.0, 0, 0, 0.5, 0, 0.3]),
                                  DT, LIMITS)
    assert shaped & lim.Violation.WORKSPACE and shaped & lim.Violation.TILT
    assert shaped & lim.Violation.YAW and shaped & lim.Violation.ACCELERATION
    assert c[5] == 0.0
    path = run(np.tile([1.0, -1.0, 1.0, 0.5, -0.5, 0.3], (600, 1)))
    np.testing.assert_allclose(path[-1], [0.1, -0.1, 0.05, 0.2, -0.2, 0.0], atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 60),
                          st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6)),
                min_size=1, max_size=8))
def test_any_target_sequence_keeps_every_bound(segments) -> None:
    targets = np.concatenate([np.tile(t, (n, 1)) for n, t in segments])
    path = run(targets)
    assert np.all(np.abs(path) <= LIMITS.half_extent + 1e-12)


def test_check_step_names_what_is_broken() -> None:
    zero = np.zeros(6)
    assert lim.check_step(zero, zero, np.array([0.0015, 0, 0, 0, 0, 0]), DT, LIMITS) == (
        lim.Violation.VELOCITY | lim.Violation.ACCELERATION)
    assert lim.check_step(zero, zero, np.array([0, 0, 0, 0, 0, 1e-3]), DT, LIMITS) & (
        lim.Violation.YAW)


def test_frames_and_poses_round_trip() -> None:
    pose = np.array([0.4, -0.1, 0.6, 0.1, -0.2])
    frame = lim.frame_from_pose(pose)
    np.testing.assert_allclose(lim.pose_from_frame(frame), pose, atol=1e-12)
    # R = R_y(alpha_y) R_x(alpha_x): alpha_y > 0 lowers the +x edge (normal tips to +x)
    assert lim.frame_from_pose(np.array([0, 0, 0, 0, 0.1]))[0, 2] > 0
    start = lim.frame_from_pose(np.array([0.5, 0, 0.4, 0.05, 0]))
    c = np.array([0.01, 0.02, -0.03, 0.1, -0.05, 0.02])
    np.testing.assert_allclose(lim.relative_coordinates(lim.frame_from_relative(c, start), start),
                               c, atol=1e-12)
    assert lim.is_rigid_frame(frame) and not lim.is_rigid_frame(2 * frame)
    noisy = frame[:, :3] + 1e-4
    assert lim.is_rigid_frame(np.c_[lim.orthonormalize(noisy), frame[:, 3]], tolerance=1e-12)


@pytest.mark.parametrize("kwargs", [
    {"workspace_half_extent": (0.1, 0.1)}, {"workspace_half_extent": (0.1, -0.1, 0.1)},
    {"max_tilt": 0.0}, {"max_tilt": 2.0}, {"max_linear_velocity": math.nan},
    {"max_yaw": -0.1}, {"max_angular_acceleration": math.inf},
])
def test_limits_are_validated_on_construction(kwargs) -> None:
    with pytest.raises(ValueError):
        lim.CartesianLimits(**kwargs)
