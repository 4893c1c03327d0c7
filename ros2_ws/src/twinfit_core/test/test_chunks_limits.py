"""One source of limits (the cell's, per joint), the check of what the controller executes, stops that
fail their own check, and phases in messages that each end at rest (stop tails)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from twinfit_core.cell.config import JointLimitsConfig, default_cell_config
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.chunks import plan_chunks, takeover_deviation
from twinfit_core.execution.limits import JointBounds, cell_bounds, check_motion, position_range_problem
from twinfit_core.execution.operation import tool_z_line
from twinfit_core.execution.path_timing import parameterize_path
from twinfit_core.execution.preflight import joint_range_problem
from twinfit_core.execution.stop import stop_along_path
from twinfit_core.execution.timing import (
    Limits,
    TimedTrajectory,
    concatenate,
    point_to_point,
    stop_trajectory,
)

Q_FREE = np.array([-0.07, -1.48, 1.81, -1.11, -1.79, 0.15, 0.2, -1.78, 1.07, -1.1, -1.77, -0.19])


@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def slow_phase(cell):
    """Both TCPs 0.2 m along their tool z, timed at 0.4 of the cell's speed: a phase several
    messages long."""
    bounds = cell_bounds(cell).scaled(0.4)
    path = tool_z_line(Q_FREE, cell, 0.2, 1000, ("left", "right"))
    return bounds, parameterize_path(path, bounds.motion).trajectory


def test_limits_come_from_the_cell_per_joint_and_caps_only_lower_them(cell):
    lim = dataclasses.replace(cell.limits, velocity=(3.0, 3.0, 3.1, 3.2, 3.2, 3.2),
                              jerk=(40.0, 40.0, 45.0, 50.0, 50.0, 50.0))
    custom = dataclasses.replace(cell, limits=lim)
    b = cell_bounds(custom)
    np.testing.assert_array_equal(b.motion.velocity, np.tile(lim.velocity, 2))
    np.testing.assert_array_equal(b.motion.jerk, np.tile(lim.jerk, 2))
    np.testing.assert_array_equal(b.lower, np.tile(lim.lower, 2))
    np.testing.assert_array_equal(b.upper, np.tile(lim.upper, 2))
    capped = cell_bounds(custom, acceleration_cap=4.0, jerk_cap=40.0)
    np.testing.assert_array_equal(capped.motion.acceleration, np.full(12, 4.0))
    np.testing.assert_array_equal(capped.motion.jerk, np.full(12, 40.0))
    np.testing.assert_array_equal(capped.motion.velocity, b.motion.velocity)  # 0 = no cap
    with pytest.raises(InputError, match="velocity cap 3.1 is above the cell's velocity limit 3 of joint 0"):
        cell_bounds(custom, velocity_cap=3.1)
    with pytest.raises(InputError, match="jerk cap"):
        cell_bounds(custom, jerk_cap=-1.0)
    # without a cell: the built-in UR5e defaults of the cell configuration
    np.testing.assert_array_equal(cell_bounds(None).motion.velocity, np.tile(JointLimitsConfig().velocity, 2))
    slow = b.scaled(0.5)
    np.testing.assert_array_equal(slow.upper, b.upper)
    np.testing.assert_allclose(slow.motion.acceleration, b.motion.acceleration * 0.25)


def test_positions_are_checked_between_the_points_not_only_at_them():
    """Two points just inside the range whose velocities make the controller's spline swing out."""
    bounds = JointBounds(np.full(2, -1.0), np.full(2, 1.0), Limits(np.full(2, 10.0), np.full(2, 100.0),
                                                                  np.full(2, 1e4)))
    tr = TimedTrajectory(np.array([0.0, 1.0]), np.array([[0.99, 0.0], [0.99, 0.0]]),
                         np.array([[0.5, 0.0], [-0.5, 0.0]]), np.zeros((2, 2)))
    assert joint_range_problem(tr.positions, bounds.lower, bounds.upper) == ""  # the points are inside
    check = check_motion(tr, bounds)
    assert not check.ok and check.position_joint == 0 and check.position_excess_rad > 0.05
    assert 0.2 < check.position_time_s < 0.8
    assert "joint 0" in position_range_problem(tr, bounds, "phase x")
    inside = TimedTrajectory(tr.time, tr.positions * 0.5, tr.velocities * 0.0, tr.accelerations)
    assert check_motion(inside, bounds).ok and position_range_problem(inside, bounds, "x") == ""


def test_a_straight_stop_that_fails_its_check_is_never_returned_as_passed():
    """A state beyond the velocity limit has no straight stop within the limits, not even the
    gentlest profile tried: the stop is refused, never returned as passed."""
    limits = Limits(np.full(12, np.pi), np.full(12, 5.0), np.full(12, 50.0))
    v = np.full(12, 2 * np.pi)
    with pytest.raises(TwinfitError, match="no straight stop keeps the joint limits"):
        stop_trajectory(Q_FREE, v, np.zeros(12), limits)


