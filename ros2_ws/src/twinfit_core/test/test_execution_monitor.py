"""Execution monitoring faults without ROS: speed scaling units and pauses, non-finite and
future-stamped states, the parts' relative pose, the grippers' close and the assembly motion's
collision check with the parts held."""

from __future__ import annotations

import math

import numpy as np
import pytest
from twinfit_core.cell.config import default_cell_config
from twinfit_core.execution.assembly_check import assembly_motion_problem, holding_world
from twinfit_core.execution.grip_check import grip_problem, knuckle_on_part
from twinfit_core.execution.monitor import MonitorConfig, PauseWatch, TrajectoryClock, assess, scaling_factor
from twinfit_core.execution.operation import tool_z_line
from twinfit_core.execution.relative_monitor import (
    RelativePoseMonitor,
    assembly_clearance,
    relative_pose_bound,
)
from twinfit_core.execution.timing import TimedTrajectory
from twinfit_core.freeflying.builtin_assembly import builtin_assembly
from twinfit_core.grasps import assembly_grasps

Q = np.array([-0.07, -1.48, 1.81, -1.11, -1.79, 0.15, 0.2, -1.78, 1.07, -1.1, -1.77, -0.19])


def test_speed_scaling_in_the_drivers_percent_and_as_a_fraction():
    assert scaling_factor(50.0, "percent") == 0.5
    assert scaling_factor(100.0, "percent") == 1.0
    assert scaling_factor(0.5, "fraction") == 0.5
    assert scaling_factor(0.5, "percent") == 0.005  # a fraction read as percent is nearly a pause
    assert scaling_factor(250.0, "percent") == 1.0 and scaling_factor(-3.0, "percent") == 0.0
    assert scaling_factor(None, "percent") == 1.0  # nothing received: full speed
    assert math.isnan(scaling_factor(float("nan"), "percent"))
    assert math.isnan(scaling_factor(float("inf"), "fraction"))
    with pytest.raises(ValueError, match="percent, fraction"):
        scaling_factor(1.0, "per mille")


def test_the_clock_follows_the_factor_and_a_nan_does_not_advance_it():
    clock = TrajectoryClock(start=0.0)
    assert clock.advance(1.0, 0.5) == pytest.approx(0.5)
    assert clock.advance(2.0, float("nan")) == pytest.approx(0.5)
    assert clock.advance(3.0, 1.0) == pytest.approx(1.5)


def test_a_scaled_controller_counts_the_wait_for_the_stamp_at_its_factor():
    """Taken up 0.1 s before its stamp at half speed, a trajectory begins 0.2 s after reception."""
    clock = TrajectoryClock(start=0.0, delay=0.1)
    assert clock.advance(0.15, 0.5) == 0.0
    assert clock.advance(0.2, 0.5) == pytest.approx(0.0, abs=1e-12)
    assert clock.advance(1.2, 0.5) == pytest.approx(0.5)
    full = TrajectoryClock(start=0.0, delay=0.1)
    assert full.advance(1.1, 1.0) == pytest.approx(1.0)


def test_a_controller_taking_a_message_up_after_its_stamp_starts_that_far_along():
    """Taken up 0.2 s after its stamp, a trajectory is sampled at the current time of its time base:
    0.2 s along at once, then advancing at the scaling."""
    clock = TrajectoryClock(start=1.0, delay=-0.2)
    assert clock.advance(1.0, 1.0) == pytest.approx(0.2)
    assert clock.advance(1.5, 1.0) == pytest.approx(0.7)
    assert clock.advance(2.5, 0.5) == pytest.approx(1.2)


def assess_q(**kwargs):
    cfg = kwargs.pop("cfg", MonitorConfig())
    measured = kwargs.pop("measured", Q)
    return assess(cfg, now=10.0, expected=Q, measured=measured, last_state_time=kwargs.pop("t", 9.99), **kwargs)


def test_non_finite_joint_states_and_scalings_are_faults():
    assert assess_q().ok
    bad = Q.copy()
    bad[3] = np.nan
    v = assess_q(measured=bad)
    assert not v.ok and "NaN or infinite" in v.reason and "index 3" in v.reason
    bad[3] = np.inf
    assert not assess_q(measured=bad).ok
    v = assess_q(speed_scalings=(float("nan"), float("nan")))
    assert not v.ok and "speed scalings contain NaN" in v.reason
    assert not assess_q(t=float("nan")).ok


def test_stamps_in_the_future_beyond_the_tolerance_are_faults():
    assert assess_q(t=10.05).ok  # within 0.1 s
    v = assess_q(t=9.99, newest_state_time=10.5)
    assert not v.ok and "0.50 s in the future" in v.reason


def test_nearly_equal_scalings_are_equal_and_unequal_ones_stop():
    assert assess_q(speed_scalings=(1.0, 0.999)).ok  # 100 % vs 99.9 %
    v = assess_q(speed_scalings=(0.5, 1.0))
    assert not v.ok and "50.0 % vs 100.0 %" in v.reason and not v.paused


