"""After the release: R2's open gripper retreats next to B2, R1 carries the assembled pair to its
put-down pose (its home where the pair hangs clear of the table there), R2 returns home.

Real meshes (the built-in bayonet) and the real collision world; the plan is the pipeline's own
built-in demo plan (GPW-IK, seed 0, the stored built-in path)."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import grasps, pipeline, se3
from twinfit_core.cell.config import default_cell_config
from twinfit_core.collision.world import CellCollisionWorld
from twinfit_core.errors import InputError, TwinfitError
from twinfit_core.execution.operation import DEFAULT_HOME, OperationConfig, build_operation
from twinfit_core.execution.operation_end import pair_bottom
from twinfit_core.execution.routes import transfer_route
from twinfit_core.execution.timing import ur5e_limits
from twinfit_core.freeflying.builtin_assembly import builtin_assembly
from twinfit_core.plan import AssemblyPlan
from twinfit_core.registry import builtin_registry

#: R1's home lowered until its TCP (tool down) is 4 cm above the table: free for the open, empty
#: gripper, but the assembled pair reaches 5 cm beyond R1's TCP, into the table
LOW_HOME = (0.0, -2.07, 2.72, -2.21, -1.5708, 0.0) + DEFAULT_HOME


@pytest.fixture(scope="module")
def cell():
    return default_cell_config()


@pytest.fixture(scope="module")
def assembly():
    return builtin_assembly()


@pytest.fixture(scope="module")
def world(demo_plan, assembly, cell):
    return pipeline.plan_after_release_world(demo_plan, assembly, cell)


@pytest.fixture(scope="module")
def end(demo_plan, assembly, cell):
    return pipeline.plan_operation_end(demo_plan, assembly, cell)


def test_the_held_pair_is_b1_plus_b2_at_the_assembled_pose(assembly, demo_plan):
    static, moving = pipeline._part(assembly.static), pipeline._part(assembly.moving)
    V, F = pipeline.held_pair_mesh(static, moving, demo_plan.relative_path[-1])
    assert V.shape == (len(static[0]) + len(moving[0]), 3) and F.shape == (len(static[1]) + len(moving[1]), 3)
    np.testing.assert_array_equal(V[:len(static[0])], static[0])
    np.testing.assert_allclose(V[len(static[0]):], se3.transform_points(demo_plan.relative_path[-1], moving[0]))
    assert F.min() == 0 and F[len(static[1]):].min() == len(static[0]) and F.max() == len(V) - 1


def test_the_world_after_release_holds_the_pair_in_r1_and_leaves_r2_open(world, demo_plan, cell):
    assert world.part_names == ("B1+B2",)
    assert world.static_collisions == []  # the pair touches nothing rigid with R1 but its fingers
    # R1 closed on B1 as in the plan, R2 at its release opening: the bayonet's shaft is clearest of
    # the fingers with the gripper wide open
    parts = builtin_assembly()
    expected = grasps.grip_opening(np.asarray(parts.static.vertices), demo_plan.left_grasp, cell.gripper.stroke)
    assert world._openings["left"] == pytest.approx(expected)
    release = grasps.release_opening(parts.static.vertices, parts.moving.vertices, demo_plan.relative_path[-1],
                                     demo_plan.right_grasp, cell.gripper.stroke,
                                     cell.safety_margin + grasps.RELEASE_SLACK_M)
    assert world._openings["right"] == pytest.approx(release) == pytest.approx(cell.gripper.default_opening)
    # at the release pose R2's fingers, just opened around B2, stay outside the margin: the closest
    # bodies are the same as without the parts (R2's own forearm and wrist 2)
    q_end = demo_plan.joint_path[-1][None]
    with_parts = world.check(q_end, early_exit=False, distance_horizon=0.1)
    without = CellCollisionWorld(cell).check(q_end, early_exit=False, distance_horizon=0.1)
    assert not with_parts.colliding[0]
    assert with_parts.min_distance[0] == pytest.approx(without.min_distance[0])


def test_the_demo_plan_still_executes_with_the_parts(world, end, demo_plan, cell):
    assert pipeline.execution_problem(demo_plan.joint_path, cell, after_release=end) == ""
    assert pipeline.execution_problem(demo_plan.joint_path, cell, after_release=world) == ""
    op = build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell,
                         collision_free=CellCollisionWorld(cell).check_edges, after_release=end)
    assert [p.name for p in op.phases][-4:] == ["release", "retreat", "put_down", "return"]
    assert "retreat/return checked without the parts" not in op.notes
    # the bayonet hangs clear of the table at home: R1 puts it down there, both arms end at home
    assert end.home_first and any(n.startswith("put-down: R1 at its home") for n in op.notes), op.notes
    np.testing.assert_allclose(op.phases[-1].trajectory.positions[-1], OperationConfig().home, atol=1e-9)
    # every sampled step after the release is free with the pair in R1
    for name in ("retreat", "put_down", "return"):
        q = op.phase(name).trajectory.positions
        assert np.all(world.check_edges(q[:-1], q[1:])), name


def test_a_home_that_would_put_the_held_pair_into_the_table_is_not_where_r1_puts_it_down(world, demo_plan,
                                                                                          assembly, cell):
    """R1's home with the pair in the table: with only the world after the release (the pair's size
    unknown), R1's put-down pose is its home and the operation is refused; knowing the pair, R1
    puts it down elsewhere above the table and R2 returns to its home."""
    low = OperationConfig(home=LOW_HOME)
    home = np.array(LOW_HOME)[None]
    # the home itself: free without parts, the pair in R1 inside the table
    assert not CellCollisionWorld(cell).check(home).colliding[0]
    result = world.check(home, early_exit=False, report_pairs=True)
    assert result.colliding[0] and result.pairs[0] == ("B1+B2", "table")
    # without the parts the operation goes through; with only their world it is refused
    assert pipeline.execution_problem(demo_plan.joint_path, cell, operation=low) == ""
    reason = pipeline.execution_problem(demo_plan.joint_path, cell, operation=low, after_release=world)
    assert reason.startswith("the put_down motion collides"), reason
    with pytest.raises(TwinfitError, match="the put_down motion collides"):
        build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell, config=low,
                        collision_free=CellCollisionWorld(cell).check_edges,
                        collision_free_after_release=world.check_edges)
    end = pipeline.plan_operation_end(demo_plan, assembly, cell, low)
    assert not end.home_first and len(end.put_down)
    assert pipeline.execution_problem(demo_plan.joint_path, cell, operation=low, after_release=end) == ""
    op = build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell, config=low,
                         collision_free=CellCollisionWorld(cell).check_edges, after_release=end)
    q_last = op.phases[-1].trajectory.positions[-1]
    np.testing.assert_allclose(q_last[6:], LOW_HOME[6:], atol=1e-9)  # R2 at home
    assert np.max(np.abs(q_last[:6] - np.array(LOW_HOME[:6]))) > 0.1  # R1 elsewhere
    V, _ = pipeline.held_pair_mesh(pipeline._part(assembly.static), pipeline._part(assembly.moving),
                                   demo_plan.relative_path[-1])
    assert pair_bottom(cell, q_last[:6], se3.transform_points(demo_plan.left_grasp, V))[0] >= \
        low.put_down_clearance_m - 1e-9
    assert not world.check(q_last).colliding[0]


def test_a_release_with_r2_fingers_in_b2_is_refused(demo_plan, assembly, cell):
    """B2 3 cm off where R2 let go (a relative path whose end does not match the joint path): the
    open fingers and the pair overlap at the release pose -- a finding, refused with what happened."""
    assembled = demo_plan.relative_path[-1]
    # B2 moved 3 cm along R2's finger-closing axis (its tool y, seen in B1's frame): into one open finger
    y_in_b1 = (assembled[:3, :3] @ se3.inverse(demo_plan.right_grasp)[:3, :3])[:, 1]
    moved = se3.make(assembled[:3, :3], assembled[:3, 3] + 0.03 * y_in_b1)
    world = pipeline.after_release_world(cell, pipeline._part(assembly.static), pipeline._part(assembly.moving),
                                         demo_plan.left_grasp, moved)
    result = world.check(demo_plan.joint_path[-1][None], report_pairs=True)
    assert result.colliding[0] and result.pairs[0][0] == "B1+B2" and result.pairs[0][1].startswith("right/finger")
    with pytest.raises(TwinfitError, match="the release collides"):
        build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell,
                        collision_free=CellCollisionWorld(cell).check_edges,
                        collision_free_after_release=world.check_edges)


def test_the_plans_parts_come_from_the_registry(demo_plan):
    assert demo_plan.assembly == builtin_assembly().name  # planned from the core directly
    assert pipeline.plan_assembly_parts(demo_plan).name == builtin_assembly().name
    registry = builtin_registry()
    named = AssemblyPlan(**{**demo_plan.__dict__, "plan_id": "", "assembly": "builtin"})
    assert len(pipeline.plan_assembly_parts(named, registry).static.vertices) == \
        len(builtin_assembly().static.vertices)
    unknown = AssemblyPlan(**{**demo_plan.__dict__, "plan_id": "", "assembly": "no-such-assembly"})
    with pytest.raises(InputError, match="'no-such-assembly' is not in the assembly registry") as exc:
        pipeline.plan_assembly_parts(unknown, registry)
    assert "\n" not in str(exc.value)


#: a home whose direct line from the demo plan's retreat is free for the empty grippers but sweeps
#: the pair R1 carries through R2's gripper body: with the parts, the way there is another
SWEEP_HOME = (-0.8, -1.28, 1.41, -0.95, -0.74, 0.01) + DEFAULT_HOME


def test_a_way_home_whose_direct_line_sweeps_the_held_pair_through_the_cell_takes_another_route(
        world, demo_plan, cell):
    cfg = OperationConfig(home=SWEEP_HOME)
    empty = CellCollisionWorld(cell)
    without = build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell, config=cfg,
                              collision_free=empty.check_edges)
    q_from = without.phase("retreat").trajectory.positions[-1][None]
    home = np.array(SWEEP_HOME)[None]
    # both arms straight home: free for the empty grippers, the pair hits R2's gripper on the way
    assert empty.check_edges(q_from, home)[0] and not world.check_edges(q_from, home)[0]
    assert not world.check(np.vstack([q_from, home])).colliding.any()  # only the sweep collides
    line = q_from + np.linspace(0.0, 1.0, 200)[:, None] * (home - q_from)
    hit = world.check(line, early_exit=False, report_pairs=True)
    assert hit.colliding.any() and not empty.check(line).colliding.any()
    assert {p for p in hit.pairs if p} == {("B1+B2", "right/gripper_body")}
    tr, route = transfer_route("return", q_from[0], home[0], ur5e_limits(), world.check_edges, home=home[0])
    assert route != "direct"
    assert np.all(world.check_edges(tr.positions[:-1], tr.positions[1:]))
    # the operation with only that world (R1's put-down pose is its home) gets there free of the pair
    held = build_operation(demo_plan.joint_path, ur5e_limits(), cell=cell, config=cfg,
                           collision_free=empty.check_edges, collision_free_after_release=world.check_edges)
    names = [p.name for p in held.phases]
    after = np.concatenate([p.trajectory.positions for p in held.phases[names.index("retreat") + 1:]])
    np.testing.assert_allclose(after[[0, -1]], np.vstack([q_from, home]), atol=1e-9)
    assert np.all(world.check_edges(after[:-1], after[1:]))