def test_a_straight_stop_beyond_the_range_falls_back_to_the_plan_to_its_standstill():
    """A joint goes up to a peak and back (two transfers joined at rest there); the range ends just
    beyond the peak. A straight deceleration decided on the way up overshoots the peak and leaves the
    range, so the stop is the plan up to the peak -- which passes its check."""
    q_peak = Q_FREE.copy()
    q_peak[0] += 1.0
    limits = Limits(np.full(12, np.pi), np.full(12, 5.0), np.full(12, 50.0))
    tr = concatenate([point_to_point(Q_FREE, q_peak, limits), point_to_point(q_peak, Q_FREE, limits)])
    peak = float(tr.positions[:, 0].max())
    lower = np.full(12, -2 * np.pi)
    upper = np.full(12, 2 * np.pi)
    upper[0] = peak + 1e-4
    bounds = JointBounds(lower, upper, limits)
    t_peak = float(tr.time[int(np.argmax(tr.positions[:, 0]))])
    t_now = 0.5 * t_peak
    # forced off the plan: no ramp fits, and the plan is not followed to its standstill
    forced = {"deceleration_factors": (80.0,), "jerk_factors": (80.0,), "max_follow_s": 0.0, "lead_s": 0.05}
    p, v, a, _ = tr.spline().evaluate(t_now + 0.05)
    straight = stop_trajectory(p[0], v[0], a[0], limits)
    assert straight.positions[:, 0].max() > upper[0]  # the straight stop leaves the range
    without_range = stop_along_path(tr, t_now, limits, **forced)
    assert without_range.kind == "straight"  # checked on the limits only, it would be sent
    stop = stop_along_path(tr, t_now, bounds, **forced)
    assert stop.kind == "plan rest" and stop.checked, stop.notes
    assert any("fails its own check" in n for n in stop.notes), stop.notes
    assert stop.t_rest == pytest.approx(t_peak)
    assert check_motion(stop.trajectory, bounds).ok
    np.testing.assert_allclose(stop.trajectory.velocities[-1], 0.0, atol=1e-12)


def test_every_message_of_a_long_phase_ends_at_rest_on_the_plan_within_the_limits(slow_phase):
    bounds, tr = slow_phase
    max_points, refresh = 120, 0.5
    chunks = plan_chunks(tr, bounds, max_points=max_points, refresh_s=refresh)
    assert len(chunks) >= 3
    plan = tr.spline()
    dense = plan.evaluate(np.linspace(0.0, tr.duration, 6000))[0]
    step = float(np.max(np.abs(np.diff(dense, axis=0))))
    for k, c in enumerate(chunks):
        c_tr = c.trajectory
        assert check_motion(c_tr, bounds).ok, k
        np.testing.assert_array_equal(c_tr.velocities[-1], 0.0)
        np.testing.assert_array_equal(c_tr.accelerations[-1], 0.0)
        # at most max_points points of the plan, then the tail
        assert np.count_nonzero(c_tr.time <= min(c.deadline, tr.time[-1]) + 1e-12) <= max_points
        sp = c_tr.spline()
        # the plan itself up to the deadline ...
        t_plan = np.linspace(c_tr.time[0], min(c.deadline, tr.time[-1]), 300)
        np.testing.assert_allclose(sp.evaluate(t_plan)[0], plan.evaluate(t_plan)[0], atol=1e-9)
        # ... then slowed down to rest along the planned path (time-free: near a plan state)
        if k < len(chunks) - 1:
            q_tail = sp.evaluate(np.arange(t_plan[-1], c_tr.time[-1], 0.002))[0]
            off = np.max(np.min(np.max(np.abs(q_tail[:, None, :] - dense[None]), axis=2), axis=1))
            assert off < 0.5 * step + 1e-6, (k, off)
            assert c.tail is not None and c.tail.kind in ("path", "plan rest")
            assert c.deadline - chunks[k + 1].send_after == pytest.approx(refresh)
            # the next message starts before it is sent: its first point is in the past
            assert chunks[k + 1].trajectory.time[0] <= chunks[k + 1].send_after - 0.05 + 1e-12
    last = chunks[-1]
    assert last.tail is None and last.deadline == float("inf")
    np.testing.assert_allclose(last.trajectory.positions[-1], tr.positions[-1])


def test_taking_the_next_message_over_continues_the_plan_exactly(slow_phase):
    """What the controller builds when the next message arrives anywhere in its window (from the
    state at reception through the points ahead) is the running plan: no join off it."""
    bounds, tr = slow_phase
    chunks = plan_chunks(tr, bounds, max_points=120, refresh_s=0.5)
    for running, new in zip(chunks, chunks[1:], strict=False):
        for t_recv in np.linspace(new.send_after, running.deadline - 1e-3, 7):
            assert takeover_deviation(running, new, float(t_recv)) < 1e-6


def test_a_short_phase_is_one_message_and_too_short_messages_are_refused(slow_phase):
    bounds, tr = slow_phase
    one = plan_chunks(tr, bounds, max_points=tr.time.shape[0], refresh_s=1.0)
    assert len(one) == 1 and one[0].tail is None
    np.testing.assert_array_equal(one[0].trajectory.positions, tr.positions)
    with pytest.raises(InputError, match="max_points_per_message 30"):
        plan_chunks(tr, bounds, max_points=30, refresh_s=1.0)
