"""Time parameterization: limits on the controller's spline, one time base, relative pose, ratio."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core.cell.config import default_cell_config
from twinfit_core.errors import InputError
from twinfit_core.execution.deviation import relative_deviation
from twinfit_core.execution.interpolation import controller_spline
from twinfit_core.execution.operation import tool_z_line
from twinfit_core.execution.path_timing import (
    TimingConfig,
    constant_speed_bound,
    corner_angles,
    parameterize_path,
    rest_to_rest_bound,
)
from twinfit_core.execution.timing import (
    TimedTrajectory,
    check_limits,
    point_to_point,
    stop_trajectory,
    ur5e_limits,
)

Q0 = np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1])


@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def line_path(cell):
    """Both TCPs 0.3 m along their tool z (IK, 600 points): a real dual-arm joint path."""
    return tool_z_line(Q0, cell, 0.3, 2000, ("left", "right"))


def dense_ratios(traj: TimedTrajectory, limits, rate=2000.0):
    """Independent check: finite differences of the controller's spline positions at 2 kHz."""
    sp = traj.spline()
    t = np.arange(0.0, sp.duration, 1.0 / rate)
    p, v, a, j = sp.evaluate(t)
    dt = 1.0 / rate
    v_fd = np.diff(p, axis=0) / dt
    a_fd = np.diff(v, axis=0) / dt
    j_fd = np.diff(a, axis=0) / dt
    return (np.max(np.abs(v_fd) / limits.velocity), np.max(np.abs(a_fd) / limits.acceleration),
            np.max(np.abs(j_fd) / limits.jerk))


def test_controller_spline_reproduces_points_and_is_quintic():
    times = np.array([0.0, 0.4, 1.0])
    pos = np.array([[0.0], [0.3], [0.5]])
    vel = np.array([[0.0], [0.8], [0.0]])
    acc = np.array([[0.0], [-0.5], [0.0]])
    sp = controller_spline(times, pos, vel, acc)
    p, v, a, _ = sp.evaluate(times)
    np.testing.assert_allclose(p, pos, atol=1e-12)
    np.testing.assert_allclose(v, vel, atol=1e-12)
    np.testing.assert_allclose(a, acc, atol=1e-12)
    cubic = controller_spline(times, pos, vel)
    pc, vc, ac, _ = cubic.evaluate(times)
    np.testing.assert_allclose(pc, pos, atol=1e-12)
    assert abs(ac[1, 0] - (-0.5)) > 1e-3  # cubic ignores the accelerations
    # before the start and after the end the controller holds
    ph, vh, _, _ = sp.evaluate(np.array([-1.0, 5.0]))
    np.testing.assert_allclose(ph[:, 0], [0.0, 0.5])
    np.testing.assert_allclose(vh, 0.0)
    # a start state before the first point: the first segment starts from it
    sp2 = controller_spline(times + 0.2, pos, vel, acc, start_state=(np.array([0.1]), np.zeros(1), np.zeros(1)))
    assert sp2.evaluate(np.array([0.0]))[0][0, 0] == pytest.approx(0.1)


def test_assembly_timing_never_exceeds_limits_on_the_controller_spline(line_path):
    limits = ur5e_limits()
    res = parameterize_path(line_path, limits)
    tr = res.trajectory
    assert res.report.ok
    rv, ra, rj = dense_ratios(tr, limits)
    assert rv <= 1.0 + 1e-6 and ra <= 1.0 + 1e-3 and rj <= 1.0 + 1e-2, (rv, ra, rj)
    # it uses the limits (not stop-and-go timidity): some limit is close to active
    assert max(res.report.velocity_ratio, res.report.acceleration_ratio, res.report.jerk_ratio) > 0.6
    # at rest at both ends, passes through the planned start and goal
    np.testing.assert_allclose(tr.positions[[0, -1]], line_path[[0, -1]], atol=1e-9)
    np.testing.assert_allclose(tr.velocities[[0, -1]], 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.accelerations[[0, -1]], 0.0, atol=1e-6)


def test_scaled_limits_hold_and_slow_down(line_path):
    limits = ur5e_limits()
    slow = limits.scaled(0.5)
    fast_t = parameterize_path(line_path, limits).trajectory.duration
    res = parameterize_path(line_path, slow)
    assert check_limits(res.trajectory, slow).ok
    assert res.trajectory.duration > 1.5 * fast_t


