"""The end of the operation: R2's release opening and retreat, R1's put-down pose for the pair's size.

Geometry of the release and the retreat on made-up points (capsule model), then the built-in
bayonet's demo plan and the dataset's 06397 (a 0.5 m pair the fixed home put into the table) with
their real meshes and the real collision world."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from twinfit_core import grasps, pipeline, se3
from twinfit_core.cell.config import default_cell_config
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.execution.limits import cell_bounds
from twinfit_core.execution.operation import AFTER_RELEASE_PHASES, OperationConfig, build_operation
from twinfit_core.execution.operation_end import OperationEnd, pair_bottom
from twinfit_core.execution.preflight import preflight
from twinfit_core.execution.timing import check_limits
from twinfit_core.freeflying.builtin_assembly import builtin_assembly
from twinfit_core.kinematics.ur5e import fk

REPO = Path(__file__).resolve().parents[4]
CLEARANCE = 0.012  # the default cell's margin (0.01 m) plus grasps.RELEASE_SLACK_M


def _box(lo, hi, spacing: float = 0.005) -> np.ndarray:
    """Points filling the box [lo, hi] (m) about ``spacing`` apart: a made-up part in a TCP frame."""
    axes = [np.linspace(a, b, int(np.ceil((b - a) / spacing)) + 1) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


# --------------------------------------------------------------------------- release and retreat geometry
def test_the_release_opening_clears_the_part_and_stays_off_what_lies_beside_the_fingers():
    """B2 a 20 mm bar between the pads (its frame = the TCP frame), B1 two blocks beside the fingers:
    wide open, the pads would reach into B1; R2 opens to the bar's width plus the clearance instead."""
    bar = _box((-0.01, -0.01, -0.005), (0.01, 0.01, 0.06))
    blocks = np.vstack([_box((-0.01, 0.062, -0.03), (0.01, 0.08, 0.0)), _box((-0.01, -0.08, -0.03), (0.01, -0.062, 0.0))])
    grasp = np.eye(4)  # B2 in R2's TCP frame; assembled: B1 in B2's frame at identity too
    opening = grasps.release_opening(blocks, bar, np.eye(4), grasp, 0.085, CLEARANCE)
    assert opening == pytest.approx(grasps.grip_opening(bar, grasp, 0.085, CLEARANCE))
    assert opening == pytest.approx(0.02 + 2 * CLEARANCE)
    assert grasps.release_clearance(blocks, bar, np.eye(4), grasp, opening) >= CLEARANCE - 1e-9
    assert grasps.release_clearance(blocks, bar, np.eye(4), grasp, 0.085) < CLEARANCE  # wide open: into B1
    # nothing beside the fingers: the widest opening is the clearest one
    assert grasps.release_opening(bar[:1] + [0.0, 0.0, 0.3], bar, np.eye(4), grasp, 0.085, CLEARANCE) == \
        pytest.approx(0.085)


def test_the_retreat_distance_is_how_far_the_fingers_must_move_to_leave_the_part():
    bar = _box((-0.01, -0.01, -0.005), (0.01, 0.01, 0.06))
    opening = 0.02 + 2 * CLEARANCE
    back = grasps.retreat_distance(bar, opening, np.array([0.0, 0.0, -1.0]), CLEARANCE)
    # the fingertips (0.005 m beyond the TCP, radius 0.011) behind the bar's near end, plus the clearance
    assert back == pytest.approx(0.005 + 0.011 + CLEARANCE + 0.005, abs=1.01e-3)
    side = grasps.retreat_distance(bar, opening, np.array([1.0, 0.0, 0.0]), CLEARANCE)
    assert side == pytest.approx(0.01 + 0.011 + CLEARANCE, abs=1.01e-3)  # the pads slide off the bar's side
    # a long part along x: sliding out sideways is farther than the reach allowed
    rod = _box((-0.5, -0.01, -0.005), (0.5, 0.01, 0.06))
    assert grasps.retreat_distance(rod, opening, np.array([1.0, 0.0, 0.0]), CLEARANCE) is None
    assert grasps.retreat_distance(rod, opening, np.array([0.0, 0.0, -1.0]), CLEARANCE) == pytest.approx(back)


def test_a_grasp_retreats_where_one_of_the_fingers_free_directions_is_clear():
    bar = _box((-0.01, -0.01, -0.005), (0.01, 0.01, 0.06))
    opening = 0.02 + 2 * CLEARANCE
    assert grasps.retreat_clear(bar, np.eye(4), opening, 0.05, CLEARANCE)
    # walls behind the gripper and on both sides of its pads: no free direction
    walls = np.vstack([bar, _box((-0.06, -0.06, -0.32), (0.06, 0.06, -0.30)), _box((0.045, -0.03, -0.04), (0.05, 0.03, 0.0)),
                       _box((-0.05, -0.03, -0.04), (-0.045, 0.03, 0.0))])
    assert not grasps.retreat_clear(walls, np.eye(4), opening, 0.05, CLEARANCE)


