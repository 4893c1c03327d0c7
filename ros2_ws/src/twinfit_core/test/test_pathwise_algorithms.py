"""The three path-wise IK algorithms on short real relative paths in the default cell (real IK, FK and
collision world): exact relative poses, the joint-step bound, failures at the right layer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.cell.config import BoxObstacle, default_cell_config
from twinfit_core.kinematics import ik, within_limits
from twinfit_core.pathwise import ALGORITHMS, PathwiseConfig, PathwiseProblem, Placement, make_world, solve
from twinfit_core.pathwise.dual_cpw import dual_world_poses
from twinfit_core.pathwise.gpw import gpw_split
from twinfit_core.pathwise.samplers import arm_limits, part_poses, tcp_targets, wrapped_difference

CELL = default_cell_config()
# B1 in the left TCP and B2 in the right TCP, 3 cm beyond the TCP on the tool axis, world-aligned when
# the left tool points along +x and the right tool along -x (the arms face each other)
G1 = se3.make(se3.rot_y(-np.pi / 2), [0.0, 0.0, 0.03])
G2 = se3.make(se3.rot_y(np.pi / 2), [0.0, 0.0, 0.03])
PLACEMENT = Placement(se3.make(np.eye(3), [-0.07, 0.2, 0.3]))
BOX = (np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01) for z in (-0.01, 0.01)]),
       np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                 [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]))


def pull_out_path(n: int = 50, length: float = 0.05, twist_deg: float = 30.0) -> np.ndarray:
    """B2 leaves B1 along B1's x axis by ``length`` while turning ``twist_deg`` about it."""
    s = np.linspace(0.0, 1.0, n)
    return se3.make(se3.rot_x(np.deg2rad(twist_deg) * s), np.stack([0.06 + length * s, 0 * s, 0 * s], axis=1))


def problem(path: np.ndarray, cell=CELL, parts: bool = True) -> PathwiseProblem:
    return PathwiseProblem(path, cell, G1, G2, BOX if parts else None, BOX if parts else None)


@pytest.fixture(scope="module")
def pull_out() -> PathwiseProblem:
    return problem(pull_out_path())


@pytest.fixture(scope="module")
def world(pull_out: PathwiseProblem):  # noqa: ANN201
    return make_world(pull_out)


@pytest.fixture(scope="module")
def results(pull_out: PathwiseProblem, world) -> dict:  # noqa: ANN001
    return {alg: solve(alg, pull_out, PLACEMENT, PathwiseConfig(), world) for alg in ALGORITHMS}


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_joint_path_realizes_the_relative_path_within_the_step_bound(algorithm: str, results: dict,
                                                                     pull_out: PathwiseProblem, world) -> None:  # noqa: ANN001
    r = results[algorithm]
    assert r.success, r.reason
    jp = r.joint_path
    assert jp.shape == (50, 12)
    p1 = part_poses(CELL, "left", jp[:, :6], G1)
    p2 = part_poses(CELL, "right", jp[:, 6:], G2)
    assert np.abs(se3.inverse(p1) @ p2 - pull_out.relative_path).max() < 1e-6
    assert np.abs(p1 - r.static_poses).max() < 1e-6 and np.abs(p2 - r.moving_poses).max() < 1e-6
    assert np.abs(p1[0] - PLACEMENT.static_pose).max() < 1e-9
    steps = np.abs(np.diff(jp, axis=0)).reshape(-1, 2, 6).max(axis=2)
    assert steps.max() <= PathwiseConfig().joint_step_limit_rad + 1e-12
    assert within_limits(jp[:, :6], arm_limits(CELL)).all() and within_limits(jp[:, 6:], arm_limits(CELL)).all()
    assert not world.check(jp).colliding.any()
    assert world.check_edges(jp[:-1], jp[1:]).all()
    if algorithm == "single_cpw":
        assert np.ptp(jp[:, :6], axis=0).max() == 0.0  # R1 holds B1 still
    else:
        assert np.ptp(jp[:, :6], axis=0).max() > 0.01  # both arms move
    m = r.metrics
    assert m["makespan_deg"] > 0 and m["path_error_m"] <= m["path_error_bound_m"]


def test_two_arms_are_faster_than_one(results: dict) -> None:
    single = results["single_cpw"].metrics["makespan_deg"]
    dual = results["dual_cpw"].metrics["makespan_deg"]
    gpw = results["gpw"].metrics["makespan_deg"]
    # the twist is all wrist 3 for one arm; split between two arms it halves
    assert gpw < 0.75 * single and dual < 0.75 * single
    assert results["gpw"].metrics["predicted_makespan_deg"] == pytest.approx(gpw, rel=0.05)


