"""The operation (phases, grippers), pre-flight refusal and the monitoring logic, without ROS."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core.cell.config import default_cell_config
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.monitor import MonitorConfig, TrajectoryClock, assess
from twinfit_core.execution.operation import (
    OperationConfig,
    build_operation,
    representation_near,
    tool_z_line,
)
from twinfit_core.execution.preflight import preflight
from twinfit_core.execution.routes import route_candidates, transfer_route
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
                                           "put_down", "return"]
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


def test_the_operation_executes_the_plans_gripper_events(cell, path):
    from twinfit_core.errors import InputError
    from twinfit_core.plan import GripperEvent

    limits = ur5e_limits()
    last = path.shape[0] - 1
    events = [GripperEvent("left", 0.61, 0), GripperEvent("right", 0.55, 0), GripperEvent("right", 0.02, last),
              GripperEvent("left", 0.3, last)]
    op = build_operation(path, limits, start=np.array(HOME), config=OperationConfig(home=HOME), cell=cell,
                         gripper_events=events)
    assert [(c.arm, c.position) for c in op.phase("close").gripper] == [("left", 0.61), ("right", 0.55)]
    assert [(c.arm, c.position) for c in op.phase("release").gripper] == [("right", 0.02), ("left", 0.3)]
    # opening both at home (to receive the parts) is the operation's own step
    assert {(c.arm, c.position) for c in op.phase("open").gripper} == {("left", 0.0), ("right", 0.0)}
    with pytest.raises(InputError, match="inside the assembly motion"):
        build_operation(path, limits, config=OperationConfig(home=HOME), cell=cell,
                        gripper_events=events + [GripperEvent("left", 0.0, last // 2)])
    with pytest.raises(InputError, match="open the right gripper"):
        build_operation(path, limits, config=OperationConfig(home=HOME), cell=cell, gripper_events=events[:2])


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


def test_after_release_checker_checks_the_release_retreat_and_return_only(cell, path):
    """``collision_free_after_release`` sees exactly the release pose, the retreat and the return;
    the transfers before the release go to ``collision_free``; without it a note says so."""
    seen: dict[str, list[np.ndarray]] = {"before": [], "after": []}

    def recorder(key):
        def check(qa, qb):
            seen[key].append(np.concatenate([qa, qb]))
            return np.ones(qa.shape[0], dtype=bool)
        return check

    cfg = OperationConfig(home=HOME)
    op = build_operation(path, ur5e_limits(), start=np.array(HOME), config=cfg, cell=cell,
                         collision_free=recorder("before"), collision_free_after_release=recorder("after"))
    assert "retreat/return checked without the parts" not in op.notes
    after = np.concatenate(seen["after"])
    before = np.concatenate(seen["before"])
    for q in (path[-1], op.phase("retreat").trajectory.positions[-1], np.array(HOME)):
        assert np.min(np.max(np.abs(after - q), axis=1)) < 1e-9  # release pose, retreat, return (home)
    # nothing of the transfer to the assembly start (R2 at the start) nor of the assembly reaches it
    assert np.min(np.max(np.abs(after - path[0]), axis=1)) > 1e-3
    assert np.min(np.max(np.abs(before - path[0]), axis=1)) < 1e-9
    assert np.min(np.max(np.abs(before - op.phase("retreat").trajectory.positions[-1]), axis=1)) > 1e-3

    def release_collides(qa, qb):
        return np.zeros(qa.shape[0], dtype=bool)

    with pytest.raises(TwinfitError, match="the release collides"):
        build_operation(path, ur5e_limits(), start=np.array(HOME), config=cfg, cell=cell,
                        collision_free=recorder("before"), collision_free_after_release=release_collides)
    op = build_operation(path, ur5e_limits(), start=np.array(HOME), config=cfg, cell=cell,
                         collision_free=recorder("before"))
    assert "retreat/return checked without the parts" in op.notes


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


# Plan starts of the built-in assembly (GPW-IK / single-arm CPW-IK placements, grippers open) whose
# straight joint line from the default home collides; the route that frees each one differs
RIGHT_FIRST_GOAL = [-0.7, -0.37, -1.09, 0.42, -1.29, 0.61, -1.88, -0.62, -2.33, -3.14, -0.52, 2.39]
VIA_READY_GOAL = [-0.45, -0.68, 1.69, -3.24, 1.63, 2.6, -3.05, -1.23, -1.83, -3.66, -2.15, 0.32]
SEARCHED_GOAL = [-0.57, -0.47, 1.1, -3.68, 1.06, 1.79, -2.67, -1.46, -1.67, -4.46, -1.5, 1.54]


@pytest.fixture(scope="module")
def world(cell):
    from twinfit_core.collision.world import CellCollisionWorld

    return CellCollisionWorld(cell)


@pytest.mark.parametrize("goal, kind", [(RIGHT_FIRST_GOAL, "right first"), (VIA_READY_GOAL, "via ready"),
                                        (SEARCHED_GOAL, "searched")])
def test_a_transfer_whose_direct_line_collides_takes_a_free_route(world, goal, kind):
    home, goal = np.array(OperationConfig().home), np.array(goal)
    assert not world.check(goal[None]).colliding[0]
    assert not world.check_edges(home[None], goal[None])[0]  # the straight joint line collides
    limits = ur5e_limits()
    tr, route = transfer_route("transfer", home, goal, limits, world.check_edges, home=home)
    assert route.startswith(kind), route
    np.testing.assert_allclose(tr.positions[[0, -1]], [home, goal], atol=1e-9)
    np.testing.assert_allclose(tr.velocities[[0, -1]], 0.0, atol=1e-9)
    assert np.all(np.diff(tr.time) > 0)
    assert np.max(np.abs(np.diff(tr.positions, axis=0))) <= np.pi * np.max(np.diff(tr.time)) * 1.001  # continuous
    assert check_limits(tr, limits).ok
    assert world.check_edges(tr.positions[:-1], tr.positions[1:]).all()  # the whole sampled route is free
    # the return from there takes a free route as well (the route search starts from the other end)
    back, _ = transfer_route("return", goal, home, limits, world.check_edges, home=home)
    assert world.check_edges(back.positions[:-1], back.positions[1:]).all()


def test_routes_are_tried_in_order_and_one_arm_moves_at_a_time_when_both_together_collide():
    def one_arm_at_a_time(qa, qb):
        moving = np.abs(np.asarray(qb) - np.asarray(qa)) > 1e-12
        return ~(moving[:, :6].any(axis=1) & moving[:, 6:].any(axis=1))

    names = [n for n, _ in route_candidates(np.array(HOME), Q0, np.array(OperationConfig().home))]
    assert names[:3] == ["direct", "left first", "right first"] and len(names) == len(set(names))
    tr, route = transfer_route("transfer", np.array(HOME), Q0, ur5e_limits(), one_arm_at_a_time)
    assert route == "left first"
    left_done = np.max(np.abs(tr.positions[:, :6] - Q0[:6]), axis=1) < 1e-9
    right_moved = np.max(np.abs(tr.positions[:, 6:] - np.array(HOME)[6:]), axis=1) > 1e-9
    assert np.all(left_done[right_moved])  # the right arm only moves once the left one has arrived


def test_a_transfer_without_a_free_route_is_refused():
    # a wall at the left shoulder pan = 0.2 rad that no edge may cross: home (0.45) and Q0 (0.3) ...
    def wall(qa, qb):
        lo, hi = np.minimum(qa[:, 0], qb[:, 0]), np.maximum(qa[:, 0], qb[:, 0])
        return ~((lo <= 0.2) & (hi >= 0.2))

    goal = Q0.copy()
    goal[0] = -0.3  # ... the goal is behind it
    with pytest.raises(TwinfitError, match="transfer motion collides: none of .* routes"):
        transfer_route("transfer", np.array(HOME), goal, ur5e_limits(), wall, search_iterations=60)
    with pytest.raises(TwinfitError, match="return motion collides: its start configuration"):
        transfer_route("return", goal, np.array(HOME), ur5e_limits(), lambda qa, qb: qa[:, 0] > 0.0)


def test_assembly_path_is_shifted_by_whole_turns_into_homes_representation(cell):
    path = np.tile(Q0, (5, 1))
    path[:, 7] = np.linspace(3.1, 3.0, 5)  # right shoulder lift: the upper arm backwards (= -3.18 rad)
    path[:, 11] = np.linspace(1.0, -6.0, 5)  # right wrist 3: a turn more would leave its +-2 pi range
    lower, upper = np.tile(cell.limits.lower, 2), np.tile(cell.limits.upper, 2)
    shifted, shifts = representation_near(path, np.array(OperationConfig().home), (lower, upper))
    np.testing.assert_allclose(shifts[7], -2 * np.pi)
    assert np.count_nonzero(shifts) == 1 and shifts[11] == 0.0
    np.testing.assert_allclose(shifted[:, 7], path[:, 7] - 2 * np.pi)
    op = build_operation(path, ur5e_limits(), config=OperationConfig(home=HOME), cell=cell)
    np.testing.assert_allclose(op.phase("assembly").trajectory.positions[0], shifted[0], atol=1e-9)
    assert any("whole turns" in n for n in op.notes)


def test_the_operation_is_read_from_the_streamers_parameter_file(tmp_path):
    """What the planner checks plans against: the repository's execution.yaml is the default
    operation; a changed home and pick step are read; a wildcard section counts under the node's
    own; missing files, sections and bad values are one-line InputErrors."""
    from pathlib import Path

    from twinfit_core.execution.operation import load_operation_config

    repo = Path(__file__).resolve().parents[4]
    assert load_operation_config(repo / "config" / "execution.yaml") == OperationConfig()
    home = [0.1, -2.0, 2.0, -1.5, -1.5, 0.0, 0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0]
    f = tmp_path / "exec.yaml"
    f.write_text(f"/**:\n  ros__parameters:\n    pick: approach\n"
                 f"trajectory_streamer:\n  ros__parameters:\n    home: {home}\n    retreat_distance_m: 0.08\n"
                 f"    stale_s: 0.2\n")
    op = load_operation_config(f)
    assert op.home == tuple(home) and op.pick == "approach" and op.retreat_distance_m == 0.08
    assert op.approach_distance_m == OperationConfig().approach_distance_m
    with pytest.raises(InputError, match="cannot read the execution parameters"):
        load_operation_config(tmp_path / "missing.yaml")
    f.write_text("fake_ur_left:\n  ros__parameters:\n    arm: left\n")
    with pytest.raises(InputError, match="no 'trajectory_streamer: ros__parameters:' section"):
        load_operation_config(f)
    f.write_text("trajectory_streamer:\n  ros__parameters:\n    home: [0.0, 1.0]\n")
    with pytest.raises(InputError, match="home needs 12 joint values"):
        load_operation_config(f)
    f.write_text("trajectory_streamer:\n  ros__parameters:\n    retreat_distance_m: far\n")
    with pytest.raises(InputError, match="operation parameter 'retreat_distance_m'"):
        load_operation_config(f)