def test_a_pause_longer_than_the_timeout_ends_with_its_reason():
    cfg = MonitorConfig(pause_timeout_s=5.0)
    watch = PauseWatch()
    assert watch.update(100.0, (0.0, 0.0), cfg.pause_factor) == 0.0
    assert watch.update(103.0, (0.0, 0.0), cfg.pause_factor) == pytest.approx(3.0)
    assert assess_q(cfg=cfg, speed_scalings=(0.0, 0.0), paused_s=3.0).ok
    assert watch.update(104.0, (0.5, 0.5), cfg.pause_factor) == 0.0  # resumed: the watch restarts
    assert watch.update(105.0, (0.0, 0.0), cfg.pause_factor) == 0.0
    paused = watch.update(110.5, (0.0, 0.0), cfg.pause_factor)
    v = assess_q(cfg=cfg, speed_scalings=(0.0, 0.0), paused_s=paused)
    assert not v.ok and v.paused and v.reason.startswith("paused for 5.0 s"), v.reason


def builtin_monitor(fraction: float = 0.5) -> RelativePoseMonitor:
    parts = builtin_assembly()
    lg, rg = assembly_grasps(parts)
    bound = relative_pose_bound(assembly_clearance(parts), fraction, 0.001)
    return RelativePoseMonitor(default_cell_config(), lg, rg, bound, parts.moving.vertices)


def test_relative_pose_bound_from_the_clearance_or_explicit():
    b = relative_pose_bound(assembly_clearance(builtin_assembly()), 0.5, 0.001)
    assert b.bound_m == pytest.approx(0.000175) and "0.350 mm clearance" in b.describe()
    b = relative_pose_bound(None, 0.5, 0.001)
    assert b.bound_m == 0.001 and "relative_pose_tolerance_m" in b.source


def test_a_joint_offset_far_below_the_joint_tolerance_breaks_the_relative_pose_bound():
    mon = builtin_monitor()
    assert mon.deviation(Q, Q) == pytest.approx(0.0, abs=1e-12)
    off = Q.copy()
    off[6] += 0.002  # R2's shoulder pan, 40x below the 0.05 rad joint tolerance
    d = mon.deviation(Q, off)
    assert 0.0005 < d < 0.005, d
    reason = mon.check(Q, off)
    assert "relative pose deviation of the parts" in reason and "mm" in reason and "0.175 mm" in reason
    # R2's wrist 3 turns B2 about the TCP axis: counted by its lever on the part's corners
    rot = Q.copy()
    rot[11] += 0.01
    origin_only = RelativePoseMonitor(mon.cell, mon.left_grasp, mon.right_grasp, mon.bound)
    assert mon.deviation(Q, rot) > 0.0001 > origin_only.deviation(Q, rot) * 2
    nan = Q.copy()
    nan[0] = np.nan
    assert mon.check(Q, nan)


def test_gripper_close_on_the_part_missing_or_short():
    cell = default_cell_config()
    parts = builtin_assembly()
    lg, rg = assembly_grasps(parts)
    expected = knuckle_on_part(cell, parts.moving.vertices, rg, 0.7929)
    assert 0.3 < expected < 0.75  # B2 is narrower than the open stroke and wider than nothing
    assert knuckle_on_part(cell, parts.static.vertices, lg, 0.2) == 0.2  # never beyond the command
    assert grip_problem("right", expected + 0.01, expected, 0.05) == ""
    missing = grip_problem("right", 0.7929, expected, 0.05)
    assert "closed past its part" in missing and "part missing" in missing
    short = grip_problem("right", 0.1, expected, 0.05)
    assert "stopped short" in short
    assert "no joint state" in grip_problem("left", None, expected, 0.05)
    assert "not finite" in grip_problem("left", float("nan"), expected, 0.05)


def test_assembly_motion_checked_with_the_parts_held():
    """R1's TCP goes down to 4 cm above the table and back up: free for the arms, but B1 reaches
    5 cm beyond R1's TCP into the table."""
    cell = default_cell_config()
    parts = builtin_assembly()
    lg, rg = assembly_grasps(parts)
    world = holding_world(cell, (parts.static.vertices, parts.static.faces),
                          (parts.moving.vertices, parts.moving.faces), lg, rg)
    low = np.array([0.0, -2.07, 2.72, -2.21, -1.5708, 0.0, *Q[6:]])
    up = tool_z_line(low, cell, -0.12, 1000, ("left",))
    dip = np.vstack([up[::-1], up[1:]])
    times = np.arange(dip.shape[0]) * 0.01
    zeros = np.zeros_like(dip)
    colliding = TimedTrajectory(times, dip, zeros, zeros)
    reason = assembly_motion_problem(colliding, world.check_edges)
    assert reason.startswith("the assembly motion collides with the parts held"), reason
    # the upper part of the same line, where B1 stays clear of the table
    high = TimedTrajectory(times[:40], up[-40:], zeros[:40], zeros[:40])
    assert assembly_motion_problem(high, world.check_edges) == ""