def test_dual_world_poses_follow_the_midpoint_recursion() -> None:
    path = pull_out_path(12, 0.1, 70.0)
    p1, p2 = dual_world_poses(path, PLACEMENT.static_pose)
    a1, a2 = PLACEMENT.static_pose, PLACEMENT.static_pose @ path[0]
    for i in range(len(path) - 1):  # the definition of the dual-arm world poses, step by step
        a2 = se3.interpolate(a2, a1 @ path[i + 1], 0.5)
        a1 = a2 @ se3.inverse(path[i + 1])
        assert np.abs(p2[i + 1] - a2).max() < 1e-12 and np.abs(p1[i + 1] - a1).max() < 1e-12


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_sudden_rotation_fails_at_its_layer(algorithm: str, world) -> None:  # noqa: ANN001
    path = pull_out_path(20)
    path[12:] = path[12:] @ se3.make(se3.rot_x(np.pi / 2), np.zeros(3))  # 90 deg jump between 11 and 12
    r = solve(algorithm, problem(path), PLACEMENT, PathwiseConfig(), world)
    assert not r.success
    assert r.failed_layer == 12 and r.reason == "joint jump at layer 12" or r.reason.endswith("joint jump at layer 12")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_obstacle_across_the_path_is_caught(algorithm: str) -> None:
    # B2 slides 30 cm along +y; a 4 cm box sits where the right gripper's fingers end up
    s = np.linspace(0.0, 1.0, 40)
    path = se3.make(np.broadcast_to(np.eye(3), (40, 3, 3)), np.stack([0.06 + 0 * s, 0.3 * s, 0 * s], axis=1))
    free_prob = problem(path)
    at = Placement(se3.make(np.eye(3), [-0.07, 0.3, 0.3]))
    ok = solve(algorithm, free_prob, at, PathwiseConfig())
    assert ok.success, ok.reason
    end_tcp = part_poses(CELL, "right", ok.joint_path[-1:, 6:], G2) @ se3.inverse(G2)
    box = BoxObstacle("block", (0.04, 0.04, 0.04), tuple(float(v) for v in end_tcp[0, :3, 3]))
    blocked = problem(path, dataclasses.replace(CELL, obstacles=(box,)))
    first_hit = int(np.argmax(make_world(blocked).check(ok.joint_path).colliding))
    assert first_hit > 0  # the unblocked solution runs into the box later on
    r = solve(algorithm, blocked, at, PathwiseConfig())
    assert not r.success
    # the prefix of the unblocked solution is still free, so the search fails no earlier than that
    assert "collision" in r.reason and first_hit <= r.failed_layer <= 39
    # kinematics alone still finds the same path: it was the obstacle
    assert solve(algorithm, blocked, at, PathwiseConfig(check_collisions=False)).success


def test_table_is_caught() -> None:
    # B2 is pushed 0.32 m down from 0.3 m above the table top: the right gripper meets the table
    s = np.linspace(0.0, 1.0, 40)
    path = se3.make(np.broadcast_to(np.eye(3), (40, 3, 3)), np.stack([0.06 + 0 * s, 0 * s, -0.32 * s], axis=1))
    r = solve("single_cpw", problem(path), PLACEMENT, PathwiseConfig())
    assert not r.success and "collision" in r.reason
    z_at_fail = 0.3 - 0.32 * s[r.failed_layer]
    assert z_at_fail < 0.08  # not before the gripper (about 4-8 cm half width) reaches the table


def test_winding_beyond_the_joint_range_fails_on_the_limit(world) -> None:  # noqa: ANN001
    # 800 deg of twist about the tool axis: the right wrist 3 would need more than its 4 pi range
    path = pull_out_path(220, 0.0, 800.0)
    r = solve("single_cpw", problem(path), PLACEMENT, PathwiseConfig(), world)
    assert not r.success and r.reason.startswith("joint limit at layer")
    assert 100 < r.failed_layer < 220
    # with both arms each wrist 3 winds about 400 deg: inside its range, and the path stays in limits
    dual = solve("dual_cpw", problem(path), PLACEMENT, PathwiseConfig(), world)
    assert dual.success, dual.reason
    lim = arm_limits(CELL)
    assert within_limits(dual.joint_path[:, :6], lim).all() and within_limits(dual.joint_path[:, 6:], lim).all()
    assert np.ptp(dual.joint_path[:, 11]) > np.deg2rad(360)


def test_gpw_split_formula() -> None:
    x, t = gpw_split(0.2, 0.6)
    assert x == pytest.approx(0.75) and t == pytest.approx(0.15)
    assert max(x * 0.2, (1 - x) * 0.6) == pytest.approx(t)  # both arms finish together
    x, t = gpw_split(np.array([0.0, np.inf, 0.3, np.inf]), np.array([0.0, 0.4, np.inf, np.inf]))
    assert x[:3].tolist() == [0.5, 0.0, 1.0] and np.isnan(x[3])
    assert t[:3].tolist() == [0.0, 0.4, 0.3] and np.isinf(t[3])


