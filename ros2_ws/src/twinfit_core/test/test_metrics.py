"""Metrics of path-wise IK results on hand-made joint paths (real FK of the cell's UR5e arms)."""

from __future__ import annotations

import numpy as np
import pytest
from twinfit_core import se3
from twinfit_core.cell.config import default_cell_config
from twinfit_core.pathwise import metrics
from twinfit_core.pathwise.problem import PathwiseProblem
from twinfit_core.pathwise.samplers import part_poses

CELL = default_cell_config()
G1 = se3.make(se3.rot_y(-np.pi / 2), [0.0, 0.0, 0.03])
G2 = se3.make(se3.rot_y(np.pi / 2), [0.0, 0.0, 0.03])
Q_LEFT = np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2])
Q_RIGHT = np.array([-0.4, -1.3, 1.6, -1.8, -1.57, -0.1])


def problem_from_joints(joint_path: np.ndarray) -> PathwiseProblem:
    """The relative path realized exactly at the waypoints of ``joint_path``."""
    p1 = part_poses(CELL, "left", joint_path[:, :6], G1)
    p2 = part_poses(CELL, "right", joint_path[:, 6:], G2)
    return PathwiseProblem(se3.inverse(p1) @ p2, CELL, G1, G2, None, None)


def test_makespan_on_a_hand_made_path() -> None:
    jp = np.zeros((4, 12))
    jp[1, 0] = np.deg2rad(10)  # left pan +10
    jp[1, 7] = np.deg2rad(-4)  # right lift -4 -> segment max 10
    jp[2] = jp[1]
    jp[2, 11] = np.deg2rad(-20) + jp[1, 11]  # right wrist 3 -20 -> 20
    jp[3] = jp[2]  # no motion -> 0
    assert metrics.makespan_deg(jp) == pytest.approx(30.0)
    v = np.full(6, np.deg2rad(10))  # 10 deg/s everywhere -> 1 s + 2 s
    assert metrics.makespan_s(jp, v) == pytest.approx(3.0)
    v12 = np.concatenate([np.full(6, np.deg2rad(5)), np.full(6, np.deg2rad(40))])
    # segment 1: left 10/5 = 2 s vs right 4/40; segment 2: right 20/40 = 0.5 s
    assert metrics.makespan_s(jp, v12) == pytest.approx(2.5)
    assert metrics.max_joint_step_rad(jp, "max") == pytest.approx(np.deg2rad(20))
    assert metrics.max_joint_step_rad(jp, "l1") == pytest.approx(np.deg2rad(20))
    with pytest.raises(ValueError):
        metrics.makespan_s(jp, np.zeros(6))


def test_success_rate() -> None:
    assert metrics.success_rate(3, 12) == pytest.approx(0.25)
    assert metrics.success_rate(0, 0) == 0.0
    with pytest.raises(ValueError):
        metrics.success_rate(5, 3)


def test_path_error_is_zero_when_joint_motion_is_the_desired_motion() -> None:
    # only the right wrist 3 turns: B2 spins about the tool axis; the desired relative path
    # (SE(3) interpolation between the exact waypoints) is the same motion when that axis passes
    # through B2's origin (our grasp: on the tool axis)
    jp = np.tile(np.concatenate([Q_LEFT, Q_RIGHT]), (5, 1))
    jp[:, 11] += np.linspace(0.0, 0.6, 5)
    prob = problem_from_joints(jp)
    assert metrics.path_error_m(prob, jp, samples_per_segment=6) < 1e-9


def test_path_error_of_a_pan_rotation_is_the_sagitta() -> None:
    # the right shoulder pan turns by phi in one segment: B2's origin follows an arc of radius r
    # about the base axis, the desired path is its chord, so the error is r (1 - cos(phi / 2))
    phi = np.deg2rad(20)
    jp = np.tile(np.concatenate([Q_LEFT, Q_RIGHT]), (2, 1))
    jp[1, 6] += phi
    prob = problem_from_joints(jp)
    origin = part_poses(CELL, "right", jp[:1, 6:], G2)[0, :3, 3]
    base = CELL.right.base_pose[:3, 3]
    r = np.linalg.norm((origin - base)[:2])  # base z is world z (default cell)
    sagitta = r * (1 - np.cos(phi / 2))
    err = metrics.path_error_m(prob, jp, samples_per_segment=8, surface_points=np.zeros((1, 3)))
    assert err == pytest.approx(sagitta, rel=1e-6)
    bound = metrics.path_error_bound_m(prob, jp, surface_points=np.zeros((1, 3)))
    assert bound >= err
    # every point of B2 moves on an arc about the base axis: the error is at most the largest sagitta
    pts = metrics.moving_part_points(prob)  # no mesh: the cube corners
    radii = np.linalg.norm((se3.transform_points(part_poses(CELL, "right", jp[:1, 6:], G2)[0], pts) - base)[:, :2],
                           axis=1)
    err_cube = metrics.path_error_m(prob, jp, samples_per_segment=8)
    assert 0 < err_cube <= radii.max() * (1 - np.cos(phi / 2)) * (1 + 1e-6)


def test_path_error_grows_with_a_detour() -> None:
    jp = np.tile(np.concatenate([Q_LEFT, Q_RIGHT]), (3, 1))
    jp[:, 11] += np.linspace(0.0, 0.2, 3)
    prob = problem_from_joints(jp)
    base = metrics.path_error_m(prob, jp)
    detour = jp.copy()
    detour[1, 7] += 0.05  # the middle waypoint is off the relative path
    assert metrics.path_error_m(prob, detour) > base + 0.01


def test_surface_points_lie_on_the_mesh_and_are_deterministic() -> None:
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 1, 2], [0, 1, 3]])  # two triangles in the planes z = 0 and y = 0
    a = metrics.surface_points(V, F, 200, seed=3)
    assert np.array_equal(a, metrics.surface_points(V, F, 200, seed=3))
    on_plane = (np.abs(a[:, 2]) < 1e-12) | (np.abs(a[:, 1]) < 1e-12)
    assert on_plane.all() and (a.sum(axis=1) <= 1 + 1e-12).all() and (a >= -1e-12).all()


def test_the_memoized_desired_polyline_belongs_to_its_problem() -> None:
    """The desired polyline is computed once per problem: repeated calls agree exactly with a fresh
    problem, and a problem with another relative path (``dataclasses.replace``) gets its own."""
    import dataclasses

    jp = np.tile(np.concatenate([Q_LEFT, Q_RIGHT]), (6, 1))
    jp[:, 11] += np.linspace(0.0, 0.5, 6)
    jp[:, 1] += np.linspace(0.0, 0.1, 6)
    prob = problem_from_joints(jp)
    first = metrics.path_error_m(prob, jp)
    assert any(k[0] == "desired_polyline" for k in prob.memo)
    detour = jp.copy()
    detour[2, 7] += 0.05
    assert metrics.path_error_m(prob, detour) == metrics.path_error_m(problem_from_joints(jp), detour)
    assert metrics.path_error_m(prob, jp) == first
    # another path in a copy of the problem: its error is measured against its own path
    other = dataclasses.replace(prob, relative_path=problem_from_joints(detour).relative_path)
    assert not other.memo
    fresh = metrics.path_error_m(problem_from_joints(detour), detour)
    assert metrics.path_error_m(other, detour) == fresh < 0.001
    assert metrics.path_error_m(prob, detour) > 0.01
    pts = metrics.moving_part_points(prob)
    pts[:] = 0.0  # a caller changing its copy does not change the memo
    assert np.abs(metrics.moving_part_points(prob)).max() > 0