def test_one_time_base_and_relative_pose_within_tolerance(line_path, cell):
    limits = ur5e_limits()
    tr = parameterize_path(line_path, limits).trajectory
    assert tr.positions.shape[1] == 12  # both arms in every point, one time column
    sp = tr.spline()
    t = np.arange(0.0, sp.duration, 0.002)
    q = sp.evaluate(t)[0]
    dev = relative_deviation(q, line_path, cell, np.eye(4), np.eye(4))
    assert dev.max_translation_m < 1e-5, dev
    # desynchronizing the arms by 20 ms (what a second time base would do) is much worse
    q_late = q.copy()
    q_late[:, 6:] = sp.evaluate(np.clip(t - 0.02, 0, None))[0][:, 6:]
    dev_late = relative_deviation(q_late, line_path, cell, np.eye(4), np.eye(4))
    assert dev_late.max_translation_m > 20 * max(dev.max_translation_m, 1e-7)


@pytest.mark.parametrize("length_rad", [6.0, 10.0])
def test_ratio_against_constant_speed_and_rest_to_rest_bounds(length_rad):
    limits = ur5e_limits()
    u = np.linspace(0.0, 1.0, 2000)[:, None]
    rng = np.random.default_rng(1)
    path = rng.uniform(-0.2, 0.2, 12) + rng.uniform(-1, 1, 12) * length_rad * u  # long and gently curved
    path = path + 0.05 * np.sin(2 * np.pi * u * rng.uniform(0.5, 1.5, 12))
    res = parameterize_path(path, limits)
    bound = constant_speed_bound(path, limits.velocity)
    assert res.constant_speed_bound_s == pytest.approx(bound)
    assert res.report.ok
    # what any rest-to-rest timing needs at these limits (the constant-speed bound ignores the
    # ~0.73 s a UR5e joint needs to reach pi rad/s at 5 rad/s^2 and 50 rad/s^3)
    lower = rest_to_rest_bound(path, limits)
    assert bound < lower < bound + 0.75
    assert res.trajectory.duration <= 1.3 * lower, (res.trajectory.duration, lower, bound)
    if length_rad >= 10.0:  # long enough for the start/stop cost to fit: the 1.3 x target itself
        assert res.trajectory.duration <= 1.3 * bound, (res.trajectory.duration, bound)


def test_point_to_point_is_a_straight_line_within_limits():
    limits = ur5e_limits()
    q1 = Q0 + np.linspace(-0.5, 0.8, 12)
    tr = point_to_point(Q0, q1, limits)
    assert check_limits(tr, limits).ok
    rv, ra, rj = dense_ratios(tr, limits)
    assert max(rv, ra) <= 1.0 + 1e-3 and rj <= 1.0 + 1e-2
    frac = (tr.positions - Q0) / (q1 - Q0)  # phase synchronized: every joint at the same fraction
    np.testing.assert_allclose(frac, frac[:, :1].repeat(12, 1), atol=1e-6)


def test_stop_trajectory_decelerates_within_limits():
    limits = ur5e_limits()
    v = np.linspace(-2.0, 2.5, 12)
    a = np.linspace(1.0, -1.0, 12)
    tr = stop_trajectory(Q0, v, a, limits)
    assert check_limits(tr, limits).ok
    np.testing.assert_allclose(tr.velocities[0], v, atol=1e-9)
    np.testing.assert_allclose(tr.velocities[-1], 0.0, atol=1e-9)
    assert tr.duration < 2.0


def test_bad_input_is_an_input_error():
    limits = ur5e_limits()
    with pytest.raises(InputError):
        parameterize_path(np.zeros((10, 6)), limits)
    with pytest.raises(InputError):
        parameterize_path(np.full((10, 12), np.nan), limits)
    with pytest.raises(InputError):
        limits.scaled(1.5)


def test_noisy_dense_path_is_smoothed_within_tolerance_not_crawled():
    """IK noise of 1e-6 rad on 1,500 points must not make the jerk term (Q''') crawl the motion."""
    limits = ur5e_limits()
    u = np.linspace(0.0, 1.0, 1500)[:, None]
    rng = np.random.default_rng(2)
    smooth = rng.uniform(-1, 1, 12) * 2.0 * np.sin(np.pi * u * 0.5 + rng.uniform(0, 6, 12))
    noisy = smooth + 1e-6 * rng.standard_normal(smooth.shape)
    res_s = parameterize_path(smooth, limits)
    res_n = parameterize_path(noisy, limits)
    assert res_n.report.ok
    assert res_n.path_deviation_rad <= 1e-5
    assert res_n.trajectory.duration < 1.25 * res_s.trajectory.duration
    # the sampled trajectory stays within the tolerance of the planned points
    sp = res_n.trajectory.spline()
    q = sp.evaluate(np.arange(0.0, sp.duration, 0.002))[0]
    nearest = np.min(np.max(np.abs(q[:, None, :] - noisy[None, ::3, :]), axis=2), axis=1)
    assert nearest.max() < 0.01  # between the (every 3rd) points, never off the path