def test_gpw_splits_a_hand_made_segment_by_solo_effort(world) -> None:  # noqa: ANN001
    # one segment: B2 turns 8 deg about B1's x axis and moves 1 cm; compute t1, t2 independently
    path = pull_out_path(2, 0.01, 8.0)
    r = solve("gpw", problem(path), PLACEMENT, PathwiseConfig(), world)
    assert r.success, r.reason
    c1, c2 = r.joint_path[0, :6], r.joint_path[0, 6:]
    p1, p2 = PLACEMENT.static_pose, PLACEMENT.static_pose @ path[0]
    s1, v1 = ik(tcp_targets(CELL, "left", p2 @ se3.inverse(path[1]), G1), tool=CELL.tool.tool0_tcp)
    s2, v2 = ik(tcp_targets(CELL, "right", p1 @ path[1], G2), tool=CELL.tool.tool0_tcp)
    t1 = np.where(v1, np.abs(wrapped_difference(c1, s1)).max(axis=-1), np.inf).min()
    t2 = np.where(v2, np.abs(wrapped_difference(c2, s2)).max(axis=-1), np.inf).min()
    x = t2 / (t1 + t2)
    assert r.metrics["predicted_makespan_deg"] == pytest.approx(np.rad2deg(t1 * t2 / (t1 + t2)), rel=1e-9)
    step2 = np.abs(r.joint_path[1, 6:] - c2).max()
    assert step2 == pytest.approx((1 - x) * t2, rel=1e-9)  # R2 moved its share
    step1 = np.abs(r.joint_path[1, :6] - c1).max()
    assert step1 == pytest.approx(x * t1, rel=0.05)  # R1's rest is close to its solo share


def test_deviation_tolerance_lowers_the_step_bound(world) -> None:  # noqa: ANN001
    prob = problem(pull_out_path(50))
    tight = solve("single_cpw", prob, PLACEMENT, PathwiseConfig(deviation_tolerance_m=1e-4, joint_norm="l1"), world)
    assert not tight.success and "joint jump" in tight.reason
    eps = 0.02
    ok = solve("single_cpw", prob, PLACEMENT, PathwiseConfig(deviation_tolerance_m=eps, joint_norm="l1"), world)
    assert ok.success, ok.reason
    assert ok.metrics["joint_step_limit_rad"] < PathwiseConfig().joint_step_limit_rad
    assert ok.metrics["path_error_m"] <= eps


def test_bad_algorithm_is_an_input_error(pull_out: PathwiseProblem) -> None:
    from twinfit_core.errors import InputError

    with pytest.raises(InputError):
        solve("nope", pull_out, PLACEMENT, PathwiseConfig(check_collisions=False))
    with pytest.raises(InputError):
        PathwiseConfig(joint_norm="l2")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_an_unreachable_start_is_named_per_arm(algorithm: str, pull_out: PathwiseProblem, world) -> None:  # noqa: ANN001
    # the parts 3 m from the cell: nothing is reachable, the left arm (R1) is named first
    far = Placement(se3.make(np.eye(3), [3.0, 0.2, 0.3]))
    r = solve(algorithm, pull_out, far, PathwiseConfig(), world)
    assert not r.success and r.failed_layer == 0
    assert r.reason in ("left arm unreachable at layer 0",
                        "static arm cannot reach the placement (unreachable at layer 0)")
    # only B2's start out of reach (the path starts 2.5 m beyond B1): the right arm is named
    away = problem(pull_out_path() @ se3.make(np.eye(3), [2.5, 0.0, 0.0]))
    r = solve(algorithm, away, PLACEMENT, PathwiseConfig(), world)
    assert not r.success and r.failed_layer == 0
    assert r.reason in ("right arm unreachable at layer 0", "unreachable at layer 0")


def test_make_world_closes_the_grippers_to_the_parts() -> None:
    from twinfit_core.errors import InputError
    from twinfit_core.grasps import grip_opening
    from twinfit_core.pipeline import fitted_world

    # parts held between the finger pads (TCP z = 0): the fitted opening is the part's width + 2 x 2 mm
    held = PathwiseProblem(pull_out_path(), CELL, se3.make(se3.rot_y(-np.pi / 2), [0.0, 0.0, 0.0]),
                           se3.make(se3.rot_y(np.pi / 2), [0.0, 0.0, 0.0]), BOX, BOX)
    fitted, opened, pipeline_world = make_world(held), make_world(held, "open"), fitted_world(held)
    for arm, grasp in (("left", held.left_grasp), ("right", held.right_grasp)):
        assert fitted._openings[arm] == pytest.approx(0.024)
        assert fitted._openings[arm] == grip_opening(BOX[0], grasp, CELL.gripper.stroke)
        assert fitted._openings[arm] == pipeline_world._openings[arm]
        assert opened._openings[arm] == CELL.gripper.default_opening
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (200, 12))
    assert np.array_equal(fitted.check(q).min_distance, pipeline_world.check(q).min_distance)
    with pytest.raises(InputError):
        make_world(held, "closed")
