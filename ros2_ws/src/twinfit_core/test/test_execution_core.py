"""The operation (phases, grippers), pre-flight refusal and the monitoring logic, without ROS."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core.cell.config import default_cell_config
from twinfit_core.errors import TwinfitError
from twinfit_core.execution.monitor import MonitorConfig, TrajectoryClock, assess
from twinfit_core.execution.operation import OperationConfig, build_operation, tool_z_line
from twinfit_core.execution.preflight import preflight
from twinfit_core.execution.timing import check_limits, ur5e_limits

Q0 = np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2, -0.3, -1.3, 1.6, -1.8, -1.57, -0.1])
HOME = tuple(Q0 + np.tile([0.15, -0.1, 0.1, 0.0, 0.0, 0.1], 2))


@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def path(cell):
    return tool_z_line(Q0, cell, 0.05, 1000, ("left", "right"))


def test_operation_phases_in_order_with_gripper_events(cell, path):
    limits = ur5e_limits()
    op = build_operation(path, limits, start=np.array(HOME), config=OperationConfig(home=HOME), cell=cell)
    assert [p.name for p in op.phases] == ["home", "open", "transfer", "close", "assembly", "release", "retreat",
                                           "return"]
    assert {(c.arm, c.position) for c in op.phase("open").gripper} == {("left", 0.0), ("right", 0.0)}
    assert all(c.position > 0.7 for c in op.phase("close").gripper)
    assert [(c.arm, c.position) for c in op.phase("release").gripper] == [("right", 0.0)]
    for prev, nxt in zip(op.phases, op.phases[1:], strict=False):  # continuous
        np.testing.assert_allclose(nxt.trajectory.positions[0], prev.trajectory.positions[-1], atol=1e-9)
    np.testing.assert_allclose(op.phase("assembly").trajectory.positions[[0, -1]], path[[0, -1]], atol=1e-9)
    # retreat: R2's TCP 5 cm back along its tool z, R1 still
    rt = op.phase("retreat").trajectory
    assert np.max(np.abs(rt.positions[:, :6] - rt.positions[0, :6])) < 1e-12
    from twinfit_core.kinematics.ur5e import fk

    tcp = cell.tool.tool0_tcp
    a, b = fk(rt.positions[[0, -1], 6:], tool=tcp)
    assert np.linalg.norm(b[:3, 3] - a[:3, 3]) == pytest.approx(0.05, abs=1e-6)
    assert np.dot(b[:3, 3] - a[:3, 3], a[:3, 2]) < 0
    for p in op.phases:
        assert check_limits(p.trajectory, limits).ok, p.name
    assert preflight(op, limits, start_state=np.array(HOME)).ok


def test_approach_pick_step(cell, path):
    op = build_operation(path, ur5e_limits(), start=np.array(HOME),
                         config=OperationConfig(home=HOME, pick="approach", approach_distance_m=0.03), cell=cell)
    names = [p.name for p in op.phases]
    assert names.index("transfer") < names.index("approach") < names.index("close")
    np.testing.assert_allclose(op.phase("approach").trajectory.positions[-1], path[0], atol=1e-9)


def test_collision_checker_refuses_a_colliding_transfer(cell, path):
    def everything_collides(qa, qb):
        return np.zeros(qa.shape[0], dtype=bool)

    with pytest.raises(TwinfitError, match="collides"):
        build_operation(path, ur5e_limits(), start=np.array(HOME), config=OperationConfig(home=HOME), cell=cell,
                        collision_free=everything_collides)


def test_preflight_refuses_start_mismatch_limits_and_range(cell, path):
    limits = ur5e_limits()
    op = build_operation(path, limits, start=np.array(HOME), config=OperationConfig(home=HOME), cell=cell)
    off = np.array(HOME)
    off[3] += 0.1
    res = preflight(op, limits, start_state=off)
    assert not res.ok and "start state" in res.reason
    res = preflight(op, limits.scaled(0.5), start_state=np.array(HOME))  # timed for faster limits
    assert not res.ok and "exceeds the joint limits" in res.reason
    bad = path.copy()
    bad[:, 2] = np.linspace(1.5, 3.3, bad.shape[0])
    op_bad = build_operation(bad, limits, start=np.array(HOME), config=OperationConfig(home=HOME), cell=cell)
    res = preflight(op_bad, limits, start_state=np.array(HOME))
    assert not res.ok and "joint position range" in res.reason
    res = preflight(op, limits, start_state=None)
    assert not res.ok and "no joint state" in res.reason


def test_monitor_stale_tracking_and_scaling():
    cfg = MonitorConfig(tracking_error_rad=0.05, stale_s=0.2)
    q = np.zeros(12)
    assert assess(cfg, now=1.0, expected=q, measured=q + 0.01, last_state_time=0.95).ok
    v = assess(cfg, now=1.0, expected=q, measured=q, last_state_time=0.7)
    assert not v.ok and "stale" in v.reason
    v = assess(cfg, now=1.0, expected=q, measured=q + np.eye(12)[4] * 0.06, last_state_time=0.99)
    assert not v.ok and "joint 4" in v.reason
    v = assess(cfg, now=1.0, expected=q, measured=q, last_state_time=0.99, speed_scalings=(1.0, 0.5))
    assert not v.ok and "speed scaling" in v.reason
    assert not assess(cfg, now=1.0, expected=q, measured=None, last_state_time=None).ok


def test_trajectory_clock_follows_speed_scaling():
    clock = TrajectoryClock(start=10.0)
    assert clock.advance(9.5) == 0.0
    assert clock.advance(11.0, 1.0) == pytest.approx(1.0)
    assert clock.advance(12.0, 0.5) == pytest.approx(1.5)
    assert clock.advance(13.0, 0.0) == pytest.approx(1.5)


def test_transfers_are_checked_against_the_cell_collision_world(cell):
    from twinfit_core.collision.world import CellCollisionWorld

    world = CellCollisionWorld(cell)
    free_start = np.array([-0.07, -1.48, 1.81, -1.11, -1.79, 0.15, 0.2, -1.78, 1.07, -1.1, -1.77, -0.19])
    ok = build_operation(tool_z_line(free_start, cell, 0.05, 1000, ("left", "right")), ur5e_limits(),
                         cell=cell, collision_free=world.check_edges)
    assert "collision checks skipped (no collision world)" not in ok.notes
    assert world.check(ok.phase("transfer").trajectory.positions).colliding.sum() == 0
    # Q0 puts the left arm into the table: the transfer there is refused
    with pytest.raises(TwinfitError, match="collides"):
        build_operation(tool_z_line(Q0, cell, 0.05, 1000, ("left", "right")), ur5e_limits(), cell=cell,
                        collision_free=world.check_edges)