# --------------------------------------------------------------------------- the built-in assembly
@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def bayonet():
    return builtin_assembly()


def _pair_in_r1(assembly, plan) -> np.ndarray:
    V, _ = pipeline.held_pair_mesh(pipeline._part(assembly.static), pipeline._part(assembly.moving),
                                   plan.relative_path[-1])
    return se3.transform_points(plan.left_grasp, V)


def _check_the_end(op, end: OperationEnd, cell, pair_r1: np.ndarray, home: np.ndarray) -> None:
    """What every operation's end must hold: R2 home, R1 with the pair at least the clearance above
    the table, everything after the release free in the world after it, the phases within limits."""
    names = [p.name for p in op.phases]
    assert names[:7] == ["home", "open", "transfer", "close", "assembly", "release", "retreat"]
    assert sorted(names[7:]) == ["put_down", "return"] or names[7:] == ["return"]
    assert set(names[names.index("release") + 1:]) <= set(AFTER_RELEASE_PHASES)
    q_last = op.phases[-1].trajectory.positions[-1]
    np.testing.assert_allclose(q_last[6:], home[6:], atol=1e-9)
    assert pair_bottom(cell, q_last[:6], pair_r1)[0] >= end.clearance_m - 1e-9
    for name in names[names.index("release") + 1:]:
        q = op.phase(name).trajectory.positions
        assert np.all(end.collision_free(q[:-1], q[1:])), name
    limits = cell_bounds(cell).motion
    for p in op.phases:
        assert check_limits(p.trajectory, limits).ok, p.name
    bounds = cell_bounds(cell)
    assert preflight(op, limits, start_state=home, lower=bounds.lower, upper=bounds.upper).ok


def test_the_demo_plan_puts_the_bayonet_down_at_home_and_opens_r2_as_the_part_needs(cell, bayonet, demo_plan):
    end = pipeline.plan_operation_end(demo_plan, bayonet, cell)
    assert end.home_first and end.no_put_down == ""
    assert end.release_opening_m == pytest.approx(grasps.release_opening(
        bayonet.static.vertices, bayonet.moving.vertices, demo_plan.relative_path[-1], demo_plan.right_grasp,
        cell.gripper.stroke, cell.safety_margin + grasps.RELEASE_SLACK_M))
    limits = cell_bounds(cell).motion
    op = build_operation(demo_plan.joint_path, limits, cell=cell, collision_free=CellCollisionWorld(cell).check_edges,
                         gripper_events=demo_plan.gripper_events, after_release=end)
    home = np.array(OperationConfig().home)
    _check_the_end(op, end, cell, _pair_in_r1(bayonet, demo_plan), home)
    np.testing.assert_allclose(op.phases[-1].trajectory.positions[-1], home, atol=1e-9)  # R1 at home too
    assert [(c.arm, c.position) for c in op.phase("release").gripper] == \
        [("right", pytest.approx(cell.gripper.knuckle_angle(end.release_opening_m)))]
    # R2 straight back along its tool z, at least the configured distance, R1 still
    rt = op.phase("retreat").trajectory.positions
    assert np.max(np.abs(rt[:, :6] - rt[0, :6])) < 1e-12
    a, b = fk(rt[[0, -1], 6:], tool=cell.tool.tool0_tcp)
    moved = b[:3, 3] - a[:3, 3]
    assert np.linalg.norm(moved) == pytest.approx(max(0.05, end.retreats[0].distance_m), abs=1e-6)
    assert moved @ a[:3, 2] == pytest.approx(-np.linalg.norm(moved), abs=1e-6)


def test_a_blocked_retreat_takes_the_next_free_direction_of_the_fingers(cell, bayonet, demo_plan):
    """Something 2 cm behind R2's gripper (along its tool z at the release, 3 cm about that axis): the
    retreat back along the tool axis collides, the next of the fingers' free directions (in the plane
    of the pads) is taken."""
    end = pipeline.plan_operation_end(demo_plan, bayonet, cell)
    T_end = fk(demo_plan.joint_path[-1][6:], tool=cell.tool.tool0_tcp)
    origin, back = T_end[:3, 3], -T_end[:3, 2]

    def walled(qa, qb):
        free = np.asarray(end.collision_free(qa, qb), dtype=bool)
        for q in (qa, qb):
            rel = fk(np.asarray(q)[:, 6:], tool=cell.tool.tool0_tcp)[:, :3, 3] - origin
            behind = rel @ back
            aside = np.linalg.norm(rel - behind[:, None] * back, axis=1)
            free &= ~((behind > 0.02) & (behind < 0.15) & (aside < 0.03))
        return free

    op = build_operation(demo_plan.joint_path, cell_bounds(cell).motion, cell=cell,
                         collision_free=CellCollisionWorld(cell).check_edges,
                         after_release=dataclasses.replace(end, collision_free=walled))
    note = next(n for n in op.notes if n.startswith("retreat:"))
    assert "back along its tool z: the retreat motion collides" in note, note
    rt = op.phase("retreat").trajectory.positions
    a, b = fk(rt[[0, -1], 6:], tool=cell.tool.tool0_tcp)
    moved = (b[:3, 3] - a[:3, 3]) / np.linalg.norm(b[:3, 3] - a[:3, 3])
    assert abs(moved @ a[:3, 1]) < 1e-6  # never along the closing axis: a pad would push into B2
    labels = dict(grasps.RETREAT_DIRECTIONS)
    label = next(lab for lab in labels if lab != "back along its tool z" and f"m {lab} (" in note)
    np.testing.assert_allclose(a[:3, :3].T @ moved, np.array(labels[label]) / np.linalg.norm(labels[label]),
                               atol=1e-6)