def test_sharp_corner_is_followed_not_overshot(cell):
    """A lift-then-twist path (a corner in joint space, as in the built-in bayonet) with coarse
    points: an interpolating cubic would overshoot the corner between the points; the timed motion
    must stay on the joint-linear path the planner checked."""
    limits = ur5e_limits()
    lift = tool_z_line(Q0, cell, 0.035, 1000, ("right",))  # 35 mm along the right tool z
    twist = np.repeat(lift[-1:], 31, axis=0)
    twist[:, 11] += np.linspace(0.0, np.pi / 2, 31)  # then 90 deg of the right wrist 3
    path = np.vstack([lift, twist[1:]])
    config = TimingConfig()
    timing = parameterize_path(path, limits, config)
    sp = timing.trajectory.spline()
    q = sp.evaluate(np.arange(0.0, sp.duration, 0.001))[0]
    # distance of every sample to the polyline, per joint vector (max-norm)
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.clip(np.einsum("mij,ij->mi", q[:, None, :] - a[None], ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    dist = np.min(np.max(np.abs(a[None] + t[..., None] * ab[None] - q[:, None, :]), axis=2), axis=1)
    assert dist.max() <= 2 * config.max_interpolation_deviation_rad, dist.max()
    assert timing.path_deviation_rad <= config.max_interpolation_deviation_rad
    assert check_limits(timing.trajectory, limits).ok
    # the refinement is what does it for an unsplit path: without it (and without corner stops,
    # which would split this path at its corner) the same path overshoots by far more
    loose = parameterize_path(path, limits, TimingConfig(max_interpolation_deviation_rad=1e9, corner_stop_deg=()))
    assert loose.path_deviation_rad > 10 * config.max_interpolation_deviation_rad


def test_sharp_corners_are_stopped_at_when_that_is_faster(cell):
    """The lift -> twist corner: timed as two rest-to-rest pieces joined at the corner point, which
    beats slowing a whole filter window around the corner; the arms are at rest at the corner."""
    limits = ur5e_limits()
    lift = tool_z_line(Q0, cell, 0.035, 1000, ("right",))
    twist = np.repeat(lift[-1:], 31, axis=0)
    twist[:, 11] += np.linspace(0.0, np.pi / 2, 31)
    path = np.vstack([lift, twist[1:]])
    angles = np.degrees(corner_angles(path, limits.velocity))
    corner = int(np.argmax(angles)) + 1
    assert corner == lift.shape[0] - 1 and angles.max() > 80  # the only sharp corner
    split = parameterize_path(path, limits)
    whole = parameterize_path(path, limits, TimingConfig(corner_stop_deg=()))
    assert any("corner" in n for n in split.notes), split.notes
    assert split.trajectory.duration < whole.trajectory.duration
    assert check_limits(split.trajectory, limits).ok
    tr = split.trajectory
    at_corner = np.flatnonzero(np.max(np.abs(tr.positions - path[corner]), axis=1) < 1e-12)
    assert at_corner.size >= 1
    assert np.max(np.abs(tr.velocities[at_corner])) < 1e-9 and np.max(np.abs(tr.accelerations[at_corner])) < 1e-9
    np.testing.assert_allclose(tr.positions[[0, -1]], path[[0, -1]], atol=1e-12)
    assert split.constant_speed_bound_s == pytest.approx(whole.constant_speed_bound_s, rel=1e-9)
    assert split.path_parameter[-1] == pytest.approx(split.constant_speed_bound_s, rel=1e-9)


def test_a_path_that_turns_back_stops_at_the_turn_within_the_limits(cell):
    """Down 12 cm along the tool z and back up the same line: the path stops where it turns (timed
    as one piece, its vanishing derivative there would ask for an unbounded filter window)."""
    limits = ur5e_limits()
    down = tool_z_line(Q0, cell, 0.12, 1000, ("left",))
    path = np.vstack([down, down[-2::-1]])
    timing = parameterize_path(path, limits)
    assert any("turns back" in n for n in timing.notes), timing.notes
    tr = timing.trajectory
    assert check_limits(tr, limits).ok
    turn = np.flatnonzero(np.max(np.abs(tr.positions - down[-1]), axis=1) < 1e-12)
    assert turn.size >= 1 and np.max(np.abs(tr.velocities[turn])) < 1e-9
    alone = parameterize_path(down, limits).trajectory.duration
    assert tr.duration == pytest.approx(2 * alone, rel=0.05)  # the two halves, rest to rest
