"""Controlled stops along the planned motion (twinfit_core.execution.stop)."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core.cell.config import default_cell_config
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.execution.deviation import relative_deviation
from twinfit_core.execution.operation import tool_z_line
from twinfit_core.execution.path_timing import parameterize_path
from twinfit_core.execution.stop import path_speed_ramp, stop_along_path
from twinfit_core.execution.timing import check_limits, stop_trajectory, ur5e_limits

# collision-free in the default cell (as tests/test_execution_nodes.py's Q_START)
Q_FREE = np.array([-0.07, -1.48, 1.81, -1.11, -1.79, 0.15, 0.2, -1.78, 1.07, -1.1, -1.77, -0.19])
LIMITS = ur5e_limits()


@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def timed(cell):
    """Both TCPs 0.2 m along their tool z (IK; collision-free in the default cell), timed: a real
    dual-arm phase trajectory."""
    path = tool_z_line(Q_FREE, cell, 0.2, 2000, ("left", "right"))
    return path, parameterize_path(path, LIMITS).trajectory


def test_path_speed_ramp_goes_from_one_to_rest_within_its_limits():
    A, J = 3.0, 20.0
    t = np.linspace(0.0, 2.0, 20001)
    s, v, a, T = path_speed_ramp(t, A, J)
    assert v[0] == 1.0 and a[0] == 0.0
    assert v[t >= T].max() == 0.0 and np.all(np.diff(v) <= 1e-12)
    assert np.max(np.abs(a)) <= A + 1e-9
    jerk = np.diff(a) / np.diff(t)
    assert np.max(np.abs(jerk)) <= J * (1 + 1e-6)
    # a symmetric S-curve from 1 to 0 covers half its duration; s is the integral of v
    assert s[-1] == pytest.approx(T / 2, rel=1e-9)
    np.testing.assert_allclose(s[1:], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)), atol=1e-7)


def test_stop_stays_on_the_planned_path_within_limits_from_any_instant(timed, cell):
    path, tr = timed
    plan = tr.spline()
    dense = plan.evaluate(np.linspace(0.0, tr.duration, 4000))[0]
    kinds = set()
    for t_now in np.linspace(0.0, tr.duration * 0.95, 12):
        stop = stop_along_path(tr, float(t_now), LIMITS, lead_s=0.2)
        kinds.add(stop.kind)
        assert stop.kind in ("path", "plan rest")
        assert check_limits(stop.trajectory, LIMITS).ok
        assert stop.trajectory.velocities[-1].max() == 0.0
        # every state the controller will command lies on the planned motion: within half a step of
        # the 4,000 plan samples, and within 1e-6 rad of the plan at the warped time
        q = stop.trajectory.spline().evaluate(np.arange(stop.trajectory.time[0], stop.t_rest, 0.002))[0]
        off = np.max(np.min(np.max(np.abs(q[:, None, :] - dense[None]), axis=2), axis=1))
        assert off < 0.5 * np.max(np.abs(np.diff(dense, axis=0))) + 1e-6, off
        assert stop.path_deviation_rad < 1e-6
        # both arms on one time base: the parts' relative pose follows the plan (FK of both arms)
        dev = relative_deviation(q, path, cell, np.eye(4), np.eye(4))
        assert dev.max_translation_m < 1e-5, dev
    assert "path" in kinds


def test_a_straight_ruckig_stop_leaves_the_path_the_path_stop_does_not(timed):
    path, tr = timed
    plan = tr.spline()
    dense = plan.evaluate(np.linspace(0.0, tr.duration, 20000))[0]
    t_now = 0.1 * tr.duration
    stop = stop_along_path(tr, t_now, LIMITS, lead_s=0.2)
    assert stop.kind == "path"
    p, v, a, _ = plan.evaluate(stop.t_start)
    straight = stop_trajectory(p[0], v[0], a[0], LIMITS)

    def off_path(q):
        return max(float(np.max(np.min(np.max(np.abs(c[:, None, :] - dense[None]), axis=2), axis=1)))
                   for c in np.array_split(q, max(1, q.shape[0] // 16)))

    q_path = stop.trajectory.spline().evaluate(np.arange(stop.t_start, stop.t_rest, 0.002))[0]
    step = float(np.max(np.abs(np.diff(dense, axis=0))))  # between the plan samples
    assert off_path(straight.positions) > 1e-3 > 5 * step  # a straight stop: millirad off the checked motion
    assert off_path(q_path) < 0.5 * step + 1e-6


def test_the_stop_is_the_running_motion_until_its_start_so_a_late_message_continues_it(timed):
    _, tr = timed
    plan = tr.spline()
    t_now = 0.3 * tr.duration
    stop = stop_along_path(tr, t_now, LIMITS, lead_s=0.25)
    assert stop.trajectory.time[0] <= t_now < stop.t_start
    assert stop.t_start >= t_now + 0.25 - 1e-9
    # same time base as the running trajectory: identical commanded state up to the stop's start,
    # wherever in [t_now, t_start] the controller receives it
    t = np.linspace(t_now, stop.t_start, 200)
    for got, want in zip(stop.trajectory.spline().evaluate(t)[:3], plan.evaluate(t)[:3], strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    # after it the speed drops: the stop ends before the plan would have
    assert stop.t_rest < tr.time[-1]


def test_near_the_end_the_plans_own_remainder_is_the_stop(timed):
    _, tr = timed
    stop = stop_along_path(tr, tr.duration - 0.15, LIMITS, lead_s=0.2)
    assert stop.kind == "plan rest"
    assert stop.t_rest == pytest.approx(tr.time[-1])
    np.testing.assert_allclose(stop.trajectory.positions[-1], tr.positions[-1])
    done = stop_along_path(tr, tr.duration + 1.0, LIMITS)
    assert done.kind == "rest"


def test_without_a_feasible_ramp_the_plan_runs_to_its_next_standstill(cell):
    """A lift -> twist path is timed with a stop at its corner: a stop that no ramp can make within
    the limits ends at that corner, on the plan, not on a straight line off it."""
    lift = tool_z_line(Q_FREE, cell, 0.035, 1000, ("right",))
    twist = np.repeat(lift[-1:], 31, axis=0)
    twist[:, 11] += np.linspace(0.0, np.pi / 2, 31)
    timing = parameterize_path(np.vstack([lift, twist[1:]]), LIMITS)
    tr = timing.trajectory
    rest = np.flatnonzero(np.max(np.abs(tr.velocities), axis=1) < 1e-12)
    corner = rest[(rest > 0) & (rest < tr.time.shape[0] - 1)]
    assert corner.size, timing.notes  # an interior standstill (the corner stop)
    t_corner = float(tr.time[corner[0]])
    stop = stop_along_path(tr, 0.3 * t_corner, LIMITS, lead_s=0.05, deceleration_factors=(80.0,),
                           jerk_factors=(80.0,))
    assert stop.kind == "plan rest" and stop.t_rest == pytest.approx(t_corner)
    np.testing.assert_allclose(stop.trajectory.positions[-1], tr.positions[corner[0]])
    assert check_limits(stop.trajectory, LIMITS).ok


def test_straight_fallback_is_collision_checked(timed, cell):
    """Ramps far beyond the limits and no following of the plan force the straight fallback; it is
    checked on the real collision world."""
    _, tr = timed
    world = CellCollisionWorld(cell)
    stop = stop_along_path(tr, 0.4 * tr.duration, LIMITS, lead_s=0.2, deceleration_factors=(80.0,),
                           jerk_factors=(80.0,), collision_free=world.check_edges, max_follow_s=0.0)
    assert stop.kind == "straight"
    assert check_limits(stop.trajectory, LIMITS).ok
    assert stop.collision_free is True
    assert stop.path_deviation_rad > 0.0
    # the same stop on a line through the table (the left arm in it) is found colliding ...
    into_table = np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1])
    assert not world.check_edges(into_table[None], into_table[None])[0]
    line = tool_z_line(into_table, cell, 0.3, 2000, ("left", "right"))
    tr2 = parameterize_path(line, LIMITS).trajectory
    bad = stop_along_path(tr2, 0.4 * tr2.duration, LIMITS, lead_s=0.2, deceleration_factors=(80.0,),
                          jerk_factors=(80.0,), collision_free=world.check_edges, max_follow_s=0.0)
    # ... so the stop follows the (checked) plan to its standstill instead, and says why
    assert bad.kind == "plan rest" and any("COLLIDES" in n for n in bad.notes), bad.notes
    assert bad.t_rest == pytest.approx(tr2.time[-1])