def test_put_down_poses_are_tried_home_first_then_by_joint_distance(cell):
    poses = np.array([[0.0, -2.3, 2.3, -1.5708, -1.5708, 0.0], [1.0, -1.0, 1.0, -1.0, -1.0, 0.0],
                      [0.2, -2.0, 2.0, -1.5, -1.5, 0.0]])
    end = OperationEnd(collision_free=lambda a, b: np.ones(len(a), dtype=bool), put_down=poses, home_first=True)
    lower, upper = np.array(cell.limits.lower), np.array(cell.limits.upper)
    q_from = np.array([1.0, -1.1, 1.1, -1.0, -1.0, -2 * np.pi + 0.2])
    order = end.put_down_order(q_from, lower, upper)
    np.testing.assert_allclose(order[0, :5], poses[0, :5])
    np.testing.assert_allclose(order[1, :5], poses[1, :5])
    assert order[1, 5] == pytest.approx(-2 * np.pi)  # the representation nearest where R1 is
    np.testing.assert_allclose(order[2, :5], poses[2, :5])
    nearest_first = dataclasses.replace(end, home_first=False).put_down_order(q_from, lower, upper)
    np.testing.assert_allclose(nearest_first[0, :5], poses[1, :5])


# --------------------------------------------------------------------------- a large pair: 06397
@pytest.fixture(scope="module")
def assembly_06397():
    from twinfit_core.experiment import resolve_assembly
    from twinfit_core.freeflying import datasets_root

    root = datasets_root()
    if root is None or not (root / "general" / "06397").is_dir():
        pytest.skip("dataset ../shared/datasets/tight-assemblies not found")
    return resolve_assembly("06397")


@pytest.mark.dataset
def test_the_06397_pair_gets_a_put_down_pose_where_the_fixed_home_put_it_into_the_table(cell, assembly_06397):
    """Its 0.5 m static part, held by R1 at home with the tool down, reaches into the table (the old
    fixed end of every operation); the put-down poses lift it the clearance above the table."""
    from twinfit_core.experiment import read_relative_path

    rel = read_relative_path(REPO / "config" / "paths" / "06397.npy")
    problem = pipeline.build_problem(assembly_06397, rel, cell)
    end = pipeline.operation_end(cell, problem.static_part, problem.moving_part, problem.left_grasp,
                                 problem.right_grasp, rel[-1])
    home = np.array(OperationConfig().home)
    result = end.world.check(home[None], early_exit=False, report_pairs=True)
    assert result.colliding[0] and result.pairs[0] == ("B1+B2", "table")
    V, _ = pipeline.held_pair_mesh(problem.static_part, problem.moving_part, rel[-1])
    pair = se3.transform_points(problem.left_grasp, V)
    assert np.ptp(pair, axis=0).max() > 0.45  # a large pair
    assert pair_bottom(cell, home[:6], pair)[0] < 0.0  # at home: below the table top
    assert not end.home_first and end.no_put_down == "" and len(end.put_down) > 10
    assert np.all(pair_bottom(cell, end.put_down, pair) >= end.clearance_m - 1e-9)
    q = np.hstack([end.put_down, np.repeat(home[None, 6:], len(end.put_down), axis=0)])
    assert not end.world.check(q).colliding.any()
    assert pipeline.home_problem(cell, None, end) == ""


@pytest.mark.dataset
@pytest.mark.slow
def test_a_06397_plan_executes_and_ends_with_the_pair_above_the_table(cell, assembly_06397):
    from twinfit_core.experiment import read_relative_path

    rel = read_relative_path(REPO / "config" / "paths" / "06397.npy")
    plan, _ = pipeline.plan_assembly(assembly_06397, "gpw", valid_target=1, time_budget_s=120.0, seed=0, workers=1,
                                     cell=cell, relative_path=rel)
    assert plan is not None
    end = pipeline.plan_operation_end(plan, assembly_06397, cell)
    assert pipeline.execution_problem(plan.joint_path, cell, after_release=end) == ""
    op = build_operation(plan.joint_path, cell_bounds(cell).motion, cell=cell,
                         collision_free=CellCollisionWorld(cell).check_edges, gripper_events=plan.gripper_events,
                         after_release=end)
    _check_the_end(op, end, cell, _pair_in_r1(assembly_06397, plan), np.array(OperationConfig().home))
    assert any(n.startswith("put-down: R1 at its put-down pose") for n in op.notes), op.notes
